r"""The Gibbs updates of one sweep: z, theta, eta, omega and alpha, and the (gamma, kappa) random walk.

Each conditional has two forms: ``sample_*``, the draw from it given arrays (the sampler's initialisation
calls these before it has a state), and ``update_*``, the move ``(key, state, ...) -> (state, info)`` of the
sweep, which reads its arguments from the state and writes the draw back.

- :func:`update_z`: z_i | F, eta, theta, X by blocked forward-filter backward-sample;
- :func:`update_theta`: theta | z, X (the emission's update);
- :func:`update_eta`: eta | z, F;
- :func:`update_omega_alpha`: alpha | F by random-walk MH with omega integrated out, then omega | F, alpha;
- :func:`update_gamma_kappa`: (gamma, kappa) | z, F by random-walk MH with eta integrated out, then
  eta | z, F, gamma, kappa.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln, logsumexp

from npbrs.model import durations
from npbrs.model.messages import feature_transitions, mask_log_likelihoods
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
from npbrs.model import variates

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


def sample_z(key, F, eta, log_lik, mask, min_duration: int = 1):
    """Blocked FFBS of every sequence: z_i ~ p(z_i | F_i, eta_i, theta, x_i), every segment at least
    ``min_duration`` steps long (:mod:`npbrs.model.durations`). Returns (z (N, T), log marginals)."""

    def one(k, eta_i, f_i, ll_i, m_i):
        init, trans = feature_transitions(eta_i, f_i)
        return durations.ffbs(k, init, trans, mask_log_likelihoods(ll_i, f_i), m_i, min_duration)

    keys = jax.random.split(key, F.shape[0])
    return jax.vmap(one)(keys, eta, F, log_lik, mask)


def update_z(key, state: BPHMMState, log_lik, mask, min_duration: int = 1) -> tuple[BPHMMState, ZInfo]:
    """The move of :func:`sample_z`: z from ``state``'s F and eta and the log-likelihoods ``log_lik`` (N, T, K)
    under its theta. Returns (state with the new z, :class:`ZInfo`)."""
    z, log_marginal = sample_z(key, state.F, state.eta, log_lik, mask, min_duration)
    return state._replace(z=z), ZInfo(log_marginal=log_marginal)


def update_theta(key, state: BPHMMState, data, emission: Emission) -> tuple[BPHMMState, ThetaInfo]:
    """theta | z, X by the emission's ``update`` (an exact conjugate draw, or the emission's own step).
    Returns (state with the new theta, :class:`ThetaInfo`)."""
    return state._replace(theta=emission.update(key, state.theta, data, state.z)), ThetaInfo()


def _positive(x):
    """x with values below the smallest normal float raised to it. Gamma and Beta draws with small shapes
    underflow to 0, a value outside the model's support (zero density, a log joint of -inf)."""
    return jnp.maximum(x, jnp.finfo(x.dtype).tiny)


