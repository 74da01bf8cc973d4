"""Tabular MDPs given as successor arrays, the discrete transition model the reward emissions plan on.

``next_state[s, a, b]`` is the b-th possible successor of taking action a in state s and ``prob[s, a, b]`` its
probability (unused branches: probability 0, any valid state index); ``features[s, f]`` are the reward
features phi(s). Successor arrays keep large factored domains in memory: a state has few likely
successors, so B is small where a dense (S, A, S) array would not fit.

:func:`validate_mdp` checks an MDP and gives it canonical dtypes; :func:`validate_demonstrations_fit` checks
that a discrete demonstrations Dataset (``state_index``, ``action``, ``length``) lives on an MDP. The model
layer owns the type; the domains build MDPs (:mod:`npbrs.domains.tabular` reads and writes them as netCDF).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from npbrs.errors import InputError

__all__ = ["TabularMDP", "validate_demonstrations_fit", "validate_mdp"]

_PROB_TOL = 1e-6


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
