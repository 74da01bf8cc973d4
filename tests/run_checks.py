"""Checks of a finished run directory computed independently of npbrs's own metrics, so that a test of a
short run can assert what its summary says instead of a range every number falls in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.optimize import linear_sum_assignment

__all__ = ["one_to_one_hamming", "assert_summary_hamming"]


def one_to_one_hamming(z, truth, mask) -> float:
    """The share of scored steps left unmatched by the best one-to-one pairing of inferred to true labels
    (scipy's Hungarian solver on the confusion counts)."""
    z, truth, mask = np.asarray(z), np.asarray(truth), np.asarray(mask, bool)
    inferred, zi = np.unique(z[mask], return_inverse=True)
    true, ti = np.unique(truth[mask], return_inverse=True)
    counts = np.zeros((inferred.size, true.size))
    np.add.at(counts, (zi, ti), 1.0)
    rows, cols = linear_sum_assignment(-counts)
    return 1.0 - counts[rows, cols].sum() / mask.sum()


def assert_summary_hamming(run_dir, demos_path=None) -> float:
    """The run's summary.json ``hamming`` equals :func:`one_to_one_hamming` of its segmentation.nc against the
    demonstrations' ``true_skill`` (on the emission's scored steps); returns it."""
    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    demos_path = demos_path or json.loads((run_dir / "config.json").read_text())["demos"]
    with xr.open_dataset(run_dir / "segmentation.nc", engine="h5netcdf") as seg:
        z, mask, offset = seg["z"].values, seg["mask"].values.astype(bool), int(seg.attrs.get("time_offset", 0))
    with xr.open_dataset(demos_path, engine="h5netcdf") as ds:
        truth = ds["true_skill"].values[:, offset: offset + z.shape[1]]
    expected = one_to_one_hamming(z, truth, mask)
    assert abs(summary["hamming"] - expected) < 1e-9, (summary["hamming"], expected)
    return expected
