"""Segmentation metrics: Hamming after Hungarian alignment, majority labels, counts, least-squares choice."""

from pathlib import Path

import numpy as np
import pytest

from npbrs.analysis.metrics import (
    change_point_scores,
    change_points,
    align_labels,
    co_assignment,
    count_skills,
    count_switches,
    hamming_distance,
    hamming_many_to_one,
    least_squares_segmentation,
    majority_labels,
)
from npbrs.io import load_mocap6

MOCAP6 = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap6"

# Two sequences of 5 steps; the last step of the second is padding (masked out, garbage labels).
Z_TRUE = np.array([[0, 0, 0, 1, 1], [1, 1, 2, 2, -1]])
Z_EST = np.array([[5, 5, 7, 7, 7], [7, 7, 9, 9, 42]])
MASK = np.array([[True] * 5, [True] * 4 + [False]])


def test_hamming_zero_for_permuted_labels():
    rng = np.random.default_rng(0)
    z_true = rng.integers(0, 4, size=(3, 20))
    permutation = np.array([2, 0, 3, 1]) + 10
    z_est = permutation[z_true]
    mask = np.ones_like(z_true, dtype=bool)
    assert hamming_distance(z_est, z_true, mask) == 0.0
    assert align_labels(z_est, z_true, mask) == {12: 0, 10: 1, 13: 2, 11: 3}


def test_hamming_hand_computed_case():
    # Co-occurrence (rows est 5, 7, 9; columns true 0, 1, 2): [[2, 0, 0], [1, 4, 0], [0, 0, 2]].
    # Best one-to-one map 5->0, 7->1, 9->2 matches 8 of the 9 masked steps.
    assert hamming_distance(Z_EST, Z_TRUE, MASK) == pytest.approx(1 / 9)
    assert align_labels(Z_EST, Z_TRUE, MASK) == {5: 0, 7: 1, 9: 2}


def test_hamming_ignores_masked_out_steps():
    z_est = Z_EST.copy()
    z_est[1, 4] = 5
    z_true = Z_TRUE.copy()
    z_true[1, 4] = 77
    assert hamming_distance(z_est, z_true, MASK) == pytest.approx(1 / 9)


def test_unmatched_estimated_states_count_as_errors():
    mask = np.ones((1, 4), dtype=bool)
    # One true label, two estimated: only one estimated label can be matched.
    assert hamming_distance(np.array([[0, 0, 1, 1]]), np.array([[3, 3, 3, 3]]), mask) == 0.5
    # Three estimated labels for two true ones: the third one's 2 steps are errors.
    mask = np.ones((1, 6), dtype=bool)
    z_est = np.array([[0, 0, 1, 1, 2, 2]])
    z_true = np.array([[0, 0, 1, 1, 1, 1]])
    assert hamming_distance(z_est, z_true, mask) == pytest.approx(2 / 6)
    assert len(align_labels(z_est, z_true, mask)) == 2


def test_more_true_than_estimated_labels():
    mask = np.ones((1, 6), dtype=bool)
    z_true = np.array([[0, 0, 1, 1, 2, 2]])
    assert hamming_distance(np.zeros((1, 6), dtype=int), z_true, mask) == pytest.approx(4 / 6)


@pytest.mark.skipif(not MOCAP6.is_dir(), reason=f"mocap6 data folder not found at {MOCAP6} (shared/ beside the repo)")
def test_one_state_per_sequence_on_mocap6_matches_published_figure():
    ds = load_mocap6(MOCAP6)
    n_traj, n_time = ds.sizes["trajectory"], ds.sizes["time"]
    steps = np.arange(n_time)[None, :]
    mask = (steps < ds["length"].values[:, None]) & (steps >= 1)
    assert mask.sum() == 2058
    z_est = np.broadcast_to(np.arange(n_traj)[:, None], (n_traj, n_time))
    h = hamming_distance(z_est, ds["true_skill"].values, mask)
    assert 0.77 < h < 0.79
    assert hamming_distance(ds["true_skill"].values, ds["true_skill"].values, mask) == 0.0