def sample_eta(key, F, z, mask, gamma, kappa, min_duration: int = 1):
    r"""eta | z, F: for owned rows j, :math:`\pi_j \sim \mathrm{Dir}(\gamma + \kappa[j=k] + n_{jk})` over owned
    k and :math:`C_j \sim \mathrm{Ga}(K_i\gamma + \kappa, 1)`, eta_jk = C_j pi_jk; every other entry from its prior
    Ga(gamma + kappa [j = k], 1). All variates come from one log-gamma call (stable for small shapes); values
    below the smallest normal float are stored as it (:func:`_positive`). With ``min_duration`` D > 1 the counts
    n are the free transitions (:func:`npbrs.model.durations.free_transitions`)."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    Ff = F.astype(dtype)
    owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
    counts = transition_counts(z, mask, K, min_duration)
    conc = gamma + kappa * jnp.eye(K, dtype=dtype)
    shape_g = conc[None] + jnp.where(owned, counts, 0.0)
    shape_c = (Ff.sum(-1, keepdims=True) * gamma + kappa) * jnp.ones((N, K), dtype)
    logs = variates.loggamma(key, jnp.concatenate([shape_g, shape_c[..., None]], -1), dtype=dtype)
    log_g, log_c = logs[..., :K], logs[..., K]
    log_g_owned = jnp.where(owned, log_g, _NEG_INF)
    log_pi = log_g_owned - logsumexp(log_g_owned, -1, keepdims=True)
    return _positive(jnp.where(owned, jnp.exp(log_c[..., None] + log_pi), jnp.exp(log_g)))


def update_eta(key, state: BPHMMState, mask, min_duration: int = 1) -> tuple[BPHMMState, EtaInfo]:
    """The move of :func:`sample_eta`: eta | z, F with ``state``'s F, z, gamma and kappa. Returns (state with the
    new eta, :class:`EtaInfo`)."""
    eta = sample_eta(key, state.F, state.z, mask, state.gamma, state.kappa, min_duration)
    return state._replace(eta=eta), EtaInfo()


def _alpha_log_target(la, hyper, m, N):
    r"""The log density of log alpha given F with omega integrated out: the Ga(a, b) prior, the Jacobian
    log alpha of the log transform, and the finite Beta-Bernoulli marginal of each feature's column,
    :math:`B(\alpha/K + m_k, N - m_k + 1) / B(\alpha/K, 1)`, up to a constant (m: (K,) owner counts)."""
    K = m.shape[0]
    a = jnp.exp(la)
    ak = a / K
    lp = _log_gamma_prior(a, hyper.alpha_shape, hyper.alpha_rate) + la
    lp += jnp.sum(gammaln(ak + m) - gammaln(ak + N + 1.0) + jnp.log(ak))
    return lp


def _random_walk(key, log_target, x0, steps, step_size):
    """``steps`` random-walk Metropolis steps on the vector x (in log space) with N(0, step_size^2) proposals.
    Returns (x, accepted steps)."""
    dtype = x0.dtype

    def step(carry, kk):
        x, cur, acc = carry
        k_prop, k_u = jax.random.split(kk)
        prop = x + step_size * jax.random.normal(k_prop, x.shape, dtype)
        new = log_target(prop)
        ok = jnp.log(jax.random.uniform(k_u, dtype=dtype)) < new - cur
        return (jnp.where(ok, prop, x), jnp.where(ok, new, cur), acc + ok), None

    carry = (x0, log_target(x0), jnp.zeros((), jnp.int32))
    (x, _, acc), _ = jax.lax.scan(step, carry, jax.random.split(key, steps))
    return x, acc


def sample_omega_alpha(key, F, alpha, config: SamplerConfig):
    r"""If hyperparameters are sampled, alpha | F by random-walk MH on log alpha with omega integrated out
    (:func:`_alpha_log_target`, ``hyper_steps`` steps); then omega_k | F, alpha ~ Beta(alpha/K + m_k, N - m_k + 1)
    (in log space). Together an exact draw of the block (alpha, omega) | F: alpha from its marginal kernel,
    omega from its exact conditional. (Alternating alpha | omega with omega | alpha instead mixes slowly: the
    unowned features' omega pin alpha.) The returned log omega is at least the log of the smallest normal
    float, so that omega = exp(log omega) > 0. Returns (log omega, alpha, accepted alpha steps)."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    k_w, k_a = jax.random.split(key)
    m = F.sum(0).astype(dtype)
    acc = jnp.zeros((), jnp.int32)
    if config.sample_hypers:
        h = config.hyper
        la, acc = _random_walk(k_a, lambda x: _alpha_log_target(x[0], h, m, N),
                               jnp.log(jnp.asarray(alpha, dtype))[None], config.hyper_steps, config.hyper_step_size)
        alpha = jnp.exp(la[0])
    shapes = jnp.concatenate([alpha / K + m, N - m + 1.0])
    lg = variates.loggamma(k_w, shapes, dtype=dtype)
    log_omega = lg[:K] - jnp.logaddexp(lg[:K], lg[K:])
    return jnp.maximum(log_omega, jnp.log(jnp.finfo(dtype).tiny)), alpha, acc


def update_omega_alpha(key, state: BPHMMState, config: SamplerConfig) -> tuple[BPHMMState, OmegaAlphaInfo]:
    """The move of :func:`sample_omega_alpha` with ``state``'s F and alpha. Returns (state with the new log
    omega and alpha, :class:`OmegaAlphaInfo`)."""
    log_omega, alpha, acc = sample_omega_alpha(key, state.F, state.alpha, config)
    tried = jnp.asarray(config.hyper_steps if config.sample_hypers else 0, jnp.int32)
    return state._replace(log_omega=log_omega, alpha=alpha), OmegaAlphaInfo(accepted=acc, tried=tried)


def _log_gamma_prior(x, shape, rate):
    return shape * jnp.log(rate) - gammaln(shape) + (shape - 1.0) * jnp.log(x) - rate * x


def _gamma_kappa_log_target(lg, lk, hyper, counts, owned, num_f):
    r"""The log density of (log gamma, log kappa) given z and F with eta integrated out: Gamma priors, the
    Jacobian log gamma + log kappa of the log transform, and for every owned row j of every sequence i the
    Dirichlet-multinomial of its transition counts n_ijk over the sequence's features with concentrations
    gamma + kappa [j = k] (:func:`npbrs.model.bp_hmm.log_z_prior_collapsed` without its first-state term),
    up to a constant. counts: (N, K, K); owned: (N, K, K) booleans; num_f: (N,) features per sequence."""
    g, k = jnp.exp(lg), jnp.exp(lk)
    K = counts.shape[-1]
    lp = _log_gamma_prior(g, hyper.gamma_shape, hyper.gamma_rate) + lg
    lp += _log_gamma_prior(k, hyper.kappa_shape, hyper.kappa_rate) + lk
    conc = g + k * jnp.eye(K, dtype=counts.dtype)
    cells = jnp.where(owned, gammaln(conc + counts) - gammaln(conc), 0.0).sum(-1)  # (N, K)
    row_conc = (num_f * g + k)[:, None]
    rows = gammaln(row_conc) - gammaln(row_conc + counts.sum(-1)) + cells
    row_owned = owned.any(-1)
    return lp + jnp.sum(jnp.where(row_owned, rows, 0.0))


def sample_gamma_kappa(key, F, z, mask, gamma, kappa, config: SamplerConfig):
    r"""(gamma, kappa) | z, F by random-walk MH on (log gamma, log kappa) with eta integrated out
    (:func:`_gamma_kappa_log_target`, ``hyper_steps`` steps), then every entry of eta | z, F, gamma, kappa
    (:func:`sample_eta`). Together an exact draw of the block (gamma, kappa, eta) | z, F: the hyperparameters
    from their marginal kernel, eta from its exact conditional. (Alternating (gamma, kappa) | eta with
    eta | gamma, kappa instead mixes slowly: the owned eta pin gamma and kappa.)

    Returns (gamma, kappa, eta, accepted)."""
    N, K = F.shape
    dtype = jnp.result_type(float)
    h = config.hyper
    Ff = F.astype(dtype)
    owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
    counts = transition_counts(z, mask, K, config.min_duration)
    num_f = Ff.sum(-1)
    k_steps, k_eta = jax.random.split(key)
    x0 = jnp.stack([jnp.log(jnp.asarray(gamma, dtype)), jnp.log(jnp.asarray(kappa, dtype))])
    x, acc = _random_walk(k_steps, lambda x: _gamma_kappa_log_target(x[0], x[1], h, counts, owned, num_f), x0,
                          config.hyper_steps, config.hyper_step_size)
    gamma, kappa = jnp.exp(x[0]), jnp.exp(x[1])
    return gamma, kappa, sample_eta(k_eta, F, z, mask, gamma, kappa, config.min_duration), acc


def update_gamma_kappa(key, state: BPHMMState, mask, config: SamplerConfig) -> tuple[BPHMMState, HyperInfo]:
    """The move of :func:`sample_gamma_kappa` with ``state``'s F, eta, gamma and kappa, when the configuration
    samples the hyperparameters (else the state unchanged and zero counts). Returns (state with the new
    gamma, kappa and eta, :class:`HyperInfo`)."""
    if not config.sample_hypers:
        zero = jnp.zeros((), jnp.int32)
        return state, HyperInfo(accepted=zero, tried=zero)
    gamma, kappa, eta, acc = sample_gamma_kappa(key, state.F, state.z, mask, state.gamma, state.kappa, config)
    return state._replace(gamma=gamma, kappa=kappa, eta=eta), HyperInfo(
        accepted=acc, tried=jnp.asarray(config.hyper_steps, jnp.int32))
