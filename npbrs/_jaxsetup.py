"""Process-wide JAX settings for the command line, the scripts, the benchmarks and the tests.

:func:`prepare_environment` sets the environment variables JAX and XLA read when JAX is first imported (so
it must run before that import): the CPU platform, one XLA host device per core so that chains run in
parallel, XLA's backend optimisation level (:data:`OPTIMIZATION_LEVEL` unless told otherwise), and the
matplotlib backend. :func:`xla_flags` builds the ``XLA_FLAGS`` value alone, for a child process's
environment. :func:`configure_jax` then turns on float64 and the persistent compilation cache (compile time
dominates short runs; a warm cache cuts a fresh process's start several-fold) and starts the CPU backend with
one intra-op thread per device (:func:`start_cpu_backend`).
"""

import os
import re
import threading
from pathlib import Path
from typing import Literal

__all__ = ["OPTIMIZATION_LEVEL", "configure_jax", "prepare_environment", "start_cpu_backend",
           "xla_flags"]

_DEVICES = "xla_force_host_platform_device_count"
_LEVEL = "xla_backend_optimization_level"

#: XLA's backend (LLVM) optimisation level of npbrs's own processes: the command line, the scripts, the
#: benchmarks and a sweep's workers. Level 2 compiles a run's chunk of sweeps in about three quarters of the
#: CPU time of XLA's default 3 and runs it as fast (docs/results/compile_ahead.md, "optimisation level 2"); the draws differ
#: from level 3's in the last bits of the log likelihoods only. ``XLA_FLAGS`` naming a level wins.
OPTIMIZATION_LEVEL = 2


