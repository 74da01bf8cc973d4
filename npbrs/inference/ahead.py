"""Compiling a run's chunk of sweeps ahead, on a thread, while the chains' start is computed.

:func:`compile_ahead` is called by the run driver (:mod:`npbrs.inference.run`) before it computes the chains'
start; the driver joins the thread before the chunk's first call. docs/results/compile_ahead.md measures it.
"""

from __future__ import annotations

import threading
import time

import jax

__all__ = ["CompileAhead", "compile_ahead"]


class CompileAhead(threading.Thread):
    """Compiles the chunk of sweeps (:func:`_make_chunk`) for the run's shapes on a thread while the main thread
    computes the chains' start (the agglomerative or fitted start: seconds of fits and their own compiles), so
    that on two cores the two overlap. XLA compiles without the GIL. The chunk's first call then finds the
    executable in JAX's caches (its first call took 0.01-2.7 s instead of 23-29 s, the persistent cache
    untouched); ``seconds`` is the compile's wall time (None if it failed: the first call then compiles as it
    always did). The draws are the same either way: one program, compiled earlier."""

    def __init__(self, jitted, args, x64: bool):
        super().__init__(name="npbrs-compile-ahead", daemon=True)
        self.jitted, self.args, self.x64, self.seconds = jitted, args, x64, None

    def run(self):
        try:
            t0 = time.perf_counter()
            with jax.enable_x64(self.x64):  # the caller's precision (a context of its thread, not inherited)
                self.jitted.lower(*self.args).compile()
            self.seconds = time.perf_counter() - t0
        except Exception:  # noqa: BLE001 (an optimisation only: the first call compiles instead)
            return


def compile_ahead(chunk_fn, chain_keys, states, data):
    """Start compiling the chunk for states and keys of these shapes (:class:`CompileAhead`), or None: for a
    chunk this process has compiled already (a second run of an equal sampler, :mod:`npbrs.inference.programs`),
    a chunk function without its jitted program (tests replace it), and, to be conservative, in a process
    without a persistent compilation cache (one that did not call :func:`npbrs._jaxsetup.configure_jax`: the
    command line and the scripts always do)."""
    jitted, sharding = getattr(chunk_fn, "jitted", None), getattr(chunk_fn, "chain_sharding", None)
    if jitted is None or not jax.config.jax_compilation_cache_dir:
        return None
    try:
        if jitted._cache_size():
            return None
    except AttributeError:
        pass

    def spec(x):
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding, weak_type=getattr(x, "weak_type", False))

    states_spec = jax.tree.map(spec, states) if sharding is not None else states
    keys_spec = spec(chain_keys) if sharding is not None else jax.ShapeDtypeStruct(chain_keys.shape,
                                                                                  chain_keys.dtype)
    # start 0 and n 1 as Python ints, as the loop passes them (weak-typed scalars: one program for every chunk)
    thread = CompileAhead(jitted, (states_spec, keys_spec, 0, 1, data), bool(jax.config.jax_enable_x64))
    thread.start()
    return thread
