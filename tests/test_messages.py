"""Forward filter, FFBS and path densities against brute-force enumeration of all K^T paths."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from npbrs.model.messages import (
    backward_sample,
    feature_transitions,
    ffbs,
    forward_backward,
    forward_filter,
    mask_log_likelihoods,
    path_log_joint,
)

# the recursions under test, each one compiled program per shape (called op by op, the module compiled some 400
# small programs); jit traces the same functions, so what is checked is unchanged
backward_sample, feature_transitions, ffbs, forward_backward, forward_filter, mask_log_likelihoods, path_log_joint = map(
    jax.jit, (backward_sample, feature_transitions, ffbs, forward_backward, forward_filter, mask_log_likelihoods,
              path_log_joint))

K, T = 3, 5
NUM_DRAWS = 20000
Z_MAX = 5.0  # per-cell z-score threshold for Monte Carlo frequency checks


def _random_problem(seed, num_scored=T, forbidden=()):
    """Random init, transition matrix and log-likelihoods; ``forbidden`` lists (t, k) with log-lik -inf."""
    rng = np.random.default_rng(seed)
    init = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), size=K)
    log_lik = rng.normal(scale=1.5, size=(T, K))
    for t, k in forbidden:
        log_lik[t, k] = -np.inf
    step_mask = np.arange(T) < num_scored
    return init, trans, log_lik, step_mask


def _enumerate(init, trans, log_lik, step_mask):
    """All paths over the scored steps with their log joint log p(y, z): (paths (M, S), log_joint (M,))."""
    S = int(step_mask.sum())
    paths = np.array(list(itertools.product(range(K), repeat=S)), dtype=int)
    with np.errstate(divide="ignore"):
        log_init, log_trans = np.log(init), np.log(trans)
    lj = log_init[paths[:, 0]] + log_lik[0, paths[:, 0]]
    for t in range(1, S):
        lj = lj + log_trans[paths[:, t - 1], paths[:, t]] + log_lik[t, paths[:, t]]
    return paths, lj


def _brute_filter(init, trans, log_lik, step_mask):
    """p(z_t | y_{1:t}) at every step by enumerating the prefixes (the last scored filter on padding)."""
    S = int(step_mask.sum())
    out = np.zeros((T, K))
    for t in range(S):
        sub_mask = np.arange(T) < t + 1
        paths, lj = _enumerate(init, trans, log_lik, sub_mask)
        w = np.exp(lj - logsumexp(lj))
        out[t] = np.bincount(paths[:, t], weights=w, minlength=K)
    out[S:] = out[S - 1]
    return out


CASES = {
    "dense": dict(seed=0),
    "forbidden": dict(seed=1, forbidden=[(0, 2), (1, 0), (2, 2), (3, 1)]),
    "padded": dict(seed=2, num_scored=3, forbidden=[(1, 1)]),
    "padded_forbidden": dict(seed=3, num_scored=4, forbidden=[(0, 0), (2, 1), (3, 0), (3, 2)]),
}


@pytest.mark.parametrize("case", CASES)
def test_log_marginal_and_filter_match_enumeration(case):
    init, trans, log_lik, step_mask = _random_problem(**CASES[case])
    log_z, filtered = forward_filter(jnp.asarray(init), jnp.asarray(trans), jnp.asarray(log_lik), jnp.asarray(step_mask))
    _, lj = _enumerate(init, trans, log_lik, step_mask)
    np.testing.assert_allclose(float(log_z), logsumexp(lj), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(filtered), _brute_filter(init, trans, log_lik, step_mask), atol=1e-12)


@pytest.mark.parametrize("case", CASES)
def test_forward_backward_smoother_and_predictive_match_enumeration(case):
    """p(z_t | y_{1:T}) and p(z_t | y_{1:t-1}) by enumerating every path (held-out segmentation uses them)."""
    init, trans, log_lik, step_mask = _random_problem(**CASES[case])
    log_z, predicted, smoothed = forward_backward(jnp.asarray(init), jnp.asarray(trans), jnp.asarray(log_lik),
                                                  jnp.asarray(step_mask))
    paths, lj = _enumerate(init, trans, log_lik, step_mask)
    np.testing.assert_allclose(float(log_z), logsumexp(lj), rtol=1e-12, atol=1e-12)
    w = np.exp(lj - logsumexp(lj))
    S = int(step_mask.sum())
    for t in range(S):
        np.testing.assert_allclose(np.asarray(smoothed[t]), np.bincount(paths[:, t], weights=w, minlength=K),
                                   atol=1e-12)
    filtered = _brute_filter(init, trans, log_lik, step_mask)
    np.testing.assert_allclose(np.asarray(predicted[0]), init, atol=1e-12)
    for t in range(1, S):
        np.testing.assert_allclose(np.asarray(predicted[t]), filtered[t - 1] @ trans, atol=1e-12)
    np.testing.assert_allclose(np.asarray(smoothed[S:]), np.broadcast_to(np.asarray(smoothed[S - 1]), (T - S, K)),
                               atol=1e-12)


def test_unscored_steps_neither_emit_nor_transition():
    """Changing log-likelihoods of padded steps changes nothing."""
    init, trans, log_lik, step_mask = _random_problem(4, num_scored=3)
    a = forward_filter(init, trans, log_lik, step_mask)
    log_lik2 = log_lik.copy()
    log_lik2[3:] = [[50.0, -np.inf, 3.0], [-np.inf, -np.inf, -np.inf]]
    b = forward_filter(init, trans, log_lik2, step_mask)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))


def test_vmapped_filter_equals_per_sequence_filter():
    problems = [_random_problem(**CASES[c]) for c in CASES]
    stacked = [jnp.asarray(np.stack(x)) for x in zip(*problems)]
    log_z, filtered = jax.vmap(forward_filter)(*stacked)
    for n, p in enumerate(problems):
        lz, fl = forward_filter(*map(jnp.asarray, p))
        np.testing.assert_allclose(log_z[n], lz, rtol=1e-13)
        np.testing.assert_allclose(filtered[n], fl, atol=1e-13)


@pytest.mark.parametrize("case", CASES)
def test_path_log_joint_minus_marginal_is_exact_log_posterior(case):
    init, trans, log_lik, step_mask = _random_problem(**CASES[case])
    paths, lj = _enumerate(init, trans, log_lik, step_mask)
    log_post = lj - logsumexp(lj)
    S = paths.shape[1]
    full = np.concatenate([paths, np.zeros((len(paths), T - S), int)], 1)  # padding holds any state
    args = tuple(map(jnp.asarray, (init, trans, log_lik)))
    log_z, _ = forward_filter(*args, jnp.asarray(step_mask))
    got = jax.vmap(lambda z: path_log_joint(*args, z, jnp.asarray(step_mask)))(jnp.asarray(full)) - log_z
    got = np.asarray(got)
    finite = np.isfinite(log_post)
    assert finite.sum() > 5 and (case == "dense" or (~finite).any())
    np.testing.assert_allclose(got[finite], log_post[finite], rtol=1e-11, atol=1e-11)
    assert np.all(got[~finite] == -np.inf)


def _path_index(z):
    """Base-K index of each path's scored prefix: (M, S) -> (M,)."""
    return (z * (K ** np.arange(z.shape[1] - 1, -1, -1))).sum(1)


