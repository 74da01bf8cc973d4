"""The calibration rows of the reward ratio (npbrs.analysis.calibration), recomputed by hand.

A small highway simulation (4 x 60 steps, numpy replay only: no sampler, no JAX compilation): the greedy
experts row is exactly 1, every damaged row matches its labels relabelled here and replayed directly with
:func:`npbrs.domains.replay.replay_segmentation`, the stochastic rows are the Boltzmann experts' replays with
the documented seeds and temperature, and bad inputs get one-line errors.
"""

import inspect

import numpy as np
import pytest

from npbrs.analysis.calibration import (
    Calibration,
    calibration,
    default_tau,
    markdown_section,
    shifted_labels,
    summarize,
)
from npbrs.domains import get_domain
from npbrs.domains.experts import expert_policies, noisy_action_probs, simulate_switching, value_iteration
from npbrs.domains.replay import replay_experts, replay_segmentation
from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions.maxent_irl import MaxEntIRL

SEED, SEEDS = 3, 2


@pytest.fixture(scope="module")
def demos():
    return simulate_switching(get_domain("highway"), 4, 60, 0.05, 0)


@pytest.fixture(scope="module")
def cal(demos):
    return calibration(demos, seed=SEED, num_seeds=SEEDS)


@pytest.fixture(scope="module")
def by_hand(demos):
    """ratio(labels, policies=greedy experts, rng=None): a replay's reward over the experts' reward."""
    domain = get_domain("highway")
    experts = expert_policies(domain)
    expert = replay_experts(demos).reward.mean()

    def ratio(labels, policies=experts, rng=None):
        return replay_segmentation(demos, policies, labels, rng=rng).reward.mean() / expert

    return domain, ratio


def _rows(cal):
    return {row["row"]: row for row in cal.rows}


def test_rows_and_greedy_experts_row_exactly_one(cal):
    assert [row["row"] for row in cal.rows] == [
        "experts", "merged collide+right", "merged collide+left", "merged right+left", "one skill", "shift -5",
        "shift +5"]
    assert _rows(cal)["experts"]["greedy"] == 1.0
    assert cal.recorded_ratio == 1.0  # greedy simulated experts: the demonstrations are the experts' replay
    assert cal.temperature == 1.0 / inspect.signature(MaxEntIRL.__init__).parameters["tau"].default
    assert default_tau("factored") == inspect.signature(MaxEntIRL.__init__).parameters["tau"].default


def test_merged_rows_match_labels_relabelled_by_hand(demos, cal, by_hand):
    domain, ratio = by_hand
    z = demos["true_skill"].values
    names = domain.skill_names
    rows = _rows(cal)
    for i in range(domain.num_skills):
        for j in range(i + 1, domain.num_skills):
            i_acts, j_acts = z.copy(), z.copy()
            i_acts[z == j] = i
            j_acts[z == i] = j
            row = rows[f"merged {names[i]}+{names[j]}"]
            assert row["variants"][f"{names[i]} acts"][0] == pytest.approx(ratio(i_acts), rel=1e-12)
            assert row["variants"][f"{names[j]} acts"][0] == pytest.approx(ratio(j_acts), rel=1e-12)
            assert row["greedy"] == pytest.approx(max(ratio(i_acts), ratio(j_acts)), rel=1e-12)


def test_one_skill_and_shift_rows_match_by_hand(demos, cal, by_hand):
    domain, ratio = by_hand
    z = demos["true_skill"].values
    rows = _rows(cal)
    singles = [ratio(np.full_like(z, k)) for k in range(domain.num_skills)]
    assert rows["one skill"]["greedy"] == pytest.approx(max(singles), rel=1e-12)
    num_steps = z.shape[1]
    early, late = np.empty_like(z), np.empty_like(z)
    for n in range(z.shape[0]):
        for t in range(num_steps):
            early[n, t] = z[n, min(t + 5, num_steps - 1)]
            late[n, t] = z[n, max(t - 5, 0)]
    assert rows["shift -5"]["greedy"] == pytest.approx(ratio(early), rel=1e-12)
    assert rows["shift +5"]["greedy"] == pytest.approx(ratio(late), rel=1e-12)
    # one expert everywhere damages more than the most favourable merge of two skills
    assert rows["one skill"]["greedy"] <= max(row["greedy"] for label, row in rows.items() if "merged" in label)
    assert rows["one skill"]["greedy"] < 1.0


