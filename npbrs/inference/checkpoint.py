"""Checkpoints: everything a run needs to continue, as named arrays (no pickles).

Sweep t of chain c uses the key fold_in(chain_key_c, t), so the chains' states, the records so far and the
thinned draws are all a resumed run needs to produce exactly the draws of an uninterrupted one. The file
(``checkpoint.npz``) belongs to the run directory (:mod:`npbrs.inference.rundir`); this module packs and
unpacks it.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.inference import guards, rundir

__all__ = ["Sampled", "load", "save"]


class Sampled(NamedTuple):
    """What a run has produced so far (per chain, on the host).

    states : the chains' sampler states (leading axis chain)
    sweeps : sweeps done per chain
    records : {name: (chain, sweep, ...)} the per-sweep record (npbrs.inference.run._build_chunk)
    z_draws : (chain, zdraw, trajectory, time) the thinned draws of z
    theta_draws : list of (chain, thetadraw, ...) the thinned draws of the emission's described parameters
    wall : seconds of sampling so far, over every process that ran the chains
    """

    states: object
    sweeps: int
    records: dict
    z_draws: np.ndarray
    theta_draws: list
    wall: float


def save(out: Path, progress: Sampled) -> None:
    """Write ``progress`` as the run's checkpoint."""
    arrays = {f"state_{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(progress.states))}
    for k, v in progress.records.items():
        arrays[f"rec_{k}"] = v
    arrays["z_draws"] = progress.z_draws
    for i, x in enumerate(progress.theta_draws):
        arrays[f"theta_{i}"] = x
    arrays["sweeps_done"] = np.asarray(progress.sweeps)
    arrays["wall"] = np.asarray(progress.wall)
    rundir.write_checkpoint(out, arrays)


def load(out: Path, template_states) -> Sampled:
    """The run's checkpoint, its states shaped as ``template_states`` (checked by npbrs.inference.guards)."""
    arrays = guards.read_checkpoint(rundir.checkpoint_path(out), jax.tree.leaves(template_states))
    treedef = jax.tree.structure(template_states)
    states = jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"state_{i}"]) for i in range(treedef.num_leaves)])
    records = {k[4:]: v for k, v in arrays.items() if k.startswith("rec_")}
    thetas = [arrays[f"theta_{i}"] for i in range(sum(k.startswith("theta_") for k in arrays))]
    return Sampled(states, int(arrays["sweeps_done"]), records, arrays["z_draws"], thetas, float(arrays["wall"]))
