r"""Split-merge proposals (Hughes, Fox and Sudderth 2012) on (F, z), theta, eta and omega integrated out.

The target is the collapsed joint :math:`p(X, z, F \mid \alpha, \gamma, \kappa)`
(:func:`npbrs.inference.moves.marginals.collapsed_log_joint`), so the move needs a conjugate emission. A split
allocates the owners of a feature between it and a free slot sequentially (:func:`_allocate`); a merge is
scored by the allocation that would regenerate the current state. ``hastings`` in [0, 1] scales the log
proposal ratio (:func:`_split_merge_log_hastings`, which the mutation tests break).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from npbrs.model.durations import ffbs, log_marginal, path_log_joint
from npbrs.model.messages import feature_transitions
from npbrs.inference.moves.marginals import _NEG_INF, collapsed_log_joint
from npbrs.inference.state import BPHMMState, SplitMergeInfo
from npbrs.model.bp_hmm import transition_counts
from npbrs.model.emissions.base import Emission

__all__ = ["SplitMergeInfo", "split_merge"]


def _partner_log_probs(stats, emission: Emission, f_j, k_a, clip):
    r"""log q(k | k_a) of choosing the second anchor feature k among the features f_j of sequence j:
    weight 1 for k = k_a (a split) and, for k != k_a, the clipped marginal-likelihood ratio of merging,
    :math:`\log m(X_{k_a} \cup X_k) - \log m(X_{k_a}) - \log m(X_k)` (Hughes et al. 2012). Returns (K,)."""
    K = f_j.shape[0]
    merged = jax.tree.map(lambda x: x + x[k_a], stats)
    # the K modes and the K merges in one call of the emission's marginal likelihood (one copy in the program)
    lm2 = emission.log_marginal(jax.tree.map(lambda a, b: jnp.concatenate([a, b]), stats, merged))
    lm = lm2[:K]
    ratio = lm2[K:] - lm - lm[k_a]
    logw = jnp.where(jnp.arange(K) == k_a, 0.0, jnp.clip(ratio, -clip, clip))
    logw = jnp.where(f_j, logw, _NEG_INF)
    return logw - logsumexp(logw)


#: the uniform share of an owner's option probabilities in the sequential allocation
ALLOC_MIX = 0.1
#: the probability that both anchors are one sequence (always with one sequence)
ONE_ANCHOR = 0.5
#: a lone anchor's two seeds: its steps in the feature within this many of two random ones (by rank)
SEED_WINDOW = 30


def one_anchor(key, N):
    """Whether the proposal of ``key`` has both anchors in one sequence: with probability :data:`ONE_ANCHOR`,
    from a key of its own, always with one sequence."""
    return (jax.random.uniform(jax.random.fold_in(key, 1), dtype=jnp.result_type(float)) < ONE_ANCHOR) | (N == 1)


_OPTIONS = np.array([[True, False], [False, True], [True, True]])  # NumPy: no program compiled at import


def _allocate(key, F_m, z_m, k, kb, order, same, sample, F_target, z_target, data, emission, gamma, kappa,
              min_duration=1):
    r"""Sequential allocation of the owners of merged feature k between k (``a``) and kb (``b``).

    Owners are visited in ``order`` (the two anchors first, forced to [10] and [01]; when both anchors are one
    sequence, ``same``, it comes first alone, forced to [11]); each other owner picks
    [10], [01] or [11] with probability proportional to its marginal likelihood under the restricted model (steps
    not in k keep their modes; steps in k may take a or b as the option allows; parameters are the posterior
    means of the data allocated so far; transitions the posterior means of the merged counts, kb's copied from
    k's), a share :data:`ALLOC_MIX` of it uniform over the three, then its steps in k are drawn by restricted
    FFBS. Without the uniform share, point estimates from a few dozen steps make one option more probable than
    another by thousands of nats, and a merge, scored by the allocation that would regenerate the current
    state, was refused whatever it gained (docs/results/mocap6_modes.md). A lone anchor has no data allocated
    before it, so its parameters are seeded from its own steps in k near two of them drawn uniformly (within
    :data:`SEED_WINDOW` of each by rank, the first's for a, the second's other steps for b: two behaviours that
    alternate within the feature give seeds of one behaviour each, where a cut in time gave two mixtures), and a
    and b do not count each other's transitions (the merged counts would make them swap at every step). The
    seeds' distribution depends on the merged state alone, the same in both directions, so they are an
    auxiliary choice of the move. With ``sample`` False the given
    (F_target, z_target) are scored instead. Every path drawn or scored keeps segments of at least
    ``min_duration`` steps (:mod:`npbrs.model.durations`). Returns (log q, F, z).
    """
    N, K = F_m.shape
    mask = data.mask
    dtype = jnp.result_type(float)
    counts = transition_counts(z_m, mask, K, min_duration)
    states = jnp.arange(K)
    counts = counts.at[:, kb, :].set(counts[:, k, :])
    counts = counts.at[:, :, kb].set(counts[:, :, k])
    pair = (states == k) | (states == kb)
    cross = same & pair[:, None] & pair[None, :] & (states[:, None] != states[None, :])  # a -> b and b -> a
    counts = jnp.where(cross[None], 0, counts)
    conc = gamma + kappa * jnp.eye(K, dtype=dtype)
    empty_stats = emission.suff_stats(
        jax.tree.map(lambda x: x[:1], data), jnp.zeros((1, mask.shape[1], 1), dtype)
    )
    anchor = order[0]
    in_k0 = (z_m[anchor] == k) & mask[anchor]
    rank = jnp.cumsum(in_k0)
    n0 = in_k0.sum()
    centre = jax.random.randint(jax.random.fold_in(key, 2), (2,), 1, jnp.maximum(n0, 1) + 1)
    near_a = in_k0 & (jnp.abs(rank - centre[0]) <= SEED_WINDOW)
    halves = jnp.stack([near_a, in_k0 & (jnp.abs(rank - centre[1]) <= SEED_WINDOW) & ~near_a], -1)
    seeds = emission.suff_stats(jax.tree.map(lambda x: x[anchor][None], data), halves[None].astype(dtype))
    seed_a = jax.tree.map(lambda x: x[:1], seeds)
    seed_b = jax.tree.map(lambda x: x[1:], seeds)

    def body(carry, inputs):
        stats_a, stats_b, F_out, z_out, log_q = carry
        p, kk = inputs
        l = order[p]
        k_c, k_z = jax.random.split(kk)
        data_l = jax.tree.map(lambda x: x[l][None], data)
        seeded = same & (p == 0)
        theta_a = emission.point_estimate(jax.tree.map(lambda u, v: jnp.where(seeded, u, v), seed_a, stats_a))
        theta_b = emission.point_estimate(jax.tree.map(lambda u, v: jnp.where(seeded, u, v), seed_b, stats_b))
        ll_a = emission.log_likelihood(theta_a, data_l)[0, :, 0]
        ll_b = emission.log_likelihood(theta_b, data_l)[0, :, 0]
        z_l = z_m[l]
        in_k = (z_l == k) & mask[l]
        fixed = jnp.where(states[None, :] == z_l[:, None], 0.0, _NEG_INF)  # (T, K)

        def restricted(opt):
            f = F_m[l].at[k].set(opt[0]).at[kb].set(opt[1])
            col_a = jnp.where(opt[0], ll_a, _NEG_INF)
            col_b = jnp.where(opt[1], ll_b, _NEG_INF)
            moving = jnp.full((mask.shape[1], K), _NEG_INF).at[:, k].set(col_a).at[:, kb].set(col_b)
            ll = jnp.where(in_k[:, None], moving, fixed)
            init, trans = feature_transitions(conc + counts[l], f)
            return f, init, trans, ll

        fs, inits, transs, lls = jax.vmap(restricted)(_OPTIONS)
        marg = jax.vmap(lambda i0, tr, ll: log_marginal(i0, tr, ll, mask[l], min_duration))(
            inits, transs, lls)
        # a share ALLOC_MIX of the options' probability is uniform, so that no option is astronomically
        # improbable: a merge is scored by the probability of the allocation that regenerates the current state
        log_qc = jnp.logaddexp(jnp.log1p(-ALLOC_MIX) + marg - logsumexp(marg), jnp.log(ALLOC_MIX / 3.0))
        c_sampled = jax.random.categorical(k_c, log_qc)
        c_target = jnp.where(F_target[l, k], jnp.where(F_target[l, kb], 2, 0), 1)
        forced = jnp.where(p == 0, jnp.where(same, 2, 0), jnp.where((p == 1) & ~same, 1, -1))
        c = jnp.where(forced >= 0, forced, jnp.where(sample, c_sampled, c_target))
        z_new, _ = ffbs(k_z, inits[c], transs[c], lls[c], mask[l], min_duration)
        z_new = jnp.where(sample, z_new, z_target[l]).astype(z_m.dtype)
        log_qz = path_log_joint(inits[c], transs[c], lls[c], z_new, mask[l], min_duration) - marg[c]
        owner = F_m[l, k]
        log_q = log_q + jnp.where(owner, jnp.where(forced >= 0, 0.0, log_qc[c]) + log_qz, 0.0)
        w = jnp.stack([z_new == k, z_new == kb], -1)[None].astype(dtype) * owner
        sa = emission.suff_stats(data_l, w[..., :1])
        sb = emission.suff_stats(data_l, w[..., 1:])
        stats_a = jax.tree.map(jnp.add, stats_a, sa)
        stats_b = jax.tree.map(jnp.add, stats_b, sb)
        F_out = F_out.at[l].set(jnp.where(owner, fs[c], F_m[l]))
        z_out = z_out.at[l].set(jnp.where(owner, z_new, z_m[l]))
        return (stats_a, stats_b, F_out, z_out, log_q), None

    carry0 = (empty_stats, empty_stats, F_m, z_m, jnp.zeros((), dtype))
    (_, _, F_out, z_out, log_q), _ = jax.lax.scan(body, carry0, (jnp.arange(N), jax.random.split(key, N)))
    return log_q, F_out, z_out


def _split_merge_log_hastings(is_split, log_sel_fwd, log_sel_rev, log_q_alloc, E, n_i, n_i_new):
    r"""log q(reverse) - log q(forward) of a split (``is_split``) or a merge: the partner choices
    (``log_sel_fwd`` of k_j in the current state, ``log_sel_rev`` of the reverse move's partner in the
    proposed one), a split's free slot 1/E and allocation probability (a merge: 1/(E + 1) and the allocation
    that regenerates the current state), and the choice of k_i among the n_i (then n_i_new) features of
    sequence i, which only a one-anchor move changes."""
    dtype = jnp.result_type(float)
    Ef = E.astype(dtype)
    log_pick_i = jnp.log(n_i.astype(dtype)) - jnp.log(jnp.maximum(n_i_new, 1).astype(dtype))
    return log_sel_rev - log_sel_fwd + jnp.where(
        is_split, jnp.log(jnp.maximum(Ef, 1.0)) - log_q_alloc, log_q_alloc - jnp.log(Ef + 1.0)
    ) + log_pick_i


def split_merge(key, state: BPHMMState, data, emission: Emission, hastings,
                clip=20.0, min_duration=1) -> tuple[BPHMMState, SplitMergeInfo]:
    r"""One split-merge proposal (Hughes, Fox and Sudderth 2012) on (F, z) with theta, eta, omega integrated out.

    The anchor sequences (i, j): i uniform, and j = i with probability :data:`ONE_ANCHOR` (always when N = 1),
    else uniform among the others. (1/N until 2026-12-25: on mocap6, whose behaviours alternate within the
    sequences, splits of one sequence's steps are what leaves the start of one feature per sequence.)
    k_i is drawn uniformly among i's features and k_j among j's by :func:`_partner_log_probs` (a similar
    feature is likely, k_j = k_i has weight 1).
    If k_i = k_j the feature is split: a free slot kb (uniform among E) receives j's part, the other owners
    are allocated sequentially (:func:`_allocate`); with one anchor sequence, it keeps both halves ([11]) and
    its steps are divided between them, so that a feature owned by a single sequence can be split. Otherwise
    k_j is merged into k_i; for distinct anchors this is refused when an anchor owns both (the reverse split,
    which gives them [10] and [01], could not produce it), and for one anchor it is the reverse of its split.
    Accepted with

    .. math:: \log\rho = \log p(X, z', F') - \log p(X, z, F) + \log q(\text{reverse}) - \log q(\text{forward}),

    where q includes the choice of k_i (1 / number of i's features, which a one-anchor move changes) and of k_j
    (in the state each direction starts from), a split's 1/E and allocation probability, and for a merge the
    probability 1/(E+1) times that of the allocation regenerating the current state.

    Parameters
    ----------
    key : the proposal's key (split by purpose at the top)
    state : the chain's state; F and z change, alpha, gamma and kappa are read
    data : the emission's prepared data
    emission : a conjugate emission (sufficient statistics, marginal likelihoods, posterior point estimates)
    hastings : scale of the log proposal ratio (1: the exact sampler)
    clip : bound on the log merge ratios that weight the choice of k_j
    min_duration : the shortest segment (:mod:`npbrs.model.durations`)

    Returns
    -------
    (state with the new F and z, :class:`SplitMergeInfo` of booleans for this one proposal)
    """
    F, z = state.F, state.z
    N, K = F.shape
    dtype = jnp.result_type(float)
    k_i, k_j, k_fi, k_fj, k_kb, k_perm, k_alloc, k_acc = jax.random.split(key, 8)
    i = jax.random.randint(k_i, (), 0, N)
    j = jax.random.randint(k_j, (), 0, N - 1)
    j = jnp.where(j >= i, j + 1, j)
    same = one_anchor(key, N)
    j = jnp.where(same, i, j)
    ki = jax.random.categorical(k_fi, jnp.where(F[i], 0.0, _NEG_INF))
    onehot = lambda zz: jax.nn.one_hot(zz, K, dtype=dtype)
    stats = emission.suff_stats(data, onehot(z))
    sel_fwd = _partner_log_probs(stats, emission, F[j], ki, clip)
    kj = jax.random.categorical(k_fj, sel_fwd)
    is_split = ki == kj
    empty = F.sum(0) == 0
    E = empty.sum()
    kb = jnp.where(is_split, jax.random.categorical(k_kb, jnp.where(empty, 0.0, _NEG_INF)), kj)
    F_merged = jnp.where(is_split, F, F.at[:, ki].set(F[:, ki] | F[:, kj]).at[:, kj].set(False))
    z_merged = jnp.where(is_split, z, jnp.where(z == kj, ki, z)).astype(z.dtype)
    rest = jax.random.permutation(k_perm, N)
    rest = rest[jnp.argsort((rest == i) | (rest == j), stable=True)]  # the anchors last (one anchor: i last)
    order = jnp.where(same, jnp.concatenate([jnp.array([i]), rest])[:N],
                      jnp.concatenate([jnp.array([i, j]), rest[: max(N - 2, 0)]])[:N]).astype(jnp.int32)
    log_q_alloc, F_split, z_split = _allocate(
        k_alloc, F_merged, z_merged, ki, kb, order, same, is_split, F, z, data, emission, state.gamma, state.kappa,
        min_duration,
    )
    F_new = jnp.where(is_split, F_split, F_merged)
    z_new = jnp.where(is_split, z_split, z_merged)
    stats_new = emission.suff_stats(data, onehot(z_new))
    # the reverse move's choice of partner, in the proposed state: kb after a split, k_i after a merge
    sel_rev = _partner_log_probs(stats_new, emission, F_new[j], ki, clip)[jnp.where(is_split, kb, ki)]
    # both states' collapsed joints in one batched evaluation: one copy of the program instead of two
    target = lambda F_, z_, st_: collapsed_log_joint(F_, z_, data, emission, state.alpha, state.gamma,
                                                    state.kappa, st_, min_duration)
    both = jax.vmap(target)(*jax.tree.map(lambda a, b: jnp.stack([a, b]), (F_new, z_new, stats_new), (F, z, stats)))
    d_target = both[0] - both[1]
    log_hastings = _split_merge_log_hastings(is_split, sel_fwd[kj], sel_rev, log_q_alloc, E, F[i].sum(),
                                             F_new[i].sum())
    valid = jnp.where(is_split, E > 0, same | (~F[i, kj] & ~F[j, ki]))
    log_r = d_target + hastings * log_hastings
    acc = valid & (jnp.log(jax.random.uniform(k_acc, dtype=dtype)) < log_r)
    F_out = jnp.where(acc, F_new, F)
    z_out = jnp.where(acc, z_new, z).astype(z.dtype)
    info = SplitMergeInfo(split_accepted=acc & is_split, split_tried=valid & is_split,
                          merge_accepted=acc & ~is_split, merge_tried=valid & ~is_split)
    return state._replace(F=F_out, z=z_out), info
