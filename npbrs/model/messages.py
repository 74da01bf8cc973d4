r"""HMM message passing for the BP-AR-HMM: forward filter, marginal likelihood and FFBS.

Per sequence, in scaled probability space (about twice as fast as log space on CPU):

.. math::
    \hat\alpha_t(k) \propto p(y_t \mid z_t = k)\, \sum_j \hat\alpha_{t-1}(j)\, \pi_{jk},\qquad
    \log p(y_{1:T}) = \sum_t \log c_t,

where :math:`c_t` is the normaliser of step t. States that a sequence does not own must carry log-likelihood
``-inf`` (see :func:`mask_log_likelihoods`); a filter run on an impossible configuration returns a marginal of
``-inf`` rather than NaN, so moves reject it. A sequence whose normaliser underflows although its marginal is
finite is filtered again in log space (:func:`forward_filter`), at no cost to the others. Unscored steps
(``step_mask`` False, padding at the end of a sequence) neither emit nor transition. Functions here are
unbatched; callers vmap over sequences. ``trans`` is a (K, K) matrix or a structured operator with the same
products (:class:`npbrs.model.durations.DurationTransitions`, the chain of a minimum duration), which the
recursions read only through :func:`_predict`, :func:`_column` and the smoother's and log-space counterparts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp

__all__ = [
    "forward_filter",
    "forward_backward",
    "log_marginal",
    "backward_sample",
    "ffbs",
    "path_log_joint",
    "mask_log_likelihoods",
    "feature_transitions",
]

_NEG_INF = -jnp.inf


def mask_log_likelihoods(log_lik, features):
    """Set the log-likelihood of states outside a sequence's features to -inf.

    Parameters
    ----------
    log_lik : (..., T, K)
    features : (..., K) bool
    """
    return jnp.where(features[..., None, :], log_lik, _NEG_INF)


def feature_transitions(eta, features):
    r"""Initial distribution and transition matrix of one sequence restricted to its features.

    :math:`\pi_{jk} = \eta_{jk} f_k / \sum_l \eta_{jl} f_l`; rows of states the sequence does not own are
    uniform over its features (never visited); the initial state is uniform over the features.

    Parameters
    ----------
    eta : (K, K) positive transition weights
    features : (K,) bool

    Returns
    -------
    init : (K,), trans : (K, K)
    """
    f = features.astype(eta.dtype)
    num = f.sum()
    init = f / jnp.maximum(num, 1.0)
    weights = eta * f[None, :]
    row = weights.sum(-1, keepdims=True)
    trans = jnp.where(row > 0, weights / jnp.where(row > 0, row, 1.0), init[None, :])
    return init, trans


def _structured(trans):
    """Whether ``trans`` is a structured transition operator (:class:`npbrs.model.durations.DurationTransitions`)
    rather than a (K, K) matrix: every recursion here reads the transitions only through the products below."""
    return hasattr(trans, "predict")


def _predict(trans, alpha):
    return trans.predict(alpha) if _structured(trans) else alpha @ trans


def _column(trans, b):
    return trans.column(b) if _structured(trans) else trans[:, b]


def forward_filter(init, trans, log_lik, step_mask):
    r"""Scaled forward filter, with a log-space fallback for sequences whose normaliser underflows.

    The normaliser :math:`c_t` underflows to 0 when the predicted mass sits only on states whose likelihood is
    below exp(-745) of the step's best one (a state the filter cannot reach, for instance through a
    transition weight flushed to 0). The marginal is then finite but beyond the scaled recursion, which would
    return -inf; such a sequence is filtered again in log space (:func:`_log_space_filter`), exactly. The
    second pass sits in a ``while_loop`` that runs at most once and not at all when no step of any sequence
    in a batch underflowed, so under ``vmap`` it costs nothing in the common case, and the outputs of other
    sequences are bit for bit those of the scaled recursion. A step at which every state is forbidden
    (log-likelihood -inf) is no underflow: the marginal is -inf.

    Parameters
    ----------
    init : (K,) p(z_0)
    trans : (K, K) p(z_t = k | z_{t-1} = j)
    log_lik : (T, K) log p(y_t | z_t = k); -inf for forbidden states
    step_mask : (T,) bool, scored steps (True first, padding after)

    Returns
    -------
    log_marginal : () log p(y_{1:T})
    filtered : (T, K) p(z_t | y_{1:t}) (at unscored steps: the last scored step's filter)
    """
    log_z, filtered, under = _scaled_filter(init, trans, log_lik, step_mask)

    def again(carry):
        # reading the flag keeps XLA from hoisting the pass out of the loop (it would then always run)
        lz, log_filtered = _log_space_filter(init, trans, log_lik, step_mask & carry[2])
        return lz, jnp.exp(log_filtered), jnp.array(False)

    log_z, filtered, _ = lax.while_loop(lambda carry: carry[2], again, (log_z, filtered, under))
    return log_z, filtered


def log_marginal(init, trans, log_lik, step_mask):
    """log p(y_{1:T}) alone: :func:`forward_filter`'s first output, with the same fallback, for callers that
    do not need the filter (the loop then carries a scalar, and the filter is never stored)."""
    log_z, _, under = _scaled_filter(init, trans, log_lik, step_mask)

    def again(carry):
        return jnp.array(False), _log_space_filter(init, trans, log_lik, step_mask & carry[0])[0]

    return lax.while_loop(lambda carry: carry[0], again, (under, log_z))[1]


def _scaled_filter(init, trans, log_lik, step_mask):
    """The scaled recursion of :func:`forward_filter`: (log_marginal, filtered, underflowed), the last True
    when a scored step's normaliser was 0 although none of the scored steps forbids every state."""
    # each step's scale, the best log-likelihood, for all steps at once; the scan exponentiates
    # ll - scale step by step, which keeps a (T, K) array of likelihoods out of memory
    top = jnp.max(log_lik, axis=-1)
    forbidden = top == _NEG_INF  # every state forbidden (all -inf)
    top = jnp.where(jnp.isfinite(top), top, 0.0)

    # the steps that start the recursion from init: those before which no step is scored
    T = step_mask.shape[0]
    first = (jnp.arange(T) <= jnp.argmax(step_mask)) | ~jnp.any(step_mask) if T else step_mask

    def step(carry, inputs):
        alpha_prev, log_z = carry
        ll_t, top, m, first = inputs
        pred = jnp.where(first, init, _predict(trans, alpha_prev))
        a = pred * jnp.exp(ll_t - top)
        c = a.sum()
        alpha = a / jnp.where(c > 0, c, 1.0)
        log_c = jnp.where(c > 0, jnp.log(jnp.where(c > 0, c, 1.0)) + top, _NEG_INF)
        alpha = jnp.where(m, alpha, alpha_prev)
        log_z = jnp.where(m, log_z + log_c, log_z)
        return (alpha, log_z), alpha

    K = init.shape[0]
    carry0 = (jnp.zeros((K,), init.dtype), jnp.zeros((), init.dtype))
    (_, log_z), filtered = _indexed_scan(step, carry0, (log_lik, top, step_mask, first), block=4)
    # a marginal of -inf is an underflow unless some scored step forbids every state (then it is exact);
    # other impossible sequences (mass only on forbidden states) take the log-space pass and stay at -inf
    forbidden_step = jnp.any(step_mask & forbidden)
    return log_z, filtered, (log_z == _NEG_INF) & ~forbidden_step


def _indexed_scan(step, carry, xs, reverse=False, block=1):
    """``lax.scan(step, carry, xs, reverse=reverse)`` that reads the inputs of steps t..t+block-1 as
    ``x[t:t + block]`` and writes their outputs into preallocated (T, ...) arrays, instead of scanning over
    and stacking along the leading axis; the steps of a block are unrolled.

    Same results, bit for bit. Under ``vmap`` over sequences the difference is the memory layout: a scan's
    stacked inputs and outputs become time-major (T, N, ...) arrays, transposed from and to the callers'
    (N, T, ...) at the cost of several full copies, where here each block reads and writes a (N, block, ...)
    slice of the (N, T, ...) arrays in place; on CPU this makes the vmapped filter twice as fast at 256
    sequences. Blocks of a few steps save most of the per-step slicing and loop overhead that dominates short
    batches.
    """
    T = jax.tree.leaves(xs)[0].shape[0]
    x_t = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), xs)
    ys = jax.tree.map(lambda y: jnp.zeros((T,) + y.shape, y.dtype), jax.eval_shape(step, carry, x_t)[1])
    n_blocks, rest = divmod(T, block)

    def run(start, n, state):
        c, ys = state
        xb = jax.tree.map(lambda x: lax.dynamic_slice_in_dim(x, start, n, 0, allow_negative_indices=False), xs)
        outs = [None] * n
        for k in range(n - 1, -1, -1) if reverse else range(n):
            c, outs[k] = step(c, jax.tree.map(lambda x: x[k], xb))
        yb = jax.tree.map(lambda *v: jnp.stack(v), *outs)
        put = lambda b, v: lax.dynamic_update_slice_in_dim(b, v, start, 0, allow_negative_indices=False)  # noqa: E731
        return c, jax.tree.map(put, ys, yb)

    def blocks(state):
        body = lambda i, state: run((n_blocks - 1 - i if reverse else i) * block, block, state)  # noqa: E731
        return lax.fori_loop(0, n_blocks, body, state) if n_blocks else state

    state = (carry, ys)
    if reverse:  # the last, partial block first
        return blocks(run(n_blocks * block, rest, state) if rest else state)
    state = blocks(state)
    return run(n_blocks * block, rest, state) if rest else state


