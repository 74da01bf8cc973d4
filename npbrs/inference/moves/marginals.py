r"""The marginal likelihoods the moves target: z summed out per sequence, and the collapsed joint.

- :func:`sequence_log_marginals`: :math:`\log p(x_i \mid F_i, \eta_i, \theta)` with z summed out by the forward
  filter, the target of the flips and of birth/death;
- :func:`collapsed_log_joint`: :math:`\log p(X, z, F \mid \alpha, \gamma, \kappa)` with theta, eta and omega
  integrated out, the target of split-merge (conjugate emissions).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.model import durations
from npbrs.model.messages import feature_transitions, mask_log_likelihoods
from npbrs.model.bp_hmm import log_feature_prior_collapsed, log_z_prior_collapsed
from npbrs.model.emissions.base import Emission

__all__ = ["sequence_log_marginals", "collapsed_log_joint"]

_NEG_INF = -jnp.inf


def _seq_marginal(eta_i, f_i, ll_i, mask_i, min_duration: int = 1):
    init, trans = feature_transitions(eta_i, f_i)
    return durations.log_marginal(init, trans, mask_log_likelihoods(ll_i, f_i), mask_i, min_duration)


def sequence_log_marginals(F, eta, log_lik, mask, min_duration: int = 1):
    """log p(x_i | F_i, eta_i, theta) with z summed out, for every sequence: (N,). ``min_duration``: the
    shortest segment (:mod:`npbrs.model.durations`)."""
    return jax.vmap(lambda *a: _seq_marginal(*a, min_duration))(eta, F, log_lik, mask)


def collapsed_log_joint(F, z, data, emission: Emission, alpha, gamma, kappa, stats=None, min_duration: int = 1):
    r"""log p(X, z, F | alpha, gamma, kappa) with theta, eta and omega integrated out:
    :math:`\sum_k \log m(X_k) + \log p(z \mid F) + \log p(F)` (conjugate emissions). ``stats`` are the
    modes' sufficient statistics under z when already at hand."""
    K = F.shape[1]
    if stats is None:
        stats = emission.suff_stats(data, jax.nn.one_hot(z, K, dtype=jnp.result_type(float)))
    return (
        jnp.sum(emission.log_marginal(stats))
        + log_z_prior_collapsed(z, F, data.mask, gamma, kappa, min_duration)
        + log_feature_prior_collapsed(F, alpha)
    )
