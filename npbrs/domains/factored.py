"""Factored discrete domains: an agent position and an exogenous Markov chain (:class:`FactoredDomain`).

The discrete domains of the thesis (highway 3.4.2, quadcopter 3.4.3; their chapter 4 forms in 4.3.1) share
one structure: the state ``s = (p, e)`` is the agent's own position ``p``, which the action moves
deterministically (``p' = move[p, a]``), and the state ``e`` of an exogenous Markov chain the agent cannot
influence (the cars ahead, the hoops ahead)::

    P(s' = (p', e') | s = (p, e), a) = [p' = move[p, a]] * P_exo(e' | e)

so the tabular index is ``s = p * E + e`` and the successor arrays have one branch per exogenous successor.
Because the exogenous chain ignores the agent, a trajectory's exogenous path ``e_0, ..., e_T`` can be drawn
up front from a seed and stored; the states of any policy in that same world are then a function of its
positions alone (:meth:`FactoredDomain.rollout`), which is what replaying inferred skills needs.
:class:`DomainEnv` runs one true skill of a domain as a Gymnasium-style environment.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import json
from typing import Any, ClassVar, NamedTuple

import numpy as np

from npbrs.errors import ConfigError, InputError
from npbrs.model.mdp import TabularMDP

__all__ = ["DomainEnv", "FactoredDomain", "Rollout"]


class Rollout(NamedTuple):
    """The path of a batch of agents through fixed exogenous paths.

    Attributes
    ----------
    state_index : int array (N, T)
        s_t, the state in which the agent acted at step t.
    action : int array (N, T)
        a_t.
    next_state_index : int array (N, T)
        s_{t+1}, the state the action led to (rewards are scored on it).
    """

    state_index: np.ndarray
    action: np.ndarray
    next_state_index: np.ndarray


def _sample_categorical(rng: np.random.Generator, probs: np.ndarray) -> np.ndarray:
    """One draw per row of ``probs`` (..., C) by inverting the row's CDF; zero-probability entries are
    never drawn, and rows need only sum to 1 up to rounding."""
    cdf = np.cumsum(probs, axis=-1)
    cdf = cdf / cdf[..., -1:]  # x / x == 1 exactly, so u < 1 always lands on a positive entry
    u = rng.random(probs.shape[:-1])
    return (cdf <= u[..., None]).sum(axis=-1)


class FactoredDomain(abc.ABC):
    """A discrete domain whose state is an agent position and an exogenous Markov chain (module docstring).

    Subclasses set the class attributes, compute the arrays below from their parameters and pass them to
    ``__init__``, and convert exogenous paths to and from their Dataset variables.

    Parameters
    ----------
    params : frozen dataclass
        The domain's parameters (every choice the thesis leaves open lives there).
    move : int array (P, A)
        ``move[p, a]``, the agent's next position.
    exo_next, exo_prob : int array (E, B), float array (E, B)
        The exogenous chain's successors of each exogenous state and their probabilities (rows sum to 1;
        padding branches have probability 0 and a valid index).
    exo_initial : float array (E,)
        The distribution of e_0.
    features : float array (S, F), S = P * E
        Reward features phi(s), indexed by ``s = p * E + e``.
    true_weights : float array (K, F)
        The true skills' reward weights: r_k(s) = true_weights[k] . phi(s).
    feature_names : tuple of F str
    """

    #: registry name, stored in a Dataset's ``domain`` attribute
    name: ClassVar[str]
    #: the domain's kind in the registry (:mod:`npbrs.domains.registry`): tabular, with an exact ``mdp``
    kind: ClassVar[str] = "factored"
    #: the parameters dataclass of the domain
    params_type: ClassVar[type]
    #: names of the A actions, in index order
    action_names: ClassVar[tuple[str, ...]]
    #: names of the K true skills, in index order
    skill_names: ClassVar[tuple[str, ...]]
    #: whether an episode of :class:`DomainEnv` ends as terminated (the course ends) rather than truncated
    episode_terminates: ClassVar[bool] = False

    def __init__(self, params, *, move, exo_next, exo_prob, exo_initial, features, true_weights,
                 feature_names):
        self.params = params
        self.move = np.asarray(move, dtype=np.int64)
        self.exo_next = np.asarray(exo_next, dtype=np.int64)
        self.exo_prob = np.asarray(exo_prob, dtype=np.float64)
        self.exo_initial = np.asarray(exo_initial, dtype=np.float64)
        self.features = np.asarray(features, dtype=np.float64)
        self.true_weights = np.asarray(true_weights, dtype=np.float64)
        self.feature_names = tuple(feature_names)
        for array in (self.move, self.exo_next, self.exo_prob, self.exo_initial, self.features,
                      self.true_weights):
            array.flags.writeable = False

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"

    # --- sizes ----------------------------------------------------------------------------------------
    @property
    def num_positions(self) -> int:
        """P, the number of agent positions."""
        return int(self.move.shape[0])

    @property
    def num_exogenous(self) -> int:
        """E, the number of exogenous states."""
        return int(self.exo_next.shape[0])

    @property
    def num_states(self) -> int:
        """S = P * E."""
        return self.num_positions * self.num_exogenous

    @property
    def num_actions(self) -> int:
        """A."""
        return int(self.move.shape[1])

    @property
    def num_features(self) -> int:
        """F."""
        return int(self.features.shape[1])

    @property
    def num_skills(self) -> int:
        """K, the number of true skills."""
        return int(self.true_weights.shape[0])

    # --- the model ------------------------------------------------------------------------------------
    @functools.cached_property
    def mdp(self) -> TabularMDP:
        """The exact transition model as successor arrays: ``next_state[(p, e), a, b] = (move[p, a],
        exo_next[e, b])`` with probability ``exo_prob[e, b]``; B = the exogenous branch count."""
        num_p, num_a = self.move.shape
        num_e, num_b = self.exo_next.shape
        next_state = self.move[:, None, :, None] * num_e + self.exo_next[None, :, None, :]
        prob = np.broadcast_to(self.exo_prob[None, :, None, :], (num_p, num_e, num_a, num_b))
        return TabularMDP(
            next_state=next_state.reshape(num_p * num_e, num_a, num_b),
            prob=prob.reshape(num_p * num_e, num_a, num_b).copy(),
            features=self.features,
        )

    @functools.cached_property
    def true_rewards(self) -> np.ndarray:
        """r_k(s) = true_weights[k] . phi(s) for every true skill and state, shape (K, S)."""
        return self.true_weights @ self.features.T

    def skill_index(self, skill: int | str) -> int:
        """The index of a true skill given by index or name; ConfigError for an unknown one."""
        if isinstance(skill, str):
            if skill not in self.skill_names:
                raise ConfigError(f"unknown {self.name} skill {skill!r}; known skills: "
                                  f"{', '.join(self.skill_names)}")
            return self.skill_names.index(skill)
        if isinstance(skill, (int, np.integer)) and 0 <= skill < self.num_skills:
            return int(skill)
        raise ConfigError(f"skill must be one of {', '.join(self.skill_names)} or an index in "
                          f"[0, {self.num_skills}), got {skill!r}")

    # --- state indices --------------------------------------------------------------------------------
    def state_index(self, position, exogenous) -> np.ndarray:
        """The tabular index s = p * E + e of positions and exogenous states (broadcast)."""
        position = np.asarray(position, dtype=np.int64)
        return position * self.num_exogenous + np.asarray(exogenous, dtype=np.int64)

    def split_state_index(self, state_index) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`state_index`: ``(position, exogenous)``; InputError when out of range."""
        s = np.asarray(state_index)
        if not np.issubdtype(s.dtype, np.integer) or s.size and (s.min() < 0 or s.max() >= self.num_states):
            raise InputError(f"{self.name} state indices must be integers in [0, {self.num_states})")
        return np.divmod(s.astype(np.int64), self.num_exogenous)

    @abc.abstractmethod
    def describe_state(self, state_index: int) -> dict[str, Any]:
        """The factored state of one state index, by variable name (e.g. for an environment's info)."""

    # --- exogenous paths ------------------------------------------------------------------------------
    def sample_exogenous(self, rng: np.random.Generator, num_trajectories: int, num_steps: int) -> np.ndarray:
        """Exogenous paths e_0 ~ exo_initial, e_{t+1} ~ P_exo(. | e_t), shape (N, num_steps)."""
        path = np.empty((num_trajectories, num_steps), dtype=np.int64)
        initial = np.broadcast_to(self.exo_initial, (num_trajectories, self.num_exogenous))
        path[:, 0] = _sample_categorical(rng, initial)
        for t in range(1, num_steps):
            branch = _sample_categorical(rng, self.exo_prob[path[:, t - 1]])
            path[:, t] = self.exo_next[path[:, t - 1], branch]
        return path

    def sample_initial_position(self, rng: np.random.Generator, num_trajectories: int) -> np.ndarray:
        """Initial agent positions, uniform over the P positions, shape (N,)."""
        return rng.integers(self.num_positions, size=num_trajectories)

    @abc.abstractmethod
    def exogenous_variables(self, exogenous: np.ndarray) -> dict[str, tuple[tuple[str, ...], np.ndarray]]:
        """Dataset variables ``{name: (dims, values)}`` that store exogenous paths (N, T + 1) readably."""

    @abc.abstractmethod
    def exogenous_from_dataset(self, dataset) -> np.ndarray:
        """The exogenous paths (N, T + 1) stored by :meth:`exogenous_variables`; InputError when missing
        or malformed."""

    def _dataset_variable(self, dataset, name: str, dims: tuple[str, ...], high: int) -> np.ndarray:
        """A Dataset's integer variable ``name`` with dims ``dims`` and values in [0, high), or InputError."""
        if name not in dataset:
            raise InputError(f"the demonstrations have no {name!r} variable, which replaying the {self.name} "
                             "domain needs (the exogenous path the trajectories were simulated in)")
        var = dataset[name]
        if tuple(var.dims) != dims:
            raise InputError(f"variable {name!r} must have dims {dims}, has {tuple(var.dims)}")
        values = np.asarray(var.values)
        if not np.issubdtype(values.dtype, np.integer) or values.size == 0 \
                or values.min() < 0 or values.max() >= high:
            raise InputError(f"variable {name!r} must hold integers in [0, {high})")
        return values.astype(np.int64)

    # --- acting ---------------------------------------------------------------------------------------
    def rollout(self, exogenous: np.ndarray, initial_position: np.ndarray, policies: np.ndarray,
                skills: np.ndarray, rng: np.random.Generator | None = None) -> Rollout:
        """Run agents through fixed exogenous paths, acting at step t with the policy of ``skills[:, t]``.

        For t = 0, ..., T-1: ``s_t = (p_t, e_t)``, ``a_t ~ policies[skills[n, t], s_t]`` and
        ``p_{t+1} = move[p_t, a_t]``, so ``s_{t+1} = (p_{t+1}, e_{t+1})``. The agent acts from the state its
        own actions led to; only the exogenous path is shared with whatever else ran in it.

        Parameters
        ----------
        exogenous : int array (N, T + 1)
        initial_position : int array (N,)
        policies : int array (K, S) of actions, or float array (K, S, A) of action probabilities
        skills : int array (N, T), values in [0, K)
        rng : numpy Generator, needed only for stochastic (K, S, A) policies

        Returns
        -------
        Rollout
        """
        num_traj, num_steps = skills.shape
        stochastic = policies.ndim == 3
        if stochastic and rng is None:
            raise ConfigError("stochastic policies (K, S, A) need a numpy Generator `rng` to draw actions")
        position = np.asarray(initial_position, dtype=np.int64).copy()
        states = np.empty((num_traj, num_steps), dtype=np.int64)
        actions = np.empty((num_traj, num_steps), dtype=np.int64)
        for t in range(num_steps):
            states[:, t] = self.state_index(position, exogenous[:, t])
            chosen = policies[skills[:, t], states[:, t]]
            actions[:, t] = _sample_categorical(rng, chosen) if stochastic else chosen
            position = self.move[position, actions[:, t]]
        last = self.state_index(position, exogenous[:, num_steps])
        next_states = np.concatenate([states[:, 1:], last[:, None]], axis=1)
        return Rollout(states, actions, next_states)

    # --- state variables ------------------------------------------------------------------------------
    def state_variables(self, position: str = "cell"):
        """The chapter 4 state variables of the domain (:class:`npbrs.domains.variables.StateVariables`),
        which a learned transition model predicts one by one (:func:`npbrs.model.dynamics.learned_mdp`).

        ``position`` (quadcopter only): ``"cell"`` writes the position as the thesis's single variable
        p = row * cols + col; ``"row_col"`` as two variables ``row`` and ``col``. ConfigError for another
        ``position``, or for a domain that defines no state variables."""
        if position not in ("cell", "row_col"):
            raise ConfigError(f"position must be 'cell' or 'row_col', got {position!r}")
        return self._state_variables(position)

    def _state_variables(self, position: str):
        """The state variables, for a checked ``position``: subclasses that have them override this."""
        raise ConfigError(f"no state variables are defined for the {self.name} domain")

    # --- demonstrations -------------------------------------------------------------------------------
    def simulate_demonstrations(self, num_trajectories: int | None, length: int, switch_prob: float, seed: int,
                                *, epsilon: float = 0.0, temperature: float | None = None, distractors: int = 0):
        """``npbrs simulate``: :func:`npbrs.domains.experts.simulate_switching` of ``num_trajectories``
        (default 16) demonstrations of ``length`` steps, the experts switching with probability
        ``switch_prob`` per step."""
        from npbrs.domains.experts import simulate_switching

        num_trajectories = 16 if num_trajectories is None else num_trajectories
        return simulate_switching(self, num_trajectories, length, switch_prob, seed, epsilon=epsilon,
                                  temperature=temperature, distractors=distractors)

    def describe_demonstrations(self, ds) -> str:
        """What ``npbrs simulate`` reports of the demonstrations: their number and length."""
        return f"{ds.sizes['trajectory']} x {ds.sizes['time']} steps of {self.name}"

    # --- parameters -----------------------------------------------------------------------------------
    def params_json(self) -> str:
        """The parameters as a JSON object (the ``domain_params`` attribute of a Dataset)."""
        return json.dumps(dataclasses.asdict(self.params), sort_keys=True)


