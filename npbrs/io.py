"""Demonstrations files: the padded xarray Dataset every part of npbrs reads, in netCDF, and text import.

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
import re
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.errors import InputError

__all__ = [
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
# A separator is a comma with optional blanks around it, or a run of blanks.
_SEPARATOR = re.compile(r"[ \t]*,[ \t]*|[ \t]+")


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
    raise (h5netcdf's ``File.close`` on a file it could not open) kept from the user's screen.
    """
    import gc
    import sys

    probe_netcdf(path, source)
    failure = None
    saved_hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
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
    if failure is not None:
        raise InputError(f"{source}: not a readable {what} ({failure})")
    return ds


#: seconds a damaged file may take to read before it is declared unreadable (see :func:`probe_netcdf`)
READ_TIMEOUT = float(os.environ.get("NPBRS_READ_TIMEOUT", "60"))


def probe_netcdf(path: str | os.PathLike, source: str, timeout: float | None = None) -> None:
    """Read a netCDF file completely in a forked child process first, so that a damaged file that sends the
    HDF5 library into an endless loop (some corrupted attribute records do) is reported instead of hanging.

    The child opens the file, reads every variable and attribute and exits; if it has not finished after
    ``timeout`` seconds (default :data:`READ_TIMEOUT`, ``$NPBRS_READ_TIMEOUT``) it is killed and the file
    reported as unreadable. Whether the child succeeded or failed otherwise, the caller then reads the file
    itself (so a readable file's errors are reported with their own messages). Where ``os.fork`` is not
    available this check is skipped.

    Raises
    ------
    InputError
        The file could not be read within the time limit.
    """
    import signal
    import time
    import warnings

    if not hasattr(os, "fork"):
        return
    limit = READ_TIMEOUT if timeout is None else timeout
    with warnings.catch_warnings():  # fork warns in a multithreaded (JAX) process; the child only reads HDF5
        warnings.simplefilter("ignore")
        pid = os.fork()
    if pid == 0:  # the child: read everything, report nothing but the exit status
        status = 1
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            with xr.open_dataset(path, engine="h5netcdf") as opened:
                opened.load()
            status = 0
        finally:
            os._exit(status)
    deadline = time.monotonic() + limit
    while True:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            return
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            raise InputError(f"{source}: not a readable netCDF file (reading it did not finish within {limit:g} s; "
                             "the file is damaged)")
        time.sleep(0.005)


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
    renamed over ``path`` (``os.replace``), so ``path`` holds either its old contents or the complete new
    file, never a partial one.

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
    directory = target.parent
    try:
        fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as err:
        raise InputError(f"{target}: cannot write to directory '{directory}' ({err.strerror or err})") from err
    os.close(fd)
    try:
        ds.to_netcdf(tmp_name, engine="h5netcdf")
        with open(tmp_name, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except (OSError, TypeError, ValueError) as err:
        raise InputError(f"{target}: could not write the demonstrations ({err})") from err
    finally:
        if os.path.exists(tmp_name):
            os.remove(tmp_name)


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


def import_sequences(
    seq_files: Sequence[str | os.PathLike],
    labels_file: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
) -> xr.Dataset:
    """Import users' own time series: one text file per sequence, optionally a labels file.

    Each sequence file holds one time step per row and one number per column, separated by blanks
    (spaces, tabs) or commas, mixed freely; separators at the end of a row, blank lines and lines whose
    first non-blank character is ``#`` are ignored. Every row of a file has as many columns as its first
    row, and all files have the same number of columns D. Values must be finite.

    The labels file has one line per sequence, in the order of ``seq_files`` (blank and ``#`` lines
    skipped), each holding one integer label per time step of that sequence, separated as above. The
    labels are kept as written (not shifted to start at 0); they must be non-negative integers
    (integral values written as floats, such as ``3.0``, are accepted).

    Parameters
    ----------
    seq_files : sequence of path-like
        One file per sequence; sequence i becomes trajectory i.
    labels_file : path-like, optional
        Ground-truth labels, stored as ``true_skill``.
    out : path-like, optional
        If given, the Dataset is also written there with :func:`save_demonstrations` (nothing is written
        if any check fails).

    Returns
    -------
    xarray.Dataset
        ``state`` (N, T, D) float64, ``length`` (N,), optionally ``true_skill`` (N, T); attributes
        ``domain="timeseries"``, ``sequence_names`` (the file stems joined by ``,``) and, with labels,
        ``labels_file``.

    Raises
    ------
    InputError
        Naming the file and line: a missing, unreadable or empty file, a non-numeric or empty cell, a
        row with a different number of columns than the file's first row, files of different widths, a
        NaN or infinite value, a labels file with a different number of lines than sequences, a labels
        line whose length differs from its sequence's, a non-integer or negative label.
    """
    if isinstance(seq_files, (str, bytes, os.PathLike)):
        raise InputError(f"import_sequences: give a list of sequence files, got the single path {seq_files!r}")
    paths = [Path(p) for p in seq_files]
    if not paths:
        raise InputError("import_sequences: no sequence files given")
    states = []
    for path in paths:
        table = _read_table(path)
        if states and table.shape[1] != states[0].shape[1]:
            raise InputError(
                f"{path}: has {table.shape[1]} columns but {paths[0]} has {states[0].shape[1]}; "
                "all sequence files must have the same width"
            )
        states.append(table)

    attrs: dict[str, object] = {"domain": "timeseries", "sequence_names": ",".join(p.stem for p in paths)}
    true_skill = None
    if labels_file is not None:
        true_skill = _read_labels(Path(labels_file), paths, [len(s) for s in states])
        attrs["labels_file"] = str(labels_file)
    ds = make_demonstrations(state=states, true_skill=true_skill, attrs=attrs)
    if out is not None:
        save_demonstrations(ds, out)
    return ds


def load_mocap6(directory: str | os.PathLike) -> xr.Dataset:
    """Read a folder in the layout of the mocap6 benchmark (NPBayesHMM ``data/mocap6``).

    The folder holds ``SeqNames.txt`` (one sequence name a line, giving the order), ``<name>.dat`` for
    each name (rows of whitespace-separated channels), ``zTrue.dat`` (one line of labels per sequence)
    and ``BehaviorNames.txt`` (one behaviour name a line; the name of label j is on line j, labels
    counting from 1 as in ``zTrue.dat``).

    Parameters
    ----------
    directory : path-like

    Returns
    -------
    xarray.Dataset
        As :func:`import_sequences` returns it (labels unchanged, 1-based), with attribute
        ``skill_names`` (the behaviour names joined by ``,``).

    Raises
    ------
    InputError
        A missing file or any problem :func:`import_sequences` reports.
    """
    folder = Path(directory)
    names = _read_name_list(folder / "SeqNames.txt")
    skill_names = _read_name_list(folder / "BehaviorNames.txt")
    ds = import_sequences([folder / f"{name}.dat" for name in names], labels_file=folder / "zTrue.dat")
    ds.attrs["skill_names"] = ",".join(skill_names)
    return ds


def _read_lines(path: Path) -> list[tuple[int, str]]:
    """The (1-based line number, stripped text) of every line of ``path`` that is not blank or a comment."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise InputError(f"{path}: no such file") from err
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a UTF-8 text file ({err.reason} at byte {err.start})") from err
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror or err})") from err
    lines = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            lines.append((number, stripped))
    if not lines:
        raise InputError(f"{path}: empty file (no data lines)")
    return lines


def _tokens(path: Path, number: int, line: str) -> list[str]:
    """Split a stripped line into cells, dropping trailing separators; an empty cell is an error."""
    cells = _SEPARATOR.split(line.rstrip(" \t,"))
    if "" in cells:
        raise InputError(f"{path}: line {number}: empty cell (two commas in a row or a leading comma)")
    return cells


def _read_table(path: Path) -> np.ndarray:
    """Parse a sequence file into a finite float64 array (rows, columns)."""
    rows = []
    width = None
    for number, line in _read_lines(path):
        cells = _tokens(path, number, line)
        if width is None:
            width = len(cells)
        elif len(cells) != width:
            raise InputError(
                f"{path}: line {number} has {len(cells)} columns, but the first data row has {width}"
            )
        row = []
        for column, cell in enumerate(cells, start=1):
            try:
                value = float(cell)
            except ValueError:
                raise InputError(f"{path}: line {number}, column {column}: '{cell}' is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"{path}: line {number}, column {column}: value '{cell}' is not finite")
            row.append(value)
        rows.append(row)
    return np.asarray(rows, dtype=np.float64)


def _read_labels(path: Path, seq_paths: list[Path], seq_lengths: list[int]) -> list[np.ndarray]:
    """Parse a labels file: line i holds one non-negative integer per step of sequence i."""
    lines = _read_lines(path)
    if len(lines) != len(seq_paths):
        raise InputError(f"{path}: has {len(lines)} label lines but {len(seq_paths)} sequence files were given")
    labels = []
    for (number, line), seq_path, seq_length in zip(lines, seq_paths, seq_lengths):
        cells = _tokens(path, number, line)
        if len(cells) != seq_length:
            raise InputError(
                f"{path}: line {number} has {len(cells)} labels but sequence {seq_path} has {seq_length} rows"
            )
        row = []
        for position, cell in enumerate(cells, start=1):
            label = _parse_label(cell)
            if label is None:
                raise InputError(f"{path}: line {number}, label {position}: '{cell}' is not an integer")
            if label < 0:
                raise InputError(f"{path}: line {number}, label {position}: '{cell}' is negative")
            row.append(label)
        labels.append(np.asarray(row, dtype=np.int64))
    return labels


def _parse_label(cell: str) -> int | None:
    """The integer written in ``cell`` (``3`` or an integral float such as ``3.0``), or None if it is not one."""
    try:
        return int(cell)
    except ValueError:
        pass
    try:
        value = float(cell)
    except ValueError:
        return None
    return int(value) if math.isfinite(value) and value.is_integer() else None


def _read_name_list(path: Path) -> list[str]:
    """The non-blank, non-comment lines of a names file."""
    return [line for _, line in _read_lines(path)]


def _describe(value: float) -> str:
    """'NaN', 'inf' or '-inf' for a non-finite float."""
    return "NaN" if math.isnan(value) else ("inf" if value > 0 else "-inf")
