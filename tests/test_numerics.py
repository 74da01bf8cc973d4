"""Numerics at the edges: 10^5-step sequences, extreme temperatures, skills with no steps, a saturated
truncation, and float32 against float64 on a reference problem."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import logsumexp

from npbrs.domains.tabular import gridworld
from npbrs.model.messages import feature_transitions, ffbs, forward_filter, mask_log_likelihoods, path_log_joint
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.io import make_demonstrations
from npbrs.model.emissions.ar_gaussian import ARGaussian
from npbrs.model.emissions.maxent_irl import MaxEntIRL

REPO = Path(__file__).resolve().parent.parent


def _log_space_filter(init, trans, log_lik):
    """Reference: the forward recursion in log space, log p(y_1:T)."""
    log_trans = jnp.log(trans)

    def step(log_alpha, ll):
        new = logsumexp(log_alpha[:, None] + log_trans, axis=0) + ll
        return new, None

    first = jnp.log(init) + log_lik[0]
    last, _ = jax.lax.scan(step, first, log_lik[1:])
    return logsumexp(last)


def test_hundred_thousand_steps_no_underflow():
    """T = 10^5 with log-likelihoods spread over hundreds of nats per step: the scaled filter's marginal
    matches the log-space recursion and FFBS returns a path of owned states with a finite joint."""
    T, K = 100_000, 6
    rng = np.random.default_rng(0)
    features = jnp.asarray([True, True, False, True, True, False])
    log_lik = jnp.asarray(rng.normal(-200.0, 150.0, size=(T, K)))
    log_lik = mask_log_likelihoods(log_lik, features)
    eta = jnp.asarray(rng.gamma(1.0, size=(K, K)) + 50.0 * np.eye(K))
    init, trans = feature_transitions(eta, features)
    mask = jnp.ones(T, bool)
    z, log_marginal = jax.jit(ffbs)(jax.random.key(0), init, trans, log_lik, mask)
    assert np.isfinite(float(log_marginal))
    ref = float(jax.jit(_log_space_filter)(init, trans, log_lik))
    np.testing.assert_allclose(float(log_marginal), ref, rtol=1e-10)
    z = np.asarray(z)
    assert np.isin(z, np.flatnonzero(np.asarray(features))).all()
    joint = float(path_log_joint(init, trans, log_lik, jnp.asarray(z), mask))
    assert np.isfinite(joint) and joint <= float(log_marginal) + 1e-6
    _, filtered = jax.jit(forward_filter)(init, trans, log_lik, mask)
    np.testing.assert_allclose(np.asarray(filtered).sum(-1), 1.0, atol=1e-9)


def test_impossible_sequence_gives_minus_inf_not_nan():
    """Every state forbidden at one step: the marginal is -inf (moves reject it), never NaN."""
    T, K = 1000, 3
    log_lik = jnp.zeros((T, K)).at[500].set(-jnp.inf)
    init, trans = feature_transitions(jnp.ones((K, K)), jnp.ones(K, bool))
    log_marginal, _ = forward_filter(init, trans, log_lik, jnp.ones(T, bool))
    assert float(log_marginal) == -np.inf


def _irl_problem(tau, prior_scale=1.0):
    mdp = gridworld(4, slip=0.1)
    rng = np.random.default_rng(1)
    ds = make_demonstrations(state_index=[rng.integers(0, 16, 30), rng.integers(0, 16, 20)],
                             action=[rng.integers(0, 4, 30), rng.integers(0, 4, 20)])
    emission = MaxEntIRL(mdp, tau=tau, prior_scale=prior_scale, fit_steps=5, propose_steps=5)
    return emission, emission.prepare(ds)


@pytest.mark.parametrize("tau", [1e-6, 1e-3, 1e3, 1e6])
def test_extreme_temperatures_give_finite_policies(tau):
    emission, data = _irl_problem(tau, prior_scale=10.0)
    theta = emission.sample_prior(jax.random.key(0), 4)
    log_pi = np.asarray(theta.log_pi)
    assert np.isfinite(theta.values).all() and not np.isnan(log_pi).any()
    np.testing.assert_allclose(np.exp(log_pi).sum(-1), 1.0, atol=1e-9)
    ll = np.asarray(emission.log_likelihood(theta, data))
    assert not np.isnan(ll).any() and (ll <= 1e-12).all()
    if tau <= 1e-6:  # nearly uniform policies (reward differences of a few hundred times tau)
        np.testing.assert_allclose(ll[np.asarray(data.mask)], np.log(0.25), atol=1e-2)
    # the update with every step in mode 0 and modes 1..3 empty stays finite
    z = jnp.zeros(data.mask.shape, jnp.int32)
    new = emission.update(jax.random.key(1), theta, data, z)
    assert np.isfinite(np.asarray(new.w)).all() and not np.isnan(np.asarray(new.log_pi)).any()


def test_ar_skill_with_no_steps_is_a_prior_draw():
    rng = np.random.default_rng(2)
    ds = make_demonstrations(state=[rng.normal(size=(40, 2)), rng.normal(size=(30, 2))])
    emission = ARGaussian.from_dataset(ds)
    data = emission.prepare(ds)
    theta = emission.sample_prior(jax.random.key(0), 5)
    z = jnp.zeros(data.mask.shape, jnp.int32)  # modes 1..4 have no steps
    new = emission.update(jax.random.key(1), theta, data, z)
    A, Sigma = np.asarray(new.A), np.asarray(new.Sigma)
    assert np.isfinite(A).all() and np.isfinite(Sigma).all()
    assert (np.linalg.eigvalsh(Sigma) > 0).all()
    stats = emission.suff_stats(data, jax.nn.one_hot(z, 5, dtype=data.Y.dtype))
    lm = np.asarray(emission.log_marginal(stats))
    assert np.isfinite(lm).all()
    np.testing.assert_allclose(lm[1:], 0.0, atol=1e-9)  # no data: the marginal likelihood of nothing is 1


@pytest.mark.slow  # compiles a whole sweep: minutes on a loaded 2-core machine
def test_saturated_truncation_is_counted_and_stays_finite():
    """K = 2 slots for data with 4 behaviours: births are refused and counted, nothing goes NaN."""
    rng = np.random.default_rng(3)
    coefs = [0.95, -0.9, 0.2, -0.3]
    seqs = []
    for i in range(4):
        x = np.zeros((60, 1))
        for t in range(1, 60):
            x[t] = coefs[(t // 15 + i) % 4] * x[t - 1] + rng.normal(scale=0.3 if t // 15 % 2 else 1.5)
        seqs.append(x)
    ds = make_demonstrations(state=seqs)
    emission = ARGaussian.from_dataset(ds)
    data = emission.prepare(ds)
    sampler = BPHMMSampler(emission, SamplerConfig(num_modes=2, init="unique", num_split_merge=1))
    F0, z0 = sampler.initial_segmentation(data)
    state = jax.jit(sampler.init)(jax.random.key(0), data, F0, z0)  # one program, not hundreds op by op

    @jax.jit
    def sweeps(state, key):
        def body(st, k):
            st, info = sampler.sweep(k, st, data)
            return st, (sampler.log_joint(st, data), info.birth_death.saturated, st.alpha, st.gamma, st.kappa)

        return jax.lax.scan(body, state, jax.random.split(key, 15))

    state, (lj, saturated, *hypers) = sweeps(state, jax.random.key(1))
    assert int(np.sum(saturated)) > 0
    assert np.isfinite(np.asarray(lj)).all()
    for h in hypers:
        assert np.isfinite(np.asarray(h)).all() and (np.asarray(h) > 0).all()
    assert np.asarray(state.F).any(axis=1).all()  # every sequence keeps a feature


def test_feature_probability_at_its_floor_keeps_the_log_joint_finite():
    """A rare feature's omega is stored at its floor, log(smallest normal float). In float32 exp of that
    rounds below the smallest normal and is flushed to 0, which made the Beta density of omega +inf and froze
    a boat chain after 32 sweeps: the model's density must read omega at the floor, not at 0."""
    rng = np.random.default_rng(0)
    ds = make_demonstrations(state=[rng.normal(size=(30, 1)).cumsum(0) for _ in range(3)])
    emission = ARGaussian.from_dataset(ds)
    data = emission.prepare(ds)
    sampler = BPHMMSampler(emission, SamplerConfig(num_modes=4, init="unique"))
    F0, z0 = sampler.initial_segmentation(data)
    state = jax.jit(sampler.init)(jax.random.key(0), data, F0, z0)  # one program, not hundreds op by op
    log_joint = jax.jit(sampler.log_joint)  # likewise (one program per dtype of omega)
    base = float(log_joint(state, data))
    for dtype in (jnp.float32, jnp.float64):
        floor = jnp.log(jnp.asarray(jnp.finfo(dtype).tiny, dtype))
        st = state._replace(log_omega=state.log_omega.astype(dtype).at[-1].set(floor))
        omega = jax.jit(sampler.model_params)(st)["omega"]
        assert omega.dtype == dtype and float(omega[-1]) >= float(jnp.finfo(dtype).tiny)
        lj = float(log_joint(st, data))
        assert np.isfinite(lj) and lj != base


