"""The irl emission's epsilon-mixture likelihood: p(a | s, k) = (1 - epsilon) pi_k(a | s) + epsilon / A.

Checks on a small random MDP: the cached policy is the mixture and normalises, the closed-form gradient the
fits and MALA use equals ``jax.grad`` of the mixture log-likelihood (for arbitrary non-negative counts, which
is what the responsibility weighting relies on), epsilon = 0 is the plain emission bit for bit, MALA targets
the mixture posterior (quadrature on a two-state problem), and a bad epsilon is a ConfigError naming it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from npbrs.errors import ConfigError
from npbrs.model.emissions.maxent_irl import MaxEntIRL
from npbrs.model.mdp import TabularMDP
from npbrs.model.planning import (
    boltzmann_log_policy,
    demonstration_log_likelihood,
    soft_value_iteration,
    transitions,
)


def random_mdp(seed=0, num_states=6, num_actions=3, num_branches=2, num_features=4):
    rng = np.random.default_rng(seed)
    next_state = rng.integers(0, num_states, (num_states, num_actions, num_branches)).astype(np.int32)
    prob = rng.dirichlet(np.ones(num_branches), (num_states, num_actions))
    return TabularMDP(next_state, prob, rng.normal(size=(num_states, num_features)))


def demos(mdp, seed=1, n=3, t=12):
    rng = np.random.default_rng(seed)
    states = rng.integers(0, mdp.num_states, (n, t))
    actions = rng.integers(0, mdp.num_actions, (n, t))
    return xr.Dataset({"state_index": (("trajectory", "time"), states),
                       "action": (("trajectory", "time"), actions), "length": ("trajectory", np.full(n, t))})


def test_cached_policy_is_the_mixture_and_normalises():
    mdp = random_mdp()
    eps = 0.3
    plain, mixed = MaxEntIRL(mdp, discount=0.8, tau=2.0), MaxEntIRL(mdp, discount=0.8, tau=2.0, epsilon=eps)
    w = jax.random.normal(jax.random.key(0), (3, mdp.num_features))
    tau = jnp.full((3,), 2.0)
    pi = np.exp(np.asarray(plain.params(w, tau).log_pi))
    theta = mixed.params(w, tau)
    np.testing.assert_allclose(np.asarray(theta.log_pi), np.log((1 - eps) * pi + eps / mdp.num_actions),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.exp(np.asarray(theta.log_pi)).sum(-1), 1.0, rtol=1e-12)
    data = mixed.prepare(demos(mdp))
    ll = np.asarray(mixed.log_likelihood(theta, data))
    expected = np.asarray(theta.log_pi)[:, np.asarray(data.state), np.asarray(data.action)]
    np.testing.assert_allclose(ll, np.moveaxis(expected, 0, -1), rtol=1e-12)


@pytest.mark.parametrize("eps", [0.0, 0.25])
def test_closed_form_gradient_is_the_mixture_gradient(eps):
    """demonstration_log_likelihood's gradient (the Boltzmann closed form on responsibility-weighted counts)
    against jax.grad through converged soft value iteration, for fractional counts."""
    mdp = random_mdp(seed=2)
    layout = transitions(mdp.next_state, mdp.prob)
    discount, tau, iters = 0.7, 1.5, 200
    rng = np.random.default_rng(3)
    rewards = jnp.asarray(rng.normal(size=(2, mdp.num_states)))
    counts = jnp.asarray(rng.gamma(0.7, 2.0, (2, mdp.num_states, mdp.num_actions)))

    def log_lik(r):
        q, _ = soft_value_iteration(r[None], mdp.next_state, mdp.prob, discount, tau, iters)
        log_pi = boltzmann_log_policy(q, tau)[0]
        if eps:
            log_pi = jnp.log((1 - eps) * jnp.exp(log_pi) + eps / mdp.num_actions)
        return log_pi

    # each side one compiled program (op by op they compiled about a hundred)
    out = jax.jit(lambda r, c: demonstration_log_likelihood(r, c, layout, discount, tau, iters, epsilon=eps))(
        rewards, counts)
    value_and_grad = jax.jit(lambda r, c: jax.value_and_grad(lambda r: jnp.sum(c * log_lik(r)))(r))
    for k in range(2):
        value, grad = value_and_grad(rewards[k], counts[k])
        np.testing.assert_allclose(out.log_lik[k], value, rtol=1e-10)
        np.testing.assert_allclose(out.grad[k], grad, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(out.log_pi[k], jax.jit(log_lik)(rewards[k]), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("mode", ["map", "sample"])
def test_epsilon_zero_is_the_plain_emission(mode):
    mdp = random_mdp(seed=4)
    data_ds = demos(mdp, seed=5)
    plain = MaxEntIRL(mdp, discount=0.8, mode=mode, fit_steps=4, propose_steps=4, mala_steps=2)
    zero = MaxEntIRL(mdp, discount=0.8, mode=mode, fit_steps=4, propose_steps=4, mala_steps=2, epsilon=0.0)
    data = plain.prepare(data_ds)
    z = jnp.asarray(np.random.default_rng(6).integers(0, 3, data.mask.shape))
    key = jax.random.key(7)
    for em in (plain, zero):
        theta = em.sample_prior(key, 3)
        new = em.update(key, theta, data, z)
        fitted = em.fit(data, z, 3)
        em.result = [np.asarray(x) for x in (*theta, *new, *fitted, em.log_likelihood(new, data))]
    for a, b in zip(plain.result, zero.result):
        np.testing.assert_array_equal(a, b)


def test_fits_and_proposals_are_deterministic_with_epsilon():
    mdp = random_mdp(seed=8)
    em = MaxEntIRL(mdp, discount=0.8, epsilon=0.2, fit_steps=5, propose_steps=5)
    data = em.prepare(demos(mdp, seed=9))
    weights = jnp.asarray(np.random.default_rng(10).random((2,) + data.mask.shape))
    w_fit = em.proposal_context(data, weights)
    np.testing.assert_array_equal(w_fit, em.proposal_context(data, weights))
    theta, log_q = em.propose_from(jax.random.key(11), data, w_fit[0])
    np.testing.assert_allclose(em.log_proposal_from(theta, data, w_fit[0]), log_q, rtol=1e-12)
    # the fit moves towards higher mixture likelihood
    z = jnp.zeros(data.mask.shape, int)
    start = em.params(jnp.zeros((1, mdp.num_features)), jnp.ones(1))
    fitted = em.fit(data, z, 1)
    assert float(em.log_likelihood(fitted, data).sum()) > float(em.log_likelihood(start, data).sum())


def test_mala_targets_the_mixture_posterior():
    """Independent chains of update (mode "sample") against the mixture posterior on a grid (two states)."""
    mdp = TabularMDP(np.array([[[0], [1]], [[1], [0]]], np.int32), np.ones((2, 2, 1)), np.array([[0.0], [1.0]]))
    eps, scale = 0.3, 1.5
    states = np.array([[0] * 8 + [1] * 8])
    actions = np.array([[1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1]])
    em = MaxEntIRL(mdp, discount=0.8, tau=1.0, prior_scale=scale, mode="sample", num_iters=60, mala_steps=2,
                   epsilon=eps)
    data = em.prepare(xr.Dataset({"state_index": (("trajectory", "time"), states),
                                  "action": (("trajectory", "time"), actions), "length": ("trajectory", [16])}))
    grid = np.linspace(-10, 10, 1001)
    q, _ = soft_value_iteration(grid[:, None] * np.array([0.0, 1.0]), mdp.next_state, mdp.prob, 0.8, 1.0, 60)
    mix = (1 - eps) * np.exp(np.asarray(boltzmann_log_policy(q, 1.0))) + eps / 2
    counts = np.zeros((2, 2))
    np.add.at(counts, (states[0], actions[0]), 1.0)
    log_post = np.sum(np.log(mix) * counts, (1, 2)) - 0.5 * (grid / scale) ** 2
    post = np.exp(log_post - log_post.max())
    post /= post.sum()
    z = jnp.zeros(data.mask.shape, int)
    num_chains = 400

    def chain(key):
        key_init, key_run = jax.random.split(key)
        theta = em.sample_prior(key_init, 1)
        theta = jax.lax.fori_loop(0, 100, lambda i, th: em.update(jax.random.fold_in(key_run, i), th, data, z),
                                  theta)
        return theta.w[0, 0]

    w = np.asarray(jax.jit(jax.vmap(chain))(jax.random.split(jax.random.key(12), num_chains)))
    mean = post @ grid
    sd = np.sqrt(post @ (grid - mean) ** 2)
    assert abs(w.mean() - mean) < 4.0 * sd / np.sqrt(num_chains)
    second = (w - mean) ** 2
    assert abs(second.mean() - sd**2) < 4.0 * second.std() / np.sqrt(num_chains)


@pytest.mark.parametrize("bad", [1.0, -0.1, 1.5, "auto", True, float("nan")])
def test_bad_epsilon_is_a_config_error_naming_it(bad):
    with pytest.raises(ConfigError, match=r"irl emission: epsilon must be a number in \[0, 1\)"):
        MaxEntIRL(random_mdp(), epsilon=bad)


def test_bad_epsilon_from_a_run_config_names_the_option(tmp_path):
    """The path of ``emission_options`` from a TOML file or robustness.py's --variant-options."""
    from npbrs.domains.tabular import save_mdp
    from npbrs.inference.config import RunConfig
    from npbrs.inference.emissions import build_emission

    mdp = random_mdp()
    save_mdp(mdp, tmp_path / "mdp.nc")
    cfg = RunConfig(demos="d.nc", emission="irl", mdp=str(tmp_path / "mdp.nc"), emission_options={"epsilon": 1.0})
    with pytest.raises(ConfigError, match=r"epsilon must be a number in \[0, 1\), got 1.0"):
        build_emission(cfg, demos(mdp))
    ok = RunConfig(demos="d.nc", emission="irl", mdp=str(tmp_path / "mdp.nc"), emission_options={"epsilon": 0.25})
    assert build_emission(ok, demos(mdp))[0].epsilon == 0.25
