r"""The fitted start of the reward emissions: windows fitted by MAP IRL, merged by held-out likelihood.

The reward emissions (irl, subgoal, single, rhirl) have no collapsed marginal likelihood, so the agglomerative
start of :mod:`npbrs.inference.init` is not open to them; this is its counterpart, built on the emission's
point fit (:meth:`~npbrs.model.emissions.base.Emission.fit`: the proposals' MAP fit from w = 0, or the most
probable goal) and on the action log-likelihood. It chooses where a chain begins and nothing else.

1. *Windows.* Every sequence is cut into windows of ``window`` steps (the first one ``window - phase[i]``
   steps, a short tail folded into its neighbour), M windows in all. The fits' cost grows with M, so the
   window is lengthened where the data would give more than ``max_windows`` - N of them
   (:func:`fitted_window`; N more are kept free for the phases of other chains' starts).
2. *Fits and held-out scores.* Every window is fitted three times, all M windows at once in one batched fit
   (the emission's modes axis, one jitted program: no Python loop over windows): on the first half of its
   steps, on the second half, and on all of them. Window b's score under window e is
   :math:`X_{be} = \sum_{t \in b} \log\pi_e(a_t \mid s_t)` with e's full fit for b != e, and for b = e the
   second half's log-likelihood under the first half's fit plus the first half's under the second half's.
   No fit is ever scored on a step it saw, so the scores are held-out likelihoods and comparable.
3. *Greedy merges.* A cluster c holds windows and is represented by one window's fit r(c); its score under
   fit r is R_c(r) = sum over its windows b of X_br, and n_c is its number of steps. Merging clusters c and e
   into one represented by the better of their fits changes the held-out log-likelihood by
   :math:`\Delta = \max\{R_c(r(e)) - R_c(r(c)),\; R_e(r(c)) - R_e(r(e))\}` (one of them scored under the other's
   fit instead of its own). The pair of largest :math:`\Delta + \lambda n` (n of the cluster that moves) is
   merged while that is >= 0, and past that while more than ``max_fraction`` of the K slots would be in use
   (so births keep free slots). The tolerance :math:`\lambda` (:data:`TOLERANCE`) is the BP-HMM's own price
   of an extra skill per step: the sticky transition prior's stay probability (gamma + kappa) / (k gamma +
   kappa) falls by the factor (2 gamma + kappa) / (gamma + kappa) when a sequence's skills go from one to
   two, log(27 / 26) = 0.038 nats per step at the sampler's starting gamma = 1, kappa = 25. So a skill is
   kept apart only when its own fit predicts its held-out steps by more than the prior charges for it;
   without the tolerance, fits of a few dozen steps that are not quite the same keep one skill in many
   pieces (a 6 x 6 gridworld of 3 skills ended in 8 to 10 clusters, the highway's 3 skills in 50).

The clusters become the modes of the windows' steps (z); :func:`npbrs.inference.init.fitted_segmentation`
adds the features F, and the sampler's initial update of theta starts at the clusters' fits
(:meth:`npbrs.inference.sampler.BPHMMSampler.init`). The window fits run in one jitted program of
``slots`` modes (the windows rounded up to a multiple of 16, or given, so that the starts of several chains
share it), shared by the runs of a process (:mod:`npbrs.inference.programs`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.errors import ConfigError
from npbrs.inference import programs
from npbrs.model.emissions.base import Emission

__all__ = ["DEFAULT_WINDOW", "MAX_WINDOWS", "TOLERANCE", "fitted_labels", "fitted_window", "window_labels",
           "window_slots"]

#: the window length of the agglomerative and fitted starts (steps)
DEFAULT_WINDOW = 10
#: the modes of the windows' fit program at most: the windows, and one per sequence for other phases
MAX_WINDOWS = 128
#: the held-out log-likelihood per step a merge may cost (module docstring, step 3): log((2 gamma + kappa) /
#: (gamma + kappa)) at the sampler's starting gamma = 1, kappa = 25
TOLERANCE = math.log((2 * 1.0 + 25.0) / (1.0 + 25.0))


def window_labels(mask: np.ndarray, window: int, phase=None) -> tuple[np.ndarray, int]:
    """(labels (N, T), M): every scored step's window (-1 elsewhere), windows of ``window`` steps numbered in
    order; sequence i's first window is ``window - phase[i]`` steps long (default: ``window``), and a tail
    shorter than ``window // 2`` is folded into the window before it."""
    N, T = mask.shape
    labels = -np.ones((N, T), np.int64)
    w = 0
    for i in range(N):
        n = int(mask[i].sum())
        first = window - int(phase[i]) if phase is not None else window
        starts = [0] + list(range(first, n, window)) if n > 0 else []
        if len(starts) > 1 and n - starts[-1] < window // 2:  # fold a short tail into its neighbour
            starts.pop()
        for a, b in zip(starts, starts[1:] + [n]):
            labels[i, a:b] = w
            w += 1
    return labels, w


def fitted_window(mask: np.ndarray, window: int, max_windows: int = MAX_WINDOWS) -> int:
    """The window length of the fitted start: ``window``, lengthened until its windows and one more per
    sequence (for other phases) are at most ``max_windows``."""
    mask = np.asarray(mask)
    steps, N = int(mask.sum()), mask.shape[0]
    window = max(int(window), math.ceil(steps / max(max_windows - N, 1)))
    while window_labels(mask, window)[1] + N > max_windows and window < max(steps, 1):
        window += 1
    return window


