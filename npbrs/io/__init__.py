"""Demonstrations files: the padded xarray Dataset every part of npbrs reads, in netCDF, and text import.

This module owns the format (:func:`validate_demonstrations`, :func:`make_demonstrations`), reading netCDF
safely (:func:`read_netcdf`, :func:`probe_netcdf`) and writing files atomically (:func:`atomic_write`); the
importers of users' text time series and of the mocap6 benchmark live in :mod:`npbrs.io.text`, and
:func:`atomic_write` in :mod:`npbrs.io.atomic`; both are re-exported here.

A demonstrations Dataset holds N trajectories padded to a common number of steps T:

========================  ==============================  =====================================================
variable                  dims                            meaning
========================  ==============================  =====================================================
``state``                 (trajectory, time, state_dim)   float, continuous domains
``state_index``           (trajectory, time)              int >= 0, discrete domains (then ``action`` is needed)
``action``                (trajectory, time)              int >= 0, optional for continuous domains
``length``                (trajectory,)                   int, 1 <= T_i <= T, required
``true_skill``            (trajectory, time)              int >= 0, optional ground-truth labels
========================  ==============================  =====================================================

At least one of ``state`` and ``state_index`` is present. Step t of trajectory i is data when t < T_i
(the mask ``t < length[i]``); the padding beyond it may hold anything (:func:`make_demonstrations` pads
floats with 0.0 and integers with -1) and is never checked. The optional attribute ``domain`` (a string)
names the domain; further attributes hold its parameters.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.errors import InputError
from npbrs.io.atomic import atomic_write

__all__ = [
    "atomic_write",
    "load_demonstrations",
    "probe_netcdf",
    "read_netcdf",
    "validate_demonstrations",
    "save_demonstrations",
    "make_demonstrations",
    "import_sequences",
    "load_mocap6",
]

_STEP_DIMS = ("trajectory", "time")
_EXPECTED_DIMS = {
    "state": ("trajectory", "time", "state_dim"),
    "state_index": _STEP_DIMS,
    "action": _STEP_DIMS,
    "length": ("trajectory",),
    "true_skill": _STEP_DIMS,
}
_INT_STEP_VARIABLES = ("state_index", "action", "true_skill")
_FLOAT_PAD = 0.0
_INT_PAD = -1


def load_demonstrations(path: str | os.PathLike) -> xr.Dataset:
    """Read a demonstrations netCDF file fully into memory and validate it.

    Parameters
    ----------
    path : str or path-like
        A netCDF-4 (HDF5) file written by :func:`save_demonstrations` or any tool producing the same
        variables.

    Returns
    -------
    xarray.Dataset
        The demonstrations, detached from the file (the file is closed on return).

    Raises
    ------
    InputError
        The file is missing, unreadable, truncated or not netCDF, or its contents fail
        :func:`validate_demonstrations`.
    """
    source = str(path)
    if not Path(path).exists():
        raise InputError(f"{source}: no such file")
    ds = read_netcdf(path, source)
    validate_demonstrations(ds, source=source)
    return ds


def read_netcdf(path: str | os.PathLike, source: str, what: str = "netCDF file", **kwargs) -> xr.Dataset:
    """Read a netCDF file fully into memory (h5netcdf), or raise InputError naming ``source``.

    Any exception while decoding counts as a damaged or foreign file. The file is first read in a child
    process (:func:`probe_netcdf`), so one that makes the HDF5 library loop is reported too; and the
    half-opened file objects a failure leaves behind are collected here, with the errors their finalisers
    raise (h5netcdf's ``File.close`` on a file it could not open) kept from the user's screen. That collection
    examines only the objects made since the read began (the older ones are frozen meanwhile, ``gc.freeze``):
    a full one takes about half a second in a process that has run a few samplers.
    """
    import gc
    import sys

    probe_netcdf(path, source)
    failure = None
    saved_hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    freeze = gc.get_freeze_count() <= _FROZEN_AT_IMPORT  # a gc.freeze() made since is left as it is
    if freeze:
        gc.freeze()
    try:
        try:
            with xr.open_dataset(path, engine="h5netcdf", **kwargs) as opened:
                ds = opened.load()
        except Exception as err:  # noqa: BLE001 - any failure to decode a foreign or damaged file is the file's
            failure = f"{type(err).__name__}: {err}"
        if failure is not None:
            gc.collect()
    finally:
        sys.unraisablehook = saved_hook
        if freeze:
            gc.unfreeze()
    if failure is not None:
        raise InputError(f"{source}: not a readable {what} ({failure})")
    return ds


#: objects the interpreter had frozen (``gc.freeze``) when this module was imported (3.12 starts with a few hundred)
_FROZEN_AT_IMPORT = __import__("gc").get_freeze_count()

#: seconds a damaged file may take to read before it is declared unreadable (see :func:`probe_netcdf`)
READ_TIMEOUT = float(os.environ.get("NPBRS_READ_TIMEOUT", "60"))


def probe_netcdf(path: str | os.PathLike, source: str, timeout: float | None = None) -> None:
    """Read a netCDF file completely in a child process first, so that a damaged file that sends the HDF5
    library into an endless loop (some corrupted attribute records do) is reported instead of hanging.

    The child opens the file, reads every variable and attribute and exits; if it has not finished after
    ``timeout`` seconds (default :data:`READ_TIMEOUT`, ``$NPBRS_READ_TIMEOUT``) it is killed and the file
    reported as unreadable. Whether the child succeeded or failed otherwise, the caller then reads the file
    itself (so a readable file's errors are reported with their own messages). A process of up to
    :data:`npbrs.io.probe.SERVER_ABOVE` resident bytes forks the child itself; a larger one (forking it costs
    more, and its JAX threads may hold locks) asks a small reader process to (:mod:`npbrs.io.probe`). Where
    ``os.fork`` is not available this check is skipped.

    Raises
    ------
    InputError
        The file could not be read within the time limit.
    """
    from npbrs.io import probe

    if not hasattr(os, "fork"):
        return
    limit = READ_TIMEOUT if timeout is None else timeout
    small = probe.resident_bytes() <= probe.SERVER_ABOVE
    finished = (probe.fork_probe if small else probe.server_probe)(path, limit)
    if not finished:
        raise InputError(f"{source}: not a readable netCDF file (reading it did not finish within {limit:g} s; "
                         "the file is damaged)")


def validate_demonstrations(ds: xr.Dataset, source: str = "<dataset>") -> None:
    """Check that a Dataset is well-formed demonstrations (see the module docstring for the layout).

    Checks, in order: required variables are present (``length``; ``state`` or ``state_index``;
    ``action`` when ``state_index`` is present); each known variable has exactly its dims; there is at
    least one trajectory and one time step; ``length`` is integer with 1 <= T_i <= T; within each
    trajectory's length (steps t < T_i), every float variable over (trajectory, time, ...) is finite;
    ``state`` is float and the other known variables are integer, the step ones non-negative within
    length; the attribute ``domain``, if present, is a string. Other variables and attributes are
    allowed and left alone (apart from the finiteness check).

    Parameters
    ----------
    ds : xarray.Dataset
    source : str
        What to call the data in error messages (usually the file name).

    Raises
    ------
    InputError
        On the first problem, naming ``source``, the variable and, for values, the trajectory and time
        index of the first offending entry.
    """
    if not isinstance(ds, xr.Dataset):
        raise InputError(f"{source}: expected an xarray.Dataset, got {type(ds).__name__}")
    missing = [] if "length" in ds.data_vars else ["length"]
    if "state" not in ds.data_vars and "state_index" not in ds.data_vars:
        missing.append("state' or 'state_index")
    if "state_index" in ds.data_vars and "action" not in ds.data_vars:
        missing.append("action")
    if missing:
        listed = ", ".join(f"'{name}'" for name in missing)
        raise InputError(f"{source}: missing required variable {listed}")

    for name, dims in _EXPECTED_DIMS.items():
        if name in ds.data_vars and ds[name].dims != dims:
            raise InputError(f"{source}: variable '{name}' has dims {ds[name].dims}, expected {dims}")
    n_traj = ds.sizes["trajectory"]
    n_time = ds.sizes["time"]
    if n_traj == 0:
        raise InputError(f"{source}: no trajectories (dimension 'trajectory' has size 0)")
    if n_time == 0:
        raise InputError(f"{source}: no time steps (dimension 'time' has size 0)")

    lengths = ds["length"].values
    if not np.issubdtype(lengths.dtype, np.integer):
        raise InputError(f"{source}: variable 'length' has dtype {lengths.dtype}, expected an integer type")
    bad = np.flatnonzero((lengths < 1) | (lengths > n_time))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{source}: variable 'length' is {int(lengths[i])} at trajectory {i}, expected 1 <= length <= {n_time}"
        )
    in_length = np.arange(n_time)[None, :] < lengths[:, None]

    # Finiteness first, for every float step variable: an integer variable read back as float because of
    # missing values is better reported as "NaN at trajectory i, time t" than as a wrong dtype.
    for name, var in ds.data_vars.items():
        if var.dims[:2] != _STEP_DIMS or not np.issubdtype(var.dtype, np.floating):
            continue
        values = var.values.reshape(n_traj, n_time, -1)
        bad_step = ~np.isfinite(values).all(axis=2) & in_length
        if bad_step.any():
            i, t = (int(k) for k in np.argwhere(bad_step)[0])
            j = int(np.flatnonzero(~np.isfinite(values[i, t]))[0])
            where = f"trajectory {i}, time {t}"
            if var.ndim > 2:
                inner = np.unravel_index(j, var.shape[2:])
                where += "".join(f", {dim} {int(k)}" for dim, k in zip(var.dims[2:], inner))
            raise InputError(f"{source}: variable '{name}' has {_describe(values[i, t, j])} at {where}")

    if "state" in ds.data_vars and not np.issubdtype(ds["state"].dtype, np.floating):
        raise InputError(f"{source}: variable 'state' has dtype {ds['state'].dtype}, expected a float type")
    for name in _INT_STEP_VARIABLES:
        if name not in ds.data_vars:
            continue
        values = ds[name].values
        if name == "action" and not np.issubdtype(values.dtype, np.integer):
            raise InputError(f"{source}: variable 'action' has dtype {values.dtype}; npbrs needs discrete actions "
                             "(integer indices 0..A-1): discretise continuous actions first")
        if not np.issubdtype(values.dtype, np.integer):
            raise InputError(f"{source}: variable '{name}' has dtype {values.dtype}, expected an integer type")
        bad_step = (values < 0) & in_length
        if bad_step.any():
            i, t = (int(k) for k in np.argwhere(bad_step)[0])
            raise InputError(
                f"{source}: variable '{name}' is negative ({int(values[i, t])}) at trajectory {i}, time {t}"
            )

    if "domain" in ds.attrs and not isinstance(ds.attrs["domain"], str):
        raise InputError(
            f"{source}: attribute 'domain' must be a string, got {type(ds.attrs['domain']).__name__}"
        )


def save_demonstrations(ds: xr.Dataset, path: str | os.PathLike) -> None:
    """Validate demonstrations and write them to a netCDF file atomically.

    The data are written to a temporary file in the target's directory, flushed to disk (fsync) and
    renamed over ``path`` (:func:`atomic_write`), so ``path`` holds either its old contents or the complete
    new file, never a partial one.

    Parameters
    ----------
    ds : xarray.Dataset
        Demonstrations (see :func:`validate_demonstrations`).
    path : str or path-like
        Target file; its directory must exist and be writable.

    Raises
    ------
    InputError
        ``ds`` fails validation (nothing is written), the directory is missing or unwritable, or the
        attributes cannot be stored in netCDF.
    """
    target = Path(path)
    validate_demonstrations(ds, source=str(target))
    try:
        # h5netcdf writes by file name: into the temporary file atomic_write holds open
        atomic_write(target, lambda handle: ds.to_netcdf(handle.name, engine="h5netcdf"))
    except InputError:
        raise
    except (OSError, TypeError, ValueError) as err:
        raise InputError(f"{target}: could not write the demonstrations ({err})") from err


def make_demonstrations(
    state: Sequence[np.ndarray] | None = None,
    state_index: Sequence[np.ndarray] | None = None,
    action: Sequence[np.ndarray] | None = None,
    lengths: Sequence[int] | None = None,
    true_skill: Sequence[np.ndarray] | None = None,
    attrs: Mapping[str, object] | None = None,
) -> xr.Dataset:
    """Build a padded, validated demonstrations Dataset from per-trajectory arrays.

    Parameters
    ----------
    state : sequence of float arrays (T_i, D), optional
        Continuous states of each trajectory; all share the same D.
    state_index : sequence of int arrays (T_i,), optional
        Discrete state indices of each trajectory.
    action : sequence of int arrays (T_i,), optional
        Actions of each trajectory (required with ``state_index``).
    lengths : sequence of int (N,), optional
        T_i for each trajectory. When given, each array needs at least T_i rows and only its first T_i
        are used (so padded (N, T, ...) arrays may be passed as they are); when omitted, T_i is the
        number of rows of the trajectory's arrays, which must then agree across variables.
    true_skill : sequence of int arrays (T_i,), optional
        Ground-truth skill labels.
    attrs : mapping, optional
        Dataset attributes (``domain`` and its parameters).

    Returns
    -------
    xarray.Dataset
        Variables padded to T = max_i T_i: ``state`` with 0.0, integer variables with -1; ``length``
        (N,) int64; floats are float64 and integers int64.

    Raises
    ------
    InputError
        Inconsistent numbers of trajectories, lengths, ranks or dtypes, or a Dataset that fails
        :func:`validate_demonstrations`.
    """
    source = "make_demonstrations"
    candidates = {"state": state, "state_index": state_index, "action": action, "true_skill": true_skill}
    given = {name: list(arrays) for name, arrays in candidates.items() if arrays is not None}
    if "state" not in given and "state_index" not in given:
        raise InputError(f"{source}: give 'state' or 'state_index'")
    counts = {name: len(arrays) for name, arrays in given.items()}
    if lengths is not None:
        counts["lengths"] = len(lengths)
    if len(set(counts.values())) != 1:
        raise InputError(f"{source}: different numbers of trajectories per variable: {counts}")
    n_traj = next(iter(counts.values()))
    if n_traj == 0:
        raise InputError(f"{source}: no trajectories")

    arrays = {}
    for name, items in given.items():
        rank = 2 if name == "state" else 1
        converted = []
        for i, item in enumerate(items):
            arr = np.asarray(item)
            if arr.ndim != rank:
                raise InputError(
                    f"{source}: variable '{name}' has {arr.ndim} dims at trajectory {i}, expected {rank}"
                )
            kinds, expected = ("fiu", "numbers") if name == "state" else ("iu", "integers")
            if arr.dtype.kind not in kinds:
                raise InputError(
                    f"{source}: variable '{name}' has dtype {arr.dtype} at trajectory {i}, expected {expected}"
                )
            converted.append(arr)
        arrays[name] = converted

    if lengths is None:
        steps = {name: [arr.shape[0] for arr in items] for name, items in arrays.items()}
        first_name, first = next(iter(steps.items()))
        for name, other in steps.items():
            for i, (a, b) in enumerate(zip(first, other)):
                if a != b:
                    raise InputError(
                        f"{source}: trajectory {i} has {a} steps in '{first_name}' but {b} in '{name}'"
                    )
        length = np.asarray(first, dtype=np.int64)
    else:
        length = np.asarray(lengths)
        if length.ndim != 1 or not np.issubdtype(length.dtype, np.integer):
            raise InputError(f"{source}: variable 'length' must be a sequence of integers")
        length = length.astype(np.int64)
        for name, items in arrays.items():
            for i, arr in enumerate(items):
                if arr.shape[0] < length[i]:
                    raise InputError(
                        f"{source}: variable '{name}' has {arr.shape[0]} steps at trajectory {i}, "
                        f"fewer than its length {int(length[i])}"
                    )
    bad = np.flatnonzero(length < 1)
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{source}: variable 'length' is {int(length[i])} at trajectory {i}, expected >= 1")
    n_time = int(length.max())

    data_vars = {"length": (("trajectory",), length)}
    for name, items in arrays.items():
        if name == "state":
            widths = {arr.shape[1] for arr in items}
            if len(widths) != 1:
                raise InputError(
                    f"{source}: variable 'state' has different widths across trajectories: {sorted(widths)}"
                )
            padded = np.full((n_traj, n_time, widths.pop()), _FLOAT_PAD, dtype=np.float64)
        else:
            padded = np.full((n_traj, n_time), _INT_PAD, dtype=np.int64)
        for i, arr in enumerate(items):
            padded[i, : length[i]] = arr[: length[i]]
        data_vars[name] = (_EXPECTED_DIMS[name], padded)
    ds = xr.Dataset(data_vars, attrs=dict(attrs or {}))
    validate_demonstrations(ds, source=source)
    return ds


def _describe(value: float) -> str:
    """'NaN', 'inf' or '-inf' for a non-finite float."""
    return "NaN" if math.isnan(value) else ("inf" if value > 0 else "-inf")


# the importers build on the format above (make_demonstrations, save_demonstrations), so they come last
from npbrs.io.text import import_sequences, load_mocap6  # noqa: E402
