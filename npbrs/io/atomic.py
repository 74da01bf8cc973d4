"""Atomic file writes: a file is replaced by its complete new contents or not at all.

The files npbrs writes for users to keep (demonstrations, tabular MDPs, skill libraries, every file of a run
directory) go through :func:`atomic_write`, so that a crash, a full disk or an interrupt mid-write never leaves a truncated file
where a good one was.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from npbrs.errors import InputError

__all__ = ["atomic_write"]


def atomic_write(path: str | os.PathLike, writer: Callable[[BinaryIO], object], *,
                 temporary: str | os.PathLike | None = None) -> None:
    """Write a file so that ``path`` holds either its old contents or the complete new file, never a part.

    ``writer(handle)`` writes the contents into a temporary file in the target's directory, open for binary
    writing (a writer that needs a file name, such as a netCDF library, may write to ``handle.name``
    instead); the file is then flushed and fsynced, renamed over ``path`` (``os.replace``, atomic within a
    file system), and the directory fsynced so that the rename itself survives a crash. On any failure the
    temporary file is removed and the exception propagates.

    Parameters
    ----------
    path : str or path-like
        Target file; its directory must exist and be writable.
    writer : callable
        Called once with the open temporary file.
    temporary : str or path-like, optional
        A fixed temporary file in the target's directory instead of a fresh unique one: for files with one
        writer (a run directory's), so that a killed write leaves one known partial file, which the next
        write of the same file replaces, rather than a new stray file per kill.

    Raises
    ------
    InputError
        The temporary file cannot be created (the directory is missing or unwritable).
    Exception
        Whatever ``writer``, the flush or the rename raises, unchanged.
    """
    target = Path(path)
    directory = target.parent
    try:
        if temporary is None:
            fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=f".{target.name}.", suffix=".tmp")
            os.close(fd)
        else:
            tmp_name = os.fspath(temporary)
            open(tmp_name, "wb").close()
    except OSError as err:
        raise InputError(f"{target}: cannot write to directory '{directory}' ({err.strerror or err})") from err
    try:
        with open(tmp_name, "wb") as handle:
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    finally:
        if os.path.exists(tmp_name):
            os.remove(tmp_name)
    _fsync_directory(directory)


def _fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (a no-op where directories cannot be opened or synced)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
