r"""Reversible-jump birth/death of the features unique to one sequence, omega and z integrated out.

Births take data-driven parameters (the emission's proposal fitted to a random window of the sequence);
deaths return the slot's parameters to a draw from p0. ``hastings`` in [0, 1] scales the log proposal ratio
(annealing; 1 is the exact sampler). Every term of the proposal ratio lives in :func:`_birth_death_log_hastings`,
which the mutation tests of the sampler break (tests/geweke_mutations.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.inference.moves.marginals import _NEG_INF, _seq_marginal, sequence_log_marginals
from npbrs.inference.state import BirthDeathInfo, BPHMMState, SamplerConfig
from npbrs.model.emissions.base import Emission, tree_set, tree_take

__all__ = ["BirthDeathInfo", "birth_death"]


def _window_weights(key, mask, i, window):
    """Indicator (N, T) of a random window of sequence i: length ~ Uniform{lo..hi} clipped to the sequence."""
    k_len, k_start = jax.random.split(key)
    T = mask.shape[1]
    n_i = mask[i].sum()
    lo, hi = window
    length = jnp.minimum(jax.random.randint(k_len, (), lo, hi + 1), n_i)
    start = jax.random.randint(k_start, (), 0, n_i - length + 1)
    t = jnp.arange(T)
    row = (t >= start) & (t < start + length)
    return jnp.zeros(mask.shape, bool).at[i].set(row).astype(jnp.result_type(float))


def _birth_death_log_hastings(birth, U, E, log_q_star, log_q_old, lp0_new, lp0_old):
    r"""log q(reverse) - log q(forward) of a birth (``birth``) or a death, for a sequence with U unique
    features and E free slots before the move: a birth is chosen with probability 1/2 (1 when U = 0), its
    slot with 1/E and theta* with density q*; the reverse death is chosen with 1/2, its feature with 1/(U + 1),
    and the slot's old parameters come back from p0. A death's ratio is the mirror image (its feature 1/U,
    the reverse birth's slot 1/(E + 1) and density q of the parameters it removes). Every term a mutation
    test of the sampler breaks lives here (tests/test_geweke.py)."""
    dtype = jnp.result_type(float)
    log_half = jnp.log(0.5)
    Uf, Ef = U.astype(dtype), E.astype(dtype)
    log_pb = lambda u: jnp.where(u == 0, 0.0, log_half)
    q_fwd_birth = log_pb(U) - jnp.log(jnp.maximum(Ef, 1.0)) + log_q_star
    q_rev_birth = log_half - jnp.log(Uf + 1.0) + lp0_old
    q_fwd_death = log_half - jnp.log(jnp.maximum(Uf, 1.0)) + lp0_new
    q_rev_death = log_pb(U - 1) - jnp.log(Ef + 1.0) + log_q_old
    return jnp.where(birth, q_rev_birth - q_fwd_birth, q_rev_death - q_fwd_death)


def birth_death(key, state: BPHMMState, data, log_lik, emission: Emission, config: SamplerConfig,
                hastings) -> tuple[BPHMMState, BirthDeathInfo, jnp.ndarray]:
    r"""Reversible-jump birth/death of features unique to one sequence, with z and omega integrated out.

    For each sequence i in turn: birth with probability 1/2 (1 when i has no unique feature): a free slot k
    (uniform among the E slots nobody owns) is switched on for i with parameters theta* from the emission's
    data-driven proposal q (a random window of sequence i); death: a unique feature of i (uniform among its U)
    is switched off and its slot gets parameters from p0. With the finite beta-Bernoulli prior
    p(f_ik = 1 | column empty) / p(f_ik = 0 | ...) = (alpha / K) / N, the birth ratio is

    .. math:: \log\rho = \Delta\log p(x_i) + \log\frac{\alpha/K}{N} + \log\frac{p_0(\theta^*)}{q(\theta^*)}
              + \log\frac{p_{\mathrm{death}}(U+1)/(U+1)}{p_{\mathrm{birth}}(U)/E}

    and a death's is its inverse. When all K slots are in use a birth is refused and counted as saturated.

    Parameters
    ----------
    key : the move's key (split per sequence, then by purpose)
    state : the chain's state; F and theta change, eta and alpha are read
    data : the emission's prepared data
    log_lik : (N, T, K), the emission's log-likelihoods under ``state.theta``
    emission : the emission (its prior, data-driven proposal and likelihood)
    config : the sampler's configuration (the proposal's ``window``)
    hastings : scale of the log proposal ratio (1: the exact sampler)

    Returns
    -------
    (state with the new F and theta, :class:`BirthDeathInfo`, log_lik)
        ``log_lik`` is the (N, T, K) log-likelihoods under the new theta (the columns of accepted births
        replaced), which the sweep hands on to the FFBS of z instead of recomputing them.
    """
    mask = data.mask
    N, K = state.F.shape
    dtype = log_lik.dtype
    ll0 = sequence_log_marginals(state.F, state.eta, log_lik, mask, config.min_duration)
    log_a = jnp.log(state.alpha / K)

    # Everything a proposal needs that does not depend on the state is drawn first, for all N sequences at
    # once (an IRL window fit then runs batched instead of N times in the scan); the scan below is the same
    # sequential kernel.
    sub = jax.vmap(lambda kk: jax.random.split(kk, 6))(jax.random.split(key, N))
    k_move, k_slot, k_win, k_prop, k_prior, k_acc = (sub[:, j] for j in range(6))
    weights = jax.vmap(lambda kw, i: _window_weights(kw, mask, i, config.window))(k_win, jnp.arange(N))
    context = emission.proposal_context(data, weights)
    theta_star, log_q_star = emission.propose_batch(k_prop, data, context)
    theta_p0 = emission.sample_prior_unowned(k_prior)  # a death's slot

    def body(carry, inputs):
        F, theta, ll_all, ll = carry
        i, k_move_i, k_slot_i, k_acc_i, context_i, theta_star_i, log_q_star_i, theta_p0_i = inputs
        f_i = F[i]
        col = F.sum(0)
        unique = f_i & (col == 1)
        empty = col == 0
        U, E, K_i = unique.sum(), empty.sum(), f_i.sum()
        birth = (U == 0) | jax.random.bernoulli(k_move_i, 0.5)
        k_birth = jax.random.categorical(k_slot_i, jnp.where(empty, 0.0, _NEG_INF))
        k_death = jax.random.categorical(k_slot_i, jnp.where(unique, 0.0, _NEG_INF))
        k = jnp.where(birth, k_birth, k_death)
        theta_new = jax.tree.map(lambda a, b: jnp.where(birth, a, b), theta_star_i, theta_p0_i)
        theta_old = tree_take(theta, k)
        one = lambda t: jax.tree.map(lambda x: x[None], t)
        # both parameters' prior densities in one batched call (one copy of the prior in the program)
        lp0_new, lp0_old = emission.log_prior(jax.tree.map(lambda a, b: jnp.stack([a, b]), theta_new, theta_old))
        log_q_old = emission.log_proposal_from(theta_old, data, context_i)
        col_new = emission.log_likelihood(one(theta_new), data)[..., 0]  # (N, T)
        ll_i_new = ll_all[i].at[:, k].set(col_new[i])
        f_new = f_i.at[k].set(birth)
        ll_new = _seq_marginal(state.eta[i], f_new, ll_i_new, mask[i], config.min_duration)
        log_prior_f = jnp.where(birth, log_a - jnp.log(N), jnp.log(N) - log_a)
        log_hastings = _birth_death_log_hastings(birth, U, E, log_q_star_i, log_q_old, lp0_new, lp0_old)
        log_r = ll_new - ll[i] + log_prior_f + lp0_new - lp0_old + hastings * log_hastings
        valid = jnp.where(birth, E > 0, (U > 0) & (K_i > 1))
        acc = valid & (jnp.log(jax.random.uniform(k_acc_i, dtype=dtype)) < log_r)
        F = jnp.where(acc, F.at[i].set(f_new), F)
        theta = jax.tree.map(lambda a, b: jnp.where(acc, a, b), tree_set(theta, k, theta_new), theta)
        ll_all = jnp.where(acc, ll_all.at[:, :, k].set(col_new), ll_all)
        ll = jnp.where(acc, ll.at[i].set(ll_new), ll)
        stats = (birth & acc, birth & (E > 0), ~birth & acc, ~birth & valid, birth & (E == 0))
        return (F, theta, ll_all, ll), stats

    carry0 = (state.F, state.theta, log_lik, ll0)
    inputs = (jnp.arange(N), k_move, k_slot, k_acc, context, theta_star, log_q_star, theta_p0)
    (F, theta, ll_all, _), stats = jax.lax.scan(body, carry0, inputs)
    b_acc, b_try, d_acc, d_try, sat = (s.sum() for s in stats)
    info = BirthDeathInfo(birth_accepted=b_acc, birth_tried=b_try, death_accepted=d_acc, death_tried=d_try,
                          saturated=sat)
    return state._replace(F=F, theta=theta), info, ll_all