def _log_space_filter(init, trans, log_lik, step_mask):
    r"""The forward recursion in log space, :math:`\log\alpha_t(k) = \log p(y_t \mid k) +
    \operatorname{logsumexp}_j(\log\alpha_{t-1}(j) + \log\pi_{jk})`: the fallback of :func:`forward_filter`
    (about twice as slow, but no mass is lost to underflow). Same arguments; returns (log_marginal, log of the
    filter)."""
    log_init = jnp.log(init)
    if _structured(trans):
        log_predict = trans.log_predict
    else:
        log_trans = jnp.log(trans)
        log_predict = lambda la: logsumexp(la[:, None] + log_trans, axis=0)  # noqa: E731

    def step(carry, inputs):
        log_alpha_prev, log_z, first = carry
        ll_t, m = inputs
        pred = jnp.where(first, log_init, log_predict(log_alpha_prev))
        la = pred + ll_t
        log_c = logsumexp(la)
        log_alpha = jnp.where(jnp.isfinite(log_c), la - jnp.where(jnp.isfinite(log_c), log_c, 0.0), _NEG_INF)
        log_alpha = jnp.where(m, log_alpha, log_alpha_prev)
        log_z = jnp.where(m, log_z + log_c, log_z)
        first = jnp.where(m, False, first)
        return (log_alpha, log_z, first), log_alpha

    K = init.shape[0]
    carry0 = (jnp.full((K,), _NEG_INF, init.dtype), jnp.zeros((), init.dtype), jnp.array(True))
    (_, log_z, _), log_filtered = _indexed_scan(step, carry0, (log_lik, step_mask))
    return log_z, log_filtered