_FLOAT32_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import jax
    jax.config.update("jax_enable_x64", {x64})
    import jax.numpy as jnp
    from npbrs.domains.tabular import gridworld
    from npbrs.model.messages import feature_transitions, forward_filter
    from npbrs.io import make_demonstrations
    from npbrs.model.emissions.ar_gaussian import ARGaussian, ARParams
    from npbrs.model.planning import soft_value_iteration

    rng = np.random.default_rng(0)
    T, K = 2000, 4
    seqs = [rng.normal(size=(T, 3)).cumsum(0) * 0.1 for _ in range(2)]
    ds = make_demonstrations(state=seqs)
    emission = ARGaussian.from_dataset(ds)
    data = emission.prepare(ds)
    theta = ARParams(jnp.asarray(np.stack([np.eye(3) * (0.2 + 0.25 * k) for k in range(K)])),
                     jnp.asarray(np.stack([np.eye(3) * 0.01 * (k + 1) for k in range(K)])))
    ll = emission.log_likelihood(theta, data)
    eta = jnp.asarray(rng.gamma(1.0, size=(K, K)) + 10 * np.eye(K))
    init, trans = feature_transitions(eta, jnp.ones(K, bool))
    marginal, _ = forward_filter(init, trans, ll[0], data.mask[0])
    stats = emission.suff_stats(data, jax.nn.one_hot(jnp.arange(T - 1) % K, K, dtype=data.Y.dtype)[None].repeat(2, 0))
    lm = emission.log_marginal(stats)
    mdp = gridworld(5, slip=0.2)
    q, v = soft_value_iteration(jnp.asarray(rng.normal(size=(2, 25))), mdp.next_state, mdp.prob, 0.9, 2.0, 80)
    out = dict(dtype=str(ll.dtype), marginal=float(marginal), log_marginal=np.asarray(lm, np.float64).tolist(),
               ll_sum=float(jnp.sum(jnp.where(data.mask[..., None], ll, 0.0))), q=np.asarray(q, np.float64).ravel().tolist())
    json.dump(out, sys.stdout)
