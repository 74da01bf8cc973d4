"""Tabular MDPs given as successor arrays, so that large factored domains fit in memory.

``next_state[s, a, b]`` is the b-th possible successor of taking action a in state s and ``prob[s, a, b]`` its
probability (unused branches: probability 0, any valid state index); ``features[s, f]`` are the reward
features phi(s). The netCDF file format (variables ``next_state``, ``prob``, ``features`` with dims
(state, action, branch) and (state, feature)) is read and validated by :func:`load_mdp` and written by
:func:`save_mdp`. :func:`validate_demonstrations_fit` checks that a demonstrations Dataset (``state_index``,
``action``, ``length``) lives on an MDP, and :func:`gridworld` builds a small MDP for tests and examples.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from npbrs.errors import ConfigError, InputError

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

_PROB_TOL = 1e-6
_MDP_DIMS = {
    "next_state": ("state", "action", "branch"),
    "prob": ("state", "action", "branch"),
    "features": ("state", "feature"),
}


class TabularMDP(NamedTuple):
    """A discrete MDP as successor arrays.

    Attributes
    ----------
    next_state : int array (S, A, B)
    prob : float array (S, A, B), each (s, a) row sums to 1
    features : float array (S, F), reward features phi(s)
    """

    next_state: np.ndarray
    prob: np.ndarray
    features: np.ndarray

    @property
    def num_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def num_features(self) -> int:
        return int(self.features.shape[1])


def _first(bad: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(bad)[0])


def validate_mdp(mdp: TabularMDP, source: str = "mdp") -> TabularMDP:
    """Check a tabular MDP and return it with canonical dtypes (int32 successors, float64 arrays).

    Checks: ``next_state`` and ``prob`` are (S, A, B) of the same shape with S, A, B >= 1; ``features``
    is (S, F); ``next_state`` is integer with values in [0, S); ``prob`` is finite, >= 0 and every (s, a)
    row sums to 1 within 1e-6; ``features`` is finite.

    Raises
    ------
    InputError
        Naming ``source``, the variable and the first offending index.
    """
    next_state, prob, features = (np.asarray(x) for x in mdp)
    if next_state.ndim != 3 or min(next_state.shape, default=0) < 1:
        raise InputError(f"{source}: variable 'next_state' must have shape (state, action, branch) with "
                         f"every size >= 1, got shape {next_state.shape}")
    if prob.shape != next_state.shape:
        raise InputError(f"{source}: variable 'prob' has shape {prob.shape}, but 'next_state' has "
                         f"{next_state.shape}; both are (state, action, branch)")
    num_states = next_state.shape[0]
    if features.ndim != 2 or features.shape[0] != num_states:
        raise InputError(f"{source}: variable 'features' must have shape (state={num_states}, feature), "
                         f"got shape {features.shape}")
    if not np.issubdtype(next_state.dtype, np.integer):
        raise InputError(f"{source}: variable 'next_state' must hold integers, got dtype {next_state.dtype}")
    bad = (next_state < 0) | (next_state >= num_states)
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable 'next_state' at (state, action, branch)={idx} is "
                         f"{next_state[idx]}, outside the states [0, {num_states})")
    if not np.issubdtype(prob.dtype, np.number) or np.iscomplexobj(prob):
        raise InputError(f"{source}: variable 'prob' must be real numbers, got dtype {prob.dtype}")
    prob = prob.astype(np.float64)
    for bad, what in ((~np.isfinite(prob), "is not finite"), (prob < 0, "is negative")):
        if bad.any():
            idx = _first(bad)
            raise InputError(f"{source}: variable 'prob' at (state, action, branch)={idx} {what} "
                             f"({prob[idx]})")
    totals = prob.sum(axis=2)
    bad = np.abs(totals - 1.0) > _PROB_TOL
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable 'prob' at (state, action)={idx} sums to {float(totals[idx])!r} over "
                         f"the branches, not 1 (tolerance {_PROB_TOL})")
    if not np.issubdtype(features.dtype, np.number) or np.iscomplexobj(features):
        raise InputError(f"{source}: variable 'features' must be real numbers, got dtype {features.dtype}")
    features = features.astype(np.float64)
    bad = ~np.isfinite(features)
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable 'features' at (state, feature)={idx} is not finite "
                         f"({features[idx]})")
    return TabularMDP(next_state.astype(np.int32), prob, features)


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


def _integer_steps(values: np.ndarray, valid: np.ndarray, name: str, upper: int, what: str, source: str):
    """The valid entries of ``values`` as int32 (0 elsewhere), checked to be integers in [0, upper)."""
    if not (np.issubdtype(values.dtype, np.integer) or np.issubdtype(values.dtype, np.floating)):
        raise InputError(f"{source}: variable {name!r} must hold integers, got dtype {values.dtype}")
    filled = np.where(valid, values, 0)
    bad = valid & ~np.isfinite(filled.astype(np.float64))
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable {name!r} at (trajectory, time)={idx} is {values[idx]}, "
                         f"inside the trajectory's length")
    bad = valid & (filled != np.round(filled))
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable {name!r} at (trajectory, time)={idx} is {values[idx]}, not an "
                         f"integer")
    bad = valid & ((filled < 0) | (filled >= upper))
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable {name!r} at (trajectory, time)={idx} is {values[idx]}, "
                         f"outside the {what} [0, {upper}) of the MDP")
    return filled.astype(np.int32)


def validate_demonstrations_fit(ds, mdp: TabularMDP, source: str = "demonstrations"):
    """Check that a discrete demonstrations Dataset lives on ``mdp`` and return its arrays.

    Reads ``state_index`` (trajectory, time), ``action`` (trajectory, time) and ``length`` (trajectory);
    steps at or beyond a trajectory's length are padding and may hold anything.

    Returns
    -------
    state : int32 (N, T)
        State indices, 0 at padded steps.
    action : int32 (N, T)
        Actions, 0 at padded steps.
    mask : bool (N, T)
        True at the steps inside each trajectory's length.

    Raises
    ------
    InputError
        Naming ``source``, the variable and the first offending (trajectory, time): a missing variable,
        wrong dims, a length outside [0, T], a non-integer or non-finite step, a state outside [0, S) or an
        action outside [0, A).
    """
    dims = {"state_index": ("trajectory", "time"), "action": ("trajectory", "time"), "length": ("trajectory",)}
    for name, want in dims.items():
        if name not in ds.variables:
            hint = " (a discrete-domain emission needs state indices, not continuous states)" if (
                name == "state_index" and "state" in ds.variables) else ""
            raise InputError(f"{source}: variable {name!r} is missing{hint}")
        if ds[name].dims != want:
            raise InputError(f"{source}: variable {name!r} has dims {ds[name].dims}, expected {want}")
    num_traj, num_steps = ds["state_index"].shape
    if ds["action"].shape != (num_traj, num_steps):
        raise InputError(f"{source}: variable 'action' has shape {ds['action'].shape}, but 'state_index' "
                         f"has {(num_traj, num_steps)}")
    length = np.asarray(ds["length"].values)
    if not (np.issubdtype(length.dtype, np.integer) or np.issubdtype(length.dtype, np.floating)):
        raise InputError(f"{source}: variable 'length' must hold integers, got dtype {length.dtype}")
    finite = np.isfinite(length.astype(np.float64))
    clean = np.where(finite, length, 0)
    bad = ~finite | (clean < 0) | (clean > num_steps) | (clean != np.round(clean))
    if bad.any():
        idx = _first(bad)
        raise InputError(f"{source}: variable 'length' at trajectory={idx[0]} is {length[idx]}, not an "
                         f"integer in [0, {num_steps}] (the time dimension)")
    mask = np.arange(num_steps)[None, :] < clean.astype(np.int64)[:, None]
    state = _integer_steps(np.asarray(ds["state_index"].values), mask, "state_index", mdp.num_states,
                           "states", source)
    action = _integer_steps(np.asarray(ds["action"].values), mask, "action", mdp.num_actions,
                            "actions", source)
    return state, action, mask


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
