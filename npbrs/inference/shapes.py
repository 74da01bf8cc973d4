"""Shape buckets: one compilation for a family of data sets, and the compiler's own counters.

XLA compiles the jitted sweep for every distinct array shape, and a sweep takes tens of seconds to compile,
so demonstrations of 480, 500 and 510 steps should not each pay for their own compilation. The run driver
pads the time axis of the demonstrations up to a *bucket* before the emission reads them; the padded
steps are unscored (``mask`` False), so they neither emit nor transition and the posterior is the
unpadded one. The draws themselves differ from an unpadded run's, because the random keys of backward
sampling are split per (padded) step.

Buckets are the numbers 2^k and 3 * 2^(k-1) (16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, ...),
starting at :data:`MIN_BUCKET`: about two per doubling, so a padded sequence is at most 1.5 times as long
as its data (500 steps: 512). The number of sequences is not padded: an empty sequence would still own
features and change the beta-process prior.

Compilation counters (:class:`CompileCounter`) read JAX's monitoring events: persistent-cache hits and
misses and the seconds spent in XLA's backend compiler, so a run can report what compilation cost it.
"""

from __future__ import annotations

import threading

import numpy as np
import xarray as xr

__all__ = ["MIN_BUCKET", "bucket_length", "pad_time", "CompileCounter"]

#: the smallest bucket: shorter data are padded to this many steps
MIN_BUCKET = 16


def bucket_length(steps: int, min_bucket: int = MIN_BUCKET) -> int:
    """The smallest bucket (2^k or 3 * 2^(k-1), at least ``min_bucket``) that holds ``steps`` steps."""
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    b = 1
    while b < min_bucket:
        b *= 2
    while True:
        if b >= steps:
            return b
        if b % 2 == 0 and b * 3 // 2 >= steps:
            return b * 3 // 2
        b *= 2


def pad_time(ds: xr.Dataset, steps: int) -> xr.Dataset:
    """``ds`` with every variable along ``time`` padded at the end to ``steps`` steps.

    Floats are padded with 0.0 and integers with -1, as :func:`npbrs.io.make_demonstrations` pads ragged
    trajectories; ``length`` is unchanged, so the new steps are padding that nothing reads.
    """
    T = ds.sizes.get("time", 0)
    if steps < T:
        raise ValueError(f"cannot pad {T} steps down to {steps}")
    if steps == T:
        return ds
    variables = {}
    for name, var in ds.data_vars.items():
        if "time" not in var.dims:
            variables[name] = var
            continue
        axis = var.dims.index("time")
        values = np.asarray(var.values)
        widths = [(0, 0)] * values.ndim
        widths[axis] = (0, steps - T)
        fill = -1 if np.issubdtype(values.dtype, np.integer) else (False if values.dtype == bool else 0.0)
        variables[name] = xr.Variable(var.dims, np.pad(values, widths, constant_values=fill), var.attrs)
    coords = {n: c for n, c in ds.coords.items() if "time" not in c.dims}
    return xr.Dataset(variables, coords=coords, attrs=ds.attrs)


class CompileCounter:
    """Process-wide counts of JAX compilations, from its monitoring events.

    ``snapshot()`` returns a dict (cache_hits, cache_misses, backend_compile_s, compiles, and ``programs``:
    per jitted function name, how many times it was compiled or fetched from the persistent cache and the
    seconds that took); the difference of two snapshots is what was compiled between them. The listeners are
    registered once per process.
    """

    _lock = threading.Lock()
    _counts = {"cache_hits": 0, "cache_misses": 0, "backend_compile_s": 0.0, "compiles": 0}
    _programs: dict = {}
    _registered = False

    @classmethod
    def _ensure(cls):
        with cls._lock:
            if cls._registered:
                return
            import jax

            def on_event(name, **_):
                if name == "/jax/compilation_cache/cache_hits":
                    cls._counts["cache_hits"] += 1
                elif name == "/jax/compilation_cache/cache_misses":
                    cls._counts["cache_misses"] += 1

            def on_duration(name, seconds, fun_name="?", **_):
                if name == "/jax/core/compile/backend_compile_duration":
                    cls._counts["backend_compile_s"] += float(seconds)
                    cls._counts["compiles"] += 1
                    count, total = cls._programs.get(fun_name, (0, 0.0))
                    cls._programs[fun_name] = (count + 1, total + float(seconds))

            jax.monitoring.register_event_listener(on_event)
            jax.monitoring.register_event_duration_secs_listener(on_duration)
            cls._registered = True

    @classmethod
    def snapshot(cls) -> dict:
        cls._ensure()
        return {**cls._counts, "programs": dict(cls._programs)}

    @staticmethod
    def since(before: dict, min_seconds: float = 0.5) -> dict:
        """What was compiled since snapshot ``before``; ``programs`` lists the functions whose compilations
        took ``min_seconds`` or more in all (name: {"count", "s"}), slowest first."""
        now = CompileCounter.snapshot()
        out = {k: (round(now[k] - before[k], 3) if isinstance(now[k], float) else now[k] - before[k])
               for k in now if k != "programs"}
        programs = {}
        for name, (count, seconds) in now["programs"].items():
            c0, s0 = before["programs"].get(name, (0, 0.0))
            if seconds - s0 >= min_seconds:
                programs[name] = {"count": count - c0, "s": round(seconds - s0, 3)}
        out["programs"] = dict(sorted(programs.items(), key=lambda kv: -kv[1]["s"]))
        return out
