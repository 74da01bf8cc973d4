"""The successor arrays of a tabular MDP as sparse linear maps laid out for gathers (:func:`transitions`).

:mod:`npbrs.model.planning`'s solvers take the layout instead of the raw ``(next_state, prob)`` arrays: a backup
E[V(s') | s, a] is the forward map applied to V, the expected visits its transpose. Built once per MDP with
NumPy, outside jit; the layouts are pytrees, so they pass into jitted functions as arguments.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["SparseRows", "Transitions", "transitions"]


@dataclasses.dataclass(frozen=True)
class SparseRows:
    """A sparse linear map x (num_sources, K) -> y (num_targets, K) laid out for gathers:

        y[target[r]] += sum_j weight[r, j] x[source[r, j]]   for every row r.

    A target with more than W nonzero entries has several consecutive rows (rows are sorted by target, so
    no target's degree can blow the layout up); ``source = num_sources`` marks an empty slot. When every
    target has exactly one row (``direct``), row r is target r and no segment sum is needed.

    Attributes
    ----------
    source : int32 (R, W)
    weight : float (R, W)
    target : int32 (R,)
    num_targets : int (static)
    direct : bool (static)
    """

    source: jnp.ndarray
    weight: jnp.ndarray
    target: jnp.ndarray
    num_targets: int
    direct: bool


@dataclasses.dataclass(frozen=True)
class Transitions:
    """The successor arrays as two :class:`SparseRows` maps (built once by :func:`transitions`).

    Attributes
    ----------
    forward : SparseRows
        V (S, K) -> E[V(s') | s, a] as (S * A, K), row s * A + a; or, with ``forward_index``, as (U, K) for
        the U distinct successor distributions, row u the first pair that has it.
    backward : SparseRows
        The transpose: y (S * A, K) -> x(s') = sum_{s, a} P(s' | s, a) y(s, a), as (S, K).
    num_states, num_actions : int (static)
    forward_index : int32 (S * A,) or None
        Pair s * A + a -> its distribution's row of ``forward`` (None: one row per pair).
    """

    forward: SparseRows
    backward: SparseRows
    num_states: int
    num_actions: int
    forward_index: jnp.ndarray | None = None


jax.tree_util.register_dataclass(SparseRows, data_fields=["source", "weight", "target"],
                                 meta_fields=["num_targets", "direct"])
jax.tree_util.register_dataclass(Transitions, data_fields=["forward", "backward", "forward_index"],
                                 meta_fields=["num_states", "num_actions"])


def _sparse_rows(target, source, weight, num_targets, num_sources, width) -> SparseRows:
    """Lay out the nonzero entries (target, source, weight) of a sparse map as :class:`SparseRows`."""
    keep = weight != 0
    order = np.argsort(target[keep], kind="stable")
    target, source, weight = target[keep][order], source[keep][order], weight[keep][order]
    degree = np.bincount(target, minlength=num_targets)
    width = int(max(1, min(width, degree.max(initial=1))))
    rank = np.arange(target.size) - np.repeat(np.cumsum(degree) - degree, degree)
    rows_per_target = -(-degree // width)
    row = (np.cumsum(rows_per_target) - rows_per_target)[target] + rank // width
    slots_source = np.full((int(rows_per_target.sum()), width), num_sources, np.int32)
    slots_weight = np.zeros(slots_source.shape, weight.dtype)
    slots_source[row, rank % width] = source
    slots_weight[row, rank % width] = weight
    row_target = np.repeat(np.arange(num_targets, dtype=np.int32), rows_per_target)
    # device_put rather than jnp.asarray, which compiles a tiny program per shape
    return SparseRows(*jax.device_put((slots_source, slots_weight, row_target)), int(num_targets),
                      bool(np.all(rows_per_target == 1)))


def _apply(rows: SparseRows, x):
    """The sparse map applied to x (num_sources, K): (num_targets, K)."""
    padded = jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)])
    # Unrolled over the static row width so that XLA fuses each gather into the multiply-add instead of
    # materialising an (R, W, K) array (about 4x faster on CPU at S = 10^4, K = 20).
    y = sum(rows.weight[:, j, None] * padded[rows.source[:, j]] for j in range(rows.source.shape[1]))
    if rows.direct:
        return y
    return jax.ops.segment_sum(y, rows.target, rows.num_targets, indices_are_sorted=True)


def _distinct_pairs(next_state, prob):
    """(first, index): the first pair of every distinct successor distribution (the same successors with the
    same probabilities in the same branch order) and every pair's distribution, over the S * A pairs."""
    num_pairs = next_state.shape[0] * next_state.shape[1]
    live = prob.reshape(num_pairs, -1) != 0
    key = np.concatenate([np.where(live, next_state.reshape(num_pairs, -1), -1).astype(np.float64),
                          np.where(live, prob.reshape(num_pairs, -1), 0.0).astype(np.float64)], axis=1)
    _, first, index = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # rows in the order of their first pair
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[index.reshape(-1)].astype(np.int32)


def transitions(next_state, prob, width: int = 8, distinct: bool | None = None) -> Transitions:
    """Build the :class:`Transitions` layout of concrete successor arrays (NumPy, outside jit).

    Zero-probability branches are dropped, so padded successor arrays (a few likely successors, many
    unused branches, as in the factored domains) cost only their nonzero entries, and the transpose by
    gathers is about 6x faster on CPU than the scatter-add that ``jax.vjp`` of a gather would use.

    Pairs with the same successor distribution share one row of the forward map. In a factored domain
    (an agent position moved by the action, an exogenous chain the action does not touch,
    :mod:`npbrs.domains.factored`) the pairs (p, e, a) and (p2, e, a2) that move the agent to the same
    position have the same distribution, so the A actions' backups of a state share its exogenous
    expectations: the highway's 3,240 pairs have 1,080 distributions. Each distinct row computes exactly
    the sum its pairs computed before (the same entries in the same order), so values are bit-identical.

    Parameters
    ----------
    next_state : int (S, A, B)
    prob : float (S, A, B)
    width : int
        Slots per row (a pair or state with more entries gets several rows).
    distinct : bool, optional
        Share the rows of equal distributions (None, the default: when at most half the pairs' entries
        remain and the pairs have more than one successor, so that the extra gather pays).
    """
    next_state, prob = np.asarray(next_state), np.asarray(prob)
    num_states, num_actions, num_branches = next_state.shape
    num_pairs = num_states * num_actions
    pair = np.repeat(np.arange(num_pairs), num_branches)
    succ, weight = next_state.reshape(-1).astype(np.int64), prob.reshape(-1)
    backward = _sparse_rows(succ, pair, weight, num_states, num_pairs, width)
    if distinct is not False:
        first, index = _distinct_pairs(next_state, prob)
    if distinct is None:
        entries = (prob.reshape(num_pairs, -1) != 0).sum(1)
        distinct = bool(entries[first].sum() * 2 <= entries.sum() and entries.max(initial=0) > 1)
    if not distinct:
        forward = _sparse_rows(pair, succ, weight, num_pairs, num_states, width)
        return Transitions(forward, backward, num_states, num_actions)
    rows = np.repeat(np.arange(first.size), num_branches)
    forward = _sparse_rows(rows, next_state[first // num_actions, first % num_actions].reshape(-1).astype(np.int64),
                           prob[first // num_actions, first % num_actions].reshape(-1), first.size, num_states, width)
    return Transitions(forward, backward, num_states, num_actions, jax.device_put(index))
