"""Demonstrations recorded from any Gymnasium environment with a discrete action space (optional extra ``gym``).

A recording drives the environment with the user's labelled skill policies, switching between them with a
sticky skill sequence, and writes what a demonstrations file holds (:mod:`npbrs.io`):

- the skills: z_0 uniform over the K policies; at every later step z_t = z_{t-1} with probability
  1 - ``switch_prob``, else one of the other K - 1 skills uniformly (the same process as the simulated
  domains, :func:`npbrs.domains.experts.simulate_switching`);
- the steps: o_0 = ``env.reset(seed=seed_i)``; a_t = pi_{z_t}(o_t) (the policy sees the environment's own
  observation, unflattened); o_{t+1} = ``env.step(a_t)``. An episode that terminates or is truncated by the
  environment after L_i < T steps ends there: its ``length`` is L_i and the steps beyond are padding
  (0.0 for floats, -1 for integers, as :func:`npbrs.io.make_demonstrations` pads);
- the states: ``state[i, t]`` = flatten(o_t) for t < L_i, and ``final_state[i]`` = flatten(o_{L_i}), the
  observation the last action led to (a learned dynamics model uses it as the last transition's successor).

Observations are flattened as :func:`gymnasium.spaces.flatten` does (:func:`flatten_observations`): a
``Box`` row-major, a ``Discrete`` or ``MultiDiscrete`` one-hot, ``MultiBinary`` as 0/1, ``Dict`` and
``Tuple`` spaces by concatenating their parts in the space's order. Spaces that do not flatten to a fixed
vector (``Text``, ``Graph``, ``Sequence``) and observations of more than :data:`MAX_STATE_DIM` values
(images) are refused: segment features extracted from them instead.

Reproducibility: one ``seed`` fixes everything npbrs draws. A numpy Generator seeded with it is split into
a stream for the skill sequences and a stream of per-episode environment seeds; episode i starts with
``env.reset(seed=seed_i)`` and the action space is seeded (``env.action_space.seed(seed)``) for policies
that sample from it. A policy that draws its own random numbers must seed itself.

The file has no ``domain`` attribute (npbrs has no model of the environment): it is segmented like any
continuous demonstrations (``npbrs run demos.nc --emission rhirl --dynamics learned``, or ``--emission ar``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError
from npbrs.io import validate_demonstrations
from npbrs.plugins import import_object

__all__ = [
    "MAX_STATE_DIM",
    "discrete_actions",
    "flat_dimension",
    "flatten_observations",
    "load_policies",
    "make_env",
    "record",
    "require_gymnasium",
    "state_names",
]

#: the most values a flattened observation may have (beyond this it is an image, not a state)
MAX_STATE_DIM = 1024


def require_gymnasium():
    """Import gymnasium, or raise ConfigError saying which extra installs it."""
    try:
        import gymnasium
    except ImportError as err:  # pragma: no cover - the extra is installed in CI
        raise ConfigError("Gymnasium is not installed; install npbrs's extra with: pip install 'npbrs[gym]'") from err
    return gymnasium


def flat_dimension(space, source: str = "observation space") -> int:
    """D, the length of the vector an observation of ``space`` flattens to.

    Raises
    ------
    InputError
        The space does not flatten to a fixed-length vector, or D exceeds :data:`MAX_STATE_DIM`.
    """
    dim = _flat_dim(space, source)
    if dim > MAX_STATE_DIM:
        raise InputError(f"{source}: observations of {space} flatten to {dim} values a step, more than "
                         f"{MAX_STATE_DIM} (images?); npbrs segments low-dimensional states: record "
                         "features extracted from the observations instead (an ObservationWrapper)")
    if dim == 0:
        raise InputError(f"{source}: observations of {space} flatten to no values")
    return dim


def _flat_dim(space, source: str) -> int:
    spaces = require_gymnasium().spaces
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64))
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    if isinstance(space, spaces.MultiBinary):
        return int(np.prod(space.shape, dtype=np.int64))
    if isinstance(space, spaces.Dict):
        return sum(_flat_dim(sub, source) for sub in space.spaces.values())
    if isinstance(space, spaces.Tuple):
        return sum(_flat_dim(sub, source) for sub in space.spaces)
    raise InputError(f"{source}: observations of {space} cannot be flattened into a state vector "
                     "(npbrs reads Box, Discrete, MultiDiscrete, MultiBinary, and Dict or Tuple of them)")


def flatten_observations(space, observations, num: int) -> np.ndarray:
    """A batch of observations of ``space`` as float64 state vectors, as :func:`gymnasium.spaces.flatten` would.

    Parameters
    ----------
    space : gymnasium.spaces.Space
    observations : batch of ``num`` observations
        An array with a leading axis of ``num`` for array spaces; for ``Dict`` a mapping of such batches by
        key, for ``Tuple`` a sequence of them (as Minari stores episodes).
    num : int
        The batch size.

    Returns
    -------
    float array (num, D)
        D = :func:`flat_dimension` of ``space``: ``Box`` and ``MultiBinary`` row-major, ``Discrete``
        one-hot of ``x - start``, ``MultiDiscrete`` one-hot per entry concatenated, ``Dict`` and ``Tuple``
        their parts' vectors concatenated in the space's order.
    """
    spaces = require_gymnasium().spaces
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        return np.asarray(observations, dtype=np.float64).reshape(num, -1)
    if isinstance(space, spaces.Discrete):
        index = np.asarray(observations, dtype=np.int64).reshape(num) - int(space.start)
        return np.eye(int(space.n), dtype=np.float64)[index]
    if isinstance(space, spaces.MultiDiscrete):
        values = np.asarray(observations, dtype=np.int64).reshape(num, -1) - np.asarray(space.start).reshape(-1)
        sizes = np.asarray(space.nvec).reshape(-1)
        return np.concatenate([np.eye(int(n), dtype=np.float64)[values[:, j]] for j, n in enumerate(sizes)], axis=1)
    if isinstance(space, spaces.Dict):
        return np.concatenate([flatten_observations(sub, observations[key], num)
                               for key, sub in space.spaces.items()], axis=1)
    if isinstance(space, spaces.Tuple):
        return np.concatenate([flatten_observations(sub, part, num)
                               for sub, part in zip(space.spaces, observations)], axis=1)
    raise InputError(f"observations of {space} cannot be flattened into a state vector")


def _stack(space, observations: list):
    """A list of single observations as one batch (arrays stacked; Dict and Tuple part by part)."""
    spaces = require_gymnasium().spaces
    if isinstance(space, spaces.Dict):
        return {key: _stack(sub, [o[key] for o in observations]) for key, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return [_stack(sub, [o[j] for o in observations]) for j, sub in enumerate(space.spaces)]
    return np.stack([np.asarray(o) for o in observations])


def state_names(space, prefix: str = "obs") -> list[str]:
    """Names of the D flattened state variables: ``obs[i,j]`` for Box entries, ``obs=k`` for one-hot
    entries, ``obs.key...`` for Dict parts and ``obs.j...`` for Tuple parts."""
    spaces = require_gymnasium().spaces
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        shape = tuple(space.shape)
        if len(shape) == 0:
            return [prefix]
        return [f"{prefix}[{','.join(str(k) for k in idx)}]" for idx in np.ndindex(*shape)]
    if isinstance(space, spaces.Discrete):
        return [f"{prefix}={int(space.start) + k}" for k in range(int(space.n))]
    if isinstance(space, spaces.MultiDiscrete):
        starts = np.asarray(space.start).reshape(-1)
        return [f"{prefix}[{j}]={int(starts[j]) + k}"
                for j, n in enumerate(np.asarray(space.nvec).reshape(-1)) for k in range(int(n))]
    if isinstance(space, spaces.Dict):
        return [name for key, sub in space.spaces.items() for name in state_names(sub, f"{prefix}.{key}")]
    if isinstance(space, spaces.Tuple):
        return [name for j, sub in enumerate(space.spaces) for name in state_names(sub, f"{prefix}.{j}")]
    raise InputError(f"observations of {space} cannot be flattened into a state vector")


def discrete_actions(space, source: str) -> tuple[int, int]:
    """(n, start) of a ``Discrete`` action space (actions start, ..., start + n - 1), or InputError naming
    ``source`` and the space."""
    spaces = require_gymnasium().spaces
    if not isinstance(space, spaces.Discrete):
        raise InputError(f"{source}: the action space is {space}; npbrs needs a discrete action space "
                         "(gymnasium.spaces.Discrete), continuous or composite actions are not supported")
    return int(space.n), int(space.start)


def _policy_table(policies, source: str) -> tuple[tuple[str, ...], tuple[Callable, ...]]:
    """(names, callables) of a mapping name -> policy or a sequence of policies."""
    if isinstance(policies, Mapping):
        names = tuple(str(k) for k in policies)
        funcs = tuple(policies.values())
    elif isinstance(policies, Sequence) and not isinstance(policies, (str, bytes)):
        funcs = tuple(policies)
        names = tuple(getattr(f, "__name__", f"skill{k}") for k, f in enumerate(funcs))
        if len(set(names)) != len(names) or "<lambda>" in names:
            names = tuple(f"skill{k}" for k in range(len(funcs)))
    else:
        raise ConfigError(f"{source}: expected a mapping of skill names to policies or a sequence of policies, "
                          f"got {type(policies).__name__}")
    if not funcs:
        raise ConfigError(f"{source}: no policies given")
    for name, func in zip(names, funcs):
        if not callable(func):
            raise ConfigError(f"{source}: policy {name!r} is not callable (got {type(func).__name__})")
        if "," in name:
            raise ConfigError(f"{source}: skill name {name!r} contains a comma")
    return names, funcs


def load_policies(spec: str, option: str = "--policies") -> dict[str, Callable]:
    """The skill policies named ``package.module:name``: a mapping of skill names to callables
    ``policy(observation) -> action``, or a sequence of callables (named by their ``__name__``).

    Raises
    ------
    ConfigError
        The module cannot be imported, has no such attribute, or the object is not such a mapping or
        sequence.
    """
    obj = import_object(spec, option)
    names, funcs = _policy_table(obj, f"{option} {spec!r}")
    return dict(zip(names, funcs))


def make_env(env_id: str, env_kwargs: Mapping | None = None):
    """``gymnasium.make(env_id, **env_kwargs)``, with Gymnasium's errors as one-line ConfigErrors.

    ``env_id`` may name the module that registers the environment, Gymnasium's ``module:EnvId`` form
    (``highway_env:highway-fast-v0``).
    """
    gym = require_gymnasium()
    try:
        return gym.make(env_id, **dict(env_kwargs or {}))
    except gym.error.Error as err:
        raise ConfigError(f"environment {env_id!r}: {err}") from err
    except ModuleNotFoundError as err:
        raise ConfigError(f"environment {env_id!r}: cannot import its module ({err})") from err
    except TypeError as err:
        raise ConfigError(f"environment {env_id!r}: bad keyword arguments ({err})") from err


def _action_of(value, name: str, num_actions: int, start: int, i: int, t: int) -> int:
    """The 0-based action index of a policy's output, or InputError naming the policy and the step."""
    arr = np.asarray(value)
    if arr.ndim != 0 or arr.dtype.kind not in "iu" and not (arr.dtype.kind == "f" and float(arr).is_integer()):
        raise InputError(f"policy {name!r} returned {value!r} at trajectory {i}, time {t}; "
                         f"expected an integer action of Discrete({num_actions}, start={start})")
    action = int(arr) - start
    if not 0 <= action < num_actions:
        raise InputError(f"policy {name!r} returned action {int(arr)} at trajectory {i}, time {t}, outside "
                         f"Discrete({num_actions}, start={start})")
    return action