@pytest.mark.parametrize("case", CASES)
def test_ffbs_path_frequencies_match_exact_posterior(case):
    init, trans, log_lik, step_mask = _random_problem(**CASES[case])
    args = tuple(map(jnp.asarray, (init, trans, log_lik, step_mask)))
    keys = jax.random.split(jax.random.key(100 + list(CASES).index(case)), NUM_DRAWS)
    zs, log_zs = jax.jit(jax.vmap(lambda k: ffbs(k, *args)))(keys)
    zs = np.asarray(zs)
    assert zs.dtype == np.int32
    paths, lj = _enumerate(init, trans, log_lik, step_mask)
    S = paths.shape[1]
    np.testing.assert_allclose(np.asarray(log_zs), logsumexp(lj), rtol=1e-12)

    p = np.exp(lj - logsumexp(lj))
    counts = np.bincount(_path_index(zs[:, :S]), minlength=len(paths))
    assert counts[p == 0].sum() == 0, "FFBS drew a path of probability zero"
    # paths expected fewer than 20 times are pooled into one cell, where the normal approximation holds
    common = NUM_DRAWS * p >= 20
    cells_p = np.append(p[common], p[~common].sum())
    cells_n = np.append(counts[common], counts[~common].sum())
    if cells_p[-1] == 0:
        cells_p, cells_n = cells_p[:-1], cells_n[:-1]
    assert common.sum() >= 5
    z = (cells_n - NUM_DRAWS * cells_p) / np.sqrt(NUM_DRAWS * cells_p * (1 - cells_p))
    assert np.max(np.abs(z)) < Z_MAX, (np.max(np.abs(z)), z)

    # scored steps never hold a forbidden state; padding holds a state the last scored filter allows
    assert np.all(np.isfinite(np.take_along_axis(log_lik[:S], zs[:, :S].T, axis=1)))
    if S < T:
        _, filtered = forward_filter(*args)
        last = np.asarray(filtered)[S - 1]
        assert np.all(last[zs[:, S:]] > 0)


