r"""The Beta-Process AR-HMM as a NumPyro model: the one source of truth for the joint density.

For sequences i = 1..N and feature slots k = 1..K (a finite truncation of the beta process):

.. math::
    \alpha \sim \mathrm{Ga}(a_\alpha, b_\alpha),\ \gamma \sim \mathrm{Ga}(a_\gamma, b_\gamma),\
    \kappa \sim \mathrm{Ga}(a_\kappa, b_\kappa),\qquad
    \omega_k \sim \mathrm{Beta}(\alpha / K, 1),\quad f_{ik} \sim \mathrm{Bernoulli}(\omega_k),

.. math::
    \eta^{(i)}_{jk} \sim \mathrm{Ga}(\gamma + \kappa [j = k], 1),\quad
    \pi^{(i)}_{jk} = \frac{\eta^{(i)}_{jk} f_{ik}}{\sum_l \eta^{(i)}_{jl} f_{il}},\quad
    z^{(i)}_0 \sim \mathrm{Uniform}\{k : f_{ik} = 1\},\quad z^{(i)}_t \sim \pi^{(i)}_{z_{t-1}},

and the observations :math:`y^{(i)}_t \sim F(\theta_{z_t})` given the past, with :math:`\theta_k \sim p_0`.

Names: alpha is the IBP (beta-process) mass, gamma the transition concentration and kappa the stickiness
(papers swap alpha and gamma; npbrs always uses these). Collapsed pieces used by the sampler
(:func:`log_feature_prior_collapsed`, :func:`log_z_prior_collapsed`) are built from the same distributions
and tested against this model.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree
from jax.scipy.special import gammaln
from numpyro.distributions import constraints

from npbrs.model import durations
from npbrs.model.messages import feature_transitions

__all__ = [
    "HyperPrior",
    "SwitchingChain",
    "BaseMeasure",
    "bp_hmm_model",
    "log_feature_prior_collapsed",
    "log_z_prior_collapsed",
    "transition_counts",
]


class HyperPrior(NamedTuple):
    """Gamma(shape, rate) hyperpriors. Defaults: alpha ~ Ga(1, 0.2) (mean 5 features per sequence),
    gamma ~ Ga(1, 1), kappa ~ Ga(1, 0.02) (mean 50: sticky but weakly informative)."""

    alpha_shape: float = 1.0
    alpha_rate: float = 0.2
    gamma_shape: float = 1.0
    gamma_rate: float = 1.0
    kappa_shape: float = 1.0
    kappa_rate: float = 0.02


class SwitchingChain(dist.Distribution):
    """Distribution of the mode sequences z (N, T) given features and transition weights.

    ``log_prob`` is :math:`\\sum_i [\\log p(z_{i0}) + \\sum_{t \\ge 1, \\text{scored}} \\log \\pi^{(i)}_{z_{t-1} z_t}]`;
    ``sample`` runs the chains forward. Unscored steps (padding) carry no density. With ``min_duration`` D > 1
    every segment lasts at least D steps (:mod:`npbrs.model.durations`): the chains run on the expanded states,
    and only transitions after D steps in a segment carry pi.
    """

    support = constraints.nonnegative_integer

    def __init__(self, features, eta, mask, min_duration: int = 1, validate_args=None):
        self.features, self.eta, self.mask, self.min_duration = features, eta, mask, int(min_duration)
        init, trans = jax.vmap(feature_transitions)(eta, features)
        self.init, self.trans = init, trans
        super().__init__(batch_shape=(), event_shape=mask.shape, validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        if sample_shape:
            raise NotImplementedError("SwitchingChain draws one set of sequences at a time")
        N, T = self.mask.shape
        keys = jax.random.split(key, N)
        D = self.min_duration

        def one(k, init, trans):
            if D > 1:
                init, trans = durations.expand_chain(init, trans, D)
                trans = trans.dense()
            k0, kt = jax.random.split(k)
            z0 = jax.random.categorical(k0, jnp.log(init))

            def step(z, kk):
                z_new = jax.random.categorical(kk, jnp.log(trans[z]))
                return z_new, z_new

            _, zs = jax.lax.scan(step, z0, jax.random.split(kt, T - 1))
            z = jnp.concatenate([z0[None], zs])
            return (z if D == 1 else z // D).astype(jnp.int32)

        return jax.vmap(one)(keys, self.init, self.trans)

    def log_prob(self, value):
        z = value
        lp0 = jnp.log(jnp.take_along_axis(self.init, z[:, :1], axis=1)[:, 0])
        lt = jnp.log(jax.vmap(lambda tr, zz: tr[zz[:-1], zz[1:]])(self.trans, z))
        scored = self.mask[:, 1:]
        if self.min_duration > 1:  # forced steps have probability 1; a segment left early, 0
            lt = jnp.where(durations.free_transitions(z, self.mask, self.min_duration), lt, 0.0)
            lt = jnp.where(durations.short_exits(z, self.mask, self.min_duration)[:, None], -jnp.inf, lt)
        return jnp.sum(lp0) + jnp.sum(jnp.where(scored, lt, 0.0))


class BaseMeasure(dist.Distribution):
    """The emission's base measure p0 over K modes, on the flattened parameters (K, P)."""

    support = constraints.real_vector

    def __init__(self, emission, num_modes, template, validate_args=None):
        self.emission, self.num_modes = emission, num_modes
        flat, self._unravel = ravel_pytree(jax.tree.map(lambda x: x[0], template))
        super().__init__(batch_shape=(), event_shape=(num_modes, flat.shape[0]), validate_args=validate_args)

    def unflatten(self, flat):
        return jax.vmap(self._unravel)(flat)

    def sample(self, key, sample_shape=()):
        theta = self.emission.sample_prior(key, self.num_modes)
        return jax.vmap(lambda t: ravel_pytree(t)[0])(theta)

    def log_prob(self, value):
        return jnp.sum(self.emission.log_prior(self.unflatten(value)))