def xla_flags(flags: str = "", devices: int | None = None, optimization_level: int | None = None,
              replace_devices: bool = False) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with a host device count and a backend optimisation level.

    Each setting is appended only where ``flags`` does not set it already, so a user's own ``XLA_FLAGS``
    wins; with ``replace_devices`` the device count of ``flags`` is replaced instead (a task that holds a
    given number of CPUs, whatever its parent process had).

    Parameters
    ----------
    flags : str
        The flags to start from (``""``: none).
    devices : int, optional
        ``--xla_force_host_platform_device_count``: XLA host devices (None: leave as in ``flags``).
    optimization_level : int, optional
        ``--xla_backend_optimization_level`` (None: leave as in ``flags``, XLA's default when absent).
    replace_devices : bool
        Drop the device count of ``flags`` before adding ``devices``.

    Returns
    -------
    str
        The flags, separated by blanks, without leading or trailing blanks.
    """
    if devices is not None and replace_devices:
        kept = [f for f in flags.split() if not f.startswith(f"--{_DEVICES}")]
        flags = " ".join(kept + [f"--{_DEVICES}={devices}"])
    elif devices is not None and _DEVICES not in flags:
        flags += f" --{_DEVICES}={devices}"
    if optimization_level is not None and _LEVEL not in flags:
        # LLVM without its optimisation passes compiles several times faster and runs the same HLO; only
        # rounding differs (see tests/conftest.py)
        flags += f" --{_LEVEL}={optimization_level}"
    return flags.strip()


def prepare_environment(devices: int | Literal["cores"] | None = "cores",
                        optimization_level: int | None = OPTIMIZATION_LEVEL,
                        *, keep_flags: bool = True, mujoco_gl: str | None = None) -> None:
    """Set the environment JAX reads at its first import: CPU, host devices, optimisation level, backends.

    Sets ``JAX_PLATFORMS=cpu`` and ``MPLBACKEND=Agg`` (and ``MUJOCO_GL`` when given) unless already set, and
    ``XLA_FLAGS`` with :func:`xla_flags`. Call it before anything imports JAX: XLA reads its flags once.

    Parameters
    ----------
    devices : int, "cores" or None
        XLA host devices, so that chains run in parallel: ``"cores"`` one per CPU core (the command line),
        an int that many, None none added.
    optimization_level : int, optional
        XLA's backend optimisation level, added unless ``XLA_FLAGS`` sets one (default
        :data:`OPTIMIZATION_LEVEL`; None: XLA's own default, 3; the tests use 0: their problems are tiny,
        so compiling dominates them).
    keep_flags : bool
        Start from the ``XLA_FLAGS`` already set (default), or from none (a benchmark that times XLA's
        defaults).
    mujoco_gl : str, optional
        ``MUJOCO_GL`` (e.g. ``"egl"``, offscreen rendering), unless already set.
    """
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ.setdefault("MPLBACKEND", "Agg")
    if mujoco_gl is not None:
        os.environ.setdefault("MUJOCO_GL", mujoco_gl)
    count = (os.cpu_count() or 1) if devices == "cores" else devices
    before = os.environ.get("XLA_FLAGS", "") if keep_flags else ""
    flags = xla_flags(before, devices=count, optimization_level=optimization_level)
    if flags != before.strip() or not keep_flags:
        os.environ["XLA_FLAGS"] = flags


def configure_jax(enable_x64: bool = True, cache_dir: str | None = None) -> None:
    """Turn on float64 and JAX's persistent compilation cache.

    The cache lives in ``$NPBRS_CACHE_DIR`` or ``~/.cache/npbrs/jax`` unless ``cache_dir`` is given.
    """
    import jax

    jax.config.update("jax_enable_x64", enable_x64)
    # arrays a jitted function captures (data-dependent priors, MDP tables) reach XLA as arguments, never
    # as literals, whatever their size: computations of one shape then share one compilation
    jax.config.update("jax_embedded_constants_max_bytes", 0)
    path = Path(cache_dir or os.environ.get("NPBRS_CACHE_DIR") or Path.home() / ".cache" / "npbrs" / "jax")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        pass  # an unwritable home only costs compile time
    else:
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    start_cpu_backend()


def _host_devices(flags: str) -> int:
    """The host device count an ``XLA_FLAGS`` value asks for (XLA's default: 1)."""
    found = re.findall(rf"--{_DEVICES}=(\d+)", flags)
    return int(found[-1]) if found else 1


def start_cpu_backend() -> int | None:
    """Start JAX's CPU backend with one intra-op thread per host device where the process has fewer devices
    than CPUs: returns how many CPUs the start was narrowed to (None: nothing narrowed).

    XLA sizes the CPU client's intra-op thread pool once, at its start, by the CPUs the process may run on
    (at least one thread per device). Its reduction kernels split their work over that pool, and on a
    sweep's many small kernels the hand-offs cost more than they gain: a single-device highway sweep
    (16 x 500, irl) took 311-384 ms of CPU and 157-252 ms of wall time with two threads on two cores, and
    163-189 ms of both with one (docs/results/compile_ahead.md, "one intra-op thread per device"). So the
    backend is started while the calling thread may run on ``devices`` CPUs only; the threads XLA starts
    meanwhile inherit that, and every one of them (and the calling thread) gets the process's CPUs back
    at once. The pool's size stays; where its threads run is not restricted. A process with a device per
    CPU (the command line's default) is left as it is: on an idle machine large kernels (the drinks'
    lookahead trees) gain from the whole pool, and a process that asked for fewer devices than CPUs (a
    sweep's Ray task, given as many CPUs as chains) is one that shares the machine. Linux only;
    elsewhere, when the platform is not the CPU, or once a backend exists, nothing is done.
    """
    if not hasattr(os, "sched_setaffinity") or os.environ.get("JAX_PLATFORMS", "cpu") != "cpu":
        return None
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return None
    cpus = os.sched_getaffinity(0)
    devices = _host_devices(os.environ.get("XLA_FLAGS", ""))
    if devices >= len(cpus):
        return None
    tasks = "/proc/self/task"
    before = set(os.listdir(tasks))
    os.sched_setaffinity(0, set(sorted(cpus)[:devices]))  # pid 0: the calling thread only
    try:
        xla_bridge.backends()
    finally:
        for tid in (set(os.listdir(tasks)) - before) | {str(threading.get_native_id())}:
            try:
                os.sched_setaffinity(int(tid), cpus)
            except OSError:  # a thread that has ended meanwhile
                pass
    return devices
