"""Data-driven starting points for chains.

``unique``: sequence i owns one feature (slot i mod K) and every step is in it. Mixing from there relies on
births, splits and merges alone, which is slow on real data (a chain on mocap6 from this start stayed near
Hamming 0.41 for 2,400 sweeps while a chain started at the truth stayed near 0.08 at a similar log joint).

``agglomerative`` (conjugate emissions): cut every sequence into windows of ``window`` steps, then merge
windows greedily, always the pair whose union has the largest collapsed marginal-likelihood gain
log m(X_a + X_b) - log m(X_a) - log m(X_b), until no merge gains or at most ``max_fraction`` of the K slots
remain in use. The clusters become the features (F) and the modes (z). The chain then corrects the start;
it only decides where the sampler begins, never what it targets.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.model.emissions.base import Emission

__all__ = ["agglomerative_segmentation", "unique_segmentation"]


def unique_segmentation(mask: np.ndarray, num_modes: int):
    """F (N, K) and z (N, T): sequence i in slot i mod K throughout."""
    N, T = mask.shape
    slot = np.arange(N) % num_modes
    F = np.zeros((N, num_modes), bool)
    F[np.arange(N), slot] = True
    return F, np.broadcast_to(slot[:, None], (N, T)).astype(np.int32).copy()


def agglomerative_segmentation(emission: Emission, data, num_modes: int, window: int = 10,
                               max_fraction: float = 0.6):
    """F (N, K) and z (N, T) from greedy Bayesian agglomeration of windows (see the module docstring)."""
    mask = np.asarray(data.mask)
    N, T = mask.shape
    labels = -np.ones((N, T), np.int64)
    w = 0
    for i in range(N):
        n = int(mask[i].sum())
        starts = list(range(0, n, window))
        if len(starts) > 1 and n - starts[-1] < window // 2:  # fold a short tail into its neighbour
            starts.pop()
        for a, b in zip(starts, starts[1:] + [n]):
            labels[i, a:b] = w
            w += 1
    M = w
    onehot = np.zeros((N, T, M))
    valid = labels >= 0
    onehot[valid, labels[valid]] = 1.0
    stats = emission.suff_stats(data, jnp.asarray(onehot))
    stats = jax.tree.map(np.asarray, stats)

    @jax.jit
    def gains_to(st, a):
        """Gain of merging window/cluster a with every other one: (M,)."""
        lm = emission.log_marginal(st)
        pair = jax.tree.map(lambda x: x + x[a], st)
        return emission.log_marginal(pair) - lm - lm[a]

    G = np.stack([np.asarray(gains_to(stats, a)) for a in range(M)])
    G[np.arange(M), np.arange(M)] = -np.inf
    alive = np.ones(M, bool)
    cluster = np.arange(M)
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
    slots = {c: k for k, c in enumerate(np.flatnonzero(alive))}
    z = np.zeros((N, T), np.int32)
    z[valid] = [slots[cluster[l]] for l in labels[valid]]
    F = np.zeros((N, num_modes), bool)
    for i in range(N):
        F[i, np.unique(z[i][mask[i]])] = True
    return F, z


def _merge_rows(x, a, b):
    x = x.copy()
    x[a] = x[a] + x[b]
    x[b] = 0
    return x
