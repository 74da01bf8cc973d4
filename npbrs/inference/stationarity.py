r"""Is a run still moving when it ends? A test of the label-invariant traces, for the run's summary.

A run that stops (at its sweeps or at its time limit) while the quantities it records are still trending has
not reached its stationary distribution, and its draws describe the road there. For every label-invariant
trace x (:data:`~npbrs.inference.record.LABEL_INVARIANT`: the log joint, the log-likelihood, the skills and
features, alpha, gamma, kappa and, with true skills, the Hamming distance) :func:`moving_traces` takes the
kept draws (the second half of every chain's sweeps, the diagnostics' default burn-in), splits them into a
first and a second half, and compares their means, pooled over chains, against their Monte Carlo error:

.. math:: z = \frac{|\bar x_{\mathrm{first}} - \bar x_{\mathrm{second}}|}
                   {\sqrt{\mathrm{MCSE}_{\mathrm{first}}^2 + \mathrm{MCSE}_{\mathrm{second}}^2}}

(Geweke's 1992 diagnostic with equal halves; the MCSE of each half's mean by ArviZ, which accounts for the
autocorrelation). A trace with z > ``threshold`` (default 3) is *moving*; so is one that is constant within
each half at different values. With fewer than ``min_draws`` kept sweeps per half the test is not made.

In a run whose skills are MAP point fits (``emission_mode`` "map") the log joint and the log-likelihood keep
rising after z has settled (:data:`~npbrs.inference.record.THETA_DEPENDENT`), so they are left out there, as
the convergence verdict of :mod:`npbrs.analysis.diagnostics` leaves them out.
"""

from __future__ import annotations

import warnings

import numpy as np

from npbrs.inference.record import LABEL_INVARIANT, THETA_DEPENDENT

__all__ = ["MIN_DRAWS", "THRESHOLD", "moving_traces"]

#: z above which a trace is moving
THRESHOLD = 3.0
#: the fewest kept sweeps per half of the test
MIN_DRAWS = 10


def _mcse(x: np.ndarray) -> float:
    """The Monte Carlo standard error of the mean of x (chain, draw): 0 for a constant x."""
    if np.all(x == x.flat[0]):
        return 0.0
    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az
    import xarray as xr

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        se = float(az.mcse(xr.DataArray(x, dims=("chain", "draw")), method="mean"))
    return se if np.isfinite(se) else float(np.std(x) / np.sqrt(x.size))


def moving_traces(traces: dict, mode: str = "exact", threshold: float | None = None,
                  min_draws: int | None = None) -> dict | None:
    """The test of the module docstring on ``traces`` {name: (chain, sweep) array}, every sweep of the run
    (``threshold`` and ``min_draws`` default to :data:`THRESHOLD` and :data:`MIN_DRAWS`).

    Returns None when there are too few sweeps, else {"z": {name: z or None where infinite}, "moving": [names
    with z > threshold],
    "threshold", "draws_per_half"}; names outside LABEL_INVARIANT, and THETA_DEPENDENT ones in a "map" run,
    are left out.
    """
    threshold = THRESHOLD if threshold is None else float(threshold)
    min_draws = MIN_DRAWS if min_draws is None else int(min_draws)
    names = [n for n in LABEL_INVARIANT if n in traces and not (mode == "map" and n in THETA_DEPENDENT)]
    if not names:
        return None
    sweeps = np.asarray(traces[names[0]]).shape[1]
    half = (sweeps - sweeps // 2) // 2
    if half < min_draws:
        return None
    out = {}
    for name in names:
        kept = np.asarray(traces[name], dtype=np.float64)[:, sweeps // 2:]
        a, b = kept[:, :half], kept[:, -half:]
        diff = abs(float(a.mean() - b.mean()))
        se = float(np.hypot(_mcse(a), _mcse(b)))
        out[name] = diff / se if se > 0 else (0.0 if diff == 0 else float("inf"))
    # z is None (in JSON: null) for a trace constant in each half at different values
    return {"z": {k: round(v, 3) if np.isfinite(v) else None for k, v in out.items()},
            "moving": [k for k, v in out.items() if v > threshold],
            "threshold": threshold, "draws_per_half": int(half)}
