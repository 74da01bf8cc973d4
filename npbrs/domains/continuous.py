"""Continuous domains: the continuous-domain protocol, planner experts and switching demonstrations.

Exact value functions do not exist in continuous state spaces, so the skills of a continuous domain act
by planning a few steps ahead (receding-horizon planning; the ``rhirl`` emission,
:mod:`npbrs.model.emissions.receding_horizon_irl`). What a planner needs of a domain is a **lookahead
model**, the protocol :class:`~npbrs.model.lookahead.LookaheadModel` of the model layer (``num_actions``,
``num_successors``, ``num_features``, ``features(states)``, ``successors(states, actions, rng)``), re-exported
here with :class:`~npbrs.model.lookahead.LookaheadTree` and :func:`~npbrs.model.lookahead.lookahead_tree`.

A **continuous domain** is a lookahead model of its own true dynamics that can also be simulated:

``name``, ``params`` (a frozen dataclass), ``params_json()``, ``state_names`` (d str),
``action_names`` (A str), ``feature_names`` (F str), ``skill_names`` (K str),
``true_weights`` float (K, F), ``expert_horizon`` int, ``expert_discount`` float,
``reset(rng, num)`` -> float (num, d)
    Initial states.
``step(states, actions, rng)`` -> float (m, d)
    One step of the true dynamics. The random numbers it draws must not depend on ``states`` or
    ``actions`` (only on m): then the same Generator gives the same exogenous randomness (the other boats,
    the objects) to any policy, which is what replaying inferred skills in the demonstrations' world needs.

Experts (:func:`planner_actions`) are the depth-h planner of lookahead trees with hard max backups and the
true weights; :func:`simulate_switching` records demonstrations that switch between them with a sticky skill
sequence (as :func:`npbrs.domains.experts.simulate_switching` does for the discrete domains), and
:func:`rollout` replays any policy in the same world. :class:`SwitchingDomain` gives a continuous domain
class the registry's capabilities (its kind, :meth:`~SwitchingDomain.simulate_demonstrations`).

A learned lookahead model (:class:`LearnedLookahead`, :func:`learned_lookahead`) keeps the domain's reward
features (they are specified, not learned: the thesis computes them from the state) and replaces its
dynamics by a :class:`~npbrs.model.dynamics.ForestDynamics` fitted to the demonstrations' own transitions.
By default (``num_successors`` 1) a successor is the forests' expected next state E[s' | s, a] (a
deterministic tree); with C > 1 it is C samples, each variable's effect from a randomly drawn tree
(TEXPLORE's sampling; sparse sampling over the learned model).
"""

from __future__ import annotations

import json
from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError
from npbrs.model.lookahead import LookaheadModel, LookaheadTree, finite_horizon_q, lookahead_tree

__all__ = [
    "ContinuousDomain",
    "LearnedLookahead",
    "LookaheadModel",
    "LookaheadTree",
    "continuous_transitions",
    "expert_policy",
    "is_continuous_domain",
    "learned_lookahead",
    "lookahead_tree",
    "params_json",
    "planner_actions",
    "planner_values",
    "rollout",
    "simulate_switching",
    "SwitchingDomain",
    "world_rngs",
]


@runtime_checkable
class ContinuousDomain(LookaheadModel, Protocol):
    """A lookahead model of a domain's true dynamics that can be simulated (module docstring)."""

    name: str
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    feature_names: tuple[str, ...]
    skill_names: tuple[str, ...]
    true_weights: np.ndarray
    expert_horizon: int
    expert_discount: float

    def params_json(self) -> str: ...

    def reset(self, rng: np.random.Generator, num: int) -> np.ndarray: ...

    def step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


def is_continuous_domain(domain: Any) -> bool:
    """Whether ``domain`` follows the :class:`ContinuousDomain` protocol."""
    return isinstance(domain, ContinuousDomain)