def test_ffbs_smoothed_and_pairwise_marginals_as_z_scores():
    """p(z_t = k | y) and p(z_t = j, z_{t+1} = k | y) from 20000 draws against enumeration (dense T=5 case)."""
    init, trans, log_lik, step_mask = _random_problem(5)
    args = tuple(map(jnp.asarray, (init, trans, log_lik, step_mask)))
    keys = jax.random.split(jax.random.key(7), NUM_DRAWS)
    zs = np.asarray(jax.jit(jax.vmap(lambda k: ffbs(k, *args)[0]))(keys))
    paths, lj = _enumerate(init, trans, log_lik, step_mask)
    w = np.exp(lj - logsumexp(lj))
    for t in range(T):
        p = np.bincount(paths[:, t], weights=w, minlength=K)
        f = np.bincount(zs[:, t], minlength=K) / NUM_DRAWS
        assert np.all(np.abs(f - p) < Z_MAX * np.sqrt(p * (1 - p) / NUM_DRAWS) + 1e-12)
    for t in range(T - 1):
        p = np.bincount(paths[:, t] * K + paths[:, t + 1], weights=w, minlength=K * K)
        f = np.bincount(zs[:, t] * K + zs[:, t + 1], minlength=K * K) / NUM_DRAWS
        assert np.all(np.abs(f - p) < Z_MAX * np.sqrt(p * (1 - p) / NUM_DRAWS) + 1e-12)


def test_feature_restricted_chain_with_huge_masked_likelihood():
    """dynamax's failure mode: a state outside the sequence's features with a log-likelihood 1000 nats above
    the others. Through feature_transitions + mask_log_likelihoods the marginal, the filter and FFBS are those
    of the chain restricted to the owned states."""
    rng = np.random.default_rng(11)
    K4 = 4
    eta = rng.gamma(1.0, size=(K4, K4)) + 2.0 * np.eye(K4)
    features = np.array([True, False, True, True])
    log_lik = rng.normal(size=(T, K4))
    log_lik[:, 1] = 1000.0
    step_mask = np.arange(T) < 4
    init, trans = feature_transitions(jnp.asarray(eta), jnp.asarray(features))
    ll = mask_log_likelihoods(jnp.asarray(log_lik), jnp.asarray(features))
    log_z, filtered = forward_filter(init, trans, ll, jnp.asarray(step_mask))

    # reference: the chain on the owned states only, built by hand
    own = np.flatnonzero(features)
    sub = eta[np.ix_(own, own)]
    sub = sub / sub.sum(1, keepdims=True)
    S = int(step_mask.sum())
    paths = np.array(list(itertools.product(range(len(own)), repeat=S)))
    lj = -np.log(len(own)) + log_lik[0, own[paths[:, 0]]]
    for t in range(1, S):
        lj = lj + np.log(sub[paths[:, t - 1], paths[:, t]]) + log_lik[t, own[paths[:, t]]]
    assert np.isfinite(float(log_z))
    np.testing.assert_allclose(float(log_z), logsumexp(lj), rtol=1e-12)
    assert np.all(np.asarray(filtered)[:, 1] == 0.0)

    keys = jax.random.split(jax.random.key(3), 4000)
    zs = np.asarray(jax.vmap(lambda k: ffbs(k, init, trans, ll, jnp.asarray(step_mask))[0])(keys))
    assert not np.any(zs == 1)
    w = np.exp(lj - logsumexp(lj))
    p0 = np.bincount(own[paths[:, 0]], weights=w, minlength=K4)
    f0 = np.bincount(zs[:, 0], minlength=K4) / len(zs)
    assert np.all(np.abs(f0 - p0) < Z_MAX * np.sqrt(p0 * (1 - p0) / len(zs)) + 1e-12)