def test_many_to_one_hand_computed_cases():
    # Co-occurrence as above, [[2, 0, 0], [1, 4, 0], [0, 0, 2]]: each row's largest count, 2 + 4 + 2 of 9.
    assert hamming_many_to_one(Z_EST, Z_TRUE, MASK) == pytest.approx(1 / 9)
    # A true behaviour split into two estimated ones costs nothing many-to-one, half the steps one-to-one.
    mask = np.ones((1, 6), dtype=bool)
    z_true = np.array([[0, 0, 0, 0, 1, 1]])
    z_split = np.array([[4, 4, 6, 6, 8, 8]])
    assert hamming_many_to_one(z_split, z_true, mask) == 0.0
    assert hamming_distance(z_split, z_true, mask) == pytest.approx(2 / 6)
    # Two true behaviours merged into one estimated: the minority's steps are errors either way.
    z_merged = np.array([[3, 3, 3, 3, 3, 3]])
    assert hamming_many_to_one(z_merged, z_true, mask) == pytest.approx(2 / 6)
    assert hamming_distance(z_merged, z_true, mask) == pytest.approx(2 / 6)
    # Est 1 holds true (0, 0, 1, 2, 2, 2) -> 3 of 6 right (true 2); est 2 holds true (1, 1) -> 2 of 2.
    z_est = np.array([[1, 1, 1, 1, 1, 1, 2, 2]])
    z_true = np.array([[0, 0, 1, 2, 2, 2, 1, 1]])
    mask = np.ones((1, 8), dtype=bool)
    assert hamming_many_to_one(z_est, z_true, mask) == pytest.approx(3 / 8)
    # one-to-one: 1 -> 2 (3 steps), 2 -> 1 (2 steps); the same 5 of 8 here
    assert hamming_distance(z_est, z_true, mask) == pytest.approx(3 / 8)
    # Masked-out steps are not read (the padding's garbage labels would otherwise count).
    z_est2, z_true2 = Z_EST.copy(), Z_TRUE.copy()
    z_est2[1, 4], z_true2[1, 4] = 5, 77
    assert hamming_many_to_one(z_est2, z_true2, MASK) == pytest.approx(1 / 9)


def test_many_to_one_threshold_and_bounds():
    # est 1: true (0, 0, 3, 3) exactly half and half, not "more than half" -> all 4 steps errors with 0.5;
    # est 2: true (3, 3) -> right.
    z_est = np.array([[1, 1, 1, 1, 2, 2]])
    z_true = np.array([[0, 0, 3, 3, 3, 3]])
    mask = np.ones((1, 6), dtype=bool)
    assert hamming_many_to_one(z_est, z_true, mask) == pytest.approx(2 / 6)
    assert hamming_many_to_one(z_est, z_true, mask, threshold=0.5) == pytest.approx(4 / 6)
    with pytest.raises(ValueError, match="threshold"):
        hamming_many_to_one(z_est, z_true, mask, threshold=1.0)
    # never above one-to-one; one label per step scores 0 many-to-one
    rng = np.random.default_rng(3)
    for _ in range(20):
        z_true = rng.integers(0, 4, size=(2, 30))
        z_est = rng.integers(0, 7, size=(2, 30))
        mask = rng.random((2, 30)) < 0.8
        assert hamming_many_to_one(z_est, z_true, mask) <= hamming_distance(z_est, z_true, mask) + 1e-12
    unique = np.arange(60).reshape(2, 30)
    assert hamming_many_to_one(unique, z_true, mask) == 0.0


def test_majority_labels():
    # est 5: 2/2 in true 0; est 7: 4/5 in true 1; est 9: 2/2 in true 2.
    assert majority_labels(Z_EST, Z_TRUE, MASK) == {5: 0, 7: 1, 9: 2}
    assert majority_labels(Z_EST, Z_TRUE, MASK, threshold=0.8) == {5: 0, 7: None, 9: 2}
    # A skill split exactly half and half is not labelled ("more than 50%").
    mask = np.ones((1, 4), dtype=bool)
    labels = majority_labels(np.array([[1, 1, 2, 2]]), np.array([[0, 3, 3, 3]]), mask)
    assert labels == {1: None, 2: 3}
    # Several inferred skills may share a true label.
    labels = majority_labels(np.array([[1, 1, 2, 2]]), np.array([[3, 3, 3, 3]]), mask)
    assert labels == {1: 3, 2: 3}


