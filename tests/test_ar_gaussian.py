"""Exact conjugate checks of the AR Gaussian / MNIW emission."""

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from scipy import stats

from npbrs.model.emissions.ar_gaussian import ARGaussian, ARParams


def _dataset(rng, N=2, T=30, D=2):
    state = np.cumsum(rng.normal(size=(N, T, D)), axis=1)
    lengths = np.array([T - 5 * i for i in range(N)])
    return xr.Dataset({"state": (("trajectory", "time", "state_dim"), state), "length": ("trajectory", lengths)})


def test_marginal_equals_candidate_identity():
    """log p(Y|X) = log p(Y|theta) + log p0(theta) - log p(theta|Y) for any theta (Bayes' rule)."""
    rng = np.random.default_rng(0)
    ds = _dataset(rng)
    em = ARGaussian.from_dataset(ds, order=2)
    data = em.prepare(ds)
    z = jnp.zeros(data.mask.shape, jnp.int32)
    stats_ = em.suff_stats(data, jax.nn.one_hot(z, 1))
    @jax.jit  # one program (op by op it compiled about a hundred)
    def sides(key):
        theta = em.sample_prior(key, 1)
        loglik = em.log_likelihood(theta, data)[..., 0].sum()
        return em.log_marginal(stats_)[0], loglik + em.log_prior(theta)[0] - em.log_posterior(theta, stats_)[0]

    for seed in range(3):
        lhs, rhs = sides(jax.random.key(seed))
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-8)


def test_mniw_density_matches_scipy():
    em = ARGaussian(dim=2, order=1, S0=np.array([[1.0, 0.3], [0.3, 2.0]]))
    theta = em.sample_prior(jax.random.key(1), 4)
    lp = np.asarray(em.log_prior(theta))
    for k in range(4):
        Sigma = np.asarray(theta.Sigma[k])
        A = np.asarray(theta.A[k])
        ref = stats.invwishart(df=em.nu, scale=em.S0).logpdf(Sigma)
        ref += stats.matrix_normal(mean=em.M0, rowcov=Sigma, colcov=np.linalg.inv(em.K0)).logpdf(A)
        np.testing.assert_allclose(lp[k], ref, rtol=1e-9)


def test_prior_draws_have_the_right_moments():
    """E[Sigma] = S0 / (nu - D - 1) under the inverse Wishart; E[A] = M; checked as z-scores."""
    em = ARGaussian(dim=2, order=1, S0=np.array([[1.0, 0.2], [0.2, 0.5]]), nu=8.0)
    theta = em.sample_prior(jax.random.key(2), 20000)
    S = np.asarray(theta.Sigma)
    mean = em.S0 / (em.nu - 3)
    se = S.std(0) / np.sqrt(S.shape[0])
    assert np.all(np.abs(S.mean(0) - mean) < 5 * se)
    A = np.asarray(theta.A)
    assert np.all(np.abs(A.mean(0)) < 5 * A.std(0) / np.sqrt(A.shape[0]))


def test_posterior_draws_match_posterior_mean():
    rng = np.random.default_rng(3)
    ds = _dataset(rng, N=1, T=200, D=1)
    em = ARGaussian.from_dataset(ds, order=1)
    data = em.prepare(ds)
    z = jnp.zeros(data.mask.shape, jnp.int32)
    st = em.suff_stats(data, jax.nn.one_hot(z, 1))
    point = em.point_estimate(st)
    theta0 = em.sample_prior(jax.random.key(0), 1)
    draws = jax.jit(jax.vmap(lambda k: em.update(k, theta0, data, z)))(jax.random.split(jax.random.key(4), 4000))
    for name in ("A", "Sigma"):
        d = np.asarray(getattr(draws, name))[:, 0]
        target = np.asarray(getattr(point, name))[0]
        assert np.all(np.abs(d.mean(0) - target) < 5 * d.std(0) / np.sqrt(d.shape[0]) + 1e-12)


def test_window_proposal_density_is_normalised_mixture():
    rng = np.random.default_rng(5)
    ds = _dataset(rng, N=1, T=40, D=1)
    em = ARGaussian.from_dataset(ds, order=1)
    data = em.prepare(ds)
    w = jnp.zeros(data.mask.shape).at[0, 5:25].set(1.0)
    theta, lq = jax.jit(em.propose)(jax.random.key(0), data, w)
    np.testing.assert_allclose(lq, jax.jit(em.log_proposal)(theta, data, w))
    # numerically integrate q over (A, Sigma) for D = 1: it must be 1
    a = np.linspace(-4, 4, 401)
    s = np.exp(np.linspace(-8, 4, 401))
    Ag, Sg = np.meshgrid(a, s, indexing="ij")
    th = ARParams(jnp.asarray(Ag.reshape(-1, 1, 1)), jnp.asarray(Sg.reshape(-1, 1, 1)))
    dens = np.exp(np.asarray(jax.jit(jax.vmap(lambda t: em.log_proposal(t, data, w)))(th))).reshape(Ag.shape)
    total = np.trapezoid(np.trapezoid(dens * Sg, np.log(s), axis=1), a)
    np.testing.assert_allclose(total, 1.0, atol=2e-3)


def test_prior_degrees_of_freedom_must_exceed_dim_plus_one():
    """nu <= D + 1 leaves a mode without data with no posterior mean of Sigma (S0 / (nu - D - 1)), the
    parameters split-merge allocates with, so every split used to be refused silently: it is refused up front."""
    import pytest

    from npbrs.errors import ConfigError

    for nu in (3.0, 2.5, 1.0, -4.0, float("nan")):
        with pytest.raises(ConfigError, match=r"ar emission: nu .* must be greater than D \+ 1 = 3 for 2-dimensional"):
            ARGaussian(dim=2, nu=nu)
    em = ARGaussian(dim=2, nu=3.01)
    empty = em.suff_stats(em.prepare(_dataset(np.random.default_rng(0))), jnp.zeros((2, 29, 1)))
    assert np.isfinite(np.asarray(em.point_estimate(empty).Sigma)).all()
    assert ARGaussian(dim=2).nu == 4.0