def forward_backward(init, trans, log_lik, step_mask):
    r"""Forward filter and backward smoother: every step's one-step predictive and smoothed state marginals.

    With the filter :math:`\hat\alpha_t(k) = p(z_t = k \mid y_{1:t})` (:func:`forward_filter`), the
    predictive :math:`p(z_t = k \mid y_{1:t-1}) = \sum_j \hat\alpha_{t-1}(j) \pi_{jk}` (``init`` at the first
    step) and the smoother (Rauch-Tung-Striebel form for discrete states)

    .. math:: p(z_t = j \mid y_{1:T}) = \hat\alpha_t(j) \sum_k \pi_{jk}
              \frac{p(z_{t+1} = k \mid y_{1:T})}{p(z_{t+1} = k \mid y_{1:t})}.

    Parameters
    ----------
    init : (K,) p(z_0)
    trans : (K, K)
    log_lik : (T, K) log p(y_t | z_t = k); -inf for forbidden states
    step_mask : (T,) bool, scored steps (True first, padding after)

    Returns
    -------
    log_marginal : () log p(y_{1:T})
    predicted : (T, K) p(z_t | y_{1:t-1})
    smoothed : (T, K) p(z_t | y_{1:T}) (at unscored steps: the last scored step's smoother)
    """
    log_z, filtered = forward_filter(init, trans, log_lik, step_mask)
    ahead = jax.vmap(trans.predict)(filtered[:-1]) if _structured(trans) else filtered[:-1] @ trans
    predicted = jnp.concatenate([init[None, :], ahead], axis=0)
    next_mask = jnp.concatenate([step_mask[1:], jnp.array([False])])

    def step(smooth_next, inputs):
        alpha, pred_next, m, m_next = inputs
        ratio = smooth_next / jnp.where(pred_next > 0, pred_next, 1.0)
        s = alpha * (trans.smooth(ratio) if _structured(trans) else trans @ ratio)
        s = s / jnp.where(s.sum() > 0, s.sum(), 1.0)
        s = jnp.where(m_next, s, alpha)
        s = jnp.where(m, s, smooth_next)
        return s, s

    pred_next = jnp.concatenate([predicted[1:], predicted[-1:]], axis=0)
    _, smoothed = lax.scan(step, filtered[-1], (filtered, pred_next, step_mask, next_mask), reverse=True)
    return log_z, predicted, smoothed


