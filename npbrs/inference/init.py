"""Data-driven starting points for chains.

``unique``: sequence i owns one feature (slot i mod K) and every step is in it. Mixing from there relies on
births, splits and merges alone, which is slow on real data (a chain on mocap6 from this start stayed near
Hamming 0.41 for 2,400 sweeps while a chain started at the truth stayed near 0.08 at a similar log joint).

``agglomerative`` (conjugate emissions): cut every sequence into windows of ``window`` steps, then merge
windows greedily, always the pair whose union has the largest collapsed marginal-likelihood gain
log m(X_a + X_b) - log m(X_a) - log m(X_b), until no merge gains or at most ``max_fraction`` of the K slots
remain in use. The clusters become the features (F) and the modes (z). The chain then corrects the start;
it only decides where the sampler begins, never what it targets.

``fitted`` (emissions with a point fit: irl, subgoal, single, rhirl; :mod:`npbrs.inference.init_fitted`): the
same windows (10 steps by default, longer for long data), each fitted by the emission's MAP fit (all windows in
one batched fit), then merged greedily by held-out action log-likelihood (a window scored under another's fit,
against its own two-fold cross-validated score) while a merge costs at most the sticky transition prior's price
of an extra skill, 0.038 nats per step. Under this start the sampler's first update of theta begins at the
clusters' fits.

``auto`` (the default) is ``agglomerative`` for conjugate emissions (ar), ``fitted`` for irl, subgoal and rhirl,
and ``unique`` for single, whose likelihood does not depend on z (every mode has the same reward after an update).
The value ``agglomerative`` keeps the meaning it had before the fitted start (``unique`` for the non-conjugate
emissions), so a run written then, whose configuration says ``agglomerative`` (or nothing), resumes from its own
start.

Chains of one run start apart (:func:`chain_segmentations`, ``init_spread = "overdispersed"``, the default) or
all from the same segmentation (``"same"``, the behaviour before per-chain starts; then only theta and eta
differ). Chain 0 always starts from the configured segmentation above, exactly as before, so a one-chain run is
unchanged by the option. Chain c >= 1 starts from its own segmentation, drawn with numpy's generator seeded by
(seed, c):

1. its base: for the agglomerative start, the agglomeration rerun with a window of round(window * 2^u) steps,
   u ~ U(-1, 1), a random phase (every sequence's first window is 1..window steps long) and a limit of
   max_fraction ~ U(0.3, 0.8) of the K slots (so the base differs in its cuts and in its number of skills);
   for the fitted start the same with u ~ U(0, 1) (windows up to twice as long, never shorter, so that every
   chain's windows fit chain 0's compiled fit); for the unique start, the unique segmentation;
2. random merges: the base's B skills are mapped onto m ~ U{ceil(B/2), ..., B} groups at random (every group
   keeps at least one skill);
3. random splits: every group, with probability 1/2 and while fewer than K - 1 slots are in use, is split: each
   of its runs (maximal stretches of one sequence in it) of two or more steps is cut at a uniform point and
   its later piece moves to a new skill.

So the starts differ in which steps share a skill and in how many skills there are, across the range a chain
could plausibly be in, and R-hat across chains of the label-invariant quantities (and the distances between
the chains' segmentations, :mod:`npbrs.analysis.diagnostics`) can see chains that stay where they began.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from npbrs.inference import programs
from npbrs.inference.init_fitted import DEFAULT_WINDOW, fitted_labels, fitted_window, window_labels, window_slots
from npbrs.model.emissions.base import Emission

__all__ = ["FITTED_BY_DEFAULT", "INITS", "SPREADS", "agglomerative_segmentation", "chain_segmentations",
           "features_of", "fitted_segmentation", "lengthen_segments", "perturb_segmentation", "start_of",
           "unique_segmentation"]

#: the values of ``init_spread``: every chain from its own start, or all from one
SPREADS = ("overdispersed", "same")
#: the values of ``init`` (module docstring)
INITS = ("auto", "agglomerative", "fitted", "unique")
#: the emissions whose ``auto`` start is the fitted one
FITTED_BY_DEFAULT = ("irl", "subgoal", "rhirl")


def unique_segmentation(mask: np.ndarray, num_modes: int):
    """F (N, K) and z (N, T): sequence i in slot i mod K throughout."""
    N, T = mask.shape
    slot = np.arange(N) % num_modes
    F = np.zeros((N, num_modes), bool)
    F[np.arange(N), slot] = True
    return F, np.broadcast_to(slot[:, None], (N, T)).astype(np.int32).copy()


def _gains_to(emission, st, a):
    """Gain of merging window/cluster a with every other one: (M,)."""
    lm = emission.log_marginal(st)
    pair = jax.tree.map(lambda x: x + x[a], st)
    return emission.log_marginal(pair) - lm - lm[a]


def agglomerative_segmentation(emission: Emission, data, num_modes: int, window: int = DEFAULT_WINDOW,
                               max_fraction: float = 0.6, phase=None, slots: int | None = None):
    """F (N, K) and z (N, T) from greedy Bayesian agglomeration of windows (see the module docstring).

    ``phase`` (N,) ints in [0, window), optional: sequence i's first window is ``window - phase[i]`` steps
    long (default 0: windows start at step 0). ``slots``: the windows' statistics and merge gains are computed
    in programs of this many windows (at least their number; default :func:`window_slots` of ``window``), so
    that starts with other windows share them; the unused slots never merge."""
    mask = np.asarray(data.mask)
    N, T = mask.shape
    labels, M = window_labels(mask, window, phase)
    slots = window_slots(mask, window) if slots is None else int(slots)
    if slots < M:
        raise ValueError(f"{M} windows do not fit programs of {slots} windows")
    onehot = np.zeros((N, T, slots))
    valid = labels >= 0
    onehot[valid, labels[valid]] = 1.0
    # both programs shared by the process's starts of an equal emission (a program per call compiled again)
    suff_stats = programs.shared("window-stats", (emission,), lambda: jax.jit(emission.suff_stats))
    stats = jax.tree.map(np.asarray, suff_stats(data, onehot))
    gains = programs.shared("merge-gains", (emission,), lambda: jax.jit(functools.partial(_gains_to, emission)))
    gains_to = lambda st, a: gains(st, int(a))  # a Python int: an np.int64 would compile another program

    G = np.full((slots, slots), -np.inf)
    G[:M, :M] = np.stack([np.asarray(gains_to(stats, a))[:M] for a in range(M)])
    G[np.arange(M), np.arange(M)] = -np.inf
    alive = np.arange(slots) < M
    cluster = np.arange(slots)
    limit = max(1, int(max_fraction * num_modes))
    while alive.sum() > 1:
        a, b = np.unravel_index(np.argmax(G), G.shape)
        if G[a, b] < 0 and alive.sum() <= limit:
            break
        stats = jax.tree.map(lambda x: _merge_rows(x, a, b), stats)
        alive[b] = False
        cluster[cluster == b] = a
        G[b, :] = G[:, b] = -np.inf
        row = np.where(alive, np.asarray(gains_to(stats, a)), -np.inf)
        row[a] = -np.inf
        G[a, :] = G[:, a] = row
    slot_of = {c: k for k, c in enumerate(np.flatnonzero(alive))}
    z = np.zeros((N, T), np.int32)
    z[valid] = [slot_of[cluster[l]] for l in labels[valid]]
    return features_of(z, mask, num_modes), z


def fitted_segmentation(emission: Emission, data, num_modes: int, window: int = DEFAULT_WINDOW,
                        max_fraction: float = 0.6, phase=None, slots: int | None = None):
    """F (N, K) and z (N, T) of the fitted start with windows of ``window`` steps
    (:func:`npbrs.inference.init_fitted.fitted_labels`, whose arguments these are)."""
    z = fitted_labels(emission, data, num_modes, window, max_fraction, phase, slots)
    return features_of(z, np.asarray(data.mask), num_modes), z


def _merge_rows(x, a, b):
    x = x.copy()
    x[a] = x[a] + x[b]
    x[b] = 0
    return x


def features_of(z: np.ndarray, mask: np.ndarray, num_modes: int) -> np.ndarray:
    """F (N, K): sequence i owns the modes its scored steps use."""
    F = np.zeros((z.shape[0], num_modes), bool)
    for i in range(z.shape[0]):
        F[i, np.unique(z[i][mask[i]])] = True
    return F


def perturb_segmentation(z: np.ndarray, mask: np.ndarray, num_modes: int, rng: np.random.Generator):
    """(F, z) from ``z`` (N, T) by random merges, then random splits (steps 2 and 3 of the module docstring)."""
    z = np.asarray(z).astype(np.int32).copy()
    used = np.unique(z[mask])
    B = used.size
    m = int(rng.integers(-(-B // 2), B + 1))
    groups = np.concatenate([np.arange(m), rng.integers(0, m, B - m)])  # every group keeps a skill
    rng.shuffle(groups)
    relabel = np.arange(max(num_modes, int(z.max()) + 1), dtype=np.int32)
    relabel[used] = groups
    z = relabel[z]
    in_use = m
    for g in range(m):
        if in_use >= num_modes - 1 or rng.random() >= 0.5:  # a free slot stays for births
            continue
        new, in_use = in_use, in_use + 1
        for i in range(z.shape[0]):
            steps = np.flatnonzero(mask[i] & (z[i] == g))
            if steps.size == 0:
                continue
            for run in np.split(steps, np.flatnonzero(np.diff(steps) > 1) + 1):
                if run.size >= 2:
                    cut = int(rng.integers(1, run.size))
                    z[i, run[cut:]] = new
    return features_of(z, mask, num_modes), z


def lengthen_segments(z: np.ndarray, mask: np.ndarray, min_duration: int) -> np.ndarray:
    """z (N, T) with every segment but a sequence's last at least ``min_duration`` scored steps long: a shorter
    one takes the skill of the segment before it (the first segment, of the one after it), until none is left.
    Relabelling only lengthens segments, so it ends; the starts of runs with a minimum duration."""
    z = np.asarray(z).copy()
    for i in range(z.shape[0]):
        n = int(mask[i].sum())
        while True:
            seq = z[i, :n]
            starts = np.flatnonzero(np.r_[True, seq[1:] != seq[:-1]])
            lengths = np.diff(np.r_[starts, n])
            short = np.flatnonzero(lengths[:-1] < min_duration)
            if short.size == 0:
                break
            s = int(short[0])
            z[i, starts[s]:starts[s] + lengths[s]] = seq[starts[s - 1]] if s > 0 else seq[starts[1]]
    return z


def start_of(init: str, emission: Emission) -> str:
    """The start ``init`` gives ``emission``: "agglomerative", "fitted" or "unique" (see :data:`INITS`)."""
    if init not in INITS:
        raise ValueError(f"init must be one of {INITS}, got {init!r}")
    if init == "auto":
        return "agglomerative" if emission.conjugate else "fitted" if emission.name in FITTED_BY_DEFAULT else "unique"
    if init == "agglomerative":
        return "agglomerative" if emission.conjugate else "unique"
    return init


def chain_segmentations(emission: Emission, data, num_modes: int, chains: int, seed: int, base: str = "agglomerative",
                        window: int = 0, spread: str = "overdispersed", min_duration: int = 1):
    """The starting segmentations of ``chains`` chains: F (C, N, K) and z (C, N, T) (module docstring).

    Chain 0's is the ``base`` start (:func:`start_of`) with windows of ``window`` steps (0: the default,
    :data:`~npbrs.inference.init_fitted.DEFAULT_WINDOW`, lengthened for long data by the fitted start's
    :func:`~npbrs.inference.init_fitted.fitted_window`); with
    ``spread = "same"`` every chain's is; with ``"overdispersed"`` chain c >= 1 has its own, drawn from
    ``numpy.random.default_rng([seed, c])``. With ``min_duration`` > 1 every start's short segments are
    merged into their neighbours (:func:`lengthen_segments`), and F is what the steps then use.
    """
    if spread not in SPREADS:
        raise ValueError(f"spread must be one of {SPREADS}, got {spread!r}")
    mask = np.asarray(data.mask)
    start = start_of(base, emission)
    window = window or DEFAULT_WINDOW
    if start == "agglomerative":
        # programs of the most windows any chain's start has (windows of half the length, other phases)
        slots = window_slots(mask, max(2, window // 2))
        F0, z0 = agglomerative_segmentation(emission, data, num_modes, window=window, slots=slots)
    elif start == "fitted":
        window = fitted_window(mask, window)
        slots = window_slots(mask, window)  # one program for every chain's windows (as long or longer)
        F0, z0 = fitted_segmentation(emission, data, num_modes, window, slots=slots)
    else:
        F0, z0 = unique_segmentation(mask, num_modes)
    Fs, zs = [F0], [z0]
    for c in range(1, chains if spread == "overdispersed" else 0):
        rng = np.random.default_rng([seed, c])
        if start == "agglomerative":
            w = max(2, int(round(window * 2.0 ** rng.uniform(-1.0, 1.0))))
            _, zb = agglomerative_segmentation(emission, data, num_modes, window=w,
                                               max_fraction=float(rng.uniform(0.3, 0.8)),
                                               phase=rng.integers(0, w, mask.shape[0]), slots=slots)
        elif start == "fitted":
            w = int(round(window * 2.0 ** rng.uniform(0.0, 1.0)))
            _, zb = fitted_segmentation(emission, data, num_modes, window=w, max_fraction=float(rng.uniform(0.3, 0.8)),
                                        phase=rng.integers(0, w, mask.shape[0]), slots=slots)
        else:
            zb = z0
        F, z = perturb_segmentation(zb, mask, num_modes, rng)
        Fs.append(F)
        zs.append(z)
    while len(Fs) < chains:
        Fs.append(F0)
        zs.append(z0)
    if min_duration > 1:
        zs = [lengthen_segments(z, mask, min_duration) for z in zs]
        Fs = [features_of(z, mask, num_modes) for z in zs]
    return np.stack(Fs), np.stack(zs).astype(np.int32)
