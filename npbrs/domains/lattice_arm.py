"""The arm on its action lattice (thesis 4.4.1): features, a lookahead planner and skills run to termination.

State and actions (thesis 4.4.1): the state is the 7 joint angles and the gripper; there are 16 actions,
``+5 deg`` and ``-5 deg`` on each joint (action ``2 j`` raises joint j, ``2 j + 1`` lowers it) and ``open``
and ``close`` (14, 15), which move the gripper one of ``gripper_levels - 1`` steps between open and closed.
A move past a joint's range or the gripper's travel leaves the state as it is. Every reachable state
therefore lies on a lattice::

    q = home + step * k,  k in Z^7 within the ranges,   closed = g / (gripper_levels - 1),  g in {0, ..}

and a continuous state ``s = (q_1, .., q_7, closed)`` (radians and the closed fraction, 0 = open) is stored
in the demonstrations beside its lattice coordinates ``(k, g)``. The arm is the Barrett WAM of
:mod:`npbrs.domains.arm_model` (the thesis used Baxter's right arm in simulation and a WAM on the robot; the
same WAM here for both).

Reward features (thesis: Gaussians with artificially large widths, plus the gripper): for each named
location c_j (Cartesian, metres) ``near_j = exp(-|x(q) - c_j|^2 / (2 sigma^2))`` with x(q) the tool point
by forward kinematics in Pinocchio, then ``closed``; domains that pour add ``tilt = (1 + u(q) . e_z) / 2``,
with u(q) the tool's approach axis (0 pointing straight down, 1 straight up). Forward kinematics runs once
per distinct arm configuration, in batches: :class:`~npbrs.domains.arm_model.KinematicsCache` keys every lattice point by one
integer and keeps the tool point and axis of every configuration seen, so that planners (and any emission
building lookahead trees) gather features from arrays and never call Pinocchio or MuJoCo in their loops.

Skills are reward weights over those features; a skill's policy is a depth-``depth`` exhaustive lookahead
(the thesis's sparse sampling planner; the lattice dynamics are deterministic, so sampling one successor
is exact) on the reward of the state reached::

    Q_h(s, a) = r(s') + discount * V_{h-1}(s'),  V_h(s) = max_a Q_h(s, a),  V_0 = 0,  r(s) = w . phi(s)

acting greedily (ties to the lowest action). A skill *terminates* at s when no plan beats staying put,
``max_a Q_h(s, a) <= r(s) (1 + discount + .. + discount^(h-1)) + progress_tol`` (its goal reached: the
location, the gripper fully open; comparing with the best state in reach instead would let a planner
procrastinate forever with moves that change nothing, such as turning the wrist about the tool axis),
when it would revisit a state of the same run, or after ``max_segment`` steps.

:class:`LatticeArm` is the arm domains' common base (:mod:`npbrs.domains.arm`, :mod:`npbrs.domains.drinks`);
its kind in the registry is ``"task"``: demonstrations follow a task, switching skills at goals.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, ClassVar

import numpy as np
import xarray as xr

from npbrs.domains.arm_model import NUM_JOINTS, WAM, ArmKinematics, KinematicsCache
from npbrs.errors import ConfigError, InputError

__all__ = ["CLOSE", "NUM_JOINTS", "OPEN", "LatticeArm", "SkillRun"]

#: the gripper's actions (after the two per joint)
OPEN, CLOSE = 14, 15


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


class SkillRun:
    """The path of one skill run to termination: lattice states (T + 1, 8), actions (T,), and why it
    stopped ("goal", "cycle" or "limit")."""

    def __init__(self, lattice: np.ndarray, actions: np.ndarray, reason: str):
        self.lattice, self.actions, self.reason = lattice, actions, reason

    def __len__(self) -> int:
        return len(self.actions)


class LatticeArm:
    """The arm on its action lattice, with cached features and a lookahead planner (module docstring).

    It follows the continuous-domain protocol of :mod:`npbrs.domains.continuous` (``num_actions``,
    ``num_successors``, ``num_features``, ``features``, ``successors``, ``reset``, ``step``, the experts'
    horizon and discount) on continuous states (..., 8); the ``*_lattice`` methods take the integer lattice
    coordinates (..., 8) = (k_1..k_7, g).
    """

    name: ClassVar[str] = "arm"
    #: the domain's kind in the registry (:mod:`npbrs.domains.registry`): demonstrations follow a task
    kind: ClassVar[str] = "task"
    action_names: ClassVar[tuple[str, ...]] = (
        *(f"joint{j + 1}{sign}" for j in range(NUM_JOINTS) for sign in ("+", "-")), "open", "close")
    #: whether the features include the tool's tilt
    with_tilt: ClassVar[bool] = False

    def __init__(self, params, kin: ArmKinematics = WAM, *, skill_names: tuple[str, ...],
                 true_weights: np.ndarray):
        self.params = params
        self.kin = kin
        self.step_rad = math.radians(params.step_deg)
        self.home = np.asarray(params.home)
        lower, upper = np.asarray(kin.lower), np.asarray(kin.upper)
        if np.any(self.home < lower) or np.any(self.home > upper):
            raise ConfigError(f"{self.name} home {params.home} lies outside the joint ranges")
        self.k_low = np.ceil((lower - self.home) / self.step_rad - 1e-9).astype(np.int64)
        self.k_high = np.floor((upper - self.home) / self.step_rad + 1e-9).astype(np.int64)
        self.location_names = tuple(name for name, _ in params.locations)
        self.locations = np.array([xyz for _, xyz in params.locations])
        self.feature_names = (*(f"near_{n}" for n in self.location_names), "closed",
                              *(("tilt",) if self.with_tilt else ()))
        self.skill_names = tuple(skill_names)
        self.true_weights = np.asarray(true_weights, dtype=np.float64)
        if self.true_weights.shape != (len(self.skill_names), len(self.feature_names)):
            raise ConfigError(f"{self.name} true weights must be (skills, features) = "
                              f"{(len(self.skill_names), len(self.feature_names))}")
        self.cache = KinematicsCache(kin, self.home, self.step_rad, self.k_low, self.k_high)
        moves = np.zeros((16, NUM_JOINTS + 1), dtype=np.int64)
        for j in range(NUM_JOINTS):
            moves[2 * j, j], moves[2 * j + 1, j] = 1, -1
        moves[OPEN, NUM_JOINTS], moves[CLOSE, NUM_JOINTS] = -1, 1
        self.moves = moves
        self.low = np.append(self.k_low, 0)
        self.high = np.append(self.k_high, params.gripper_levels - 1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"

    # --- sizes --------------------------------------------------------------------------------------
    num_actions: ClassVar[int] = 16
    state_dim: ClassVar[int] = NUM_JOINTS + 1

    @property
    def num_features(self) -> int:
        return len(self.feature_names)

    @property
    def num_skills(self) -> int:
        return len(self.skill_names)

    def params_json(self) -> str:
        return json.dumps(dataclasses.asdict(self.params), sort_keys=True)

    # --- lattice <-> continuous states ---------------------------------------------------------------
    def to_state(self, lattice) -> np.ndarray:
        """Continuous states (..., 8) of lattice points (..., 8)."""
        lattice = np.asarray(lattice)
        q = self.home + self.step_rad * lattice[..., :NUM_JOINTS]
        closed = lattice[..., NUM_JOINTS:] / (self.params.gripper_levels - 1)
        return np.concatenate([q, closed], axis=-1)

    def to_lattice(self, states, *, tol: float | None = None) -> np.ndarray:
        """The nearest lattice points (..., 8) of continuous states (..., 8), clipped to the ranges.

        With ``tol`` a state farther than ``tol`` (in lattice units) from its lattice point is an InputError
        (demonstrations must lie on the lattice); without it, states are rounded (a learned model's
        predictions)."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape[-1:] != (self.state_dim,):
            raise InputError(f"{self.name} states must have {self.state_dim} values (7 joint angles and the "
                             f"gripper), got shape {states.shape}")
        if not np.all(np.isfinite(states)):
            raise InputError(f"{self.name} states must be finite")
        units = np.concatenate([(states[..., :NUM_JOINTS] - self.home) / self.step_rad,
                                states[..., NUM_JOINTS:] * (self.params.gripper_levels - 1)], axis=-1)
        lattice = np.rint(units)
        if tol is not None:
            off = np.abs(units - lattice).max(axis=-1) > tol
            if off.any():
                where = tuple(int(i) for i in np.argwhere(off)[0])
                raise InputError(f"{self.name} state at index {where} is not on the action lattice "
                                 f"({self.params.step_deg} degree steps from home, "
                                 f"{self.params.gripper_levels} gripper levels)")
        return np.clip(lattice.astype(np.int64), self.low, self.high)

    # --- dynamics and features --------------------------------------------------------------------------
    def successors_lattice(self, lattice, actions) -> np.ndarray:
        """The lattice point each action leads to (deterministic), shape broadcast (..., 8)."""
        actions = np.asarray(actions)
        if actions.size and (not np.issubdtype(actions.dtype, np.integer) or actions.min() < 0
                             or actions.max() >= self.num_actions):
            raise InputError(f"{self.name} actions must be integers in [0, {self.num_actions})")
        nxt = np.asarray(lattice, dtype=np.int64) + self.moves[actions]
        return np.clip(nxt, self.low, self.high)

    def tool(self, lattice) -> np.ndarray:
        """Tool point (..., 3) of lattice points (..., 8) (cached forward kinematics)."""
        return self.cache.lookup(np.asarray(lattice)[..., :NUM_JOINTS])[..., :3]

    def features_lattice(self, lattice) -> np.ndarray:
        """phi (..., F) of lattice points (..., 8): the location Gaussians, closed, and tilt if any."""
        lattice = np.asarray(lattice, dtype=np.int64)
        kin = self.cache.lookup(lattice[..., :NUM_JOINTS])
        diff = kin[..., None, :3] - self.locations
        near = np.exp(-0.5 * np.sum(diff * diff, axis=-1) / self.params.sigma ** 2)
        closed = lattice[..., NUM_JOINTS:] / (self.params.gripper_levels - 1)
        parts = [near, closed]
        if self.with_tilt:
            parts.append(0.5 * (1.0 + kin[..., 5:6]))
        return np.concatenate(parts, axis=-1)

    def features(self, states) -> np.ndarray:
        """phi (..., F) of continuous states (..., 8) (rounded to the lattice, see :meth:`to_lattice`)."""
        return self.features_lattice(self.to_lattice(states))

    def successors(self, states, actions, rng: np.random.Generator | None = None):
        """The lookahead model's successors: states (m, 8) under each of the actions (A',) give
        ``(next_states (m, A', 1, 8), prob (m, A', 1))``, one branch of probability 1 (deterministic;
        ``rng`` is not used)."""
        lattice = self.to_lattice(states)
        actions = np.asarray(actions)
        nxt = self.successors_lattice(lattice[:, None, :], actions[None, :])
        return self.to_state(nxt)[:, :, None, :], np.ones((lattice.shape[0], actions.shape[0], 1))

    def reset(self, rng: np.random.Generator, num: int = 1) -> np.ndarray:
        """``num`` initial continuous states (num, 8): home + uniform offsets within ``init_spread`` steps,
        gripper open."""
        spread = self.params.init_spread
        k = rng.integers(-spread, spread + 1, size=(int(num), NUM_JOINTS))
        lattice = np.concatenate([np.clip(k, self.k_low, self.k_high), np.zeros((int(num), 1), np.int64)], axis=1)
        return self.to_state(lattice)

    def step(self, states, actions, rng: np.random.Generator | None = None) -> np.ndarray:
        """One step of the (deterministic) dynamics: states (m, 8) and actions (m,) give states (m, 8)."""
        return self.to_state(self.successors_lattice(self.to_lattice(states), np.asarray(actions)))

    #: branches per (state, action) of the lookahead model
    num_successors: ClassVar[int] = 1

    @property
    def expert_horizon(self) -> int:
        """The experts' lookahead depth (``params.depth``)."""
        return self.params.depth

    @property
    def expert_discount(self) -> float:
        """The experts' discount (``params.discount``)."""
        return self.params.discount

    # --- planning -----------------------------------------------------------------------------------------
    def lookahead(self, lattice, weights, depth: int | None = None, discount: float | None = None):
        """Depth-h values of every action and the best reward within reach.

        Parameters
        ----------
        lattice : int array (N, 8)
        weights : float array (F,) or (N, F)
            Reward weights (one skill for all states, or one per state).
        depth, discount : defaults from the parameters

        Returns
        -------
        q : float array (N, A)
            Q_h(s, a) (module docstring).
        best : float array (N,)
            The largest reward r(s') over all states within h steps of s (s itself included).
        """
        depth = self.params.depth if depth is None else int(depth)
        discount = self.params.discount if discount is None else float(discount)
        lattice = np.asarray(lattice, dtype=np.int64)
        weights = np.asarray(weights, dtype=np.float64)
        num = lattice.shape[0]
        w = np.broadcast_to(weights, (num, self.num_features))
        levels = [lattice[:, None, :]]  # level l: (N, A^l, 8)
        for _ in range(depth):
            prev = levels[-1]
            nxt = self.successors_lattice(prev[:, :, None, :], np.arange(self.num_actions)[None, None, :])
            levels.append(nxt.reshape(num, -1, self.state_dim))
        rewards = [np.einsum("nmf,nf->nm", self.features_lattice(level), w) for level in levels]
        value = np.zeros_like(rewards[-1])
        for level in range(depth, 0, -1):
            q = rewards[level] + discount * value  # (N, A^level)
            value = q.reshape(num, -1, self.num_actions).max(axis=-1) if level > 1 else q
        best = np.max(np.concatenate(rewards, axis=1), axis=1)
        return value, best

    def done(self, q: np.ndarray, here: np.ndarray, depth: int | None = None,
             discount: float | None = None) -> np.ndarray:
        """Whether a skill terminates (module docstring) given its Q (N, A) and rewards r(s) (N,)."""
        depth = self.params.depth if depth is None else int(depth)
        discount = self.params.discount if discount is None else float(discount)
        stay = np.asarray(here) * sum(discount ** level for level in range(depth))
        return q.max(axis=-1) <= stay + self.params.progress_tol

    def greedy(self, q: np.ndarray) -> np.ndarray:
        """argmax over the last axis, ties within 1e-9 (relative) going to the lowest action."""
        tie = 1e-9 * np.maximum(1.0, np.abs(q).max(axis=-1, keepdims=True))
        return np.argmax(q >= q.max(axis=-1, keepdims=True) - tie, axis=-1)

    def run_skill(self, lattice, weights, max_steps: int | None = None, depth: int | None = None,
                  discount: float | None = None, choose=None) -> SkillRun:
        """Act greedily with a skill's planner from one lattice point (8,) until it terminates.

        ``choose(q (1, A)) -> actions (1,)`` replaces the greedy choice (a noisy demonstrator,
        :func:`npbrs.domains.experts.noisy_chooser`); a noisy skill may revisit states, so only the greedy one
        stops at a cycle (a noisy one runs until it terminates or ``max_steps``)."""
        max_steps = self.params.max_segment if max_steps is None else int(max_steps)
        current = np.asarray(lattice, dtype=np.int64)
        path, actions, seen = [current], [], {current.tobytes()}
        weights = np.asarray(weights, dtype=np.float64)
        reason = "limit"
        for _ in range(max_steps):
            q, _ = self.lookahead(current[None], weights, depth=depth, discount=discount)
            here = self.features_lattice(current[None]) @ weights
            if self.done(q, here, depth, discount)[0]:
                reason = "goal"
                break
            action = int((self.greedy if choose is None else choose)(q)[0])
            nxt = self.successors_lattice(current, action)
            if choose is None and nxt.tobytes() in seen:
                reason = "cycle"
                break
            seen.add(nxt.tobytes())
            actions.append(action)
            path.append(nxt)
            current = nxt
        return SkillRun(np.array(path), np.array(actions, dtype=np.int64), reason)

    def skill_index(self, skill) -> int:
        if isinstance(skill, str) and skill in self.skill_names:
            return self.skill_names.index(skill)
        if _is_int(skill) and 0 <= skill < self.num_skills:
            return int(skill)
        raise ConfigError(f"unknown {self.name} skill {skill!r}; known skills: {', '.join(self.skill_names)}")

    def rewards_lattice(self, lattice, skills) -> np.ndarray:
        """True rewards r_{skills}(s) of lattice points (..., 8) under true skills (...)."""
        return np.einsum("...f,...f->...", self.features_lattice(lattice), self.true_weights[np.asarray(skills)])

    # --- demonstrations -----------------------------------------------------------------------------------
    def _dataset(self, lattice_paths, action_paths, skill_paths, attrs) -> xr.Dataset:
        from npbrs.io import make_demonstrations

        lengths = [len(a) for a in action_paths]
        states = [self.to_state(p[:-1]) for p in lattice_paths]
        ds = make_demonstrations(state=states, action=action_paths, true_skill=skill_paths, lengths=lengths,
                                 attrs=attrs)
        n, t = ds.sizes["trajectory"], ds.sizes["time"]
        lattice = np.full((n, t + 1, self.state_dim), 0, dtype=np.int64)
        reward = np.zeros((n, t))
        for i, (path, skills) in enumerate(zip(lattice_paths, skill_paths)):
            lattice[i, : len(path)] = path
            lattice[i, len(path):] = path[-1]
            reward[i, : len(skills)] = self.rewards_lattice(path[1:], skills)
        ds["lattice"] = (("trajectory", "step", "lattice_dim"), lattice)
        ds["reward"] = (("trajectory", "time"), reward)
        ds = ds.assign_coords(state_dim=list(self.state_names))
        return ds

    def simulate_demonstrations(self, num_trajectories: int | None, length: int, switch_prob: float, seed: int,
                                *, epsilon: float = 0.0, temperature: float | None = None,
                                distractors: int = 0) -> xr.Dataset:
        """``npbrs simulate``: the task's demonstrations (the subclass's ``simulate``), each cut at ``length``
        steps; the skills switch at goals, so ``switch_prob`` is not used."""
        return self.simulate(num_trajectories, seed, max_length=length, epsilon=epsilon, temperature=temperature,
                             distractors=distractors)

    def describe_demonstrations(self, ds: xr.Dataset) -> str:
        """What ``npbrs simulate`` reports of the demonstrations: their number and range of lengths."""
        return (f"{ds.sizes['trajectory']} demonstrations of {self.name}, "
                f"{int(ds['length'].min())}-{int(ds['length'].max())} steps")

    def learned_model(self, dataset, *, seed: int = 0, n_estimators: int = 10, max_samples: float = 0.55):
        """The lookahead model learned from demonstrations (:class:`npbrs.domains.arm_learned.LearnedArmModel`)."""
        from npbrs.domains.arm_learned import LearnedArmModel

        return LearnedArmModel(self, dataset, seed=seed, n_estimators=n_estimators, max_samples=max_samples)

    @property
    def state_names(self) -> tuple[str, ...]:
        return (*(f"q{j + 1}" for j in range(NUM_JOINTS)), "closed")

    def base_attrs(self) -> dict[str, Any]:
        return {"domain": self.name, "domain_params": self.params_json(), "num_actions": self.num_actions,
                "skill_names": ",".join(self.skill_names), "action_names": ",".join(self.action_names),
                "feature_names": ",".join(self.feature_names)}

    def lattice_from_dataset(self, dataset) -> np.ndarray:
        """The lattice paths (N, T + 1, 8) of a demonstrations Dataset (``lattice`` or rounded ``state``)."""
        if "lattice" in dataset:
            lattice = np.asarray(dataset["lattice"].values, dtype=np.int64)
            if lattice.ndim != 3 or lattice.shape[2] != self.state_dim:
                raise InputError(f"variable 'lattice' must be (trajectory, step, {self.state_dim})")
            return np.clip(lattice, self.low, self.high)
        states = np.asarray(dataset["state"].values)
        return self.to_lattice(states, tol=1e-6)