def record(env, policies, trajectories: int, length: int, switch_prob: float, seed: int,
           *, env_kwargs: Mapping | None = None) -> xr.Dataset:
    """Demonstrations of a Gymnasium environment driven by labelled skill policies with sticky switching.

    Parameters
    ----------
    env : gymnasium.Env or str
        The environment (its action space must be ``Discrete``), or an id for ``gymnasium.make``.
    policies : mapping str -> callable, or sequence of callables
        The K skills: ``policy(observation) -> action`` (an integer of the action space) for each, keyed by
        skill name (a sequence is named by the functions' ``__name__``, or ``skill0``, ``skill1``, ...).
    trajectories : int >= 1
        N, the number of episodes.
    length : int >= 1
        T, the most steps an episode keeps (one ends earlier when the environment terminates or truncates it).
    switch_prob : float in [0, 1]
        The chance per step of switching to another skill.
    seed : int >= 0
        Seeds the skill sequences, the episodes' resets and the action space (module docstring).
    env_kwargs : mapping, optional
        Keyword arguments of ``gymnasium.make`` when ``env`` is an id.

    Returns
    -------
    xarray.Dataset
        ``state`` (trajectory, time, state_dim) float64, the flattened observations o_0..o_{L_i-1};
        ``final_state`` (trajectory, state_dim), o_{L_i}; ``action``, ``true_skill`` (trajectory, time)
        int64 (actions counted from 0: a_t - start); ``reward`` (trajectory, time) float64; ``length``
        (trajectory) int64; ``terminated``, ``truncated`` (trajectory) int8, whether the environment ended
        the episode early and how. Coordinate ``state_dim`` holds :func:`state_names`. Attributes:
        ``source`` ("gymnasium"), ``env_id``, ``env_kwargs`` (JSON), ``seed``, ``switch_prob``,
        ``num_actions``, ``action_start``, comma-separated ``skill_names`` (skill k is ``true_skill`` k)
        and, when the environment names them, ``action_names``. No ``domain`` attribute.

    Raises
    ------
    ConfigError
        Bad arguments or policies, or an unknown environment id.
    InputError
        A non-discrete action space, observations that do not flatten to a state vector, a policy that
        returns an action outside the action space.
    """
    from npbrs.domains.experts import check_switching

    trajectories, length, switch_prob, seed = check_switching(trajectories, length, switch_prob, seed, "trajectories")
    names, funcs = _policy_table(policies, "policies")
    owned = isinstance(env, str)
    env_id = env if owned else getattr(getattr(env, "spec", None), "id", None) or type(env.unwrapped).__name__
    if owned:
        env = make_env(env, env_kwargs)
    try:
        return _record(env, env_id, env_kwargs, names, funcs, trajectories, length, switch_prob, seed)
    finally:
        if owned:
            env.close()