def window_slots(mask: np.ndarray, window: int) -> int:
    """The modes of the windows' fit program for windows of at least ``window`` steps in any phase: their
    number and one more per sequence, rounded up to a multiple of 16."""
    mask = np.asarray(mask)
    return _bucket(window_labels(mask, window)[1] + mask.shape[0])


def _held_out_scores(emission: Emission, data, window, first, slots: int):
    """X (slots, slots): the held-out log-likelihood of every window's steps (rows) under every window's fits
    (columns), module docstring step 2; ``window`` (N, T) the steps' windows (-1 unscored), ``first`` (N, T)
    the first halves of the windows."""
    N, T = data.mask.shape
    z = jnp.where(window >= 0, window, 0)
    fit_first = emission.fit(data._replace(mask=data.mask & first), z, slots)
    fit_second = emission.fit(data._replace(mask=data.mask & ~first), z, slots)
    held_out = jnp.where(first[..., None], emission.log_likelihood(fit_second, data),
                         emission.log_likelihood(fit_first, data))
    ll = jnp.where(jax.nn.one_hot(z, slots, dtype=bool), held_out,
                   emission.log_likelihood(emission.fit(data, z, slots), data))
    segment = jnp.where(window >= 0, window, slots).reshape(-1)
    return jax.ops.segment_sum(ll.reshape(N * T, slots), segment, slots + 1)[:slots]


def _first_halves(labels: np.ndarray) -> np.ndarray:
    """(N, T) bool: the steps in the first half of their window (of ``labels``, :func:`window_labels`)."""
    N, T = labels.shape
    flat = labels.reshape(-1)
    valid = flat >= 0
    size = np.bincount(flat[valid])
    start = np.full(size.size, flat.size)
    np.minimum.at(start, flat[valid], np.flatnonzero(valid))
    out = np.zeros(flat.size, bool)
    pos = np.flatnonzero(valid)
    out[pos] = pos - start[flat[pos]] < size[flat[pos]] // 2
    return out.reshape(N, T)


def _scorer(emission: Emission):
    """The jitted :func:`_held_out_scores` of ``emission`` (shared by the runs of a process)."""
    return programs.shared("fitted-start", (emission,), lambda: jax.jit(
        lambda data, window, first, slots: _held_out_scores(emission, data, window, first, slots),
        static_argnums=(3,)))


def _bucket(m: int) -> int:
    return 16 * max(1, -(-int(m) // 16))


def _greedy(X: np.ndarray, steps: np.ndarray, limit: int, tolerance: float) -> np.ndarray:
    """The cluster of every window (M,) from greedy merges (module docstring, step 3) of the windows' held-out
    scores X (M, M) and their steps (M,)."""
    R, steps = X.astype(np.float64).copy(), steps.astype(np.float64).copy()
    reps = np.arange(R.shape[0])
    group = np.arange(R.shape[0])
    alive = np.ones(R.shape[0], bool)
    while alive.sum() > 1:
        idx = np.flatnonzero(alive)
        Y = R[np.ix_(idx, reps[idx])]  # Y[c, e]: cluster c under e's fit
        # D[c, e]: cluster c under e's fit less under its own, with the tolerance of its steps
        D = Y - np.diag(Y)[:, None] + tolerance * steps[idx][:, None]
        G = np.maximum(D, D.T)
        np.fill_diagonal(G, -np.inf)
        a, b = np.unravel_index(np.argmax(G), G.shape)
        if G[a, b] < 0 and idx.size <= limit:
            break
        ca, cb = idx[a], idx[b]
        reps[ca] = reps[cb] if D[a, b] >= D[b, a] else reps[ca]  # the fit that lost less
        R[ca] += R[cb]
        steps[ca] += steps[cb]
        alive[cb] = False
        group[group == cb] = ca
    return np.searchsorted(np.flatnonzero(alive), group)


def fitted_labels(emission: Emission, data, num_modes: int, window: int = DEFAULT_WINDOW,
                  max_fraction: float = 0.6, phase=None, slots: int | None = None,
                  tolerance: float = TOLERANCE) -> np.ndarray:
    """z (N, T): the fitted start's modes of every step (module docstring), clusters numbered 0, 1, ....

    ``window`` is used as given (:func:`fitted_window` lengthens it for long data); ``phase`` (N,) ints in
    [0, window), optional, is where every sequence's first window ends (:func:`window_labels`); ``slots`` the
    modes of the windows' fit program (default: :func:`window_slots` of ``window``), so that the starts of
    other chains, with longer windows or other phases, can share it; ``tolerance`` the nats per step a merge
    may cost."""
    if not getattr(emission, "fits", False):
        raise ConfigError(f"init 'fitted' needs an emission with a point fit (irl, subgoal, single, rhirl); the "
                          f"{emission.name} emission has none (use agglomerative or unique)")
    mask = np.asarray(data.mask)
    labels, M = window_labels(mask, window, phase)
    if M == 0:
        return np.zeros(mask.shape, np.int32)
    slots = window_slots(mask, window) if slots is None else int(slots)
    if slots < M:
        raise ValueError(f"{M} windows do not fit a program of {slots} modes")
    X = np.asarray(_scorer(emission)(data, np.asarray(labels, np.int32), np.asarray(_first_halves(labels)),
                                     slots))[:M, :M]
    size = np.bincount(labels[labels >= 0], minlength=M)
    cluster = _greedy(X, size, max(1, int(max_fraction * num_modes)), tolerance)
    return np.where(labels >= 0, cluster[np.maximum(labels, 0)], 0).astype(np.int32)
