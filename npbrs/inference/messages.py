r"""HMM message passing for the BP-AR-HMM: forward filter, marginal likelihood and FFBS.

Per sequence, in scaled probability space (about twice as fast as log space on CPU):

.. math::
    \hat\alpha_t(k) \propto p(y_t \mid z_t = k)\, \sum_j \hat\alpha_{t-1}(j)\, \pi_{jk},\qquad
    \log p(y_{1:T}) = \sum_t \log c_t,

where :math:`c_t` is the normaliser of step t. States that a sequence does not own must carry log-likelihood
``-inf`` (see :func:`mask_log_likelihoods`); a filter run on an impossible configuration returns a marginal of
``-inf`` rather than NaN, so moves reject it. Unscored steps (``step_mask`` False, padding at the end of a
sequence) neither emit nor transition. Functions here are unbatched; callers vmap over sequences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = [
    "forward_filter",
    "forward_backward",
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


def forward_filter(init, trans, log_lik, step_mask):
    r"""Scaled forward filter.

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

    # the per-step scaling exp(ll - max ll) for all steps at once, outside the sequential scan
    top = jnp.max(log_lik, axis=-1)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    lik = jnp.exp(log_lik - top[:, None])

    def step(carry, inputs):
        alpha_prev, log_z, first = carry
        lik_t, top, m = inputs
        pred = jnp.where(first, init, alpha_prev @ trans)
        a = pred * lik_t
        c = a.sum()
        alpha = a / jnp.where(c > 0, c, 1.0)
        log_c = jnp.where(c > 0, jnp.log(jnp.where(c > 0, c, 1.0)) + top, _NEG_INF)
        alpha = jnp.where(m, alpha, alpha_prev)
        log_z = jnp.where(m, log_z + log_c, log_z)
        first = jnp.where(m, False, first)
        return (alpha, log_z, first), alpha

    K = init.shape[0]
    carry0 = (jnp.zeros((K,), init.dtype), jnp.zeros((), init.dtype), jnp.array(True))
    (_, log_z, _), filtered = lax.scan(step, carry0, (lik, top, step_mask))
    return log_z, filtered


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
    predicted = jnp.concatenate([init[None, :], filtered[:-1] @ trans], axis=0)
    next_mask = jnp.concatenate([step_mask[1:], jnp.array([False])])

    def step(smooth_next, inputs):
        alpha, pred_next, m, m_next = inputs
        ratio = smooth_next / jnp.where(pred_next > 0, pred_next, 1.0)
        s = alpha * (trans @ ratio)
        s = s / jnp.where(s.sum() > 0, s.sum(), 1.0)
        s = jnp.where(m_next, s, alpha)
        s = jnp.where(m, s, smooth_next)
        return s, s

    pred_next = jnp.concatenate([predicted[1:], predicted[-1:]], axis=0)
    _, smoothed = lax.scan(step, filtered[-1], (filtered, pred_next, step_mask, next_mask), reverse=True)
    return log_z, predicted, smoothed


def _inverse_cdf(p, u):
    """Index of the first cumulative weight >= u * total, for u in (0, 1]: a draw from p / sum(p) that never
    picks a zero-weight state (its cumulative weight equals its predecessor's, which is found first)."""
    c = jnp.cumsum(p)
    return jnp.sum(c < u * c[-1]).astype(jnp.int32)


def backward_sample(key, trans, filtered, step_mask):
    r"""Draw z_{1:T} from p(z_{1:T} | y_{1:T}) given forward filter output.

    :math:`z_T \sim \hat\alpha_T`, :math:`z_t \mid z_{t+1} \propto \hat\alpha_t(z_t)\,\pi_{z_t z_{t+1}}`.
    Draws by inverse CDF from one uniform in (0, 1] per step (all drawn before the scan, which is several
    times faster than a categorical draw per step), so a zero-probability state is never picked.
    Unscored (padding) steps hold a valid state drawn from the last scored filter; callers mask them.
    """
    T = filtered.shape[0]
    u = 1.0 - jax.random.uniform(key, (T,), dtype=filtered.dtype)  # in (0, 1]
    next_mask = jnp.concatenate([step_mask[1:], jnp.array([False])])

    def step(z_next, inputs):
        u_t, alpha, m, m_next = inputs
        cond = jnp.where(m_next, alpha * trans[:, z_next], alpha)
        z = jnp.where(m, _inverse_cdf(cond, u_t), z_next)
        return z, z

    z_last = _inverse_cdf(jnp.maximum(filtered[-1], 0.0), u[-1])
    _, zs = lax.scan(step, z_last, (u, filtered, step_mask, next_mask), reverse=True)
    return zs.astype(jnp.int32)


def ffbs(key, init, trans, log_lik, step_mask):
    """Forward filter, backward sample. Returns (z (T,) int32, log_marginal)."""
    log_z, filtered = forward_filter(init, trans, log_lik, step_mask)
    return backward_sample(key, trans, filtered, step_mask), log_z


def path_log_joint(init, trans, log_lik, z, step_mask):
    r"""log p(y_{1:T}, z_{1:T}) of one path: :math:`\log p(z_0) + \sum_t \log\pi_{z_{t-1}z_t}
    + \sum_t \log p(y_t\mid z_t)` over scored steps. With :func:`forward_filter`'s marginal this gives the
    FFBS probability of the path, log p(z | y) = path_log_joint - log_marginal."""
    lp0 = jnp.log(init[z[0]])
    lt = jnp.log(trans[z[:-1], z[1:]])
    trans_mask = step_mask[1:]
    emit = jnp.take_along_axis(log_lik, z[:, None], axis=1)[:, 0]
    total = lp0 + jnp.sum(jnp.where(trans_mask, lt, 0.0)) + jnp.sum(jnp.where(step_mask, emit, 0.0))
    return total
