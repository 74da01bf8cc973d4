r"""Split-merge of features with window-fitted parameters, for every emission (opt-in; z and omega summed out).

Split-merge (:mod:`.splitmerge`) needs a marginal likelihood, so the reward emissions have had no move that
breaks one skill into two across all the sequences that use it: a per-sequence birth of the missing skill gains
a few nats in one sequence and dies again, while the two-skill state is a few dozen nats worse overall (the
demo's second chain, docs/results/shared_births.md). This move proposes both halves' parameters at once.

Two windows :math:`w_1, w_2` are drawn as for births (a uniformly chosen sequence, a random window: auxiliary
choices that do not depend on the state, the same in both directions), and with probability 1/2 each:

*Split*: a used feature k (uniform among the D used) and a free slot k' (uniform among the E free) get new
parameters :math:`\theta_{k'} \sim q(\cdot \mid w_1)` and :math:`\theta_k \sim q(\cdot \mid w_2)`; every owner
j of k then keeps k, takes k' instead, or holds both, with probability

.. math:: P_j(o) = (1 - \epsilon)\,\mathrm{softmax}_o\, \log p(x_j \mid F_j^{(o)}, \eta_j, \theta^{new})
          + \epsilon / 3,\qquad o \in \{10, 01, 11\}

(z summed out by the forward filter, the other features of j as they are; :data:`MIX` = epsilon), refused
unless both k and k' keep an owner; the old parameters of k' were a p0 draw. *Merge*: an ordered pair (k, k') of used features (uniform among D(D - 1))
becomes one feature k owned by every owner of either, with :math:`\theta_k \sim q(\cdot \mid w_2)`, and the slot
k' gets parameters from p0. A merge's reverse is the split of k into (k, k') that restores the owners, so its
ratio carries :math:`q(\theta_{k'} \mid w_1)\, q(\theta_k \mid w_2) \prod_j P_j(o_j)` at the merged-away state's
parameters. The target is the model with z summed out and the collapsed beta-Bernoulli prior of F, as for
births; ``hastings`` scales the proposal ratio (:func:`_window_split_log_hastings`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.inference.moves.births import _window_weights
from npbrs.inference.moves.marginals import _NEG_INF, sequence_log_marginals
from npbrs.inference.moves.shared import proposals_in_turn
from npbrs.inference.state import BPHMMState, SamplerConfig, SplitMergeInfo
from npbrs.model.bp_hmm import log_feature_prior_collapsed
from npbrs.model.emissions.base import Emission, tree_set, tree_take

__all__ = ["MIX", "window_split_merge"]

#: the uniform share of the owners' option probabilities, so that every allocation can be proposed
MIX = 0.1


def _window_split_log_hastings(split, D, E, log_q_fwd, log_q_rev, log_alloc):
    r"""log q(reverse) - log q(forward) with D used and E free slots before the move. A split chooses (k, k')
    with 1/(D E), draws both parameters (``log_q_fwd``) and the owners' options (``log_alloc``); its reverse
    merge chooses the ordered pair with 1/((D + 1) D) and draws k's old parameters and k''s p0 ones
    (``log_q_rev``). A merge: the pair 1/(D (D - 1)), k's parameters and k''s p0 draw (``log_q_fwd``); its
    reverse split 1/((D - 1)(E + 1)), both old parameters and the old options (``log_q_rev``, ``log_alloc``)."""
    dtype = jnp.result_type(float)
    Df, Ef = D.astype(dtype), E.astype(dtype)
    safe = lambda x: jnp.log(jnp.maximum(x, 1.0))
    split_ratio = (-safe((Df + 1.0) * Df) + log_q_rev) - (-safe(Df * Ef) + log_q_fwd + log_alloc)
    merge_ratio = (-safe((Df - 1.0) * (Ef + 1.0)) + log_q_rev + log_alloc) - (-safe(Df * (Df - 1.0)) + log_q_fwd)
    return jnp.where(split, split_ratio, merge_ratio)


def _one_proposal(key, state: BPHMMState, log_lik, data, emission: Emission, config: SamplerConfig, hastings):
    mask = data.mask
    N, K = state.F.shape
    dtype = log_lik.dtype
    keys = jax.random.split(key, 11)
    seqs = jax.random.randint(keys[0], (2,), 0, N)
    weights = jnp.stack([_window_weights(keys[1 + j], mask, seqs[j], config.window) for j in range(2)])
    context = emission.proposal_context(data, weights)  # window fits of w1 and w2
    theta_q, log_q = emission.propose_batch(jnp.stack([keys[3], keys[4]]), data, context)
    theta_p0 = tree_take(emission.sample_prior_unowned(keys[5][None]), 0)  # a merged-away slot's
    ctx1, ctx2 = tree_take(context, 0), tree_take(context, 1)

    F, theta = state.F, state.theta
    used = F.any(0)
    D, E = used.sum(), (~used).sum()
    split = jax.random.bernoulli(keys[6], 0.5)
    k = jax.random.categorical(keys[7], jnp.where(used, 0.0, _NEG_INF))
    k2_split = jax.random.categorical(keys[8], jnp.where(used, _NEG_INF, 0.0))
    k2_merge = jax.random.categorical(keys[8], jnp.where(used & (jnp.arange(K) != k), 0.0, _NEG_INF))
    k2 = jnp.where(split, k2_split, k2_merge)
    one = lambda t: jax.tree.map(lambda x: x[None], t)
    old_k, old_k2 = tree_take(theta, k), tree_take(theta, k2)
    new_k, new_k2_split = tree_take(theta_q, 1), tree_take(theta_q, 0)
    new_k2 = jax.tree.map(lambda a, b: jnp.where(split, a, b), new_k2_split, theta_p0)

    # the split's parameters (proposed in a split, the current ones in a merge's reverse) and the options
    sp_k = jax.tree.map(lambda a, b: jnp.where(split, a, b), new_k, old_k)
    sp_k2 = jax.tree.map(lambda a, b: jnp.where(split, a, b), new_k2_split, old_k2)
    col = lambda t: emission.log_likelihood(one(t), data)[..., 0]
    ll_split = log_lik.at[:, :, k].set(col(sp_k)).at[:, :, k2].set(col(sp_k2))
    base = F.at[:, k].set(False).at[:, k2].set(False)
    options = jnp.array([[True, False], [False, True], [True, True]])
    marginals = lambda F_, ll_: sequence_log_marginals(F_, state.eta, ll_, mask, config.min_duration)  # noqa: E731
    opt_ll = jnp.stack([marginals(base.at[:, k].set(o[0]).at[:, k2].set(o[1]), ll_split) for o in options],
                       axis=1)  # (N, 3)
    probs = (1.0 - MIX) * jax.nn.softmax(opt_ll, axis=1) + MIX / 3.0
    owners = F[:, k] | jnp.where(split, False, F[:, k2])  # the split's owners: k's, or the merge's union
    drawn = jax.random.categorical(keys[9], jnp.log(probs))  # (N,) in a split
    current = jnp.where(F[:, k] & F[:, k2], 2, jnp.where(F[:, k], 0, 1))  # the options a merge undoes
    o = jnp.where(split, drawn, current)
    log_alloc = jnp.sum(jnp.where(owners, jnp.log(jnp.take_along_axis(probs, o[:, None], 1)[:, 0]), 0.0))

    F_split = base.at[:, k].set(owners & (o != 1)).at[:, k2].set(owners & (o != 0))
    F_merge = base.at[:, k].set(owners)
    F_new = jnp.where(split, F_split, F_merge)
    ll_merge = log_lik.at[:, :, k].set(col(new_k))
    ll_new = jnp.where(split, marginals(F_split, ll_split), marginals(F_merge, ll_merge))
    ll_old = marginals(F, log_lik)
    dll = jnp.sum(jnp.where(owners, ll_new - ll_old, 0.0))
    d_prior_f = log_feature_prior_collapsed(F_new, state.alpha) - log_feature_prior_collapsed(F, state.alpha)
    lp0 = lambda t: emission.log_prior(one(t))[0]
    d_prior_theta = lp0(new_k) + lp0(new_k2) - lp0(old_k) - lp0(old_k2)
    log_q_new_k = log_q[1]
    log_q_fwd = log_q_new_k + jnp.where(split, log_q[0], lp0(theta_p0))
    log_q_rev = emission.log_proposal_from(old_k, data, ctx2) + jnp.where(
        split, lp0(old_k2), emission.log_proposal_from(old_k2, data, ctx1))
    log_hastings = _window_split_log_hastings(split, D, E, log_q_fwd, log_q_rev, log_alloc)
    log_r = dll + d_prior_f + d_prior_theta + hastings * log_hastings
    # a split must leave both features owned (else no merge could undo it)
    both_kept = jnp.any(owners & (o != 1)) & jnp.any(owners & (o != 0))
    valid = jnp.where(split, (E > 0) & both_kept, D > 1)
    acc = valid & (jnp.log(jax.random.uniform(keys[10], dtype=dtype)) < log_r)
    theta_after = tree_set(tree_set(theta, k, new_k), k2, new_k2)
    col_k2_after = jnp.where(split, col(new_k2_split), col(theta_p0))
    state = state._replace(F=jnp.where(acc, F_new, F),
                           theta=jax.tree.map(lambda a, b: jnp.where(acc, a, b), theta_after, theta))
    log_lik = jnp.where(acc, log_lik.at[:, :, k].set(col(new_k)).at[:, :, k2].set(col_k2_after), log_lik)
    info = SplitMergeInfo(split_accepted=split & acc, split_tried=split & valid,
                          merge_accepted=~split & acc, merge_tried=~split & valid)
    return state, info, log_lik


def window_split_merge(key, state: BPHMMState, data, log_lik, emission: Emission, config: SamplerConfig,
                       hastings) -> tuple[BPHMMState, SplitMergeInfo, jnp.ndarray]:
    """``config.num_shared`` window split-merge proposals in turn (module docstring): the state, the counts
    (reported as the sweep's splits and merges) and the log-likelihoods under the new theta."""
    return proposals_in_turn(_one_proposal, key, state, log_lik, data, emission, config, hastings)