def bp_hmm_model(emission, data, num_modes: int, hyper: HyperPrior = HyperPrior(), theta_template=None,
                 min_duration: int = 1):
    """NumPyro model of the BP-AR-HMM.

    Sites: ``alpha``, ``gamma``, ``kappa`` (scalars), ``omega`` (K,), ``F`` (N, K) in {0,1}, ``eta`` (N, K, K),
    ``theta`` (K, P) flattened emission parameters, ``z`` (N, T) and the factor ``obs``, the emission's
    log-likelihood of the observations given z. ``min_duration``: the shortest segment (see
    :class:`SwitchingChain`).
    """
    mask = data.mask
    N = mask.shape[0]
    K = num_modes
    alpha = numpyro.sample("alpha", dist.Gamma(hyper.alpha_shape, hyper.alpha_rate))
    gamma = numpyro.sample("gamma", dist.Gamma(hyper.gamma_shape, hyper.gamma_rate))
    kappa = numpyro.sample("kappa", dist.Gamma(hyper.kappa_shape, hyper.kappa_rate))
    omega = numpyro.sample("omega", dist.Beta(alpha / K, 1.0).expand([K]).to_event(1))
    F = numpyro.sample("F", dist.Bernoulli(probs=omega).expand([N, K]).to_event(2))
    conc = gamma + kappa * jnp.eye(K)
    eta = numpyro.sample("eta", dist.Gamma(conc, 1.0).expand([N, K, K]).to_event(3))
    if theta_template is None:
        theta_template = emission.sample_prior(jax.random.key(0), 1)
    base = BaseMeasure(emission, K, theta_template)
    theta_flat = numpyro.sample("theta", base)
    features = F.astype(bool)
    z = numpyro.sample("z", SwitchingChain(features, eta, mask, min_duration))
    theta = base.unflatten(theta_flat)
    ll = emission.log_likelihood(theta, data)
    ll_z = jnp.take_along_axis(ll, z[..., None], axis=-1)[..., 0]
    numpyro.factor("obs", jnp.sum(jnp.where(mask, ll_z, 0.0)))


def log_feature_prior_collapsed(F, alpha):
    r"""log p(F | alpha) with omega integrated out (finite beta-Bernoulli):

    .. math:: \sum_k \log B(m_k + \alpha/K, N - m_k + 1) - \log B(\alpha/K, 1),\quad m_k = \sum_i f_{ik}.
    """
    N, K = F.shape
    m = F.sum(0).astype(jnp.result_type(float))
    a = alpha / K
    # log B(x, y) by log-gammas (B(a, 1) = 1 / a): jax's betaln is a series of several hundred operations, which
    # the sweep's split-merge and shared births compiled four times over; the arguments here are at most N + 1
    x, y = m + a, N - m + 1.0
    return jnp.sum(gammaln(x) + gammaln(y) - gammaln(x + y) + jnp.log(a))


def transition_counts(z, mask, num_modes, min_duration: int = 1):
    """n[i, j, k]: number of scored transitions j -> k in sequence i. z: (N, T), mask: (N, T). With
    ``min_duration`` D > 1 only the free transitions, after D steps in a segment
    (:func:`npbrs.model.durations.free_transitions`)."""
    valid = durations.free_transitions(z, mask, min_duration).astype(jnp.result_type(float))
    idx = z[:, :-1] * num_modes + z[:, 1:]
    oh = jax.nn.one_hot(idx, num_modes * num_modes, dtype=valid.dtype) * valid[..., None]
    return oh.sum(1).reshape(z.shape[0], num_modes, num_modes)


def log_z_prior_collapsed(z, F, mask, gamma, kappa, min_duration: int = 1):
    r"""log p(z | F, gamma, kappa) with the transition weights eta integrated out.

    Row j of sequence i is a Dirichlet-multinomial over the sequence's features with concentrations
    :math:`\gamma + \kappa [j = k]`; the first state is uniform over the features. With ``min_duration`` D > 1
    the counts are the free transitions, and a segment left before D steps has probability 0.
    """
    N, K = F.shape
    Ff = F.astype(jnp.result_type(float))
    counts = transition_counts(z, mask, K, min_duration)
    conc = (gamma + kappa * jnp.eye(K))[None] * Ff[:, None, :]  # (N, K, K) restricted to owned columns
    owned = Ff[:, :, None] * Ff[:, None, :] > 0
    row_conc = conc.sum(-1)
    row_n = counts.sum(-1)
    term = jnp.where(owned, gammaln(conc + counts) - gammaln(jnp.where(owned, conc, 1.0)), 0.0).sum(-1)
    rows = jnp.where(Ff > 0, gammaln(row_conc) - gammaln(row_conc + row_n) + term, 0.0)
    # transitions from or into unowned states have probability 0
    bad = (jnp.sum(jnp.where(owned, 0.0, counts)) > 0) | jnp.any(durations.short_exits(z, mask, min_duration))
    num_f = Ff.sum(-1)
    z0_ok = jnp.take_along_axis(Ff, z[:, :1], axis=1)[:, 0] > 0
    init = jnp.where(z0_ok, -jnp.log(num_f), -jnp.inf)
    return jnp.where(bad, -jnp.inf, jnp.sum(rows) + jnp.sum(init))
