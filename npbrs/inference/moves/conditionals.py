r"""The Gibbs updates of one sweep: z, theta, eta, omega and alpha, and the (gamma, kappa) random walk.

Each conditional has two forms: ``sample_*``, the draw from it given arrays (the sampler's initialisation
calls these before it has a state), and ``update_*``, the move ``(key, state, ...) -> (state, info)`` of the
sweep, which reads its arguments from the state and writes the draw back.

- :func:`update_z`: z_i | F, eta, theta, X by blocked forward-filter backward-sample;
- :func:`update_theta`: theta | z, X (the emission's update);
- :func:`update_eta`: eta | z, F;
- :func:`update_omega_alpha`: omega | F, then alpha | omega;
- :func:`update_gamma_kappa`: (gamma, kappa) | owned eta by random-walk MH, the unowned eta redrawn.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln, logsumexp

from npbrs.model.messages import feature_transitions, ffbs, mask_log_likelihoods
from npbrs.inference.moves.marginals import _NEG_INF
from npbrs.inference.state import (
    BPHMMState,
    EtaInfo,
    HyperInfo,
    OmegaAlphaInfo,
    SamplerConfig,
    ThetaInfo,
    ZInfo,
)
from npbrs.model.bp_hmm import transition_counts
from npbrs.model.emissions.base import Emission

__all__ = [
    "ZInfo",
    "ThetaInfo",
    "EtaInfo",
    "OmegaAlphaInfo",
    "HyperInfo",
    "sample_z",
    "update_z",
    "update_theta",
    "sample_eta",
    "update_eta",
    "sample_omega_alpha",
    "update_omega_alpha",
    "sample_gamma_kappa",
    "update_gamma_kappa",
]


def sample_z(key, F, eta, log_lik, mask):
    """Blocked FFBS of every sequence: z_i ~ p(z_i | F_i, eta_i, theta, x_i). Returns (z (N, T), log marginals)."""

    def one(k, eta_i, f_i, ll_i, m_i):
        init, trans = feature_transitions(eta_i, f_i)
        return ffbs(k, init, trans, mask_log_likelihoods(ll_i, f_i), m_i)

    keys = jax.random.split(key, F.shape[0])
    return jax.vmap(one)(keys, eta, F, log_lik, mask)


def update_z(key, state: BPHMMState, log_lik, mask) -> tuple[BPHMMState, ZInfo]:
    """The move of :func:`sample_z`: z from ``state``'s F and eta and the log-likelihoods ``log_lik`` (N, T, K)
    under its theta. Returns (state with the new z, :class:`ZInfo`)."""
    z, log_marginal = sample_z(key, state.F, state.eta, log_lik, mask)
    return state._replace(z=z), ZInfo(log_marginal=log_marginal)


def update_theta(key, state: BPHMMState, data, emission: Emission) -> tuple[BPHMMState, ThetaInfo]:
    """theta | z, X by the emission's ``update`` (an exact conjugate draw, or the emission's own step).
    Returns (state with the new theta, :class:`ThetaInfo`)."""
    return state._replace(theta=emission.update(key, state.theta, data, state.z)), ThetaInfo()


def _positive(x):
    """x with values below the smallest normal float raised to it. Gamma and Beta draws with small shapes
    underflow to 0, a value outside the model's support (zero density, a log joint of -inf)."""
    return jnp.maximum(x, jnp.finfo(x.dtype).tiny)


def sample_eta(key, F, z, mask, gamma, kappa):
    r"""eta | z, F: for owned rows j, :math:`\pi_j \sim \mathrm{Dir}(\gamma + \kappa[j=k] + n_{jk})` over owned
    k and :math:`C_j \sim \mathrm{Ga}(K_i\gamma + \kappa, 1)`, eta_jk = C_j pi_jk; every other entry from its prior
    Ga(gamma + kappa [j = k], 1). All variates come from one log-gamma call (stable for small shapes); values
    below the smallest normal float are stored as it (:func:`_positive`)."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    Ff = F.astype(dtype)
    owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
    counts = transition_counts(z, mask, K)
    conc = gamma + kappa * jnp.eye(K, dtype=dtype)
    shape_g = conc[None] + jnp.where(owned, counts, 0.0)
    shape_c = (Ff.sum(-1, keepdims=True) * gamma + kappa) * jnp.ones((N, K), dtype)
    logs = jax.random.loggamma(key, jnp.concatenate([shape_g, shape_c[..., None]], -1), dtype=dtype)
    log_g, log_c = logs[..., :K], logs[..., K]
    log_g_owned = jnp.where(owned, log_g, _NEG_INF)
    log_pi = log_g_owned - logsumexp(log_g_owned, -1, keepdims=True)
    return _positive(jnp.where(owned, jnp.exp(log_c[..., None] + log_pi), jnp.exp(log_g)))


def update_eta(key, state: BPHMMState, mask) -> tuple[BPHMMState, EtaInfo]:
    """The move of :func:`sample_eta`: eta | z, F with ``state``'s F, z, gamma and kappa. Returns (state with the
    new eta, :class:`EtaInfo`)."""
    return state._replace(eta=sample_eta(key, state.F, state.z, mask, state.gamma, state.kappa)), EtaInfo()


def sample_omega_alpha(key, F, alpha, config: SamplerConfig):
    r"""omega_k | F ~ Beta(alpha/K + m_k, N - m_k + 1) (in log space), then, if hyperparameters are sampled,
    alpha | omega ~ Ga(a + K, b - (1/K) sum_k log omega_k) (conjugate in the finite model). The returned
    log omega is at least the log of the smallest normal float, so that omega = exp(log omega) > 0."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    k_w, k_a = jax.random.split(key)
    m = F.sum(0).astype(dtype)
    shapes = jnp.concatenate([alpha / K + m, N - m + 1.0])
    lg = jax.random.loggamma(k_w, shapes, dtype=dtype)
    log_omega = lg[:K] - jnp.logaddexp(lg[:K], lg[K:])
    if config.sample_hypers:
        h = config.hyper
        rate = h.alpha_rate - jnp.sum(log_omega) / K
        alpha = jax.random.gamma(k_a, h.alpha_shape + K, dtype=dtype) / rate
    return jnp.maximum(log_omega, jnp.log(jnp.finfo(dtype).tiny)), alpha