def planner_actions(model: LookaheadModel, states: np.ndarray, weights: np.ndarray, horizon: int,
                    discount: float, rng: np.random.Generator | None = None) -> np.ndarray:
    """Greedy actions of the depth-h planner with hard max backups for reward weights per state.

    a(s) = argmax_a Q_h(s, a) with Q_h from :func:`npbrs.model.planning.finite_horizon_q` (``"max"``),
    r(s') = weights . phi(s'); ties within 1e-9 (relative) go to the lowest action index.

    Parameters
    ----------
    model : LookaheadModel
    states : float (m, d)
    weights : float (m, F) or (F,)
        The reward weights of the skill acting in each state.
    horizon : int
    discount : float
    rng : numpy Generator, optional

    Returns
    -------
    int (m,)
    """
    from npbrs.domains.experts import greedy_policy

    return greedy_policy(planner_values(model, states, weights, horizon, discount, rng))


def planner_values(model: LookaheadModel, states: np.ndarray, weights: np.ndarray, horizon: int,
                   discount: float, rng: np.random.Generator | None = None) -> np.ndarray:
    """Q_h(s, a) (m, A) of the depth-h planner with hard max backups (what :func:`planner_actions` maximises)."""
    tree = lookahead_tree(model, states, horizon, rng)
    weights = np.broadcast_to(np.asarray(weights, dtype=np.float64), (len(states), model.num_features))
    rewards = [np.einsum("mjf,mf->jm", f, weights) for f in tree.features]
    q = finite_horizon_q(rewards, [p.T for p in tree.prob], tree.num_actions, tree.num_successors, discount,
                         1.0, "max")
    return np.asarray(q).T


def rollout(domain: ContinuousDomain, initial_states: np.ndarray, skills: np.ndarray,
            policy: Callable[[np.ndarray, np.ndarray], np.ndarray], rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray]:
    """Run agents in the true dynamics, acting at step t with ``policy(states, skills[:, t])``.

    Parameters
    ----------
    domain : ContinuousDomain
    initial_states : float (N, d)
    skills : int (N, T)
    policy : callable (states (N, d), skills (N,)) -> actions (N,)
    rng : numpy Generator
        The world's randomness (``domain.step``); the same Generator state gives the same world.

    Returns
    -------
    states : float (N, T + 1, d)
        s_0..s_T (s_{t+1} is the state step t's action led to).
    actions : int (N, T)
    """
    num_traj, num_steps = skills.shape
    states = np.empty((num_traj, num_steps + 1, initial_states.shape[1]))
    actions = np.empty((num_traj, num_steps), dtype=np.int64)
    states[:, 0] = initial_states
    for t in range(num_steps):
        actions[:, t] = policy(states[:, t], skills[:, t])
        states[:, t + 1] = domain.step(states[:, t], actions[:, t], rng)
    return states, actions


