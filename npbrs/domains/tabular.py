"""Tabular MDPs as netCDF files, and a small gridworld MDP for tests and examples.

The MDP type itself, :class:`~npbrs.model.mdp.TabularMDP` (successor arrays ``next_state[s, a, b]``,
``prob[s, a, b]`` and reward features ``features[s, f]``), and its checks :func:`validate_mdp` and
:func:`validate_demonstrations_fit` belong to the model layer (:mod:`npbrs.model.mdp`), which plans on it;
they are re-exported here. The netCDF file format (variables ``next_state``, ``prob``, ``features`` with dims
(state, action, branch) and (state, feature)) is read and validated by :func:`load_mdp` and written by
:func:`save_mdp`, and :func:`gridworld` builds a small MDP for tests and examples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from npbrs.errors import ConfigError, InputError
from npbrs.model.mdp import TabularMDP, validate_demonstrations_fit, validate_mdp

__all__ = [
    "TabularMDP",
    "validate_mdp",
    "load_mdp",
    "save_mdp",
    "validate_demonstrations_fit",
    "gridworld",
    "GRID_ACTIONS",
]

#: gridworld actions in order: (row step, column step)
GRID_ACTIONS = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1)}

_MDP_DIMS = {
    "next_state": ("state", "action", "branch"),
    "prob": ("state", "action", "branch"),
    "features": ("state", "feature"),
}


def load_mdp(path) -> TabularMDP:
    """Read and validate a tabular MDP from a netCDF file.

    The file holds ``next_state`` (state, action, branch; integer), ``prob`` (state, action, branch) and
    ``features`` (state, feature), as written by :func:`save_mdp`.

    Raises
    ------
    InputError
        When the file is missing or unreadable, a variable is missing or has other dims, or
        :func:`validate_mdp` rejects the values.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such MDP file")
    from npbrs.io import read_netcdf

    ds = read_netcdf(path, str(path), "netCDF MDP file", mask_and_scale=False, decode_times=False)
    arrays = {}
    for name, dims in _MDP_DIMS.items():
        if name not in ds.variables:
            raise InputError(f"{path}: variable {name!r} is missing (an MDP file needs {', '.join(_MDP_DIMS)})")
        if ds[name].dims != dims:
            raise InputError(f"{path}: variable {name!r} has dims {ds[name].dims}, expected {dims}")
        arrays[name] = np.asarray(ds[name].values)
    return validate_mdp(TabularMDP(**arrays), source=str(path))


def save_mdp(mdp: TabularMDP, path) -> None:
    """Validate ``mdp`` and write it to ``path`` as netCDF (h5netcdf), atomically (:func:`npbrs.io.atomic_write`)."""
    import xarray as xr

    path = Path(path)
    mdp = validate_mdp(mdp, source=str(path))
    ds = xr.Dataset({name: (dims, np.asarray(getattr(mdp, name))) for name, dims in _MDP_DIMS.items()})
    from npbrs.io import atomic_write

    try:
        atomic_write(path, lambda handle: ds.to_netcdf(handle.name, engine="h5netcdf"))
    except OSError as err:
        raise InputError(f"{path}: could not write the MDP ({err.strerror or err})") from None


def gridworld(size: int = 5, slip: float = 0.0, features: str = "onehot") -> TabularMDP:
    """A size x size gridworld: state s = row * size + col, actions up, down, left, right (GRID_ACTIONS).

    A move into the border leaves the agent in place. With ``slip`` > 0 the agent moves in a uniformly
    random direction with probability ``slip`` (so the intended one with 1 - slip + slip / 4): B = 4
    branches, one per direction; with ``slip`` = 0 moves are deterministic and B = 1.

    Parameters
    ----------
    size : int >= 1
    slip : float in [0, 1]
    features : "onehot" (phi(s) = e_s, F = S) or "coords" (phi(s) = (row, col) / (size - 1), F = 2)
    """
    if size < 1 or not 0.0 <= slip <= 1.0 or features not in ("onehot", "coords"):
        raise ConfigError(f"gridworld: need size >= 1, slip in [0, 1] and features 'onehot' or 'coords'; "
                          f"got size={size}, slip={slip}, features={features!r}")
    rows, cols = np.divmod(np.arange(size * size), size)
    moves = np.array(list(GRID_ACTIONS.values()))
    new_rows = np.clip(rows[:, None] + moves[None, :, 0], 0, size - 1)
    new_cols = np.clip(cols[:, None] + moves[None, :, 1], 0, size - 1)
    moved = (new_rows * size + new_cols).astype(np.int32)
    num_actions = len(moves)
    if slip == 0.0:
        next_state = moved[:, :, None]
        prob = np.ones(next_state.shape)
    else:
        next_state = np.broadcast_to(moved[:, None, :], (size * size, num_actions, num_actions)).copy()
        prob = np.broadcast_to(slip / num_actions + (1.0 - slip) * np.eye(num_actions),
                               next_state.shape).copy()
    if features == "onehot":
        phi = np.eye(size * size)
    else:
        phi = np.stack([rows, cols], axis=1) / max(size - 1, 1)
    return TabularMDP(next_state, prob, phi)
