"""Guards of the run driver: option types, chains that go non-finite, and checkpoint files.

A chain *fails* at the first sweep whose recorded log joint, per-sequence log-likelihoods or
hyperparameters (alpha, gamma, kappa) are not all finite. From then on the chain is frozen: after every
chunk of sweeps its state is put back to the one it had before the chunk in which it failed, and its float
records from the failing sweep on are NaN (so a resumed run, which reads the records back from the
checkpoint, finds the same failure and freezes the same chain). The other chains are independent (vmapped,
separately keyed), so their draws are exactly those of a run without the failed chain's trouble; the run's
outputs (draws, z draws, segmentation, summary figures) are computed from the healthy chains only and the
summary lists every failed chain with its first bad sweep. A run whose every chain failed ends with
:class:`npbrs.errors.NumericalError` after writing its checkpoint, and so does an *exact* run (an emission whose
update is an exact conditional draw, no annealing) with any failed chain, unless the run's option
``drop_failed_chains`` (``--drop-failed-chains``) asks for the healthy chains' outputs: in an exact sampler a
chain that goes non-finite is a fault, not noise to be averaged away. Point fits and annealed runs drop such
chains with a warning.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import zipfile
from pathlib import Path

import numpy as np

from npbrs.errors import ConfigError, InputError
from npbrs.inference.record import FINITE_FIELDS

__all__ = ["check_config_types", "naming", "first_failures", "freeze_failed", "blank_failed_records", "read_checkpoint",
           "FINITE_RECORDS"]

#: the records that must stay finite in a healthy chain (defined with the record, :mod:`npbrs.inference.record`)
FINITE_RECORDS = FINITE_FIELDS


def check_config_types(cfg) -> None:
    """Check the type of every field of a RunConfig against its default's type.

    Booleans must be booleans; whole-number options (``chains``, ``sweeps``, ...) integers (not booleans,
    not floats); seconds (``time_limit``, ``checkpoint_every``) real numbers; paths strings; ``anneal`` a
    list of numbers and ``emission_options`` a table (dict) with string keys. ``mdp``, ``sweeps``,
    ``time_limit``, ``discount`` and ``holdout`` may be None (unset).

    Raises
    ------
    ConfigError
        Naming the option, the value given and the type expected.
    """
    optional = {"mdp", "sweeps", "time_limit", "discount", "holdout"}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if value is None and f.name in optional:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if f.name in ("time_limit", "discount"):
            default = 0.0
        if f.name == "sweeps":
            default = 0
        if f.name in ("mdp", "holdout"):
            default = ""
        if isinstance(default, bool):
            ok, want = isinstance(value, bool), "true or false"
        elif isinstance(default, int):
            ok, want = isinstance(value, int) and not isinstance(value, bool), "a whole number"
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            want = "a finite number"
        elif isinstance(default, str):
            ok, want = isinstance(value, str), "a string"
        elif isinstance(default, list):
            ok = isinstance(value, (list, tuple)) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            want = "a list of numbers"
        elif isinstance(default, dict):
            ok, want = isinstance(value, dict) and all(isinstance(k, str) for k in value), "a table of options"
        else:  # pragma: no cover - every RunConfig field has one of the types above
            continue
        if not ok:
            raise ConfigError(f"option '{f.name}' must be {want}, got {value!r} ({type(value).__name__})")


@contextlib.contextmanager
def naming(source):
    """Prefix ``source: `` to InputError and ConfigError messages raised inside that do not name it yet."""
    source = str(source)
    try:
        yield
    except (InputError, ConfigError) as err:
        message = str(err)
        if source in message:
            raise
        if message.startswith("demonstrations: "):  # the generic name of the data, replaced by the file's
            message = message[len("demonstrations: "):]
        raise type(err)(f"{source}: {message}") from None


def first_failures(records: dict) -> np.ndarray:
    """The first sweep (0-based, over all recorded sweeps) at which each chain went non-finite, or -1.

    ``records`` are the run's records, arrays (chain, sweep, ...); the keys of :data:`FINITE_RECORDS`
    that are present are checked. Since :func:`blank_failed_records` leaves NaN from the failing sweep on,
    the answer does not change as a frozen chain's later sweeps are appended.
    """
    chains, sweeps = np.shape(records["log_joint"])[:2]
    bad = np.zeros((chains, sweeps), bool)
    for name in FINITE_RECORDS:
        if name in records:
            values = np.asarray(records[name], dtype=np.float64).reshape(chains, sweeps, -1)
            bad |= ~np.isfinite(values).all(axis=2)
    return np.where(bad.any(axis=1), bad.argmax(axis=1), -1).astype(np.int64)


def freeze_failed(before, after, failed: np.ndarray):
    """``after`` with the chains flagged in ``failed`` (chain,) bool put back to their state in ``before``."""
    import jax
    import jax.numpy as jnp

    if not failed.any():
        return after
    flags = jnp.asarray(failed)

    def pick(b, a):
        return jnp.where(flags.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)

    return jax.tree.map(pick, before, after)


def blank_failed_records(records: dict, failed_at: np.ndarray) -> dict:
    """Float records of each failed chain set to NaN from its failing sweep on (integers are left as they are)."""
    out = {}
    for name, values in records.items():
        values = np.asarray(values)
        if np.issubdtype(values.dtype, np.floating) and (failed_at >= 0).any():
            values = values.copy()
            for c in np.flatnonzero(failed_at >= 0):
                values[c, failed_at[c]:] = np.nan
        out[name] = values
    return out


def read_checkpoint(path: Path, template_leaves: list) -> dict:
    """The arrays of a checkpoint file, checked against the sampler state it must restore.

    Never unpickles (``allow_pickle=False``). ``template_leaves`` are the leaves of the freshly built
    chain states; every ``state_i`` entry must exist with the same shape.

    Raises
    ------
    InputError
        The file is truncated or not a checkpoint, an entry is missing, or the state's shapes differ from
        the configuration's (the run directory's data or options were changed).
    """
    try:  # the handle is ours: np.load leaks its own when the zip directory is unreadable
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(f"{path}: unreadable checkpoint ({exc}); remove it to start the run again") from None
    missing = [k for k in ("sweeps_done", "wall", "z_draws", "rec_log_joint") if k not in arrays]
    missing += [f"state_{i}" for i in range(len(template_leaves)) if f"state_{i}" not in arrays]
    if missing:
        raise InputError(f"{path}: not a complete checkpoint (missing {', '.join(missing[:5])})")
    for i, leaf in enumerate(template_leaves):
        if tuple(arrays[f"state_{i}"].shape) != tuple(np.shape(leaf)):
            raise InputError(f"{path}: checkpoint entry 'state_{i}' has shape {arrays[f'state_{i}'].shape}, but "
                             f"the run's configuration and data give {tuple(np.shape(leaf))}; the demonstrations "
                             "or options changed since the checkpoint was written")
    return arrays