def _inverse_cdf(p, u):
    """Index of the first cumulative weight >= u * total, for u in (0, 1]: a draw from p / sum(p) that never
    picks a zero-weight state (its cumulative weight equals its predecessor's, which is found first).

    When the weights have no positive finite total (all 0, or NaN) there is nothing to draw from, and the
    index returned is K = len(p), which names no state: the model's log joint of a path holding it is NaN,
    so the run's guards (:mod:`npbrs.inference.guards`) stop the chain, where returning state 0 would have
    put a step in a state the sequence may not own without a trace."""
    K = p.shape[0]
    if K > _CHAIN_MAX:
        c = jnp.cumsum(p)
        total = c[-1]
        ok = (total > 0) & jnp.isfinite(total)
        return jnp.where(ok, jnp.sum(c < u * total), K).astype(jnp.int32)
    c = _cumulative_weights(p)
    total = c[-1]
    ok = (total > 0) & jnp.isfinite(total)
    below = sum((c_k < u * total).astype(jnp.int32) for c_k in c)
    return jnp.where(ok, below, K).astype(jnp.int32)


#: the largest K whose cumulative weights :func:`_cumulative_weights` sums as XLA's cumsum does (two levels)
_CHAIN_MAX = 256


def _cumulative_weights(p):
    """``jnp.cumsum(p)`` for K <= 256, as K scalars summed in the order of XLA's CPU cumsum (running sums
    over blocks of 16 states, each block's total added to the next block's running sums), hence the same
    values (tests/test_messages.py checks this; only subnormal weights, below 2.2e-308, which XLA's
    reduce-window may flush to zero, can differ). As scalars, each sequence of a vmapped backward sampler
    keeps them in registers, where the cumsum's reduce-window makes four passes over (N, K) arrays per step
    and took most of the sampler's time (the backward pass is several times faster at 256 sequences)."""
    K = p.shape[0]
    c, offset = [], None
    for start in range(0, K, 16):
        run = p[start]
        c.append(run if offset is None else offset + run)
        for k in range(start + 1, min(start + 16, K)):
            run = run + p[k]
            c.append(run if offset is None else offset + run)
        offset = run if offset is None else offset + run
    return c