def test_count_switches_and_skills_by_hand():
    z = np.array([[0, 0, 1, 1, 0, 9], [3, 3, 3, 3, 3, 3], [2, 4, 2, 4, 2, 4]])
    mask = np.array([[True] * 5 + [False], [True] * 6, [True, True, True, False, False, False]])
    np.testing.assert_array_equal(count_switches(z, mask), [2, 0, 2])
    assert count_skills(z, mask) == 5  # {0, 1} + {3} + {2, 4}; the padding 9 is not counted


def test_count_switches_skips_pairs_across_a_gap():
    z = np.array([[0, 1, 1, 2, 2]])
    mask = np.array([[False, True, True, True, True]])
    np.testing.assert_array_equal(count_switches(z, mask), [1])
    mask = np.array([[True, True, False, True, True]])
    np.testing.assert_array_equal(count_switches(z, mask), [1])


# Five draws on 2 sequences x 3 steps (the last step of sequence 1 is padding). Draws 2, 3 and 4 share
# the partition {(0,0), (0,1)} {(0,2), (1,0), (1,1)} under different label names; draw 0 splits it
# differently and draw 1 puts everything together, so the least-squares choice is draw 2.
DRAW_MASK = np.array([[True, True, True], [True, True, False]])
DRAWS = [
    np.array([[0, 1, 1], [1, 1, 7]]),
    np.array([[4, 4, 4], [4, 4, 4]]),
    np.array([[0, 0, 1], [1, 1, -1]]),
    np.array([[5, 5, 2], [2, 2, 0]]),
    np.array([[1, 1, 0], [0, 0, 3]]),
]


def test_co_assignment_by_hand():
    p = co_assignment(DRAWS, DRAW_MASK)
    assert p.shape == (5, 5)
    np.testing.assert_array_equal(np.diag(p), 1.0)
    np.testing.assert_array_equal(p, p.T)
    assert p[0, 1] == pytest.approx(4 / 5)  # together in draws 1..4
    assert p[0, 2] == pytest.approx(1 / 5)  # together in draw 1 only
    assert p[1, 2] == pytest.approx(2 / 5)  # draws 0 and 1
    assert p[2, 3] == 1.0 and p[3, 4] == 1.0
    np.testing.assert_array_equal(co_assignment(np.stack(DRAWS), DRAW_MASK), p)


def test_least_squares_segmentation_picks_the_consensus_draw():
    assert least_squares_segmentation(DRAWS, DRAW_MASK) == 2
    assert least_squares_segmentation(np.stack(DRAWS), DRAW_MASK) == 2