def expert_policy(domain: ContinuousDomain, epsilon: float = 0.0, temperature: float | None = None,
                  rng: np.random.Generator | None = None) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The experts of the true skills: the depth-``expert_horizon`` hard-max planner of the true model, acting
    greedily, or noisily with ``epsilon`` / ``temperature`` and ``rng`` (:func:`npbrs.domains.experts.
    noisy_action_probs`, Boltzmann over the planner's Q)."""
    from npbrs.domains.experts import noisy_chooser

    weights = np.asarray(domain.true_weights, dtype=np.float64)
    if epsilon == 0.0 and temperature is None:
        def policy(states, skills):
            return planner_actions(domain, states, weights[skills], domain.expert_horizon, domain.expert_discount)

        return policy
    choose = noisy_chooser(epsilon, temperature, rng, None)

    def noisy(states, skills):
        return choose(planner_values(domain, states, weights[skills], domain.expert_horizon, domain.expert_discount))

    return noisy


def world_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The independent streams of a simulation: (world, initial states, skill sequence)."""
    return tuple(np.random.default_rng(int(seed)).spawn(3))


def simulate_switching(domain: ContinuousDomain, num_trajectories: int, length: int, switch_prob: float,
                       seed: int, *, epsilon: float = 0.0, temperature: float | None = None,
                       distractors: int = 0) -> xr.Dataset:
    """Demonstrations of a continuous domain whose experts switch with a sticky skill sequence.

    z_0 uniform, then z_t = z_{t-1} with probability 1 - ``switch_prob``, else a uniformly drawn other
    skill; the agent acts with the planner expert of z_t (:func:`expert_policy`). The reward of step t is
    r_{z_t}(s_{t+1}) = true_weights[z_t] . phi(s_{t+1}). ``epsilon`` and ``temperature`` make the experts noisy
    (:mod:`npbrs.domains.experts`); ``distractors`` adds that many unused reward features to the file
    (:mod:`npbrs.domains.distractors`).

    Returns
    -------
    xarray.Dataset
        ``state`` (trajectory, time, state_dim) s_0..s_{T-1}; ``final_state`` (trajectory, state_dim) s_T;
        ``action``, ``true_skill``, ``reward`` (trajectory, time); ``length`` (trajectory); attributes
        ``domain``, ``domain_params`` (JSON), ``seed``, ``switch_prob``, ``num_actions`` and the
        comma-separated ``skill_names``, ``action_names``, ``feature_names``.
    """
    from npbrs.domains.experts import _sticky_skills, check_noise, check_switching, noise_attrs, noise_rng

    num_trajectories, length, switch_prob, seed = check_switching(num_trajectories, length, switch_prob, seed)
    epsilon, temperature = check_noise(epsilon, temperature)
    noisy = epsilon > 0.0 or temperature is not None
    rng_world, rng_initial, rng_skill = world_rngs(seed)
    initial = domain.reset(rng_initial, num_trajectories)
    skills = _sticky_skills(rng_skill, num_trajectories, length, len(domain.skill_names), float(switch_prob))
    policy = expert_policy(domain, epsilon, temperature, noise_rng(seed) if noisy else None)
    states, actions = rollout(domain, initial, skills, policy, rng_world)
    phi_next = domain.features(states[:, 1:].reshape(-1, states.shape[-1])).reshape(num_trajectories, length, -1)
    reward = np.einsum("ntf,ntf->nt", phi_next, np.asarray(domain.true_weights)[skills])
    dims = ("trajectory", "time")
    ds = xr.Dataset(
        {
            "state": (dims + ("state_dim",), states[:, :-1]),
            "final_state": (("trajectory", "state_dim"), states[:, -1]),
            "action": (dims, actions),
            "true_skill": (dims, skills.astype(np.int64)),
            "reward": (dims, reward),
            "length": (("trajectory",), np.full(num_trajectories, length, dtype=np.int64)),
        },
        coords={"state_dim": list(domain.state_names)},
        attrs={
            "domain": domain.name,
            "domain_params": domain.params_json(),
            "seed": int(seed),
            "switch_prob": float(switch_prob),
            "num_actions": int(domain.num_actions),
            "skill_names": ",".join(domain.skill_names),
            "action_names": ",".join(domain.action_names),
            "feature_names": ",".join(domain.feature_names),
        },
    )
    if noisy:
        ds.attrs.update(noise_attrs(epsilon, temperature))
    if distractors:
        from npbrs.domains.distractors import add_distractors

        ds = add_distractors(ds, domain, distractors, seed)
    return ds


class SwitchingDomain:
    """The registry's capabilities of a continuous domain whose experts switch with a sticky skill sequence
    (the boat): its kind, and demonstrations by :func:`simulate_switching` (``npbrs simulate``)."""

    #: the domain's kind in the registry (:mod:`npbrs.domains.registry`)
    kind: ClassVar[str] = "continuous"

    def simulate_demonstrations(self, num_trajectories: int | None, length: int, switch_prob: float, seed: int,
                                *, epsilon: float = 0.0, temperature: float | None = None,
                                distractors: int = 0) -> xr.Dataset:
        """:func:`simulate_switching` of ``num_trajectories`` (default 16) demonstrations of ``length`` steps."""
        num_trajectories = 16 if num_trajectories is None else num_trajectories
        return simulate_switching(self, num_trajectories, length, switch_prob, seed, epsilon=epsilon,
                                  temperature=temperature, distractors=distractors)

    def describe_demonstrations(self, ds: xr.Dataset) -> str:
        """What ``npbrs simulate`` reports of the demonstrations: their number and length."""
        return f"{ds.sizes['trajectory']} x {ds.sizes['time']} steps of {self.name}"


def params_json(params) -> str:
    """A parameters dataclass as the JSON object stored in a Dataset's ``domain_params``."""
    import dataclasses

    return json.dumps(dataclasses.asdict(params), sort_keys=True)


class LearnedLookahead:
    """A lookahead model whose dynamics are learned (module docstring) and whose features are a domain's.

    Parameters
    ----------
    dynamics : ForestDynamics
        Fitted on the domain's states.
    domain : ContinuousDomain
        Supplies ``features``, ``num_features``, ``num_actions``, ``state_names``.
    num_successors : int
        C: 1 for the expected successor, more for sampled ones.
    """

    def __init__(self, dynamics, domain, num_successors: int = 1):
        if isinstance(num_successors, bool) or not isinstance(num_successors, (int, np.integer)) \
                or num_successors < 1:
            raise ConfigError(f"learned num_successors must be a positive integer, got {num_successors!r}")
        self.dynamics = dynamics
        self.domain = domain
        self.num_actions = int(domain.num_actions)
        self.num_features = int(domain.num_features)
        self.num_successors = int(num_successors)
        self.state_names = tuple(domain.state_names)

    def features(self, states):
        """The domain's reward features."""
        return self.domain.features(states)

    def successors(self, states, actions, rng=None):
        """Expected (C = 1) or sampled successors (m, A', C, d) of the learned model, probabilities 1/C."""
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.int64)
        m, dim, num_a, num_c = states.shape[0], states.shape[1], actions.shape[0], self.num_successors
        tiled = np.repeat(states, num_a, axis=0)
        acts = np.tile(actions, m)
        if num_c == 1:
            nxt = self.dynamics.expected(tiled, acts)
        else:
            rng = np.random.default_rng(0) if rng is None else rng
            nxt = self.dynamics.successors(tiled, acts, num=num_c, rng=rng)
        return nxt.reshape(m, num_a, num_c, dim), np.full((m, num_a, num_c), 1.0 / num_c)