def backward_sample(key, trans, filtered, step_mask):
    r"""Draw z_{1:T} from p(z_{1:T} | y_{1:T}) given forward filter output.

    :math:`z_T \sim \hat\alpha_T`, :math:`z_t \mid z_{t+1} \propto \hat\alpha_t(z_t)\,\pi_{z_t z_{t+1}}`.
    Draws by inverse CDF from one uniform in (0, 1] per step (all drawn before the scan, which is several
    times faster than a categorical draw per step), so a zero-probability state is never picked (and a step
    with no state of positive weight gets the index K, no state; see :func:`_inverse_cdf`).
    Unscored (padding) steps hold a valid state drawn from the last scored filter; callers mask them.
    """
    T = filtered.shape[0]
    u = 1.0 - jax.random.uniform(key, (T,), dtype=filtered.dtype)  # in (0, 1]
    next_mask = jnp.concatenate([step_mask[1:], jnp.array([False])])

    def step(z_next, inputs):
        u_t, alpha, m, m_next = inputs
        cond = jnp.where(m_next, alpha * _column(trans, z_next), alpha)
        z = jnp.where(m, _inverse_cdf(cond, u_t), z_next)
        return z, z

    z_last = _inverse_cdf(jnp.maximum(filtered[-1], 0.0), u[-1])
    _, zs = _indexed_scan(step, z_last, (u, filtered, step_mask, next_mask), reverse=True)
    return zs.astype(jnp.int32)


def _log_backward_sample(key, trans, log_filtered, step_mask):
    """:func:`backward_sample` from a log-space filter (the same uniforms): each step's weights
    log alpha_t + log pi_{., z_{t+1}} are exponentiated after subtracting their maximum, so states whose
    filter underflows in probability space keep their share."""
    T = log_filtered.shape[0]
    u = 1.0 - jax.random.uniform(key, (T,), dtype=log_filtered.dtype)
    next_mask = jnp.concatenate([step_mask[1:], jnp.array([False])])
    log_column = trans.log_column if _structured(trans) else (lambda b, lt=jnp.log(trans): lt[:, b])

    def weights(lw):
        top = jnp.max(lw)
        return jnp.exp(lw - jnp.where(jnp.isfinite(top), top, 0.0))

    def step(z_next, inputs):
        u_t, log_alpha, m, m_next = inputs
        lw = jnp.where(m_next, log_alpha + log_column(z_next), log_alpha)
        z = jnp.where(m, _inverse_cdf(weights(lw), u_t), z_next)
        return z, z

    z_last = _inverse_cdf(weights(log_filtered[-1]), u[-1])
    _, zs = _indexed_scan(step, z_last, (u, log_filtered, step_mask, next_mask), reverse=True)
    return zs.astype(jnp.int32)


def ffbs(key, init, trans, log_lik, step_mask):
    """Forward filter, backward sample. Returns (z (T,) int32, log_marginal).

    As in :func:`forward_filter`, a sequence whose scaled normaliser underflowed is filtered again in log
    space and sampled again, in log space, with the same key (the loop carries the path, not the filter,
    which keeps its cost nil when nothing underflowed)."""
    log_z, filtered, under = _scaled_filter(init, trans, log_lik, step_mask)
    z = backward_sample(key, trans, filtered, step_mask)

    def again(carry):
        lz, log_filtered = _log_space_filter(init, trans, log_lik, step_mask & carry[0])
        return jnp.array(False), _log_backward_sample(key, trans, log_filtered, step_mask), lz

    _, z, log_z = lax.while_loop(lambda carry: carry[0], again, (under, z, log_z))
    return z, log_z


def path_log_joint(init, trans, log_lik, z, step_mask):
    r"""log p(y_{1:T}, z_{1:T}) of one path: :math:`\log p(z_0) + \sum_t \log\pi_{z_{t-1}z_t}
    + \sum_t \log p(y_t\mid z_t)` over scored steps. With :func:`forward_filter`'s marginal this gives the
    FFBS probability of the path, log p(z | y) = path_log_joint - log_marginal."""
    lp0 = jnp.log(init[z[0]])
    lt = jnp.log(trans.entries(z[:-1], z[1:]) if _structured(trans) else trans[z[:-1], z[1:]])
    trans_mask = step_mask[1:]
    emit = jnp.take_along_axis(log_lik, z[:, None], axis=1)[:, 0]
    total = lp0 + jnp.sum(jnp.where(trans_mask, lt, 0.0)) + jnp.sum(jnp.where(step_mask, emit, 0.0))
    return total