""")


def _reference_problem(x64: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _FLOAT32_SCRIPT.format(x64=x64)], capture_output=True, text=True,
                          env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


@pytest.mark.slow  # two fresh processes
def test_float32_agrees_with_float64_on_a_reference_problem():
    """The same AR likelihood, forward filter, MNIW marginal and soft value iteration with x64 off and on
    (in fresh processes): float32 agrees to its precision (relative 1e-4 on sums of thousands of terms, 1e-3
    for the MNIW marginal). npbrs runs in float64 (:mod:`npbrs._jaxsetup`)."""
    f32, f64 = _reference_problem(False), _reference_problem(True)
    assert f32["dtype"] == "float32" and f64["dtype"] == "float64"
    assert np.isfinite(f32["marginal"]) and np.isfinite(f32["log_marginal"]).all()
    np.testing.assert_allclose(f32["marginal"], f64["marginal"], rtol=1e-4)
    np.testing.assert_allclose(f32["ll_sum"], f64["ll_sum"], rtol=1e-4)
    # the MNIW marginal of ~1,000 steps per mode of a random walk (ill-conditioned X X^T) is the least
    # precise in float32: measured 0.4-0.5 nats off on about 2,500 (relative 2e-4)
    np.testing.assert_allclose(f32["log_marginal"], f64["log_marginal"], rtol=1e-3)
    np.testing.assert_allclose(f32["q"], f64["q"], rtol=1e-4, atol=1e-4)
    # and the comparison can fail: float64 differs from float32 in the digits float32 cannot hold
    assert f32["marginal"] != f64["marginal"]


# --- the filter's log-space fallback and the inverse-CDF draw ---------------------------------------------
def _underflow_problem():
    """Two states that never switch (exact zeros off the diagonal) and log-likelihoods 1e4 apart: state 1 is
    the better path, but after step 0 its filter weight exp(-1e4) is 0 in floating point, so at step 1 the
    scaled normaliser is 0 (the old filter's marginal was -inf; the true one is log(1/2) - 1e4)."""
    init = jnp.asarray([0.5, 0.5])
    trans = jnp.eye(2)
    log_lik = jnp.asarray([[0.0, -1e4], [-1e4, 0.0], [-1e4, 0.0], [-2e4, 0.0], [0.0, 0.0]])
    return init, trans, log_lik, jnp.asarray([True, True, True, True, False])


def test_filter_falls_back_to_log_space_when_its_normaliser_underflows():
    init, trans, log_lik, mask = _underflow_problem()
    from npbrs.model.messages import _scaled_filter, log_marginal

    assert float(_scaled_filter(init, trans, log_lik, mask)[0]) == -np.inf  # what the filter returned before
    ref = float(_log_space_filter(init, trans, log_lik[:4]))
    np.testing.assert_allclose(ref, np.log(0.5) - 1e4, rtol=1e-12)
    log_z, filtered = jax.jit(forward_filter)(init, trans, log_lik, mask)
    np.testing.assert_allclose(float(log_z), ref, rtol=1e-12)
    np.testing.assert_allclose(float(jax.jit(log_marginal)(init, trans, log_lik, mask)), ref, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(filtered), [[1.0, 0.0], [0.5, 0.5]] + [[0.0, 1.0]] * 3, atol=1e-12)
    z, lz = jax.jit(ffbs)(jax.random.key(0), init, trans, log_lik, mask)
    np.testing.assert_allclose(float(lz), ref, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(z)[:4], [1, 1, 1, 1])  # the only path with a finite joint


def test_fallback_leaves_other_sequences_bit_identical():
    """Batched with a sequence that underflows, a sequence that does not gets exactly the scaled recursion's
    outputs (the fallback is a loop that skips it), and an impossible sequence (a step forbidding every state)
    keeps its marginal of -inf."""
    from npbrs.model.messages import _scaled_filter, backward_sample

    init, trans, bad_ll, mask = _underflow_problem()
    rng = np.random.default_rng(4)
    good_ll = jnp.asarray(rng.normal(-50.0, 30.0, size=bad_ll.shape))
    impossible = good_ll.at[2].set(-jnp.inf)
    trans_good = jnp.asarray([[0.9, 0.1], [0.3, 0.7]])
    inits = jnp.stack([init] * 3)
    transs = jnp.stack([trans, trans_good, trans_good])
    lls = jnp.stack([bad_ll, good_ll, impossible])
    masks = jnp.stack([mask] * 3)
    keys = jax.random.split(jax.random.key(1), 3)
    log_z, filtered = jax.jit(jax.vmap(forward_filter))(inits, transs, lls, masks)
    z, log_z2 = jax.jit(jax.vmap(ffbs))(keys, inits, transs, lls, masks)
    lz_ref, f_ref, under = _scaled_filter(init, trans_good, good_ll, mask)
    assert not bool(under)
    assert float(log_z[1]) == float(lz_ref) and float(log_z2[1]) == float(lz_ref)
    np.testing.assert_array_equal(np.asarray(filtered[1]), np.asarray(f_ref))
    np.testing.assert_array_equal(np.asarray(z[1]), np.asarray(backward_sample(keys[1], trans_good, f_ref, mask)))
    assert np.isfinite(float(log_z[0])) and float(log_z[2]) == -np.inf and float(log_z2[2]) == -np.inf


def test_inverse_cdf_never_returns_an_unowned_state():
    """With no positive finite weight the draw returns K, an index that names no state (before: state 0,
    which the sequence may not own), and the model's log joint of a path holding it is NaN, which the run's
    guards catch; ordinary weights draw as before."""
    from npbrs.model.messages import _inverse_cdf

    for u in (1e-9, 0.5, 1.0):
        assert int(_inverse_cdf(jnp.zeros(3), u)) == 3
        assert int(_inverse_cdf(jnp.asarray([jnp.nan, 1.0, 0.0]), u)) == 3
        assert int(_inverse_cdf(jnp.asarray([0.0, 0.0, jnp.inf]), u)) == 3
    assert [int(_inverse_cdf(jnp.asarray([0.0, 0.25, 0.0, 0.75]), u)) for u in (1e-9, 0.25, 0.26, 1.0)] == [1, 1, 3, 3]
    # the sentinel makes the log joint non-finite (so a chain holding it is stopped, not silently wrong)
    rng = np.random.default_rng(2)
    ds = make_demonstrations(state=[rng.normal(size=(12, 1)).cumsum(0) for _ in range(2)])
    emission = ARGaussian.from_dataset(ds)
    data = emission.prepare(ds)
    sampler = BPHMMSampler(emission, SamplerConfig(num_modes=3, init="unique"))
    F0, z0 = sampler.initial_segmentation(data)
    state = jax.jit(sampler.init)(jax.random.key(0), data, F0, z0)  # one program, not hundreds op by op
    log_joint = jax.jit(sampler.log_joint)
    assert np.isfinite(float(log_joint(state, data)))
    for t in (0, 5):
        bad = state._replace(z=state.z.at[0, t].set(3))
        assert not np.isfinite(float(log_joint(bad, data)))
