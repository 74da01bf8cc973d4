"""Segmentation metrics on sampler results (numpy, not jitted).

Every function takes labels ``z`` as an (N, T) integer array (sequence i, time t) with a boolean mask
(N, T) saying which steps count (within each sequence's length, and for AR models after the first frame).
Labels are arbitrary integers; only masked steps are read. Where steps are pooled, they are taken in
row-major order (sequence by sequence, time within sequence), M = mask.sum() of them.

- :func:`hamming_distance` / :func:`align_labels`: the normalised Hamming distance after a one-to-one
  (Hungarian) alignment of estimated to true labels, pooled over sequences (Fox et al. 2014).
- :func:`hamming_many_to_one`: the error when every estimated label is read as the true label holding most of
  its steps (several estimated labels may map to one true label, so splitting a true behaviour costs nothing).
- :func:`majority_labels`: the thesis's labelling of an inferred skill by the true skill holding more
  than half of its steps.
- :func:`count_switches`, :func:`count_skills`: the thesis's table columns.
- :func:`change_points`, :func:`change_point_scores`: where labels change, and the precision, recall and F1
  of estimated change points against true ones within a tolerance (one-to-one matching).
- :func:`co_assignment`, :func:`least_squares_segmentation`: the posterior similarity matrix of many
  draws and Dahl's (2006) least-squares choice of one segmentation to report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "hamming_distance",
    "align_labels",
    "hamming_many_to_one",
    "majority_labels",
    "count_switches",
    "count_skills",
    "change_points",
    "change_point_scores",
    "co_assignment",
    "least_squares_segmentation",
    "co_assignment_distance",
    "z_convergence",
]


def hamming_distance(z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray) -> float:
    r"""Normalised Hamming distance after the best one-to-one alignment of estimated to true labels.

    With co-occurrence counts :math:`C_{et} = \#\{(i, t'): \text{mask}, \hat z = e, z = t\}` over the
    M pooled masked steps, and :math:`\sigma` a one-to-one map of estimated labels to true labels
    maximising :math:`\sum_e C_{e\sigma(e)}` (Hungarian algorithm; rectangular, so when there are more
    estimated than true labels the extra ones stay unmatched and all their steps count as errors),

    .. math:: h = 1 - \frac{1}{M} \sum_{e} C_{e \sigma(e)}.

    Parameters
    ----------
    z_est, z_true : int arrays (N, T)
    mask : bool array (N, T), at least one True

    Returns
    -------
    float
        h in [0, 1]; 0 when the labels agree up to a renaming.
    """
    est, true = _masked_pair(z_est, z_true, mask)
    _, _, counts = _contingency(est, true)
    rows, cols = linear_sum_assignment(counts, maximize=True)
    return float(1.0 - counts[rows, cols].sum() / est.size)


def align_labels(z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray) -> dict[int, int]:
    """The one-to-one map of estimated to true labels that :func:`hamming_distance` uses.

    Parameters
    ----------
    z_est, z_true : int arrays (N, T)
    mask : bool array (N, T), at least one True

    Returns
    -------
    dict int -> int
        ``{estimated label: true label}`` for every matched estimated label: as many entries as the
        smaller of the numbers of distinct estimated and true labels. Estimated labels left out are
        unmatched; a pair may have zero co-occurrence when the assignment has nothing better to give it.
    """
    est, true = _masked_pair(z_est, z_true, mask)
    est_labels, true_labels, counts = _contingency(est, true)
    rows, cols = linear_sum_assignment(counts, maximize=True)
    return {int(est_labels[r]): int(true_labels[c]) for r, c in zip(rows, cols)}


def hamming_many_to_one(z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray,
                        threshold: float | None = None) -> float:
    r"""Normalised Hamming distance after a many-to-one map of estimated to true labels.

    With co-occurrence counts :math:`C_{et}` over the M pooled masked steps, every estimated label e is read
    as the true label :math:`\arg\max_t C_{et}` holding most of its steps (ties: the smallest true label),
    so several estimated labels may map to one true label and a true behaviour split into several estimated
    ones costs nothing:

    .. math:: h_{m:1} = 1 - \frac{1}{M} \sum_e \max_t C_{et}.

    It is a lower bound of :func:`hamming_distance` (the one-to-one map is one of the many-to-one maps), and
    0 for any refinement of the truth (one estimated label per step would score 0): read it beside the
    one-to-one figure and the number of estimated labels. With ``threshold`` (e.g. 0.5, the thesis's
    "more than half", as :func:`majority_labels`), an estimated label whose largest share of its steps is
    not above the threshold maps to nothing and all its steps count as errors. z_est, z_true: int arrays
    (N, T); mask: bool (N, T), at least one True; threshold in [0, 1) or None. Returns a float in [0, 1].
    """
    if threshold is not None and not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    est, true = _masked_pair(z_est, z_true, mask)
    _, _, counts = _contingency(est, true)
    best = counts.max(axis=1)
    if threshold is not None:
        best = np.where(best / counts.sum(axis=1) > threshold, best, 0)
    return float(1.0 - best.sum() / est.size)


def majority_labels(
    z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray, threshold: float = 0.5
) -> dict[int, int | None]:
    r"""Label each inferred skill with the true skill holding more than ``threshold`` of its steps.

    For estimated label e with co-occurrence counts :math:`C_{et}` over the pooled masked steps, the
    label is :math:`\arg\max_t C_{et}` when :math:`\max_t C_{et} / \sum_t C_{et} > \text{threshold}`,
    else None (unlabelled). Unlike :func:`align_labels`, several inferred skills may get the same true
    label (the thesis's "A", "A'", ...).

    Parameters
    ----------
    z_est, z_true : int arrays (N, T)
    mask : bool array (N, T), at least one True
    threshold : float in [0, 1)
        0.5 is the thesis's "more than 50%".

    Returns
    -------
    dict int -> int or None
        For every estimated label used in the masked steps.
    """
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    est, true = _masked_pair(z_est, z_true, mask)
    est_labels, true_labels, counts = _contingency(est, true)
    best = counts.argmax(axis=1)
    share = counts[np.arange(len(est_labels)), best] / counts.sum(axis=1)
    return {
        int(e): (int(true_labels[b]) if s > threshold else None) for e, b, s in zip(est_labels, best, share)
    }


def count_switches(z: np.ndarray, mask: np.ndarray) -> np.ndarray:
    r"""Number of label changes in each sequence.

    :math:`s_i = \#\{t \ge 1: \text{mask}_{i,t-1}, \text{mask}_{i,t}, z_{i,t} \ne z_{i,t-1}\}`: a change
    counts when both adjacent steps are masked in (with the usual prefix mask t < T_i, every change
    within the sequence).

    Parameters
    ----------
    z : int array (N, T)
    mask : bool array (N, T)

    Returns
    -------
    int array (N,)
    """
    return _changed_steps(z, mask).sum(axis=1).astype(np.int64)


def count_skills(z: np.ndarray, mask: np.ndarray) -> int:
    """Number of distinct labels used in the masked steps, over all sequences.

    Parameters
    ----------
    z : int array (N, T)
    mask : bool array (N, T)

    Returns
    -------
    int
    """
    z, mask = _labels_and_mask(z, mask, "z")
    return int(np.unique(z[mask]).size)


def change_points(z: np.ndarray, mask: np.ndarray) -> list[np.ndarray]:
    r"""The steps at which each sequence's label changes.

    :math:`c_i = \{t \ge 1: \text{mask}_{i,t-1}, \text{mask}_{i,t}, z_{i,t} \ne z_{i,t-1}\}` (the steps
    :func:`count_switches` counts): a change point is the first step of a new segment.

    Parameters
    ----------
    z : int array (N, T)
    mask : bool array (N, T)

    Returns
    -------
    list of N sorted int arrays
    """
    return [np.flatnonzero(row) + 1 for row in _changed_steps(z, mask)]


def _changed_steps(z, mask) -> np.ndarray:
    """(N, T - 1) bool: step t + 1 changes the label and both steps are masked in."""
    z, mask = _labels_and_mask(z, mask, "z")
    return (z[:, 1:] != z[:, :-1]) & mask[:, 1:] & mask[:, :-1]


def change_point_scores(z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray, tolerance: int = 5) -> dict:
    r"""Precision, recall and F1 of estimated change points against the true ones, within ``tolerance`` steps.

    Per sequence, estimated change points (:func:`change_points` of ``z_est``) are matched one-to-one to true
    ones at most ``tolerance`` steps away, as many pairs as possible (a maximum bipartite matching, so two
    estimated changes near one true change count once); with TP matched pairs pooled over sequences, P
    estimated and R true change points,

    .. math:: \text{precision} = TP / P,\quad \text{recall} = TP / R,\quad
              F_1 = 2\,\text{precision}\,\text{recall} / (\text{precision} + \text{recall}),

    with 0/0 = 1 (no change estimated where there is none is perfect) and F1 = 0 when both are 0. The scores
    depend on where labels change, not on the labels, so they need no alignment.

    Parameters
    ----------
    z_est, z_true : int arrays (N, T)
    mask : bool array (N, T)
    tolerance : int >= 0

    Returns
    -------
    dict
        ``precision``, ``recall``, ``f1`` (floats), ``matched``, ``estimated``, ``true`` (counts) and
        ``tolerance``.
    """
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, np.integer)) or tolerance < 0:
        raise ValueError(f"tolerance must be a non-negative integer number of steps, got {tolerance!r}")
    est = change_points(z_est, mask)
    true = change_points(z_true, mask)
    matched = 0
    for e, t in zip(est, true):
        if e.size and t.size:
            close = (np.abs(e[:, None] - t[None, :]) <= tolerance).astype(np.int64)
            rows, cols = linear_sum_assignment(close, maximize=True)
            matched += int(close[rows, cols].sum())
    n_est, n_true = sum(e.size for e in est), sum(t.size for t in true)
    precision = matched / n_est if n_est else 1.0
    recall = matched / n_true if n_true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"precision": float(precision), "recall": float(recall), "f1": float(f1), "matched": int(matched),
            "estimated": int(n_est), "true": int(n_true), "tolerance": int(tolerance)}


def co_assignment(
    z_draws: Sequence[np.ndarray] | np.ndarray,
    mask: np.ndarray,
    max_steps: int | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    r"""Posterior co-assignment (similarity) matrix of the pooled masked steps.

    For S draws :math:`z^{(s)}` and pooled steps u, v,
    :math:`P_{uv} = \frac{1}{S} \sum_s [z^{(s)}_u = z^{(s)}_v]`.

    Parameters
    ----------
    z_draws : sequence of S int arrays (N, T), or an int array (S, N, T)
    mask : bool array (N, T), at least one True
    max_steps : int, optional
        If given and M > max_steps, P is computed on max_steps pooled steps drawn uniformly without
        replacement with ``rng`` (kept in pooled order), so that the (M, M) matrix stays small.
    rng : numpy.random.Generator, optional
        Required when subsampling happens.

    Returns
    -------
    float array (M', M')
        M' = min(M, max_steps); symmetric, ones on the diagonal.
    """
    pooled = _pooled_draws(z_draws, mask)
    pooled = pooled[:, _subsample(pooled.shape[1], max_steps, rng)]
    return _mean_co_assignment(pooled)


def least_squares_segmentation(
    z_draws: Sequence[np.ndarray] | np.ndarray,
    mask: np.ndarray,
    max_steps: int | None = None,
    rng: np.random.Generator | None = None,
) -> int:
    r"""Index of the draw closest to the posterior co-assignment matrix (Dahl's least-squares clustering).

    With :math:`A^{(s)}_{uv} = [z^{(s)}_u = z^{(s)}_v]` and :math:`P = \frac{1}{S}\sum_s A^{(s)}`
    (:func:`co_assignment`), returns :math:`\arg\min_s \lVert A^{(s)} - P \rVert_F^2` (the first such s on
    ties). The choice is invariant to relabelling within each draw, so it needs no label alignment.

    Parameters
    ----------
    z_draws : sequence of S int arrays (N, T), or an int array (S, N, T)
    mask : bool array (N, T), at least one True
    max_steps : int, optional
        If given and M > max_steps, the matrices are computed on max_steps pooled steps drawn uniformly
        without replacement with ``rng`` (the same steps for every draw).
    rng : numpy.random.Generator, optional
        Required when subsampling happens.

    Returns
    -------
    int
        s in [0, S).
    """
    pooled = _pooled_draws(z_draws, mask)
    pooled = pooled[:, _subsample(pooled.shape[1], max_steps, rng)]
    mean = _mean_co_assignment(pooled)
    distances = [np.square((labels[:, None] == labels[None, :]) - mean).sum() for labels in pooled]
    return int(np.argmin(distances))


def co_assignment_distance(P: np.ndarray, Q: np.ndarray) -> float:
    r"""Mean absolute difference of two (M, M) co-assignment matrices over the pairs of distinct steps,
    :math:`\frac{1}{M(M-1)} \sum_{u \neq v} |P_{uv} - Q_{uv}|`, in [0, 1]: 0 when they agree on every pair;
    for two single segmentations it is one minus their Rand index."""
    M = P.shape[0]
    if M < 2:
        return 0.0
    return float(np.abs(P - Q).sum() / (M * (M - 1)))  # the diagonal is 1 in both


def z_convergence(z_draws: np.ndarray, mask: np.ndarray, consensus: np.ndarray, max_steps: int | None = 1000,
                  max_draws: int = 200, rng: np.random.Generator | None = None) -> dict:
    r"""Label-invariant convergence figures of the segmentation z across chains.

    For the kept draws of every chain c, its co-assignment matrix
    :math:`P^{(c)}_{uv} = \frac{1}{S} \sum_s [z^{(c,s)}_u = z^{(c,s)}_v]` (:func:`co_assignment`), and

    - ``distance`` (C, C): :func:`co_assignment_distance` between the chains' matrices (0 when two chains
      put the same pairs of steps together equally often);
    - ``within`` (C,): the same distance between the first and the second half of each chain's draws (the
      Monte Carlo noise of one chain's matrix, for scale; nan with fewer than 2 draws);
    - ``hamming`` (C, S): the Hamming distance (:func:`hamming_distance`, Hungarian alignment) of every draw
      to ``consensus`` (the run's chosen segmentation, Dahl's least-squares draw);
    - ``n_skills`` (C, S): skills used by every draw (:func:`count_skills`).

    Parameters
    ----------
    z_draws : int array (C, S, N, T), S >= 1 kept draws per chain
    mask : bool array (N, T)
    consensus : int array (N, T)
    max_steps : int, optional
        The matrices are computed on at most this many pooled steps (drawn with ``rng``, the same for every
        chain; default 1000).
    max_draws : int
        At most this many draws per chain, evenly spaced, enter the figures.
    rng : numpy.random.Generator, optional
        Required when the steps are subsampled (default: a generator seeded 0).

    Returns
    -------
    dict with ``distance``, ``within``, ``hamming``, ``n_skills`` and ``draws`` (the draws used per chain)
    """
    z_draws = np.asarray(z_draws)
    C, S = z_draws.shape[:2]
    if S > max_draws:
        z_draws = z_draws[:, np.unique(np.linspace(0, S - 1, max_draws).round().astype(int))]
        S = z_draws.shape[1]
    pooled = _pooled_draws(z_draws.reshape((C * S,) + z_draws.shape[2:]), mask)
    steps = _subsample(pooled.shape[1], max_steps, np.random.default_rng(0) if rng is None else rng)
    pooled = pooled[:, steps].reshape(C, S, -1)
    K = int(pooled.max()) + 1

    def matrix(labels):  # (S', M) -> (M, M), through one-hot products
        Y = np.zeros((labels.shape[1], labels.shape[0] * K), np.float32)
        Y[np.arange(labels.shape[1])[:, None], np.arange(labels.shape[0])[None, :] * K + labels.T] = 1.0
        return (Y @ Y.T) / labels.shape[0]

    P = [matrix(pooled[c]) for c in range(C)]
    distance = np.zeros((C, C))
    for a in range(C):
        for b in range(a + 1, C):
            distance[a, b] = distance[b, a] = co_assignment_distance(P[a], P[b])
    within = np.array([co_assignment_distance(matrix(pooled[c, : S // 2]), matrix(pooled[c, S // 2 :]))
                       if S >= 2 else np.nan for c in range(C)])
    hamming = np.array([[hamming_distance(z_draws[c, s], consensus, mask) for s in range(S)] for c in range(C)])
    n_skills = np.array([[count_skills(z_draws[c, s], mask) for s in range(S)] for c in range(C)])
    return dict(distance=distance, within=within, hamming=hamming, n_skills=n_skills, draws=int(S))


def _labels_and_mask(z: np.ndarray, mask: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Check an (N, T) integer label array against an (N, T) boolean mask."""
    z = np.asarray(z)
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.dtype != np.bool_:
        raise ValueError(f"mask must be a 2-d bool array (N, T), got shape {mask.shape} dtype {mask.dtype}")
    if z.shape != mask.shape:
        raise ValueError(f"{name} has shape {z.shape}, but mask has shape {mask.shape}")
    if not np.issubdtype(z.dtype, np.integer):
        raise ValueError(f"{name} must hold integer labels, got dtype {z.dtype}")
    return z, mask


def _masked_pair(z_est: np.ndarray, z_true: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pooled masked steps (M,) of two label arrays; M must be positive."""
    z_est, mask = _labels_and_mask(z_est, mask, "z_est")
    z_true, _ = _labels_and_mask(z_true, mask, "z_true")
    if not mask.any():
        raise ValueError("mask selects no steps")
    return z_est[mask], z_true[mask]


def _contingency(est: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct estimated labels (E,), distinct true labels (K,) and co-occurrence counts (E, K)."""
    est_labels, est_codes = np.unique(est, return_inverse=True)
    true_labels, true_codes = np.unique(true, return_inverse=True)
    counts = np.zeros((est_labels.size, true_labels.size), dtype=np.int64)
    np.add.at(counts, (est_codes, true_codes), 1)
    return est_labels, true_labels, counts


def _pooled_draws(z_draws: Sequence[np.ndarray] | np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Stack S draws of (N, T) labels into their pooled masked steps (S, M); S and M must be positive."""
    if len(z_draws) == 0:
        raise ValueError("z_draws is empty")
    pooled = []
    for s, z in enumerate(z_draws):
        z, checked_mask = _labels_and_mask(z, mask, f"z_draws[{s}]")
        pooled.append(z[checked_mask])
    if pooled[0].size == 0:
        raise ValueError("mask selects no steps")
    return np.stack(pooled)


def _subsample(num_steps: int, max_steps: int | None, rng: np.random.Generator | None) -> np.ndarray:
    """Sorted indices of at most max_steps of num_steps steps, drawn without replacement by rng."""
    if max_steps is None or num_steps <= max_steps:
        return np.arange(num_steps)
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    if rng is None:
        raise ValueError(f"{num_steps} steps exceed max_steps={max_steps}: pass rng (a numpy Generator) to subsample")
    return np.sort(rng.choice(num_steps, size=max_steps, replace=False))


def _mean_co_assignment(pooled: np.ndarray) -> np.ndarray:
    """P[u, v] = mean over draws s of [pooled[s, u] == pooled[s, v]], pooled (S, M) -> P (M, M)."""
    total = np.zeros((pooled.shape[1], pooled.shape[1]))
    for labels in pooled:
        total += labels[:, None] == labels[None, :]
    return total / pooled.shape[0]