def test_subsampled_co_assignment_and_choice():
    # 40 steps, each of the 5 draw patterns above repeated over blocks of steps.
    rng = np.random.default_rng(3)
    block = np.repeat(np.arange(5), 8)
    draws = [np.array([[0, 1, 1, 1, 1]])[:, block], np.zeros((1, 40), dtype=int)]
    draws += [np.array([[0, 0, 1, 1, 1]])[:, block] + shift for shift in (0, 10, 20)]
    mask = np.ones((1, 40), dtype=bool)
    p = co_assignment(draws, mask, max_steps=12, rng=rng)
    assert p.shape == (12, 12)
    np.testing.assert_array_equal(np.diag(p), 1.0)
    assert set(np.round(p.ravel() * 5).astype(int)) <= {1, 2, 4, 5}
    np.testing.assert_array_equal(
        co_assignment(draws, mask, max_steps=12, rng=np.random.default_rng(3)), p
    )
    assert least_squares_segmentation(draws, mask, max_steps=12, rng=np.random.default_rng(5)) == 2
    assert co_assignment(draws, mask, max_steps=100).shape == (40, 40)
    with pytest.raises(ValueError, match="pass rng"):
        co_assignment(draws, mask, max_steps=12)
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        least_squares_segmentation(draws, mask, max_steps=0, rng=rng)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: hamming_distance(Z_EST, Z_TRUE[:, :4], MASK), "z_true has shape"),
        (lambda: hamming_distance(Z_EST, Z_TRUE, MASK.astype(int)), "mask must be a 2-d bool array"),
        (lambda: hamming_distance(Z_EST[0], Z_TRUE[0], MASK[0]), "mask must be a 2-d bool array"),
        (lambda: hamming_distance(Z_EST.astype(float), Z_TRUE, MASK), "z_est must hold integer labels"),
        (lambda: hamming_distance(Z_EST, Z_TRUE, np.zeros_like(MASK)), "mask selects no steps"),
        (lambda: majority_labels(Z_EST, Z_TRUE, MASK, threshold=1.0), "threshold"),
        (lambda: count_switches(Z_EST[:, :3], MASK), "z has shape"),
        (lambda: co_assignment([], MASK), "z_draws is empty"),
        (lambda: co_assignment([Z_EST, Z_EST[:, :2]], MASK), r"z_draws\[1\] has shape"),
        (lambda: least_squares_segmentation([Z_EST], np.zeros_like(MASK)), "mask selects no steps"),
    ],
)
def test_bad_shapes_and_values_raise(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_change_point_scores_hand_built_case():
    """True changes at 10 and 30 (sequence 0) and 20 (sequence 1); estimated at 8 (2 away), 13 (3 away of
    10, but 10 is taken), 37 (7 away: too far) and 20 (exact): TP 2 of 4 estimated and 3 true."""
    T = 50
    mask = np.ones((2, T), bool)
    mask[1, 40:] = False
    true = np.zeros((2, T), int)
    true[0, 10:30], true[0, 30:] = 1, 2
    true[1, 20:] = 5
    est = np.zeros((2, T), int)
    est[0, 8:13], est[0, 13:37], est[0, 37:] = 4, 7, 4  # labels differ from the truth's: no alignment needed
    est[1, 20:] = 1
    est[1, 45:] = 3  # a change in the padding does not count
    assert [c.tolist() for c in change_points(est, mask)] == [[8, 13, 37], [20]]
    s = change_point_scores(est, true, mask, tolerance=5)
    assert (s["matched"], s["estimated"], s["true"]) == (2, 4, 3)
    assert s["precision"] == 0.5 and s["recall"] == pytest.approx(2 / 3)
    assert s["f1"] == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    wide = change_point_scores(est, true, mask, tolerance=7)  # 37 now reaches 30
    assert (wide["matched"], wide["precision"], wide["recall"]) == (3, 0.75, 1.0)
    exact = change_point_scores(true, true, mask, tolerance=0)
    assert exact["f1"] == 1.0 and exact["matched"] == 3
    none = change_point_scores(np.zeros((2, T), int), np.zeros((2, T), int), mask)
    assert none["f1"] == 1.0 and none["estimated"] == none["true"] == 0
    missed = change_point_scores(np.zeros((2, T), int), true, mask)
    assert (missed["precision"], missed["recall"], missed["f1"]) == (1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="tolerance"):
        change_point_scores(est, true, mask, tolerance=-1)


def test_the_tests_independent_hamming_agrees_with_npbrs_on_random_segmentations():
    """tests/run_checks.py's Hungarian Hamming (scipy on confusion counts), which the run tests compare the
    summaries against, agrees with npbrs.inference.metrics.hamming_distance, and a hand-made case."""
    from run_checks import one_to_one_hamming

    from npbrs.inference.metrics import hamming_distance

    assert one_to_one_hamming([[0, 0, 1, 1, 2]], [[1, 1, 0, 0, 0]], [[True] * 5]) == pytest.approx(0.2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        z, truth = rng.integers(0, 5, (3, 30)), rng.integers(0, 3, (3, 30))
        mask = rng.random((3, 30)) < 0.8
        assert one_to_one_hamming(z, truth, mask) == pytest.approx(hamming_distance(z, truth, mask), abs=1e-12)