def test_state_forbidden_at_some_steps_with_huge_likelihood_elsewhere():
    """A state that is -inf at one step and 800 nats above the others at the next stays exact (no
    underflow of the others through the per-step maximum)."""
    init, trans, log_lik, step_mask = _random_problem(6, forbidden=[(1, 2)])
    log_lik[2, 2] = 800.0
    log_lik[3, 0] = 700.0
    log_z, filtered = forward_filter(*map(jnp.asarray, (init, trans, log_lik, step_mask)))
    _, lj = _enumerate(init, trans, log_lik, step_mask)
    np.testing.assert_allclose(float(log_z), logsumexp(lj), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(filtered), _brute_filter(init, trans, log_lik, step_mask), atol=1e-12)


@pytest.mark.parametrize("where", ["one_step", "everywhere", "no_features"])
def test_impossible_configuration_gives_minus_inf_not_nan(where):
    init, trans, log_lik, step_mask = _random_problem(8, num_scored=4)
    if where == "one_step":
        log_lik[2] = -np.inf
    elif where == "everywhere":
        log_lik[:] = -np.inf
    else:
        init, trans = map(np.asarray, feature_transitions(jnp.ones((K, K)), jnp.zeros(K, bool)))
        log_lik = np.asarray(mask_log_likelihoods(jnp.asarray(log_lik), jnp.zeros(K, bool)))
    log_z, filtered = forward_filter(*map(jnp.asarray, (init, trans, log_lik, step_mask)))
    assert float(log_z) == -np.inf
    assert not np.any(np.isnan(np.asarray(filtered)))


def test_backward_sample_uses_given_filter():
    """backward_sample on a filter computed separately equals ffbs with the same key."""
    init, trans, log_lik, step_mask = _random_problem(**CASES["padded_forbidden"])
    args = tuple(map(jnp.asarray, (init, trans, log_lik, step_mask)))
    key = jax.random.key(5)
    _, filtered = forward_filter(*args)
    z1 = backward_sample(key, args[1], filtered, args[3])
    z2, _ = ffbs(key, *args)
    np.testing.assert_array_equal(np.asarray(z1), np.asarray(z2))


@pytest.mark.parametrize("num_states", [1, 2, 5, 15, 16, 17, 20, 31, 32, 33, 64, 100, 255, 256, 257, 300])
def test_inverse_cdf_equals_the_cumsum_draw_bit_for_bit(num_states):
    """The backward sampler's inverse CDF sums the cumulative weights as scalars in XLA's order: the same
    draws as ``jnp.cumsum``'s, including ties with u * total and zero weights, alone and under vmap."""
    from npbrs.model.messages import _inverse_cdf

    def reference(p, u):
        c = jnp.cumsum(p)
        ok = (c[-1] > 0) & jnp.isfinite(c[-1])
        return jnp.where(ok, jnp.sum(c < u * c[-1]), p.shape[0]).astype(jnp.int32)

    rng = np.random.default_rng(num_states)
    p = rng.random((400, num_states)) ** 3 * 10.0 ** rng.integers(-200, 200, (400, 1))
    p[rng.random(p.shape) < 0.3] = 0.0
    p[:5] = 0.0  # nothing to draw from: index K
    p[5, -1] = np.nan
    u = 1.0 - rng.random(400)
    cum = np.cumsum(p[10:20], axis=1)  # u on a cumulative weight exactly (a tie)
    u[10:20] = np.where(cum[:, -1] > 0, cum[:, (num_states - 1) // 2] / np.maximum(cum[:, -1], 1e-300), u[10:20])
    p, u = jnp.asarray(p), jnp.asarray(u)
    got = jax.jit(jax.vmap(_inverse_cdf))(p, u)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(jax.jit(jax.vmap(reference))(p, u)))
    for i in (0, 5, 10, 30):
        assert int(jax.jit(_inverse_cdf)(p[i], u[i])) == int(jax.jit(reference)(p[i], u[i]))
