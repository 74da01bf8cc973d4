"""End to end: the sampler recovers a known switching AR(1) segmentation, shared and unique modes included."""

import jax
import numpy as np
import xarray as xr

from npbrs.analysis.metrics import align_labels, hamming_distance
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.ar_gaussian import ARGaussian


def _rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


A_TRUE = np.stack([
    0.97 * _rot(0.3), np.array([[0.5, 0.0], [0.0, -0.5]]), np.array([[-0.6, 0.5], [0.0, 0.8]]), 0.9 * _rot(-1.2),
])
SIGMA_TRUE = np.stack([0.1 * np.eye(2), 0.6 * np.eye(2), np.array([[0.3, 0.1], [0.1, 0.2]]), 0.25 * np.eye(2)])
# modes 0-2 shared by several sequences, mode 3 unique to sequence 5
FEATURES = [[0, 1], [1, 2], [0, 2], [0, 1, 2], [0, 1], [2, 3]]
UNIQUE_MODE, UNIQUE_SEQ = 3, 5


def _simulate(rng, T=300):
    """Sticky switching: each sequence cycles through its modes in segments of 40-89 steps."""
    N = len(FEATURES)
    z = np.zeros((N, T), int)
    y = np.zeros((N, T, 2))
    chol = np.linalg.cholesky(SIGMA_TRUE)
    for i, f in enumerate(FEATURES):
        t, c = 0, rng.integers(len(f))
        while t < T:
            length = rng.integers(40, 90)
            z[i, t : t + length] = f[c % len(f)]
            c, t = c + 1, t + length
        y[i, 0] = rng.normal(size=2)
        for t in range(1, T):
            y[i, t] = A_TRUE[z[i, t]] @ y[i, t - 1] + chol[z[i, t]] @ rng.normal(size=2)
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), y), "length": ("trajectory", np.full(N, T))})
    return ds, z


def test_sampler_recovers_the_true_segmentation():
    ds, z_true = _simulate(np.random.default_rng(0))
    em = ARGaussian.from_dataset(ds)
    data = em.prepare(ds)
    # one feature per sequence to start: the moves (births, deaths, splits, merges, flips) must find the modes
    sampler = BPHMMSampler(em, SamplerConfig(num_modes=12, init="unique"))
    state = sampler.init(jax.random.key(0), data)

    run = jax.jit(lambda st, keys: jax.lax.scan(lambda s, k: (sampler.sweep(k, s, data)[0], None), st, keys)[0])
    state = run(state, jax.random.split(jax.random.key(1), 150))

    z_est, mask = np.asarray(state.z), np.asarray(data.mask)
    truth = z_true[:, 1:]  # the AR(1) emission scores every frame but the first
    h = hamming_distance(z_est, truth, mask)
    print(f"Hamming {h:.4f}, modes used {int(sampler.used_modes(state, data))}")
    assert h <= 0.05

    # the unique behaviour is found and kept to its sequence
    est_of = {t: e for e, t in align_labels(z_est, truth, mask).items()}
    per_seq = ((z_est == est_of[UNIQUE_MODE]) & mask).sum(1)
    assert per_seq[UNIQUE_SEQ] >= 0.9 * (truth[UNIQUE_SEQ] == UNIQUE_MODE).sum()
    assert np.all(np.delete(per_seq, UNIQUE_SEQ) <= 3)
