r"""Reversible-jump birth/death of whole features, shared by any set of sequences (omega and z integrated out).

The births of :mod:`.births` open a feature in one sequence at a time, and a feature owned by one sequence pays
the beta process's price of a rare feature, :math:`\log((\alpha/K)/N)` per sequence, so a skill whose gain is
spread thinly over several sequences (a few nats in each) is born and dies again before the flips can share it.
For the conjugate emissions split-merge proposes such features whole; this move does it for every emission,
the reward emissions included, with the parameters held fixed (no marginal likelihood needed).

*Shared birth* (probability 1/2): a free slot k (uniform among the E slots nobody owns) gets data-driven
parameters :math:`\theta^* \sim q(\cdot \mid w)` fitted to a random window w (a uniformly chosen sequence, a
window as in births: an auxiliary choice that does not depend on the state, the same in both directions); every
sequence j is then given the feature independently with probability

.. math:: p_j = \mathrm{clip}(\sigma(g_j), \epsilon, 1 - \epsilon),\qquad
          g_j = \log p(x_j \mid F_j \cup \{k\}, \eta_j, \theta) - \log p(x_j \mid F_j \setminus \{k\}, \eta_j, \theta)

(z summed out by the forward filter, :math:`\theta_k = \theta^*`), refused when nobody is chosen. *Shared death*
(probability 1/2): a used feature k (uniform among the D slots somebody owns) is removed from all its owners S
(refused if an owner would be left without a feature) and its slot gets parameters from p0. The gains g_j
depend on the features of sequence j other than k and on :math:`\theta_k`, so a death recomputes exactly the
:math:`p_j` a birth of the same feature would have used. With the collapsed finite beta-Bernoulli prior
:func:`~npbrs.model.bp_hmm.log_feature_prior_collapsed`, a birth's acceptance ratio is

.. math:: \log\rho = \sum_{j \in S} g_j + \Delta \log p(F \mid \alpha) + \log p_0(\theta^*) - \log p_0(\theta_k)
          + \log\frac{p_0(\theta_k) / (D + 1)}{q(\theta^* \mid w) \prod_j p_j^{s_j} (1 - p_j)^{1 - s_j} / E}

and a death's is its inverse. ``hastings`` scales the last term (:func:`_shared_log_hastings`, which the mutation
tests of the sampler break).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.inference.moves.births import _window_weights
from npbrs.inference.moves.marginals import _NEG_INF, sequence_log_marginals
from npbrs.inference.state import BPHMMState, SamplerConfig, SharedInfo
from npbrs.model.bp_hmm import log_feature_prior_collapsed
from npbrs.model.emissions.base import Emission, tree_set, tree_take

__all__ = ["SharedInfo", "shared_birth_death", "CLIP", "proposals_in_turn"]

#: the inclusion probabilities p_j are kept in [CLIP, 1 - CLIP], so that every owner set can be proposed
CLIP = 0.02


def proposals_in_turn(proposal, key, state: BPHMMState, log_lik, data, emission: Emission, config: SamplerConfig,
                      hastings):
    """``config.num_shared`` calls of ``proposal(key, state, log_lik, data, emission, config, hastings) -> (state,
    info, log_lik)`` in turn (one key each): the last state and log-likelihoods, and each info field summed."""

    def body(carry, kk):
        st, ll = carry
        st, info, ll = proposal(kk, st, ll, data, emission, config, hastings)
        return (st, ll), info

    (state, log_lik), per = jax.lax.scan(body, (state, log_lik), jax.random.split(key, config.num_shared))
    return state, jax.tree.map(lambda c: c.sum().astype(jnp.int32), per), log_lik


def _shared_log_hastings(birth, D, E, log_q_star, log_q_old, log_p_set, lp0_new, lp0_old):
    r"""log q(reverse) - log q(forward) of a shared birth (``birth``) or death, with D used and E free slots
    before the move: a birth chooses its slot with 1/E, theta* with density q* and the owner set with
    probability :math:`P(S)` (``log_p_set``); its reverse death chooses the feature with 1/(D + 1) and the
    slot's old parameters come back from p0. A death's ratio is the mirror image. (The move's choice, 1/2 each
    way, cancels.)"""
    dtype = jnp.result_type(float)
    Df, Ef = D.astype(dtype), E.astype(dtype)
    q_fwd_birth = -jnp.log(jnp.maximum(Ef, 1.0)) + log_q_star + log_p_set
    q_rev_birth = -jnp.log(Df + 1.0) + lp0_old
    q_fwd_death = -jnp.log(jnp.maximum(Df, 1.0)) + lp0_new
    q_rev_death = -jnp.log(Ef + 1.0) + log_q_old + log_p_set
    return jnp.where(birth, q_rev_birth - q_fwd_birth, q_rev_death - q_fwd_death)


def _one_proposal(key, state: BPHMMState, log_lik, data, emission: Emission, config: SamplerConfig, hastings):
    mask = data.mask
    N, K = state.F.shape
    dtype = log_lik.dtype
    k_move, k_seq, k_win, k_prop, k_prior, k_slot, k_set, k_acc = jax.random.split(key, 8)
    i = jax.random.randint(k_seq, (), 0, N)
    weights = _window_weights(k_win, mask, i, config.window)[None]  # (1, N, T)
    context = emission.proposal_context(data, weights)
    theta_star, log_q_star = emission.propose_batch(k_prop[None], data, context)
    theta_star, log_q_star, context = tree_take(theta_star, 0), log_q_star[0], tree_take(context, 0)
    theta_p0 = tree_take(emission.sample_prior_unowned(k_prior[None]), 0)  # a dead slot's

    F, theta = state.F, state.theta
    used = F.any(0)
    D, E = used.sum(), (~used).sum()
    birth = jax.random.bernoulli(k_move, 0.5)
    k = jax.random.categorical(k_slot, jnp.where(birth != used, 0.0, _NEG_INF))  # a free slot, or a used one
    theta_old = tree_take(theta, k)
    theta_feat = jax.tree.map(lambda a, b: jnp.where(birth, a, b), theta_star, theta_old)  # k's while owned
    theta_new = jax.tree.map(lambda a, b: jnp.where(birth, a, b), theta_star, theta_p0)  # the slot's after
    one = lambda t: jax.tree.map(lambda x: x[None], t)
    col_feat = emission.log_likelihood(one(theta_feat), data)[..., 0]  # (N, T)
    ll_feat = log_lik.at[:, :, k].set(col_feat)
    F_off, F_on = F.at[:, k].set(False), F.at[:, k].set(True)
    gain = (sequence_log_marginals(F_on, state.eta, ll_feat, mask, config.min_duration)
            - sequence_log_marginals(F_off, state.eta, ll_feat, mask, config.min_duration))
    p = jnp.clip(jax.nn.sigmoid(gain), CLIP, 1.0 - CLIP)
    owners = jnp.where(birth, jax.random.bernoulli(k_set, p), F[:, k])
    log_p_set = jnp.sum(jnp.where(owners, jnp.log(p), jnp.log1p(-p)))
    F_new = jnp.where(birth, F.at[:, k].set(owners), F_off)
    dll = jnp.where(birth, 1.0, -1.0) * jnp.sum(jnp.where(owners, gain, 0.0))
    d_prior_f = log_feature_prior_collapsed(F_new, state.alpha) - log_feature_prior_collapsed(F, state.alpha)
    lp0_new = emission.log_prior(one(theta_new))[0]
    lp0_old = emission.log_prior(one(theta_old))[0]
    log_q_old = emission.log_proposal_from(theta_old, data, context)
    log_hastings = _shared_log_hastings(birth, D, E, log_q_star, log_q_old, log_p_set, lp0_new, lp0_old)
    log_r = dll + d_prior_f + lp0_new - lp0_old + hastings * log_hastings
    valid = jnp.where(birth, (E > 0) & owners.any(), (D > 0) & jnp.all(~owners | (F_off.sum(1) > 0)))
    acc = valid & (jnp.log(jax.random.uniform(k_acc, dtype=dtype)) < log_r)
    col_new = jnp.where(birth, col_feat, emission.log_likelihood(one(theta_p0), data)[..., 0])
    state = state._replace(F=jnp.where(acc, F_new, F),
                           theta=jax.tree.map(lambda a, b: jnp.where(acc, a, b), tree_set(theta, k, theta_new), theta))
    log_lik = jnp.where(acc, log_lik.at[:, :, k].set(col_new), log_lik)
    info = SharedInfo(birth_accepted=birth & acc, birth_tried=birth & (E > 0),
                      death_accepted=~birth & acc, death_tried=~birth & valid)
    return state, info, log_lik


def shared_birth_death(key, state: BPHMMState, data, log_lik, emission: Emission, config: SamplerConfig,
                       hastings) -> tuple[BPHMMState, SharedInfo, jnp.ndarray]:
    """``config.num_shared`` shared birth/death proposals in turn (module docstring).

    Parameters
    ----------
    key : the move's key (split per proposal)
    state : the chain's state; F and theta change, eta and alpha are read
    data : the emission's prepared data
    log_lik : (N, T, K), the emission's log-likelihoods under ``state.theta``
    emission, config : the emission and the sampler's configuration (``num_shared``, the births' ``window``)
    hastings : scale of the log proposal ratio (1: the exact sampler)

    Returns
    -------
    (state, :class:`SharedInfo` counts over the proposals, log_lik under the new theta)
    """
    return proposals_in_turn(_one_proposal, key, state, log_lik, data, emission, config, hastings)