def learned_lookahead(domain: ContinuousDomain, ds: xr.Dataset, *, num_successors: int = 1,
                      n_estimators: int = 10, max_samples: float = 0.55, seed: int = 0) -> LearnedLookahead:
    """A :class:`LearnedLookahead` fitted to the transitions of continuous demonstrations.

    The transitions are (s_t, a_t, s_{t+1}) for every step t inside a trajectory's length, s_{L} being the
    ``final_state`` variable where the file has it (otherwise the last step is left out). Every state
    variable is modelled as continuous (a regression forest of its effect s'_v - s_v).
    """
    from npbrs.model.dynamics import ForestDynamics

    states, actions, nxt = continuous_transitions(ds)
    if not len(states):
        raise InputError("the demonstrations have no transitions to learn a model from")
    model = ForestDynamics(n_estimators=n_estimators, max_samples=max_samples, seed=seed)
    model.fit(states, actions, nxt, discrete=False, num_actions=domain.num_actions)
    return LearnedLookahead(model, domain, num_successors)


def continuous_transitions(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The transitions (s_t, a_t, s_{t+1}) of continuous demonstrations, in trajectory-major order.

    Every step t inside a trajectory's length whose successor is known: s_{t+1} is the next row of ``state``,
    or for the last step the ``final_state`` variable where the file has it (otherwise the last step is left
    out).

    Returns
    -------
    states : float (n, d)
    actions : int64 (n,)
    next_states : float (n, d)
    """
    states = np.asarray(ds["state"].values, dtype=np.float64)
    actions = np.asarray(ds["action"].values)
    lengths = np.asarray(ds["length"].values)
    num_traj, num_steps, dim = states.shape
    nxt = np.concatenate([states[:, 1:], np.full((num_traj, 1, dim), np.nan)], axis=1)
    # the row after a trajectory's last step is padding (or nothing): not a successor
    nxt[np.arange(num_traj), lengths - 1] = np.nan
    if "final_state" in ds:
        final = np.asarray(ds["final_state"].values, dtype=np.float64)
        nxt[np.arange(num_traj), lengths - 1] = final
    keep = (np.arange(num_steps)[None, :] < lengths[:, None]) & np.isfinite(nxt).all(-1)
    return states[keep], actions[keep].astype(np.int64), nxt[keep]