def _record(env, env_id, env_kwargs, names, funcs, trajectories, length, switch_prob, seed) -> xr.Dataset:
    from npbrs.domains.experts import _sticky_skills

    source = f"environment {env_id!r}"
    num_actions, start = discrete_actions(env.action_space, source)
    obs_space = env.observation_space
    dim = flat_dimension(obs_space, source)
    rng_skill, rng_env = np.random.default_rng(seed).spawn(2)
    if len(funcs) > 1:
        skills = _sticky_skills(rng_skill, trajectories, length, len(funcs), switch_prob).astype(np.int64)
    else:  # one skill: nothing to switch to
        skills = np.zeros((trajectories, length), dtype=np.int64)
    episode_seeds = rng_env.integers(0, 2**31 - 1, size=trajectories)
    env.action_space.seed(seed)

    state = np.zeros((trajectories, length, dim))
    final = np.zeros((trajectories, dim))
    action = np.full((trajectories, length), -1, dtype=np.int64)
    reward = np.zeros((trajectories, length))
    lengths = np.zeros(trajectories, dtype=np.int64)
    terminated = np.zeros(trajectories, dtype=np.int8)
    truncated = np.zeros(trajectories, dtype=np.int8)
    for i in range(trajectories):
        obs, _ = env.reset(seed=int(episode_seeds[i]))
        seen = [obs]
        for t in range(length):
            k = int(skills[i, t])
            action[i, t] = _action_of(funcs[k](obs), names[k], num_actions, start, i, t)
            obs, r, term, trunc, _ = env.step(int(action[i, t]) + start)
            reward[i, t] = float(r)
            seen.append(obs)
            if term or trunc:
                terminated[i], truncated[i] = int(bool(term)), int(bool(trunc) and not term)
                break
        lengths[i] = len(seen) - 1
        flat = flatten_observations(obs_space, _stack(obs_space, seen), len(seen))
        state[i, : lengths[i]] = flat[:-1]
        final[i] = flat[-1]
    steps = int(lengths.max())  # the time axis is as long as the longest episode, as make_demonstrations pads
    state, action, reward, skills = state[:, :steps], action[:, :steps], reward[:, :steps], skills[:, :steps]
    in_length = np.arange(steps)[None, :] < lengths[:, None]
    skills = np.where(in_length, skills, -1)

    dims = ("trajectory", "time")
    attrs = {
        "source": "gymnasium",
        "env_id": str(env_id),
        "env_kwargs": json.dumps(_jsonable(env_kwargs or {}), sort_keys=True),
        "seed": seed,
        "switch_prob": switch_prob,
        "num_actions": num_actions,
        "action_start": start,
        "skill_names": ",".join(names),
    }
    action_names = _action_names(env, num_actions)
    if action_names is not None:
        attrs["action_names"] = ",".join(action_names)
    ds = xr.Dataset(
        {
            "state": (dims + ("state_dim",), state),
            "final_state": (("trajectory", "state_dim"), final),
            "action": (dims, action),
            "true_skill": (dims, skills),
            "reward": (dims, reward),
            "length": (("trajectory",), lengths),
            "terminated": (("trajectory",), terminated),
            "truncated": (("trajectory",), truncated),
        },
        coords={"state_dim": state_names(obs_space)},
        attrs=attrs,
    )
    validate_demonstrations(ds, source=source)
    return ds


def _action_names(env, num_actions: int) -> list[str] | None:
    """The environment's names of its actions, where it gives them (Atari's ``get_action_meanings``,
    highway-env's ``action_type.actions``), else None."""
    unwrapped = env.unwrapped
    names = None
    if hasattr(unwrapped, "get_action_meanings"):
        names = list(unwrapped.get_action_meanings())
    elif isinstance(getattr(getattr(unwrapped, "action_type", None), "actions", None), Mapping):
        table = unwrapped.action_type.actions
        names = [str(table.get(a, a)) for a in range(num_actions)]
    if names is None or len(names) != num_actions or any("," in str(n) for n in names):
        return None
    return [str(n) for n in names]


def _jsonable(obj):
    """Keyword arguments as JSON-able values (anything else by its repr)."""
    try:
        json.dumps(obj)
        return obj
    except TypeError:
        if isinstance(obj, Mapping):
            return {str(k): _jsonable(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [_jsonable(v) for v in obj]
        return repr(obj)
