"""The robot arm domain (thesis 4.4.1): a 7-DOF arm with a gripper reaching, grasping and carrying objects.

The arm, its lattice of states, its reward features and its skills' planner are those of
:mod:`npbrs.domains.lattice_arm` (:class:`LatticeArm`, re-exported here). The
chapter 4 demonstrations chain skills in the thesis's task (pick up A, bring it to C and back, then the same
for B), switching "at goal locations", i.e. when the active skill terminates.

True skills (chapter 4): A, B, C move to the locations A, B, C (C also rewards a closed gripper, the object
must not be dropped on the way), D opens the gripper, E closes it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import xarray as xr

from npbrs.domains.arm_model import NUM_JOINTS, KinematicsCache  # noqa: F401 - re-exported
from npbrs.domains.lattice_arm import CLOSE, OPEN, LatticeArm, SkillRun, _is_int  # noqa: F401 - re-exported
from npbrs.errors import ConfigError

__all__ = [
    "noisy_demonstrator",
    "ArmDomain",
    "ArmParams",
    "KinematicsCache",
    "LatticeArm",
    "SkillRun",
]


def _locations(value, where: str) -> tuple[tuple[str, tuple[float, float, float]], ...]:
    try:
        items = tuple((str(name), tuple(float(c) for c in xyz)) for name, xyz in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} locations must be (name, (x, y, z)) pairs, got {value!r}") from None
    if not items or any(len(xyz) != 3 or not all(math.isfinite(c) for c in xyz) for _, xyz in items):
        raise ConfigError(f"{where} locations must be (name, (x, y, z)) pairs of finite numbers, got {value!r}")
    if len({name for name, _ in items}) != len(items):
        raise ConfigError(f"{where} location names must be distinct, got {[n for n, _ in items]}")
    return items


@dataclasses.dataclass(frozen=True)
class ArmParams:
    """Every choice of the arm domain that the thesis leaves open, with its default.

    Attributes
    ----------
    step_deg : float
        The joint increment of one action (thesis: 5 degrees).
    gripper_levels : int
        Gripper positions from open to closed (>= 2); the thesis's "open and close by a small amount".
    home : 7 floats
        The lattice origin (radians): the tool above the table, pointing down.
    locations : (name, (x, y, z)) pairs
        The object locations A, B and the target C (metres; world frame, base at the origin).
    sigma : float
        Width of the location Gaussians (metres; "artificially large").
    depth, discount : int, float
        The experts' lookahead depth and discount.
    progress_tol : float
        A skill terminates when no plan beats staying put by more than this (module docstring).
    max_segment : int
        The longest a skill runs in a demonstration.
    init_spread : int
        Demonstrations start at home + k, k uniform in [-init_spread, init_spread]^7 lattice steps, gripper open.
    plan : skill names
        The chapter 4 task as a sequence of skills.
    """

    step_deg: float = 5.0
    gripper_levels: int = 5
    home: tuple[float, ...] = (0.0, 0.6, 0.0, 1.9, 0.0, 0.6, 0.0)
    locations: tuple = (("A", (0.55, 0.35, 0.55)), ("B", (0.55, -0.35, 0.55)), ("C", (0.85, 0.0, 0.6)))
    sigma: float = 0.3
    depth: int = 2
    discount: float = 0.9
    progress_tol: float = 1e-3
    max_segment: int = 80
    init_spread: int = 3
    plan: tuple[str, ...] = ("A", "E", "C", "A", "D", "B", "E", "C", "B", "D")

    def __post_init__(self):
        _check_common(self, "arm")
        object.__setattr__(self, "plan", tuple(str(p) for p in self.plan))


def _check_common(params, where: str) -> None:
    for name in ("step_deg", "sigma", "discount", "progress_tol"):
        value = getattr(params, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} {name} must be a finite number, got {value!r}")
        object.__setattr__(params, name, float(value))
    if not 0 < params.step_deg <= 45:
        raise ConfigError(f"{where} step_deg must be in (0, 45], got {params.step_deg}")
    if params.sigma <= 0:
        raise ConfigError(f"{where} sigma must be positive, got {params.sigma}")
    if not 0 <= params.discount <= 1:
        raise ConfigError(f"{where} discount must be in [0, 1], got {params.discount}")
    for name, low in (("gripper_levels", 2), ("depth", 1), ("max_segment", 1), ("init_spread", 0)):
        value = getattr(params, name)
        if not _is_int(value) or value < low:
            raise ConfigError(f"{where} {name} must be an integer >= {low}, got {value!r}")
    if params.depth > 4:
        raise ConfigError(f"{where} depth must be <= 4 (16^depth leaves per state), got {params.depth}")
    try:
        home = tuple(float(v) for v in params.home)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} home must be 7 joint angles, got {params.home!r}") from None
    if len(home) != NUM_JOINTS or not all(math.isfinite(v) for v in home):
        raise ConfigError(f"{where} home must be 7 finite joint angles, got {params.home!r}")
    object.__setattr__(params, "home", home)
    object.__setattr__(params, "locations", _locations(params.locations, where))


class ArmDomain(LatticeArm):
    """The chapter 4 arm task (module docstring) for given :class:`ArmParams` (None: the defaults)."""

    name = "arm"
    params_type = ArmParams
    skill_names_default = ("A", "B", "C", "D", "E")

    def __init__(self, params: ArmParams | None = None):
        params = ArmParams() if params is None else params
        names = [n for n, _ in params.locations]
        if names != ["A", "B", "C"]:
            raise ConfigError(f"the arm task needs the locations A, B, C, got {names}")
        weights = np.zeros((5, 4))
        weights[0, 0] = weights[1, 1] = weights[2, 2] = 1.0
        weights[2, 3] = 0.5  # C: keep the object held on the way
        weights[3, 3], weights[4, 3] = -1.0, 1.0  # D opens, E closes
        super().__init__(params, skill_names=self.skill_names_default, true_weights=weights)
        for skill in params.plan:
            self.skill_index(skill)

    def scene(self):
        """What the renderer shows: the objects at A and B (grasped at their middle), a marker below C,
        and the table under them: ``(objects, table)`` (see :func:`npbrs.domains.arm_model.mjcf`)."""
        from npbrs.domains.arm_model import SceneObject

        half = 0.06
        top = float(min(self.locations[:2, 2])) - half
        objects = (
            SceneObject("object_A", (*self.locations[0, :2], self.locations[0, 2] - half), "cylinder",
                        (0.035, half), (0.85, 0.25, 0.2, 1.0)),
            SceneObject("object_B", (*self.locations[1, :2], self.locations[1, 2] - half), "cylinder",
                        (0.035, half), (0.2, 0.45, 0.85, 1.0)),
            SceneObject("target_C", (*self.locations[2, :2], top), "marker", (0.07,), (0.2, 0.7, 0.3, 1.0),
                        movable=False),
        )
        return objects, (0.75, 0.0, 0.4, 0.6, top)

    def demonstrate(self, rng: np.random.Generator, choose=None):
        """One demonstration of the task: the plan's skills in turn, each until it terminates (``choose``: a
        noisy demonstrator's action choice, see :meth:`run_skill`).

        Returns ``(lattice (T + 1, 8), actions (T,), skills (T,))``."""
        current = self.to_lattice(self.reset(rng)[0])
        paths, actions, skills = [current[None]], [], []
        for skill in self.params.plan:
            k = self.skill_index(skill)
            run = self.run_skill(current, self.true_weights[k], choose=choose)
            paths.append(run.lattice[1:])
            actions.append(run.actions)
            skills.append(np.full(len(run), k, dtype=np.int64))
            current = run.lattice[-1]
        return np.concatenate(paths), np.concatenate(actions), np.concatenate(skills)

    def simulate(self, num_trajectories: int | None = None, seed: int = 0,
                 max_length: int | None = None, *, epsilon: float = 0.0, temperature: float | None = None,
                 distractors: int = 0) -> xr.Dataset:
        """``num_trajectories`` (default 8, as many as the thesis's boat domain; it does not say how many
        arm demonstrations it used) demonstrations of the task (each as long as the planner takes, cut at
        ``max_length`` steps), as a Dataset: ``state`` (trajectory, time, 8), ``action``, ``true_skill``,
        ``reward`` (the true skill's reward of the state reached), ``length``, and ``lattice`` (trajectory,
        step, 8), the lattice path including the final state. ``epsilon`` / ``temperature`` make the
        demonstrator noisy, ``distractors`` adds unused reward features (:func:`noisy_demonstrator`)."""
        num_trajectories = 8 if num_trajectories is None else num_trajectories
        if not _is_int(num_trajectories) or num_trajectories < 1:
            raise ConfigError(f"num_trajectories must be a positive integer, got {num_trajectories!r}")
        if not _is_int(seed) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        if max_length is not None and (not _is_int(max_length) or max_length < 1):
            raise ConfigError(f"max_length must be a positive integer, got {max_length!r}")
        choose, finish = noisy_demonstrator(self, seed, epsilon, temperature, distractors)
        rngs = np.random.default_rng(int(seed)).spawn(int(num_trajectories))
        lattice, actions, skills = [], [], []
        for rng in rngs:
            path, acts, sk = self.demonstrate(rng, choose)
            if max_length is not None:
                path, acts, sk = path[: max_length + 1], acts[:max_length], sk[:max_length]
            lattice.append(path)
            actions.append(acts)
            skills.append(sk)
        attrs = {**self.base_attrs(), "seed": int(seed)}
        return finish(self._dataset(lattice, actions, skills, attrs))


def noisy_demonstrator(domain, seed: int, epsilon: float, temperature: float | None, distractors: int):
    """(choose, finish) of a task domain's simulation: the noisy action choice (None for the greedy planner)
    drawing from the noise stream of ``seed``, and a function completing the Dataset with the noise's
    attributes and the distractor features (:mod:`npbrs.domains.experts`, :mod:`npbrs.domains.distractors`)."""
    from npbrs.domains.distractors import add_distractors, check_distractors
    from npbrs.domains.experts import check_noise, noise_attrs, noise_rng, noisy_chooser

    epsilon, temperature = check_noise(epsilon, temperature)
    distractors = check_distractors(distractors)
    noisy = epsilon > 0.0 or temperature is not None
    choose = noisy_chooser(epsilon, temperature, noise_rng(seed), None) if noisy else None

    def finish(ds):
        if noisy:
            ds.attrs.update(noise_attrs(epsilon, temperature))
        return add_distractors(ds, domain, distractors, seed) if distractors else ds

    return choose, finish
