"""Local Minari datasets as demonstrations (optional extra ``gym``).

A Minari dataset (https://minari.farama.org) stores episodes of a Gymnasium environment: episode i has
``observations`` o_0..o_{T_i} (T_i + 1 rows) and ``actions`` a_0..a_{T_i - 1} (T_i rows). It becomes a
demonstrations file (:mod:`npbrs.io`) with

- ``state[i, t]`` = flatten(o_t) for t < T_i and ``final_state[i]`` = flatten(o_{T_i}), flattened as
  :func:`npbrs.domains.gym.flatten_observations` does (``Box`` row-major, ``Discrete`` one-hot, ``Dict``
  and ``Tuple`` parts concatenated; image observations of more than
  :data:`npbrs.domains.gym.MAX_STATE_DIM` values are refused);
- ``action[i, t]`` = a_t - start of the ``Discrete`` action space (other action spaces are refused);
- ``reward``, and ``length[i]`` = T_i, the episodes padded to the longest.

Where the dataset is found (:func:`resolve_dataset`): ``source`` is a dataset directory (the folder holding
``data/``, or the ``data/`` folder itself, with ``metadata.json`` and the episode file), or a dataset id
(``namespace/name-v0``) under ``$MINARI_DATASETS_PATH`` (Minari's default ``~/.minari/datasets`` when the
variable is unset), the directory being tried first. Nothing is ever downloaded.

The result has no ``domain`` attribute and is segmented like any continuous demonstrations. A Minari
dataset carries no skill labels, so there is no ``true_skill``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.domains.gym import discrete_actions, flat_dimension, flatten_observations, state_names
from npbrs.errors import ConfigError, InputError
from npbrs.io import save_demonstrations, validate_demonstrations

__all__ = ["import_minari", "read_minari", "resolve_dataset"]


def _datasets_root() -> Path:
    """Minari's local datasets folder: $MINARI_DATASETS_PATH, else ~/.minari/datasets (as minari resolves it)."""
    root = os.environ.get("MINARI_DATASETS_PATH")
    return Path(root) if root else Path.home() / ".minari" / "datasets"


def resolve_dataset(source: str | os.PathLike) -> Path:
    """The ``data`` folder of a local Minari dataset named by a directory or an id (module docstring).

    Raises
    ------
    InputError
        Neither a dataset directory nor a local dataset id.
    """
    path = Path(source)
    candidates = [path / "data", path]
    if not path.is_absolute():
        candidates += [_datasets_root() / path / "data"]
    for candidate in candidates:
        if (candidate / "metadata.json").is_file():
            return candidate
    root = os.environ.get("MINARI_DATASETS_PATH")
    where = f"MINARI_DATASETS_PATH={root}" if root else f"{_datasets_root()} (MINARI_DATASETS_PATH is unset)"
    raise InputError(f"--minari {source}: no local Minari dataset there (neither a dataset directory holding "
                     f"data/metadata.json nor a dataset id under {where}); npbrs does not download datasets")


