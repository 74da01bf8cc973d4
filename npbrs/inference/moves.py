r"""The moves of one BP-AR-HMM sweep. Each is a pure function of (key, state, data) given a static spec.

Targets (X: data, everything else as in :mod:`npbrs.model.bp_hmm`):

- :func:`flip_features`: f_ik | omega, eta, theta, X with z summed out (Metropolis-Hastings flip, every (i, k),
  vectorised over sequences since the f_ik are independent given omega);
- :func:`birth_death`: reversible jump on the features unique to one sequence, omega and z integrated out,
  data-driven parameters for births;
- :func:`sample_z`: z_i | F, eta, theta, X by blocked forward-filter backward-sample;
- :func:`split_merge`: (F, z) | X with theta, eta and omega integrated out (conjugate emissions only);
- :func:`sample_eta`, :func:`sample_omega_alpha`, :func:`sample_gamma_kappa`: the remaining conditionals.

Every move that integrates a variable out is followed, within the sweep, by a draw of that variable from its
full conditional before anything conditions on it, which keeps the partially collapsed sweep exact.
``hastings`` in [0, 1] scales the log proposal ratios of the reversible-jump and split-merge moves
(annealing; 1 is the exact sampler).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln, logsumexp

from npbrs.model.messages import (
    feature_transitions,
    ffbs,
    log_marginal,
    mask_log_likelihoods,
    path_log_joint,
)
from npbrs.inference.state import BPHMMState, SamplerConfig
from npbrs.model.bp_hmm import log_feature_prior_collapsed, log_z_prior_collapsed, transition_counts
from npbrs.model.emissions.base import Emission, tree_set, tree_take

__all__ = [
    "sequence_log_marginals",
    "flip_features",
    "birth_death",
    "sample_z",
    "split_merge",
    "sample_eta",
    "sample_omega_alpha",
    "sample_gamma_kappa",
    "collapsed_log_joint",
]

_NEG_INF = -jnp.inf


def _seq_marginal(eta_i, f_i, ll_i, mask_i):
    init, trans = feature_transitions(eta_i, f_i)
    return log_marginal(init, trans, mask_log_likelihoods(ll_i, f_i), mask_i)


def sequence_log_marginals(F, eta, log_lik, mask):
    """log p(x_i | F_i, eta_i, theta) with z summed out, for every sequence: (N,)."""
    return jax.vmap(_seq_marginal)(eta, F, log_lik, mask)


def _log1mexp(x):
    return jnp.where(x > -0.693, jnp.log(-jnp.expm1(x)), jnp.log1p(-jnp.exp(x)))


def flip_features(key, state: BPHMMState, log_lik, mask):
    r"""MH flip of every f_ik given omega: log rho = log p(x_i | f') - log p(x_i | f) + log prior odds,
    odds :math:`\omega_k / (1 - \omega_k)` for turning on. A flip that leaves a sequence with no feature is
    refused. Returns (F, accepted, tried)."""
    N, K = state.F.shape
    log_on = state.log_omega
    log_off = _log1mexp(state.log_omega)
    ll0 = sequence_log_marginals(state.F, state.eta, log_lik, mask)

    def body(carry, inputs):
        F, ll = carry
        k, kk = inputs
        fk = F[:, k]
        Fp = F.at[:, k].set(~fk)
        ok = Fp.sum(1) > 0
        llp = sequence_log_marginals(Fp, state.eta, log_lik, mask)
        log_prior = jnp.where(fk, log_off[k] - log_on[k], log_on[k] - log_off[k])
        log_r = llp - ll + log_prior
        u = jax.random.uniform(kk, (N,), dtype=ll.dtype)
        acc = ok & (jnp.log(u) < log_r)
        return (jnp.where(acc[:, None], Fp, F), jnp.where(acc, llp, ll)), (acc.sum(), ok.sum())

    (F, _), (acc, tried) = jax.lax.scan(body, (state.F, ll0), (jnp.arange(K), jax.random.split(key, K)))
    return F, acc.sum(), tried.sum()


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


def birth_death(key, state: BPHMMState, data, log_lik, emission: Emission, config: SamplerConfig, hastings):
    r"""Reversible-jump birth/death of features unique to one sequence, with z and omega integrated out.

    For each sequence i in turn: birth with probability 1/2 (1 when i has no unique feature): a free slot k
    (uniform among the E slots nobody owns) is switched on for i with parameters theta* from the emission's
    data-driven proposal q (a random window of sequence i); death: a unique feature of i (uniform among its U)
    is switched off and its slot gets parameters from p0. With the finite beta-Bernoulli prior
    p(f_ik = 1 | column empty) / p(f_ik = 0 | ...) = (alpha / K) / N, the birth ratio is

    .. math:: \log\rho = \Delta\log p(x_i) + \log\frac{\alpha/K}{N} + \log\frac{p_0(\theta^*)}{q(\theta^*)}
              + \log\frac{p_{\mathrm{death}}(U+1)/(U+1)}{p_{\mathrm{birth}}(U)/E}

    and a death's is its inverse. When all K slots are in use a birth is refused and counted as saturated.
    Returns (F, theta, log_lik, info dict).
    """
    mask = data.mask
    N, K = state.F.shape
    dtype = log_lik.dtype
    ll0 = sequence_log_marginals(state.F, state.eta, log_lik, mask)
    log_a = jnp.log(state.alpha / K)

    # Everything a proposal needs that does not depend on the state is drawn first, for all N sequences at
    # once (an IRL window fit then runs batched instead of N times in the scan); the scan below is the same
    # sequential kernel.
    sub = jax.vmap(lambda kk: jax.random.split(kk, 6))(jax.random.split(key, N))
    k_move, k_slot, k_win, k_prop, k_prior, k_acc = (sub[:, j] for j in range(6))
    weights = jax.vmap(lambda kw, i: _window_weights(kw, mask, i, config.window))(k_win, jnp.arange(N))
    context = emission.proposal_context(data, weights)
    theta_star, log_q_star = emission.propose_batch(k_prop, data, context)
    theta_p0 = emission.sample_prior_batch(k_prior)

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
        lp0_new = emission.log_prior(one(theta_new))[0]
        lp0_old = emission.log_prior(one(theta_old))[0]
        log_q_old = emission.log_proposal_from(theta_old, data, context_i)
        col_new = emission.log_likelihood(one(theta_new), data)[..., 0]  # (N, T)
        ll_i_new = ll_all[i].at[:, k].set(col_new[i])
        f_new = f_i.at[k].set(birth)
        ll_new = _seq_marginal(state.eta[i], f_new, ll_i_new, mask[i])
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
    info = dict(birth_accepted=b_acc, birth_tried=b_try, death_accepted=d_acc, death_tried=d_try, saturated=sat)
    return F, theta, ll_all, info


def sample_z(key, F, eta, log_lik, mask):
    """Blocked FFBS of every sequence: z_i ~ p(z_i | F_i, eta_i, theta, x_i). Returns (z (N, T), log marginals)."""

    def one(k, eta_i, f_i, ll_i, m_i):
        init, trans = feature_transitions(eta_i, f_i)
        return ffbs(k, init, trans, mask_log_likelihoods(ll_i, f_i), m_i)

    keys = jax.random.split(key, F.shape[0])
    return jax.vmap(one)(keys, eta, F, log_lik, mask)


def collapsed_log_joint(F, z, data, emission: Emission, alpha, gamma, kappa, stats=None):
    r"""log p(X, z, F | alpha, gamma, kappa) with theta, eta and omega integrated out:
    :math:`\sum_k \log m(X_k) + \log p(z \mid F) + \log p(F)` (conjugate emissions). ``stats`` are the
    modes' sufficient statistics under z when already at hand."""
    K = F.shape[1]
    if stats is None:
        stats = emission.suff_stats(data, jax.nn.one_hot(z, K, dtype=jnp.result_type(float)))
    return (
        jnp.sum(emission.log_marginal(stats))
        + log_z_prior_collapsed(z, F, data.mask, gamma, kappa)
        + log_feature_prior_collapsed(F, alpha)
    )


def _partner_log_probs(stats, emission: Emission, f_j, k_a, clip):
    r"""log q(k | k_a) of choosing the second anchor feature k among the features f_j of sequence j:
    weight 1 for k = k_a (a split) and, for k != k_a, the clipped marginal-likelihood ratio of merging,
    :math:`\log m(X_{k_a} \cup X_k) - \log m(X_{k_a}) - \log m(X_k)` (Hughes et al. 2012). Returns (K,)."""
    lm = emission.log_marginal(stats)
    merged = jax.tree.map(lambda x: x + x[k_a], stats)
    ratio = emission.log_marginal(merged) - lm - lm[k_a]
    K = lm.shape[0]
    logw = jnp.where(jnp.arange(K) == k_a, 0.0, jnp.clip(ratio, -clip, clip))
    logw = jnp.where(f_j, logw, _NEG_INF)
    return logw - logsumexp(logw)


_OPTIONS = jnp.array([[True, False], [False, True], [True, True]])


def _allocate(key, F_m, z_m, k, kb, order, same, sample, F_target, z_target, data, emission, gamma, kappa):
    r"""Sequential allocation of the owners of merged feature k between k (``a``) and kb (``b``).

    Owners are visited in ``order`` (the two anchors first, forced to [10] and [01]; when both anchors are one
    sequence, ``same``, it comes first alone, forced to [11]); each other owner picks
    [10], [01] or [11] with probability proportional to its marginal likelihood under the restricted model (steps
    not in k keep their modes; steps in k may take a or b as the option allows; parameters are the posterior
    means of the data allocated so far; transitions the posterior means of the merged counts, kb's copied from
    k's), then its steps in k are drawn by restricted FFBS. A lone anchor has no data allocated before it, so its
    parameters are seeded from its own steps in k cut in two at a uniformly drawn one of them (those before the
    cut for a, the rest for b), and a and b do not count each other's transitions (the merged counts would make
    them swap at every step). The cut's distribution depends on the merged state alone, the same in both
    directions, so it is an auxiliary choice of the move. With ``sample`` False the given
    (F_target, z_target) are scored instead. Returns (log q, F, z).
    """
    N, K = F_m.shape
    mask = data.mask
    dtype = jnp.result_type(float)
    counts = transition_counts(z_m, mask, K)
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
    cut = 1 + jnp.floor(jax.random.uniform(jax.random.fold_in(key, 1), dtype=dtype) * jnp.maximum(n0 - 1, 1))
    halves = jnp.stack([in_k0 & (rank <= cut), in_k0 & (rank > cut)], -1)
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
        marg = jax.vmap(lambda i0, tr, ll: log_marginal(i0, tr, ll, mask[l]))(inits, transs, lls)
        log_qc = marg - logsumexp(marg)
        c_sampled = jax.random.categorical(k_c, marg)
        c_target = jnp.where(F_target[l, k], jnp.where(F_target[l, kb], 2, 0), 1)
        forced = jnp.where(p == 0, jnp.where(same, 2, 0), jnp.where((p == 1) & ~same, 1, -1))
        c = jnp.where(forced >= 0, forced, jnp.where(sample, c_sampled, c_target))
        z_new, _ = ffbs(k_z, inits[c], transs[c], lls[c], mask[l])
        z_new = jnp.where(sample, z_new, z_target[l]).astype(z_m.dtype)
        log_qz = path_log_joint(inits[c], transs[c], lls[c], z_new, mask[l]) - marg[c]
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


def split_merge(key, state: BPHMMState, data, emission: Emission, hastings, clip=20.0):
    r"""One split-merge proposal (Hughes, Fox and Sudderth 2012) on (F, z) with theta, eta, omega integrated out.

    The anchor sequences (i, j) are an ordered pair drawn uniformly among all N^2: the same sequence with
    probability 1/N (always when N = 1), else two distinct ones. k_i is drawn uniformly among i's features and
    k_j among j's by :func:`_partner_log_probs` (a similar feature is likely, k_j = k_i has weight 1).
    If k_i = k_j the feature is split: a free slot kb (uniform among E) receives j's part, the other owners
    are allocated sequentially (:func:`_allocate`); with one anchor sequence, it keeps both halves ([11]) and
    its steps are divided between them, so that a feature owned by a single sequence can be split. Otherwise
    k_j is merged into k_i; for distinct anchors this is refused when an anchor owns both (the reverse split,
    which gives them [10] and [01], could not produce it), and for one anchor it is the reverse of its split.
    Accepted with

    .. math:: \log\rho = \log p(X, z', F') - \log p(X, z, F) + \log q(\text{reverse}) - \log q(\text{forward}),

    where q includes the choice of k_i (1 / number of i's features, which a one-anchor move changes) and of k_j
    (in the state each direction starts from), a split's 1/E and allocation probability, and for a merge the
    probability 1/(E+1) times that of the allocation regenerating the current state. Returns (F, z, accepted
    split, tried split, accepted merge, tried merge).
    """
    F, z = state.F, state.z
    N, K = F.shape
    dtype = jnp.result_type(float)
    k_i, k_j, k_fi, k_fj, k_kb, k_perm, k_alloc, k_acc = jax.random.split(key, 8)
    i = jax.random.randint(k_i, (), 0, N)
    j = jax.random.randint(k_j, (), 0, N - 1)
    j = jnp.where(j >= i, j + 1, j)
    # one anchor sequence with probability 1/N, from a key of its own: the distinct-anchor proposals (and so
    # the draws of every move where they are made) are those of the sampler before one-anchor moves existed
    same = jax.random.randint(jax.random.fold_in(key, 1), (), 0, N) == 0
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
        k_alloc, F_merged, z_merged, ki, kb, order, same, is_split, F, z, data, emission, state.gamma, state.kappa
    )
    F_new = jnp.where(is_split, F_split, F_merged)
    z_new = jnp.where(is_split, z_split, z_merged)
    stats_new = emission.suff_stats(data, onehot(z_new))
    # the reverse move's choice of partner, in the proposed state: kb after a split, k_i after a merge
    sel_rev = _partner_log_probs(stats_new, emission, F_new[j], ki, clip)[jnp.where(is_split, kb, ki)]
    target = lambda F_, z_, st_: collapsed_log_joint(F_, z_, data, emission, state.alpha, state.gamma,
                                                    state.kappa, st_)
    d_target = target(F_new, z_new, stats_new) - target(F, z, stats)
    log_hastings = _split_merge_log_hastings(is_split, sel_fwd[kj], sel_rev, log_q_alloc, E, F[i].sum(),
                                             F_new[i].sum())
    valid = jnp.where(is_split, E > 0, same | (~F[i, kj] & ~F[j, ki]))
    log_r = d_target + hastings * log_hastings
    acc = valid & (jnp.log(jax.random.uniform(k_acc, dtype=dtype)) < log_r)
    F_out = jnp.where(acc, F_new, F)
    z_out = jnp.where(acc, z_new, z).astype(z.dtype)
    return F_out, z_out, acc & is_split, valid & is_split, acc & ~is_split, valid & ~is_split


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