class DomainEnv:
    """A Gymnasium-style environment (same API; gymnasium itself is not needed) for one true skill.

    Observations are tabular state indices; the reward of a step is the skill's true reward of the state
    reached, r_k(s_{t+1}); ``info`` holds the factored state. Exogenous randomness comes from the
    environment's own Generator, created by :meth:`reset` from its seed.

    Parameters
    ----------
    domain : FactoredDomain
    skill : int or str
        The true skill whose reward the environment pays.
    max_steps : int
        Episode length: the episode ends as ``terminated`` for domains whose course ends
        (``episode_terminates``), as ``truncated`` (a time limit) otherwise.
    """

    def __init__(self, domain: FactoredDomain, skill: int | str, max_steps: int):
        if not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ConfigError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.domain = domain
        self.skill = domain.skill_index(skill)
        self.max_steps = int(max_steps)
        self.num_states = domain.num_states
        self.num_actions = domain.num_actions
        self.np_random: np.random.Generator | None = None
        self._position = self._exogenous = self._steps = None

    def _observation(self) -> tuple[int, dict[str, Any]]:
        state = int(self.domain.state_index(self._position, self._exogenous))
        return state, self.domain.describe_state(state)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict[str, Any]]:
        """Start an episode: a uniform initial position and e_0 ~ exo_initial. A ``seed`` reseeds the
        environment's Generator (a fresh one from OS entropy on the first reset without one);
        ``options`` is accepted for API compatibility and unused."""
        if seed is not None or self.np_random is None:
            self.np_random = np.random.default_rng(seed)
        self._position = int(self.domain.sample_initial_position(self.np_random, 1)[0])
        self._exogenous = int(self.domain.sample_exogenous(self.np_random, 1, 1)[0, 0])
        self._steps = 0
        return self._observation()

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """Apply ``action``: returns ``(obs, reward, terminated, truncated, info)``."""
        if self._steps is None:
            raise ConfigError("call reset() before step()")
        if self._steps >= self.max_steps:
            raise ConfigError("the episode has ended; call reset()")
        if not isinstance(action, (int, np.integer)) or not 0 <= action < self.num_actions:
            raise InputError(f"action must be an integer in [0, {self.num_actions}) "
                             f"({', '.join(self.domain.action_names)}), got {action!r}")
        domain = self.domain
        self._position = int(domain.move[self._position, action])
        branch = _sample_categorical(self.np_random, domain.exo_prob[self._exogenous])
        self._exogenous = int(domain.exo_next[self._exogenous, branch])
        self._steps += 1
        state, info = self._observation()
        reward = float(domain.true_rewards[self.skill, state])
        done = self._steps >= self.max_steps
        return state, reward, done and domain.episode_terminates, done and not domain.episode_terminates, info