def read_minari(source: str | os.PathLike) -> xr.Dataset:
    """Read a local Minari dataset of discrete actions into a demonstrations Dataset.

    Parameters
    ----------
    source : str or path-like
        A dataset directory or a dataset id (:func:`resolve_dataset`).

    Returns
    -------
    xarray.Dataset
        ``state`` (trajectory, time, state_dim) float64, ``final_state`` (trajectory, state_dim),
        ``action`` (trajectory, time) int64 counted from 0, ``reward`` (trajectory, time) float64,
        ``length`` (trajectory) int64, ``terminated``, ``truncated`` (trajectory) int8 (how each episode
        ended); coordinate ``state_dim`` of :func:`npbrs.domains.gym.state_names`; attributes ``source``
        ("minari"), ``dataset_id``, ``env_id`` (when the dataset names its environment), ``num_actions``,
        ``action_start``, ``episode_ids`` (comma-separated). No ``domain`` attribute.

    Raises
    ------
    ConfigError
        Minari is not installed.
    InputError
        No such dataset, an unreadable one, continuous or composite actions, observations that do not
        flatten to a state vector, an episode without steps or whose observations are not one row more
        than its actions.
    """
    try:
        import minari
    except ImportError as err:  # pragma: no cover - the extra is installed in CI
        raise ConfigError("Minari is not installed; install npbrs's extra with: pip install 'npbrs[gym]'") from err
    label = f"--minari {source}"
    data_path = resolve_dataset(source)
    try:
        dataset = minari.MinariDataset(str(data_path))
    except Exception as err:  # noqa: BLE001 - a damaged or foreign dataset is the user's file
        raise InputError(f"{label}: not a readable Minari dataset ({type(err).__name__}: {err})") from err
    num_actions, start = discrete_actions(dataset.action_space, label)
    obs_space = dataset.observation_space
    flat_dimension(obs_space, label)  # refuses images and spaces that do not flatten

    states, finals, actions, rewards, ends, ids = [], [], [], [], [], []
    try:
        episodes = list(dataset.iterate_episodes())
    except Exception as err:  # noqa: BLE001
        raise InputError(f"{label}: not a readable Minari dataset ({type(err).__name__}: {err})") from err
    if not episodes:
        raise InputError(f"{label}: the dataset has no episodes")
    for episode in episodes:
        steps = int(np.asarray(episode.actions).shape[0])
        if steps < 1:
            raise InputError(f"{label}: episode {episode.id} has no steps")
        obs = flatten_observations(obs_space, episode.observations, steps + 1) \
            if _rows(episode.observations) == steps + 1 else None
        if obs is None:
            raise InputError(f"{label}: episode {episode.id} has {_rows(episode.observations)} observations for "
                             f"{steps} actions, expected {steps + 1}")
        act = np.asarray(episode.actions)
        if act.dtype.kind not in "iu":
            if act.dtype.kind == "f" and np.all(np.isfinite(act)) and np.all(act == np.round(act)):
                act = act.astype(np.int64)
            else:
                raise InputError(f"{label}: episode {episode.id} has actions of dtype {act.dtype}, expected integers")
        act = act.reshape(steps).astype(np.int64) - start
        bad = np.flatnonzero((act < 0) | (act >= num_actions))
        if bad.size:
            raise InputError(f"{label}: episode {episode.id} has action {int(act[bad[0]]) + start} at step "
                             f"{int(bad[0])}, outside Discrete({num_actions}, start={start})")
        states.append(obs[:-1])
        finals.append(obs[-1])
        actions.append(act)
        rewards.append(np.asarray(episode.rewards, dtype=np.float64).reshape(steps))
        ends.append((bool(np.asarray(episode.terminations)[-1]), bool(np.asarray(episode.truncations)[-1])))
        ids.append(int(episode.id))

    lengths = np.asarray([a.shape[0] for a in actions], dtype=np.int64)
    n, steps_max = len(actions), int(lengths.max())
    state = np.zeros((n, steps_max, states[0].shape[1]))
    action = np.full((n, steps_max), -1, dtype=np.int64)
    reward = np.zeros((n, steps_max))
    for i in range(n):
        state[i, : lengths[i]] = states[i]
        action[i, : lengths[i]] = actions[i]
        reward[i, : lengths[i]] = rewards[i]
    dims = ("trajectory", "time")
    attrs = {"source": "minari", "dataset_id": str(dataset.spec.dataset_id), "num_actions": num_actions,
             "action_start": start, "episode_ids": ",".join(str(i) for i in ids)}
    env_spec = getattr(dataset.spec, "env_spec", None)
    if env_spec is not None and getattr(env_spec, "id", None):
        attrs["env_id"] = str(env_spec.id)
    ds = xr.Dataset(
        {
            "state": (dims + ("state_dim",), state),
            "final_state": (("trajectory", "state_dim"), np.stack(finals)),
            "action": (dims, action),
            "reward": (dims, reward),
            "length": (("trajectory",), lengths),
            "terminated": (("trajectory",), np.asarray([e[0] for e in ends], dtype=np.int8)),
            "truncated": (("trajectory",), np.asarray([e[1] and not e[0] for e in ends], dtype=np.int8)),
        },
        coords={"state_dim": state_names(obs_space)},
        attrs=attrs,
    )
    validate_demonstrations(ds, source=label)
    return ds


def _rows(observations) -> int:
    """The number of steps in an episode's observations (an array, or a Dict/Tuple of arrays)."""
    while isinstance(observations, (dict, list, tuple)):
        observations = next(iter(observations.values())) if isinstance(observations, dict) else observations[0]
    return int(np.asarray(observations).shape[0])


def import_minari(source: str | os.PathLike, out: str | os.PathLike | None = None) -> xr.Dataset:
    """:func:`read_minari`, and write the result to ``out`` (atomically, :func:`npbrs.io.save_demonstrations`)."""
    ds = read_minari(source)
    if out is not None:
        save_demonstrations(ds, out)
    return ds
