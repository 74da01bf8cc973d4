r"""Feature flips: f_ik | omega, eta, theta, X with z summed out, a Metropolis-Hastings flip of every (i, k).

The f_ik of different sequences are independent given omega, so each column k is flipped for all N sequences
at once, and the columns in turn.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.inference.moves.marginals import sequence_log_marginals
from npbrs.inference.state import BPHMMState, FlipInfo

__all__ = ["FlipInfo", "flip_features"]


def _log1mexp(x):
    return jnp.where(x > -0.693, jnp.log(-jnp.expm1(x)), jnp.log1p(-jnp.exp(x)))


def flip_features(key, state: BPHMMState, log_lik, mask, min_duration: int = 1) -> tuple[BPHMMState, FlipInfo]:
    r"""MH flip of every f_ik given omega: log rho = log p(x_i | f') - log p(x_i | f) + log prior odds,
    odds :math:`\omega_k / (1 - \omega_k)` for turning on. A flip that leaves a sequence with no feature is
    refused.

    Parameters
    ----------
    key : the move's key (one per column k)
    state : the chain's state; its F, eta and log omega are read
    log_lik : (N, T, K), the emission's log-likelihoods under ``state.theta``
    mask : (N, T), the scored steps
    min_duration : the shortest segment (:mod:`npbrs.model.durations`)

    Returns
    -------
    (state with the new F, :class:`FlipInfo`)
    """
    N, K = state.F.shape
    log_on = state.log_omega
    log_off = _log1mexp(state.log_omega)
    ll0 = sequence_log_marginals(state.F, state.eta, log_lik, mask, min_duration)

    def body(carry, inputs):
        F, ll = carry
        k, kk = inputs
        fk = F[:, k]
        Fp = F.at[:, k].set(~fk)
        ok = Fp.sum(1) > 0
        llp = sequence_log_marginals(Fp, state.eta, log_lik, mask, min_duration)
        log_prior = jnp.where(fk, log_off[k] - log_on[k], log_on[k] - log_off[k])
        log_r = llp - ll + log_prior
        u = jax.random.uniform(kk, (N,), dtype=ll.dtype)
        acc = ok & (jnp.log(u) < log_r)
        return (jnp.where(acc[:, None], Fp, F), jnp.where(acc, llp, ll)), (acc.sum(), ok.sum())

    (F, _), (acc, tried) = jax.lax.scan(body, (state.F, ll0), (jnp.arange(K), jax.random.split(key, K)))
    return state._replace(F=F), FlipInfo(accepted=acc.sum(), tried=tried.sum())
