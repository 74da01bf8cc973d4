"""Compiled programs shared by the runs of one process.

A run traces and lowers its jitted chunk of sweeps before XLA compiles it (or fetches it from the persistent
compilation cache), and for a small problem tracing and lowering are most of a warm run's time: 8 s of a
tiny two-chain AR run, of which the cached compilation is 1.5 s. The jitted functions close over the run's
sampler (emission, truncation, moves), so each run made new ones and paid again. Here runs whose samplers
are equal *by value* get the same jitted function back, and JAX's own in-memory cache then skips tracing,
lowering and compilation for arguments of shapes it has seen: a loop over seeds, a resume in the same
process, or a sweep of many runs pays once.

Equality by value is a fingerprint (:func:`fingerprint`) of everything the traced program can read: the
classes and attributes of the sampler's configuration and emission, arrays by content hash, the user's
callables by identity. An object it cannot read (an attribute of an unknown kind) makes the run build its
own programs, as before. Only the last :data:`MAX_PROGRAMS` programs are kept, so a process that loops over
runs of many shapes keeps a bounded number of compiled programs (each holds memory maps; see the run
driver's note on pmap). Sharing changes no draw: the same program is the same computation. What the
fingerprint cannot see is code: a function of npbrs replaced at run time (a monkeypatched move, in a test)
is not traced into a program already shared; :func:`clear` forgets them.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import threading

import numpy as np

__all__ = ["MAX_PROGRAMS", "fingerprint", "shared", "restore", "clear"]

#: how many jitted functions (each with its compiled programs) the process keeps between runs (a run uses
#: two, its chunk of sweeps and its initialisation)
MAX_PROGRAMS = 8

_lock = threading.Lock()
_programs: "collections.OrderedDict[tuple, object]" = collections.OrderedDict()


#: the modules whose objects are read attribute by attribute (their state is in ``vars()`` or ``__slots__``)
_READABLE = ("npbrs.", "numpyro.", "jax.")


class _Unknown(Exception):
    pass


def fingerprint(obj):
    """A hashable value equal for objects that trace to the same program (raises ``TypeError`` when ``obj``
    holds something that cannot be read, such as an open file)."""
    try:
        return _fp(obj, 0, set())
    except _Unknown as exc:
        raise TypeError(f"cannot fingerprint {exc}") from None


def _fp(obj, depth, seen):
    if depth > 12:
        raise _Unknown("a structure nested more than 12 levels")
    if isinstance(obj, float):
        return ("float", obj.hex())  # -0.0 apart from 0.0 (they trace to different constants)
    if obj is None or isinstance(obj, (bool, int, complex, str, bytes)):
        return (type(obj).__name__, obj)
    if isinstance(obj, np.dtype):
        return ("dtype", str(obj))
    if isinstance(obj, np.generic):
        return ("np", str(obj.dtype), np.asarray(obj).tobytes())
    if _is_array(obj):
        a = np.asarray(obj)
        digest = hashlib.blake2b(np.ascontiguousarray(a).tobytes(), digest_size=16).hexdigest()
        return ("array", type(obj).__name__, a.shape, str(a.dtype), digest)
    key = id(obj)
    if key in seen:
        raise _Unknown(f"a reference cycle through {type(obj).__name__}")
    seen = seen | {key}
    if isinstance(obj, (tuple, list)):
        return (type(obj).__qualname__, tuple(_fp(x, depth + 1, seen) for x in obj))
    if isinstance(obj, dict):
        return ("dict", tuple(sorted(((repr(k), _fp(v, depth + 1, seen)) for k, v in obj.items()))))
    if isinstance(obj, (frozenset, set)):
        return ("set", tuple(sorted(repr(_fp(x, depth + 1, seen)) for x in obj)))
    if callable(obj):
        # functions (and callable objects) by identity: the same object computes the same thing (the cache
        # keeps it alive, so its id is not reused while the entry exists)
        return ("callable", getattr(obj, "__qualname__", type(obj).__qualname__), id(obj))
    cls = type(obj)
    if not (cls.__module__ or "").startswith(_READABLE):
        # an object of another library (a C extension's, say) may keep its state where vars() cannot see it
        raise _Unknown(f"an object of type {_qual(cls)}")
    if dataclasses.is_dataclass(obj):
        fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        extra = {k: v for k, v in vars(obj).items() if k not in fields} if hasattr(obj, "__dict__") else {}
        return (_qual(cls), _fp({**fields, **extra}, depth + 1, seen))
    if hasattr(obj, "__dict__") or hasattr(cls, "__slots__"):
        state = dict(vars(obj)) if hasattr(obj, "__dict__") else {}
        for slot in getattr(cls, "__slots__", ()):
            if hasattr(obj, slot):
                state[slot] = getattr(obj, slot)
        return (_qual(cls), _fp(state, depth + 1, seen))
    raise _Unknown(f"an object of type {_qual(cls)}")


def _qual(cls) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _is_array(obj) -> bool:
    if isinstance(obj, np.ndarray):
        return True
    mod = type(obj).__module__ or ""
    return mod.startswith("jax") and hasattr(obj, "shape") and hasattr(obj, "dtype") and hasattr(obj, "__array__")


def shared(name: str, parts: tuple, build):
    """The program ``name`` for ``parts`` (objects fingerprinted by value): built by ``build()`` the first time
    and returned from the cache while it is among the :data:`MAX_PROGRAMS` most recently used. Where
    ``parts`` cannot be fingerprinted, ``build()`` every time."""
    import jax

    try:
        key = (name, fingerprint(parts), bool(jax.config.jax_enable_x64), jax.local_device_count())
    except TypeError:
        return build()
    with _lock:
        if key in _programs:
            _programs.move_to_end(key)
            return _programs[key][0]
    program = build()
    with _lock:
        # the parts ride along so the callables whose ids are in the key stay alive with the entry
        _programs[key] = (program, parts)
        while len(_programs) > MAX_PROGRAMS:
            _programs.popitem(last=False)
    return program


def restore(emission, description: dict):
    """``emission.restore(description)`` by one jitted program shared per emission (eagerly, an irl restore
    compiled about 50 tiny programs, one per operation of its policy solve)."""
    import jax

    return shared("restore", (emission,), lambda: jax.jit(emission.restore))(description)


def clear() -> None:
    """Forget every shared program (their compiled code goes when nothing else holds them)."""
    with _lock:
        _programs.clear()
