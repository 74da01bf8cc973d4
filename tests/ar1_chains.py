"""Converged or shifted AR(1) chains, the synthetic draws of the R-hat checks (tests/test_rhat_bound.py and
benchmarks/rhat_calibration.py)."""

import numpy as np


def ar1_chains(rng, chains: int, n: int, rho: float, delta: float = 0.0) -> np.ndarray:
    """(chains, n) stationary AR(1) series of unit variance and autocorrelation ``rho``; chain 0 shifted by
    ``delta`` standard deviations (0: every chain samples the same distribution)."""
    e = rng.normal(size=(chains, n))
    x = np.empty((chains, n))
    x[:, 0] = e[:, 0]
    scale = np.sqrt(1.0 - rho**2)
    for t in range(1, n):
        x[:, t] = rho * x[:, t - 1] + scale * e[:, t]
    x[0] += delta
    return x