def test_stochastic_rows_are_the_boltzmann_experts_with_the_seeds(demos, cal, by_hand):
    domain, ratio = by_hand
    _, q = value_iteration(domain.mdp, domain.true_rewards, float(demos.attrs["discount"]))
    boltzmann = noisy_action_probs(q, 0.0, cal.temperature)
    z = demos["true_skill"].values
    draws = [ratio(z, boltzmann, np.random.default_rng([SEED, i])) for i in range(SEEDS)]
    row = _rows(cal)["experts"]
    assert row["stochastic"] == pytest.approx(np.mean(draws), rel=1e-12)
    assert row["stochastic_sd"] == pytest.approx(np.std(draws, ddof=1), rel=1e-9, abs=1e-15)
    late = shifted_labels(z, demos["length"].values, 5)
    draws = [ratio(late, boltzmann, np.random.default_rng([SEED, i])) for i in range(SEEDS)]
    assert _rows(cal)["shift +5"]["stochastic"] == pytest.approx(np.mean(draws), rel=1e-12)


def test_stochastic_rows_reproducible_with_a_seed(demos, cal):
    again = calibration(demos, seed=SEED, num_seeds=SEEDS)
    assert again.rows == cal.rows
    other = calibration(demos, seed=SEED + 1, num_seeds=SEEDS)
    assert [row["greedy"] for row in other.rows] == [row["greedy"] for row in cal.rows]
    assert [row["stochastic"] for row in other.rows] != [row["stochastic"] for row in cal.rows]


def test_a_fitted_tau_sets_the_temperature(demos):
    hot = calibration(demos, tau=0.5, seed=SEED, num_seeds=1)
    assert hot.temperature == 2.0
    assert _rows(hot)["experts"]["stochastic_sd"] == 0.0


def test_shifted_labels_within_each_length():
    labels = np.array([[0, 0, 1, 1, 2], [1, 2, 2, 0, 0]])
    lengths = np.array([5, 3])
    np.testing.assert_array_equal(shifted_labels(labels, lengths, -1), [[0, 1, 1, 2, 2], [2, 2, 2, 0, 0]])
    np.testing.assert_array_equal(shifted_labels(labels, lengths, 1), [[0, 0, 0, 1, 1], [1, 1, 2, 0, 0]])
    np.testing.assert_array_equal(shifted_labels(labels, lengths, 9), [[0, 0, 0, 0, 0], [1, 1, 1, 0, 0]])


def test_markdown_section_and_summary_over_runs(cal):
    text = markdown_section(cal)
    assert text.startswith("## Calibration")
    assert "| experts | 1.000 |" in text
    assert sum(line.startswith("| ") for line in text.splitlines()) == 1 + len(cal.rows)
    two = summarize([cal, cal._replace(rows=[{**row, "greedy": 0.5} for row in cal.rows])])
    assert two[0]["greedy"] == f"{np.mean([1.0, 0.5]):.3f} ± {np.std([1.0, 0.5], ddof=1):.3f}"
    assert "collide acts:" in two[1]["detail"]
    assert isinstance(Calibration(**cal._asdict()), Calibration)


@pytest.mark.parametrize("damage, error, words", [
    (lambda ds: ds.drop_vars("true_skill"), InputError, "no 'true_skill' variable"),
    (lambda ds: ds.drop_attrs(), InputError, "no 'domain' attribute"),
    (lambda ds: ds.assign_attrs(domain="nowhere"), ConfigError, "unknown domain 'nowhere'"),
    (lambda ds: ds.drop_vars("state_index"), InputError, "no 'state_index' variable"),
])
def test_bad_inputs_get_one_line_errors(demos, damage, error, words):
    with pytest.raises(error, match=words) as info:
        calibration(damage(demos))
    assert "\n" not in str(info.value)


def test_bad_options_get_one_line_errors(demos):
    for kwargs, words in (({"tau": 0.0}, "tau must be a positive number"),
                          ({"num_seeds": 0}, "num_seeds must be an integer >= 1"),
                          ({"shift": 0}, "shift must be an integer >= 1")):
        with pytest.raises(ConfigError, match=words):
            calibration(demos, **kwargs)