def update_omega_alpha(key, state: BPHMMState, config: SamplerConfig) -> tuple[BPHMMState, OmegaAlphaInfo]:
    """The move of :func:`sample_omega_alpha` with ``state``'s F and alpha. Returns (state with the new log
    omega and alpha, :class:`OmegaAlphaInfo`)."""
    log_omega, alpha = sample_omega_alpha(key, state.F, state.alpha, config)
    return state._replace(log_omega=log_omega, alpha=alpha), OmegaAlphaInfo()


def _log_gamma_prior(x, shape, rate):
    return shape * jnp.log(rate) - gammaln(shape) + (shape - 1.0) * jnp.log(x) - rate * x


def _gamma_kappa_log_target(lg, lk, hyper, n_diag, s_diag, n_off, s_off):
    r"""The log density of (log gamma, log kappa) given the owned entries of eta: Gamma priors, the Jacobian
    log gamma + log kappa of the log transform, and n_diag (n_off) owned diagonal (off-diagonal) entries with
    log sums s_diag (s_off) of their Ga(gamma + kappa, 1) (Ga(gamma, 1)) densities, up to a constant."""
    g, k = jnp.exp(lg), jnp.exp(lk)
    lp = _log_gamma_prior(g, hyper.gamma_shape, hyper.gamma_rate) + lg
    lp += _log_gamma_prior(k, hyper.kappa_shape, hyper.kappa_rate) + lk
    lp += (g + k - 1.0) * s_diag - n_diag * gammaln(g + k)
    lp += (g - 1.0) * s_off - n_off * gammaln(g)
    return lp


def sample_gamma_kappa(key, F, eta, gamma, kappa, config: SamplerConfig):
    r"""(gamma, kappa) | owned eta by random-walk MH on (log gamma, log kappa), the unowned entries integrated
    out; then the unowned entries of eta are redrawn from their prior given the new values.

    Target: :math:`p(\gamma)p(\kappa)\prod_{(i,j,k)\ \text{owned}} \mathrm{Ga}(\eta_{ijk}; \gamma + \kappa[j=k], 1)`.
    Returns (gamma, kappa, eta, accepted)."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    h = config.hyper
    Ff = F.astype(dtype)
    owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
    log_eta = jnp.log(jnp.maximum(eta, jnp.finfo(dtype).tiny))
    eye = jnp.eye(K, dtype=dtype)
    n_diag = jnp.sum(owned * eye)
    n_off = jnp.sum(owned * (1 - eye))
    s_diag = jnp.sum(jnp.where(owned, log_eta, 0.0) * eye)
    s_off = jnp.sum(jnp.where(owned, log_eta, 0.0) * (1 - eye))

    def log_target(lg, lk):
        return _gamma_kappa_log_target(lg, lk, h, n_diag, s_diag, n_off, s_off)

    k_steps, k_prior = jax.random.split(key)

    def step(carry, kk):
        lg, lk, cur, acc = carry
        k_prop, k_u = jax.random.split(kk)
        dg, dk = config.hyper_step_size * jax.random.normal(k_prop, (2,), dtype)
        new = log_target(lg + dg, lk + dk)
        ok = jnp.log(jax.random.uniform(k_u, dtype=dtype)) < new - cur
        return (jnp.where(ok, lg + dg, lg), jnp.where(ok, lk + dk, lk), jnp.where(ok, new, cur), acc + ok), None

    lg0, lk0 = jnp.log(gamma), jnp.log(kappa)
    carry = (lg0, lk0, log_target(lg0, lk0), jnp.zeros((), jnp.int32))
    (lg, lk, _, acc), _ = jax.lax.scan(step, carry, jax.random.split(k_steps, config.hyper_steps))
    gamma, kappa = jnp.exp(lg), jnp.exp(lk)
    shapes = jnp.broadcast_to(gamma + kappa * eye, (N, K, K))
    fresh = _positive(jnp.exp(jax.random.loggamma(k_prior, shapes, dtype=dtype)))
    return gamma, kappa, jnp.where(owned, eta, fresh), acc


def update_gamma_kappa(key, state: BPHMMState, config: SamplerConfig) -> tuple[BPHMMState, HyperInfo]:
    """The move of :func:`sample_gamma_kappa` with ``state``'s F, eta, gamma and kappa, when the configuration
    samples the hyperparameters (else the state unchanged and zero counts). Returns (state with the new
    gamma, kappa and eta, :class:`HyperInfo`)."""
    if not config.sample_hypers:
        zero = jnp.zeros((), jnp.int32)
        return state, HyperInfo(accepted=zero, tried=zero)
    gamma, kappa, eta, acc = sample_gamma_kappa(key, state.F, state.eta, state.gamma, state.kappa, config)
    return state._replace(gamma=gamma, kappa=kappa, eta=eta), HyperInfo(
        accepted=acc, tried=jnp.asarray(config.hyper_steps, jnp.int32))
