"""Users' own time series as demonstrations: text files, one per sequence, and the mocap6 benchmark's folder.

:func:`import_sequences` reads one text file per sequence (one time step a row, one number a column) and,
optionally, a labels file; :func:`load_mocap6` reads a folder in the layout of the mocap6 benchmark. Both
return a demonstrations Dataset (:mod:`npbrs.io`) with ``state`` (N, T, D) and, with labels,
``true_skill``; every problem is an InputError naming the file and line.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.errors import InputError
from npbrs.io import make_demonstrations, save_demonstrations

__all__ = ["import_sequences", "load_mocap6"]

# A separator is a comma with optional blanks around it, or a run of blanks.
_SEPARATOR = re.compile(r"[ \t]*,[ \t]*|[ \t]+")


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
