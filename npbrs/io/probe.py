"""Reading a netCDF file completely in another process, with a time limit (see :func:`npbrs.io.probe_netcdf`).

Some damaged HDF5 files send the library into an endless loop when an attribute is read. The file is therefore
read first in a child process, which is killed when it has not finished in time. Two ways to get the child:

- :func:`fork_probe` forks this process. That is cheapest for a small process (a command line that has just
  started: about 40 ms), but the cost of a fork grows with the memory the process maps, and the child's first
  writes copy pages: in a process of 1 GB (a notebook or a test worker after a few runs) a probe takes 0.1 to
  0.3 s, and every later file pays it again.
- :func:`server_probe` asks a small reader process, started once per process with the same Python (it imports
  xarray, under a second), to fork a child for each file. Each probe then costs what it costs a fresh process,
  and the large process never forks while its threads (JAX's) hold locks. A reader whose child did not finish
  in time is killed with the child; the next probe starts a new one.

Both return whether the child finished within the limit; what the child found is not reported (the caller reads
the file itself, so that a readable file's errors come with their own messages).
"""

from __future__ import annotations

import atexit
import os
import select
import signal
import subprocess
import sys
import threading
import time

__all__ = ["SERVER_ABOVE", "fork_probe", "resident_bytes", "server_probe"]

#: resident memory (bytes) above which :func:`npbrs.io.probe_netcdf` uses the reader process instead of a fork
SERVER_ABOVE = 512 * 2**20

#: seconds the reader process may take to start (import xarray), not counted in a file's time limit
START_TIMEOUT = 300.0

_READER_CODE = r"""
import os, sys
os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
import h5netcdf
import xarray as xr
xr.backends.list_engines()  # found once here, not in every child
out = sys.stdout.buffer
out.write(b"ready\n"); out.flush()
for line in sys.stdin.buffer:
    path = os.fsdecode(bytes.fromhex(line.decode("ascii").strip()))
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            with xr.open_dataset(path, engine="h5netcdf") as opened:
                opened.load()
            status = 0
        finally:
            os._exit(status)
    os.waitpid(pid, 0)
    out.write(b"done\n"); out.flush()
"""


def resident_bytes() -> int:
    """This process's resident memory in bytes (0 where the system does not say)."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def fork_probe(path: str | os.PathLike, limit: float) -> bool:
    """Read ``path`` in a forked child of this process; False if it had not finished after ``limit`` seconds
    (then it is killed)."""
    import warnings

    import xarray as xr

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
            return True
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return False
        time.sleep(0.005)


class _Reader:
    """The reader process: one line in (the file's path, hex-encoded), one line out when its child ended."""

    def __init__(self):
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self._registered = False
        self._unavailable = False  # a reader could not be started: this process forks itself from then on

    def _start(self) -> subprocess.Popen | None:
        try:
            proc = subprocess.Popen([sys.executable, "-P", "-c", _READER_CODE], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError:  # no interpreter to start (an embedded Python)
            self._unavailable = True
            return None
        if not self._registered:
            atexit.register(self.close)
            self._registered = True
        ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT)
        if not ready or proc.stdout.readline() != b"ready\n":  # no xarray there, or it did not start
            self._kill(proc)
            self._unavailable = True
            return None
        return proc

    @staticmethod
    def _kill(proc: subprocess.Popen) -> None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the reader and the child it forked
        except (ProcessLookupError, PermissionError):
            proc.kill()
        proc.wait()
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()
            except OSError:  # a path still buffered for a reader that is gone
                pass

    def probe(self, path: str | os.PathLike, limit: float) -> bool | None:
        """True: read within ``limit`` seconds; False: not (the reader is killed); None: no reader to ask."""
        with self._lock:
            if self._unavailable:
                return None
            if self._proc is not None and self._proc.poll() is not None:  # it died: its pipes closed, a new one
                self._kill(self._proc)
                self._proc = None
            if self._proc is None:
                self._proc = self._start()
            proc = self._proc
            if proc is None:
                return None
            try:
                proc.stdin.write(os.fsencode(os.path.abspath(path)).hex().encode("ascii") + b"\n")
                proc.stdin.flush()
            except (BrokenPipeError, OSError):
                self._kill(proc)
                self._proc = None
                return None
            ready, _, _ = select.select([proc.stdout], [], [], limit)
            if ready and proc.stdout.readline() == b"done\n":
                return True
            self._kill(proc)  # still reading, or the reader died: start afresh next time
            self._proc = None
            return None if ready else False

    def close(self) -> None:
        with self._lock:
            proc, self._proc = self._proc, None
        if proc is None:
            return
        proc.stdin.close()  # the reader's loop ends
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._kill(proc)
            return
        proc.stdout.close()


_READER = _Reader()


def server_probe(path: str | os.PathLike, limit: float) -> bool:
    """Read ``path`` in a child of the reader process; False if it had not finished after ``limit`` seconds.
    Where no reader process can be started, falls back to :func:`fork_probe`."""
    finished = _READER.probe(path, limit)
    return fork_probe(path, limit) if finished is None else finished
