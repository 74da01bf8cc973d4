"""Tabular MDPs learned from users' own discrete demonstrations: no simulator, no MDP file.

**Discrete demonstrations** (``state_index``, ``action``, ``length``, no MDP file):
:func:`learned_tabular_mdp` learns the tabular model by counting: P(s' | s, a) = n(s, a, s') / n(s, a), the
maximum-likelihood estimate from the observed transitions. A state-action pair never observed stays in
place (P(s | s, a) = 1): the demonstrations say nothing of it, and a self-loop neither invents a route nor
rewards the unknown. States are 0..S-1 with S the ``num_states`` attribute where the file has one, else the
largest index + 1; actions likewise (``num_actions``). Features are one-hot of the states (phi(s) = e_s)
unless given: the file's ``features`` variable (phi(s_t) at every step; the same state must have the same
features wherever it is visited; never-visited states get zeros), and/or a callable mapping the state
indices (S,) to features (S, F').

The file's options and checks are shared with the continuous models (:mod:`npbrs.domains.demonstration_files`):
at least :func:`~npbrs.domains.demonstration_files.min_transitions` transitions (5 per action, and 20 in all).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from npbrs.domains.demonstration_files import (_check_count, _feature_option, _file_features, _num_actions,
                                               load_feature_callable)
from npbrs.errors import ConfigError, InputError
from npbrs.model.dynamics import transitions_from_dataset
from npbrs.model.mdp import TabularMDP
from npbrs.plugins import one_line

__all__ = ["learned_tabular_mdp"]


def learned_tabular_mdp(ds: xr.Dataset, *, features: str = "auto", source: str = "demonstrations",
                        option: str = "--features") -> tuple[TabularMDP, dict]:
    """The tabular MDP of discrete demonstrations, counted from their transitions (module docstring).

    Parameters
    ----------
    ds : xarray.Dataset
        ``state_index``, ``action``, ``length``; optionally ``features`` (trajectory, time, feature) and the
        attributes ``num_states``, ``num_actions``.
    features : "auto", "onehot" or "package.module:function"
        The callable maps state indices int (S,) to features (S, F').
    source, option : str
        What error messages call the data and the features option.

    Returns
    -------
    mdp : TabularMDP
        ``next_state`` (S, A, B), ``prob`` (S, A, B) with B the most distinct successors seen of one
        (state, action); ``features`` (S, F).
    description : dict
        JSON-ready: states, actions, transitions, observed and unobserved (state, action) pairs, features.
    """
    features = _feature_option(features, discrete=True, option=option)
    lengths = np.asarray(ds["length"].values)
    mask = np.arange(ds.sizes["time"])[None, :] < lengths[:, None]
    state = np.asarray(ds["state_index"].values)
    action = np.asarray(ds["action"].values)
    for name, values in (("state_index", state), ("action", action)):
        if not np.issubdtype(values.dtype, np.integer):
            raise InputError(f"{source}: variable {name!r} has dtype {values.dtype}; npbrs needs discrete "
                             f"{'states' if name == 'state_index' else 'actions'} (integer indices)")
    num_actions = _num_actions(ds, action[mask], source)
    largest = int(state[mask].max())
    num_states = largest + 1
    if "num_states" in ds.attrs:
        given = ds.attrs["num_states"]
        if isinstance(given, (bool, np.bool_)) or not isinstance(given, (int, np.integer)) or given <= largest:
            raise InputError(f"{source}: attribute 'num_states' must be an integer above every state_index "
                             f"(the largest is {largest}), got {given!r}")
        num_states = int(given)
    found = int(mask[:, 1:].sum())
    _check_count(found, num_actions, source)
    s, a, s_next = transitions_from_dataset(ds, num_states, num_actions)
    pair = s * num_actions + a
    keys, counts = np.unique(pair * num_states + s_next, return_counts=True)
    key_pair, key_next = np.divmod(keys, num_states)
    per_pair = np.bincount(key_pair, minlength=num_states * num_actions)
    width = int(per_pair.max())
    # the b-th successor of a pair: its distinct next states in increasing order
    start = np.concatenate([[0], np.cumsum(per_pair)[:-1]])
    branch = np.arange(len(keys)) - start[key_pair]
    self_loop = np.repeat(np.arange(num_states), num_actions)
    next_state = np.repeat(self_loop[:, None], width, axis=1)
    prob = np.zeros((num_states * num_actions, width))
    next_state[key_pair, branch] = key_next
    prob[key_pair, branch] = counts / np.bincount(key_pair, weights=counts,
                                                  minlength=num_states * num_actions)[key_pair]
    unseen = per_pair == 0
    prob[unseen, 0] = 1.0
    phi, names = _discrete_features(ds, features, num_states, mask, source, option)
    mdp = TabularMDP(next_state.reshape(num_states, num_actions, width).astype(np.int32),
                     prob.reshape(num_states, num_actions, width), phi)
    description = {
        "kind": "discrete: transition counts of the demonstrations (unobserved pairs stay in place)",
        "num_states": num_states, "num_actions": num_actions, "transitions": found,
        "observed_pairs": int((~unseen).sum()), "unobserved_pairs": int(unseen.sum()),
        "features": {"names": names, "option": features,
                     "file_features": "features" in ds.data_vars,
                     "onehot": features == "onehot" or (features == "auto" and "features" not in ds.data_vars),
                     **({"callable": features} if ":" in features else {})},
    }
    return mdp, description


def _discrete_features(ds, features, num_states, mask, source, option) -> tuple[np.ndarray, list[str]]:
    """phi (S, F) of discrete demonstrations and the features' names (module docstring)."""
    phi_file, names = _file_features(ds, source)
    parts, all_names = [], []
    if phi_file is not None:
        state = np.asarray(ds["state_index"].values)[mask]
        rows = phi_file[mask]
        table = np.zeros((num_states, rows.shape[1]))
        table[state] = rows
        differ = ~np.isclose(table[state], rows).all(axis=1)
        if differ.any():
            where = np.argwhere(mask)[int(np.flatnonzero(differ)[0])]
            raise InputError(f"{source}: variable 'features' differs between visits of state "
                             f"{int(state[differ][0])} (first at trajectory {int(where[0])}, time {int(where[1])}); "
                             "features of discrete states must be a function of the state")
        parts.append(table)
        all_names += names
    if features == "onehot" or (features == "auto" and phi_file is None):
        parts.append(np.eye(num_states))
        all_names += [f"state={s}" for s in range(num_states)]
    elif ":" in features:
        fn = load_feature_callable(features, option)
        index = np.arange(num_states)
        try:
            out = fn(index)
        except Exception as exc:  # noqa: BLE001 - the user's function failing is the user's
            raise ConfigError(f"{option} {features!r} fails on the state indices (shape ({num_states},)): "
                              f"{type(exc).__name__}: {one_line(exc)}") from None
        out = np.asarray(out, dtype=np.float64)
        if out.ndim == 1 and out.shape[0] == num_states:
            out = out[:, None]
        if out.ndim != 2 or out.shape[0] != num_states:
            raise ConfigError(f"{option} {features!r} returned shape {out.shape} for the {num_states} state "
                              f"indices; it must map states ({num_states},) to features ({num_states}, F)")
        bad = ~np.isfinite(out).all(axis=1)
        if bad.any():
            raise ConfigError(f"{option} {features!r} returned NaN or infinite features at state "
                              f"{int(np.flatnonzero(bad)[0])}")
        parts.append(out)
        all_names += [f"{features}[{j}]" for j in range(out.shape[1])]
    return np.concatenate(parts, axis=1), all_names
