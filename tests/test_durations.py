"""The minimum behaviour duration (npbrs.model.durations): its structured transitions against the dense matrix,
its filter, smoother, path density and FFBS against enumeration of every path of the semi-Markov chain, the
model's prior of z against the same enumeration (and the collapsed prior summing to one), the counts, the
starting segmentations, and the option's plumbing. The whole sweep under a minimum duration is checked by the
Geweke test (tests/test_geweke.py, slow)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from npbrs.errors import ConfigError
from npbrs.inference.config import RunConfig, sampler_config
from npbrs.inference.init import lengthen_segments
from npbrs.inference.moves.conditionals import sample_z
from npbrs.model import durations
from npbrs.model.bp_hmm import SwitchingChain, log_z_prior_collapsed, transition_counts


def _semi_markov_log_prob(z, init, trans, D, n=None):
    """log p(z) of the chain with minimum duration D, step by step from its definition (None: impossible)."""
    n = len(z) if n is None else n
    lp, run = np.log(init[z[0]]), 1
    for t in range(1, n):
        if z[t] != z[t - 1]:
            if run < D:
                return -np.inf
            lp, run = lp + np.log(trans[z[t - 1], z[t]]), 1
        else:
            if run >= D:
                lp += np.log(trans[z[t], z[t]])
            run += 1
    return lp


def _problem(K=3, T=7, seed=0):
    rng = np.random.default_rng(seed)
    return np.full(K, 1.0 / K), rng.dirichlet(np.ones(K), K), rng.normal(size=(T, K))


@pytest.mark.parametrize("D", [2, 3])
def test_structured_transitions_are_the_dense_matrix(D):
    _, trans, _ = _problem(K=4)
    op = durations.DurationTransitions(jnp.asarray(trans), D)
    P = np.asarray(op.dense())
    assert np.allclose(P.sum(1), 1.0)
    v = np.random.default_rng(1).random(4 * D)
    assert np.allclose(op.predict(jnp.asarray(v)), v @ P, atol=1e-14)
    assert np.allclose(op.smooth(jnp.asarray(v)), P @ v, atol=1e-14)
    assert np.allclose(op.log_predict(jnp.log(jnp.asarray(v))), np.log(v @ P), atol=1e-13)
    columns = np.asarray(jax.jit(jax.vmap(op.column))(jnp.arange(4 * D)))
    assert np.array_equal(columns.T, P)
    # P itself, from the definition: forced steps, then stay with pi_kk or enter (j, 0) with pi_kj
    for a, b in itertools.product(range(4 * D), repeat=2):
        (ka, ca), (kb, cb) = divmod(a, D), divmod(b, D)
        want = (1.0 if ka == kb and cb == ca + 1 else trans[ka, kb] if ca == D - 1 and (
            (ka != kb and cb == 0) or (ka == kb and cb == D - 1)) else 0.0)
        assert P[a, b] == pytest.approx(want), (a, b)


@pytest.mark.parametrize("D,n", [(2, 7), (3, 5)])
def test_filter_smoother_and_paths_match_enumeration(D, n):
    """log p(y), the smoothed marginals and every path's joint against the sum over all K^T paths (n scored
    steps of T = 7; the rest is padding)."""
    init, trans, ll = _problem()
    T, K = ll.shape
    mask = np.arange(T) < n
    paths = np.array(list(itertools.product(range(K), repeat=n)))
    lps = np.array([_semi_markov_log_prob(z, init, trans, D) + ll[np.arange(n), z].sum() for z in paths])
    assert np.isinf(lps).any() and np.isfinite(lps).any()
    args = (jnp.asarray(init), jnp.asarray(trans), jnp.asarray(ll), jnp.asarray(mask))
    assert float(jax.jit(durations.log_marginal, static_argnums=4)(*args, D)) == pytest.approx(logsumexp(lps),
                                                                                               abs=1e-12)
    log_z, _, smoothed = jax.jit(durations.forward_backward, static_argnums=4)(*args, D)
    assert float(log_z) == pytest.approx(logsumexp(lps), abs=1e-12)
    w = np.exp(lps - logsumexp(lps))
    want = np.array([[w[paths[:, t] == k].sum() for k in range(K)] for t in range(n)])
    assert np.allclose(np.asarray(smoothed)[:n], want, atol=1e-12)
    pad = lambda z: np.concatenate([z, np.zeros(T - n, int)])  # noqa: E731
    joint = jax.jit(jax.vmap(lambda z: durations.path_log_joint(*args[:3], z, args[3], D)))
    got = np.asarray(joint(jnp.asarray(np.stack([pad(z) for z in paths]))))
    assert np.array_equal(np.isinf(got), np.isinf(lps))
    assert np.allclose(got[np.isfinite(lps)], lps[np.isfinite(lps)], atol=1e-12)


def test_ffbs_draws_paths_with_their_posterior_probabilities():
    init, trans, ll = _problem(T=6)
    D, (T, K) = 3, ll.shape
    paths = np.array(list(itertools.product(range(K), repeat=T)))
    lps = np.array([_semi_markov_log_prob(z, init, trans, D) + ll[np.arange(T), z].sum() for z in paths])
    p = np.exp(lps - logsumexp(lps))
    keys = jax.random.split(jax.random.key(0), 40000)
    draw = jax.jit(jax.vmap(lambda k: durations.ffbs(k, jnp.asarray(init), jnp.asarray(trans), jnp.asarray(ll),
                                                     jnp.ones(T, bool), D)[0]))
    zs = np.asarray(draw(keys))
    freq = np.bincount(np.ravel_multi_index(zs.T, (K,) * T), minlength=len(paths)) / len(zs)
    assert freq[p == 0].sum() == 0  # never a segment shorter than D (but the last)
    top = np.argsort(-p)[:10]
    se = np.sqrt(p[top] * (1 - p[top]) / len(zs))
    assert np.all(np.abs(freq[top] - p[top]) < 5 * se), np.c_[p[top], freq[top]]


def test_the_models_prior_of_z_is_the_semi_markov_chain():
    """SwitchingChain's log_prob against the definition, its forward draws never short, and the collapsed prior
    log p(z | F, gamma, kappa) (eta integrated out) a distribution over every z (it sums to one)."""
    D, T, K = 2, 6, 3
    F = jnp.array([[True, False, True]])
    eta = jnp.asarray(np.random.default_rng(2).gamma(1.0, size=(1, K, K)))
    mask = jnp.ones((1, T), bool)
    chain = SwitchingChain(F, eta, mask, min_duration=D)
    init, trans = np.asarray(chain.init[0]), np.asarray(chain.trans[0])
    owned = [0, 2]
    paths = np.array(list(itertools.product(owned, repeat=T)))
    got = np.asarray(jax.jit(jax.vmap(lambda z: chain.log_prob(z[None])))(jnp.asarray(paths)))
    want = np.array([_semi_markov_log_prob(z, init, trans, D) for z in paths])
    finite = np.isfinite(want)
    assert np.array_equal(np.isinf(got), ~finite) and np.allclose(got[finite], want[finite])
    assert logsumexp(got) == pytest.approx(0.0, abs=1e-12)
    draws = np.asarray(jax.jit(jax.vmap(chain.sample))(jax.random.split(jax.random.key(1), 2000)))[:, 0]
    assert not np.asarray(durations.short_exits(jnp.asarray(draws), jnp.ones_like(draws, bool), D)).any()
    assert np.isin(draws, owned).all()
    prior = jax.jit(jax.vmap(lambda z: log_z_prior_collapsed(z[None], F, mask, 0.7, 2.0, D)))
    collapsed = np.asarray(prior(jnp.asarray(paths)))
    assert np.array_equal(np.isinf(collapsed), np.isinf(want))
    assert logsumexp(collapsed) == pytest.approx(0.0, abs=1e-12)


def test_only_free_transitions_are_counted():
    z = jnp.array([[0, 0, 0, 0, 1, 1, 1, 2, 2, 2]])
    mask = jnp.ones_like(z, bool)
    n = np.asarray(transition_counts(z, mask, 3, 3))[0]
    # segment 0 (4 steps): one stay after 3 steps, then the exit 0 -> 1; segment 1 (3 steps): the exit 1 -> 2;
    # the last segment (3 steps): nothing after its third step
    want = np.zeros((3, 3))
    want[0, 0] = want[0, 1] = want[1, 2] = 1
    assert np.array_equal(n, want)
    assert np.array_equal(np.asarray(transition_counts(z, mask, 3, 1)), np.asarray(transition_counts(z, mask, 3)))
    assert not bool(durations.short_exits(z, mask, 3)[0]) and bool(durations.short_exits(z, mask, 4)[0])


def test_the_z_move_keeps_every_segment_at_least_the_minimum():
    rng = np.random.default_rng(3)
    N, T, K, D = 4, 30, 3, 5
    ll = jnp.asarray(rng.normal(scale=3.0, size=(N, T, K)))  # noisy evidence that alone would switch often
    F = jnp.ones((N, K), bool)
    eta = jnp.ones((N, K, K))
    mask = jnp.asarray(np.arange(T)[None] < np.array([30, 28, 25, 30])[:, None])
    draw = jax.jit(sample_z, static_argnums=5)
    z_free, _ = draw(jax.random.key(0), F, eta, ll, mask, 1)
    z, log_marginal = draw(jax.random.key(0), F, eta, ll, mask, D)
    assert bool(durations.short_exits(z_free, mask, D).any())
    assert not bool(durations.short_exits(z, mask, D).any())
    assert np.all(np.isfinite(np.asarray(log_marginal)))


def test_starting_segmentations_are_lengthened():
    z = np.array([[0, 0, 1, 1, 1, 1, 2, 0, 0, 0, 3, 3], [4, 1, 1, 1, 1, 9, 9, 9, 9, 9, 9, 9]])
    mask = np.ones_like(z, bool)
    mask[1, 7:] = False
    out = lengthen_segments(z, mask, 3)
    assert out[0].tolist() == [1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 3, 3]  # the last segment may stay short
    assert out[1].tolist() == [1, 1, 1, 1, 1, 9, 9, 9, 9, 9, 9, 9]  # the first takes the next one's skill
    assert not np.asarray(durations.short_exits(jnp.asarray(out), jnp.asarray(mask), 3)).any()


def test_the_option_reaches_the_sampler_and_is_checked():
    cfg = RunConfig(demos="d.nc", min_duration=4).validate()
    assert sampler_config(cfg).min_duration == 4 and sampler_config(RunConfig()).min_duration == 1
    with pytest.raises(ConfigError, match="min_duration must be >= 1, got 0"):
        RunConfig(demos="d.nc", min_duration=0).validate()
    with pytest.raises(ConfigError, match="min_duration"):
        RunConfig(demos="d.nc", min_duration=2.5).validate()


@pytest.mark.parametrize("min_duration,finds_the_switch", [(1, True), (40, False)])
def test_heldout_evaluation_decodes_under_the_runs_minimum_duration(tmp_path, min_duration, finds_the_switch):
    """Held-out segmentation uses the run's min_duration: two AR skills switching at step 15 of 30 are found
    with no minimum, and with a minimum of 40 steps (longer than the sequences) no switch is possible."""
    import xarray as xr
    from test_heldout import _fake_run

    from npbrs.analysis.heldout import evaluate_heldout
    from npbrs.io import save_demonstrations

    rng = np.random.default_rng(0)
    T = 30
    truth = (np.arange(T)[None, :] >= 15).astype(np.int64).repeat(2, 0)
    x = np.zeros((2, T, 1))
    for t in range(1, T):
        x[:, t, 0] = np.where(truth[:, t] == 0, 0.95, -0.9) * x[:, t - 1, 0] + 0.3 * rng.normal(size=2) + 0.5
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), x), "length": ("trajectory", np.array([T, T])),
                     "true_skill": (("trajectory", "time"), truth)})
    save_demonstrations(ds, tmp_path / "ar.nc")
    theta = {"A": np.array([[[0.95]], [[-0.9]], [[0.0]]]), "Sigma": np.full((3, 1, 1), 0.09)}
    run = _fake_run(tmp_path / "run", tmp_path / "ar.nc", truth[:, 1:], np.ones((2, T - 1), bool), theta,
                    emission="ar", min_duration=min_duration)
    result = evaluate_heldout(run, tmp_path / "ar.nc", write=False)
    assert np.isfinite(result["state_log_density_per_step"])
    assert (result["change_point_recall"] == 1.0) == finds_the_switch, result


@pytest.mark.slow
def test_a_run_with_a_minimum_duration_writes_no_shorter_behaviour(tmp_path):
    """``npbrs run --min-duration 8`` end to end on the suite's tiny AR problem (its own compiled sweep): the
    option is recorded, every kept draw's segments but the last of a sequence last 8 steps or more, and the
    segmentation still finds the switches every 20 steps: the median Hamming distance of three seeds (one seed
    of 30 sweeps is one chain's luck: seeds 0, 1 and 2 gave 0.35, 0.20 and 0.19 after split-merge's allocation
    change of 2026-12-25, 0.20, 0.20 and 0.22 before). The runs share one compiled sweep."""
    import json

    import tiny
    import xarray as xr

    from npbrs.cli import main

    demos = tiny.write(tmp_path / "demos.nc")
    hamming = []
    for seed in (0, 1, 2):
        out = tmp_path / f"run{seed}"
        status = main(["run", demos, "--emission", "ar", "--chains", "2", "--num-modes", "5", "--sweeps", "30",
                       "--min-duration", "8", "--seed", str(seed), "--out", str(out), "--quiet"])
        assert status in (0, None)
        assert json.loads((out / "config.json").read_text())["min_duration"] == 8
        with xr.open_dataset(out / "z_draws.nc", engine="h5netcdf") as zds:
            z, mask = np.asarray(zds["z"].values), np.asarray(zds["mask"].values, bool)
        for draw in z.reshape(-1, *z.shape[-2:]):
            assert not np.asarray(durations.short_exits(jnp.asarray(draw), jnp.asarray(mask), 8)).any()
        hamming.append(json.loads((out / "summary.json").read_text())["hamming"])
    assert np.median(hamming) < 0.25, hamming


def test_a_minimum_longer_than_every_sequence_is_refused_before_anything_is_written(tmp_path):
    import tiny

    from npbrs.inference.run import run

    demos = tiny.write(tmp_path / "demos.nc")
    cfg = RunConfig(demos=demos, emission="ar", chains=1, num_modes=5, sweeps=1, min_duration=45)
    with pytest.raises(ConfigError, match=r"min_duration 45 is longer than the longest sequence of .*demos.nc "
                                          r"\(39 scored steps\): no behaviour could ever end; give at most 39"):
        run(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_flips_accept_by_the_duration_chains_marginal():
    """The first flip of a sweep (feature 0 of the one sequence) is accepted with probability min(1, rho), rho
    from the marginals under the run's minimum duration: checked on 4000 keys, on data that alternates between
    two skills every 2 steps, where a minimum of 3 makes owning both skills worth far less than with none. The
    same check with the flips' marginals taken from the plain chain (the Geweke test's duration_flips mutant,
    which that test does not see at its size) fails."""
    import geweke_mutations as gm

    from npbrs.inference.moves import flips
    from npbrs.inference.moves.marginals import sequence_log_marginals
    from npbrs.inference.state import BPHMMState

    D, T = 3, 12
    which = (np.arange(T) // 2) % 2  # skill 0, 0, 1, 1, 0, 0, ...
    ll = jnp.asarray(np.where(np.arange(2)[None, :] == which[:, None], 0.0, -1.5)[None])  # (1, T, 2)
    mask = jnp.ones((1, T), bool)
    F = jnp.ones((1, 2), bool)
    eta = jnp.ones((1, 2, 2))
    state = BPHMMState(F, jnp.zeros((1, T), jnp.int32), eta, None, jnp.log(jnp.array([0.5, 0.5])),
                       jnp.asarray(1.0), jnp.asarray(1.0), jnp.asarray(1.0))

    def accept_prob(min_duration):
        off = F.at[0, 0].set(False)
        marginals = jax.jit(sequence_log_marginals, static_argnums=4)  # one program, not op by op
        log_r = (marginals(off, eta, ll, mask, min_duration)
                 - marginals(F, eta, ll, mask, min_duration))[0]  # prior odds 1 at omega 1/2
        return float(jnp.minimum(1.0, jnp.exp(log_r)))

    def frequency():
        move = jax.jit(jax.vmap(lambda k: flips.flip_features(k, state, ll, mask, D)[0].F[0, 0]))
        return 1.0 - float(np.mean(np.asarray(move(jax.random.split(jax.random.key(0), 4000)))))

    want, plain = accept_prob(D), accept_prob(1)
    se = np.sqrt(want * (1 - want) / 4000)
    assert abs(plain - want) > 10 * se, (want, plain)  # the check can tell the two chains apart
    assert abs(frequency() - want) < 4 * se, (frequency(), want)
    mutant = next(m for m in gm.MUTANTS if m.name == "duration_flips")
    with gm.applied(mutant):
        broken = frequency()
    assert abs(broken - want) > 4 * se, (broken, want)
