"""The suite's one tiny AR problem: a shape and a configuration that every test of the run driver shares.

A run's chunk of sweeps is a program of a few megabytes of HLO that takes 15-25 s to compile on a loaded
2-core machine, and the suite used to compile one for nearly every file (3 x 30, 2 x 30, 2 x 24 and 3 x 40
steps, with 3, 4 or 5 modes and 1 or 2 chains). Tests of the run directory, resume, faults, the time limit,
the sweep command and held-out evaluation need *a* run, not a particular one, so they use this one: the runs of
one process share the jitted chunk (npbrs.inference.programs), and processes (the command line in a
subprocess, Ray's workers) fetch it from the persistent compilation cache.

``write(path)`` writes the demonstrations: 3 sequences of 40, 35 and 30 steps of a scalar AR(1) switching
between coefficients 0.95 and -0.6 every 20 steps, with ``true_skill``. ``RUN`` holds the run options that
fix the program (emission, chains, truncation, chunk); tests add sweeps, seeds and the rest.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from npbrs.io import save_demonstrations

__all__ = ["RUN", "dataset", "write", "toml"]

#: the options that fix the compiled program; sweeps, seed, z_thin and checkpointing do not
RUN = dict(emission="ar", chains=2, num_modes=5, chunk=3)


def dataset() -> xr.Dataset:
    rng = np.random.default_rng(0)
    N, T = 3, 40
    A = [np.array([[0.95]]), np.array([[-0.6]])]
    truth = (np.arange(T)[None, :] // 20 + np.arange(N)[:, None]) % 2
    x = np.zeros((N, T, 1))
    for i in range(N):
        for t in range(1, T):
            x[i, t] = A[truth[i, t]] @ x[i, t - 1] + 0.5 * rng.normal(size=1)
    return xr.Dataset({"state": (("trajectory", "time", "state_dim"), x),
                       "length": ("trajectory", np.array([40, 35, 30])),
                       "true_skill": (("trajectory", "time"), truth)})


def write(path) -> str:
    save_demonstrations(dataset(), path)
    return str(path)


def toml(demos, **options) -> str:
    """A run configuration file's text: ``RUN`` with ``options`` over it."""
    lines = [f'demos = "{demos}"']
    for key, value in {**RUN, **options}.items():
        lines.append(f"{key} = " + (f'"{value}"' if isinstance(value, str) else
                                    str(value).lower() if isinstance(value, bool) else str(value)))
    return "\n".join(lines) + "\n"
