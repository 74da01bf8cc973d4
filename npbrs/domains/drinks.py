"""The drink-making domain (thesis chapter 5): the WAM arm adds coffee, sugar and cocoa to a pot.

The arm, its 16 actions, its lattice of states and the cached forward kinematics are those of
:mod:`npbrs.domains.arm` (the thesis: 8 state variables, the 7 joint angles and the hand, open or closed;
``gripper_levels`` = 2 by default). Three containers (coffee, sugar, cocoa) stand on a table beside a pot.
Features: ``near_coffee``, ``near_sugar``, ``near_cocoa``, ``near_pot`` (wide Gaussians of the tool point's
distance to each container's grasp point and to the pouring point above the pot), ``closed`` and ``tilt``
(0 with the tool pointing down, a container held upright; 0.5 with it horizontal, pouring).

The demonstrations' annotations (display only) are the thesis's: A move to pot, B pour, C move to coffee,
D move to sugar, E move to cocoa, F close gripper, G open gripper. Each annotated skill is the teleoperator's
intent, a reward over the features (:data:`INTENT_WEIGHTS`); a drink is made ingredient by ingredient::

    [G] move to X, F, A, B, A, move to X, G        (X = each ingredient of the recipe in turn)

How a person at a keyboard makes a demonstration (:meth:`DrinksDomain.teleoperate`): at each step the key
the intent's planner would press, except that with probability ``hesitation_prob`` they press some other
joint's key and then take it back (a hesitation), with probability ``wrong_key_prob`` they press a wrong
key and correct it a few steps later, and when a move reaches its goal they overshoot it by one step with
probability ``overshoot_prob`` and come back. A pour ends when the tilt reaches ``pour_tilt``.

Whether a drink got made is tracked from the lattice path alone (:class:`DrinkTracker`): a container is
picked up when the hand closes with the tool within ``grasp_radius`` of it, poured when it is held with
tilt >= ``pour_tilt`` - 0.05 and the tool within ``pour_radius`` (horizontally) of the pot, and put down where
the hand opens.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import xarray as xr

from npbrs.domains.arm import _check_common, noisy_demonstrator
from npbrs.domains.lattice_arm import NUM_JOINTS, OPEN, LatticeArm, _is_int
from npbrs.errors import ConfigError

__all__ = ["DRINKS", "DrinkTracker", "DrinksDomain", "DrinksParams", "INTENT_WEIGHTS"]

#: the recipes: drink -> ingredients, in the order they are added
DRINKS = {
    "sugar water": ("sugar",),
    "coffee with sugar": ("coffee", "sugar"),
    "cocoa with sugar": ("cocoa", "sugar"),
    "mocha": ("coffee", "sugar", "cocoa"),
}
INGREDIENTS = ("coffee", "sugar", "cocoa")
SKILLS = ("A", "B", "C", "D", "E", "F", "G")
SKILL_MEANING = {"A": "move to pot", "B": "pour", "C": "move to coffee", "D": "move to sugar",
                 "E": "move to cocoa", "F": "close gripper", "G": "open gripper"}
MOVE_SKILL = {"coffee": "C", "sugar": "D", "cocoa": "E"}

#: features: near_coffee, near_sugar, near_cocoa, near_pot, closed, tilt
INTENT_WEIGHTS = np.array([
    [0.0, 0.0, 0.0, 1.0, 0.0, -1.0],  # A move to pot, container upright
    [0.0, 0.0, 0.0, 0.5, 0.0, 2.0],  # B pour: tip the container over the pot
    [1.0, 0.0, 0.0, 0.0, 0.0, -1.0],  # C move to coffee
    [0.0, 1.0, 0.0, 0.0, 0.0, -1.0],  # D move to sugar
    [0.0, 0.0, 1.0, 0.0, 0.0, -1.0],  # E move to cocoa
    [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],  # F close
    [0.0, 0.0, 0.0, 0.0, -1.0, 0.0],  # G open
])


@dataclasses.dataclass(frozen=True)
class DrinksParams:
    """Every choice of the drink-making domain, with its default (see :class:`npbrs.domains.arm.ArmParams`
    for the arm's fields).

    Attributes
    ----------
    locations : (name, (x, y, z)) pairs
        Grasp points of coffee, sugar and cocoa, and the pouring point above the pot (metres).
    pour_tilt, pour_radius, grasp_radius : float
        A pour ends at this tilt; it counts within this horizontal distance of the pot; a close grasps a
        container within ``grasp_radius`` of the tool.
    hesitation_prob, wrong_key_prob, overshoot_prob : float
        The teleoperator's slips (module docstring).
    demonstrations : (drink, count) pairs
        The demonstrations :meth:`DrinksDomain.simulate` makes, in order (thesis: 3, 3, 2).
    """

    step_deg: float = 5.0
    gripper_levels: int = 2
    home: tuple[float, ...] = (0.0, 0.6, 0.0, 1.9, 0.0, 0.6, 0.0)
    locations: tuple = (("coffee", (0.62, 0.12, 0.55)), ("sugar", (0.42, 0.45, 0.55)),
                        ("cocoa", (0.45, -0.42, 0.55)), ("pot", (0.85, -0.2, 0.68)))
    sigma: float = 0.3
    depth: int = 2
    discount: float = 0.9
    progress_tol: float = 1e-3
    max_segment: int = 80
    init_spread: int = 0
    pour_tilt: float = 0.5
    pour_radius: float = 0.15
    grasp_radius: float = 0.08
    hesitation_prob: float = 0.04
    wrong_key_prob: float = 0.03
    overshoot_prob: float = 0.5
    demonstrations: tuple = (("coffee with sugar", 3), ("cocoa with sugar", 3), ("mocha", 2))

    def __post_init__(self):
        _check_common(self, "drinks")
        names = [n for n, _ in self.locations]
        if names != [*INGREDIENTS, "pot"]:
            raise ConfigError(f"drinks locations must be coffee, sugar, cocoa, pot in that order, got {names}")
        for name in ("pour_tilt", "pour_radius", "grasp_radius", "hesitation_prob", "wrong_key_prob",
                     "overshoot_prob"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise ConfigError(f"drinks {name} must be a non-negative number, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("hesitation_prob", "wrong_key_prob", "overshoot_prob"):
            if getattr(self, name) > 0.5:
                raise ConfigError(f"drinks {name} must be at most 0.5, got {getattr(self, name)}")
        try:
            demos = tuple((str(d), int(n)) for d, n in self.demonstrations)
        except (TypeError, ValueError):
            raise ConfigError("drinks demonstrations must be (drink, count) pairs") from None
        for drink, count in demos:
            if drink not in DRINKS or count < 0:
                raise ConfigError(f"drinks demonstrations: unknown drink {drink!r} or negative count; "
                                  f"drinks: {', '.join(DRINKS)}")
        if sum(n for _, n in demos) < 1:
            raise ConfigError("drinks demonstrations must ask for at least one demonstration")
        object.__setattr__(self, "demonstrations", demos)


class DrinkTracker:
    """What has happened to the containers along a lattice path (module docstring).

    ``held`` is the container in the hand (or None), ``where`` each container's grasp point, ``poured`` the
    ingredients poured so far, in order. :meth:`advance` consumes one transition; :meth:`in_place` says
    whether a container stands where it started."""

    def __init__(self, domain: "DrinksDomain"):
        self.domain = domain
        self.where = {name: domain.locations[i].copy() for i, name in enumerate(INGREDIENTS)}
        self.held: str | None = None
        self.poured: list[str] = []

    def in_place(self, name: str) -> bool:
        """Whether container ``name`` is not in the hand and stands within ``grasp_radius`` of its starting
        grasp point."""
        home = self.domain.locations[INGREDIENTS.index(name)]
        return self.held != name and float(np.linalg.norm(self.where[name] - home)) <= self.domain.params.grasp_radius

    def copy(self) -> "DrinkTracker":
        other = DrinkTracker.__new__(DrinkTracker)
        other.domain, other.held, other.poured = self.domain, self.held, list(self.poured)
        other.where = {k: v.copy() for k, v in self.where.items()}
        return other

    def key(self) -> tuple:
        return (self.held, tuple(self.poured), *(tuple(np.round(v, 3)) for v in self.where.values()))

    def advance(self, before: np.ndarray, after: np.ndarray) -> None:
        dom, p = self.domain, self.domain.params
        full = p.gripper_levels - 1
        tool = dom.tool(after)
        if self.held is None and after[NUM_JOINTS] == full and before[NUM_JOINTS] < full:
            dists = {name: np.linalg.norm(pos - tool) for name, pos in self.where.items()}
            name = min(dists, key=dists.get)
            if dists[name] <= p.grasp_radius:
                self.held = name
        elif self.held is not None and after[NUM_JOINTS] < before[NUM_JOINTS]:
            self.where[self.held] = np.array([tool[0], tool[1], dom.locations[0, 2]])
            self.held = None
        if self.held is not None:
            self.where[self.held] = tool.copy()
            tilt = dom.features_lattice(after)[5]
            if tilt >= p.pour_tilt - 0.05 and np.hypot(*(tool[:2] - dom.locations[3, :2])) <= p.pour_radius \
                    and self.held not in self.poured:
                self.poured.append(self.held)

    def run(self, lattice: np.ndarray) -> "DrinkTracker":
        for before, after in zip(lattice[:-1], lattice[1:]):
            self.advance(before, after)
        return self


class DrinksDomain(LatticeArm):
    """The drink-making domain (module docstring) for given :class:`DrinksParams` (None: the defaults)."""

    name = "drinks"
    params_type = DrinksParams
    with_tilt = True
    #: the rhirl emission's lookahead depth on this domain unless its options set ``horizon`` (the teleoperator's
    #: intents plan 2 steps deep too): 16 + 256 nodes per observed state, where the emission's default depth 3
    #: has 4,368, 16 times the cost of a sweep, and the fitted start's held-out scores of 128 windows under
    #: every window's fit did not fit in 23 GB (docs/results/drinks_speed.md)
    planning_horizon = 2

    def __init__(self, params: DrinksParams | None = None):
        params = DrinksParams() if params is None else params
        super().__init__(params, skill_names=SKILLS, true_weights=INTENT_WEIGHTS)

    def scene(self):
        """Containers (movable), the pot and the table: ``(objects, table)``."""
        from npbrs.domains.arm_model import SceneObject

        half = 0.06
        colours = {"coffee": (0.35, 0.2, 0.1, 1.0), "sugar": (0.95, 0.95, 0.92, 1.0),
                   "cocoa": (0.55, 0.3, 0.15, 1.0)}
        top = float(self.locations[0, 2]) - half
        objects = tuple(SceneObject(name, (*self.locations[i, :2], self.locations[i, 2] - half), "cylinder",
                                    (0.035, half), colours[name]) for i, name in enumerate(INGREDIENTS))
        pot = SceneObject("pot", (*self.locations[3, :2], top), "cylinder", (0.09, 0.06),
                          (0.6, 0.6, 0.65, 1.0), movable=False)
        return (*objects, pot), (0.7, 0.0, 0.45, 0.7, top)

    # --- teleoperation -------------------------------------------------------------------------------------
    def _intent_plan(self, drink: str) -> list[tuple[str, str | None]]:
        """The annotated skills of a drink: (skill, ingredient it concerns)."""
        plan = []
        for ingredient in DRINKS[drink]:
            move = MOVE_SKILL[ingredient]
            plan += [("G", None), (move, ingredient), ("F", ingredient), ("A", ingredient), ("B", ingredient),
                     ("A", ingredient), (move, ingredient), ("G", ingredient)]
        return plan

    def teleoperate(self, drink: str, rng: np.random.Generator, choose=None):
        """One keyboard demonstration of ``drink``: ``(lattice (T + 1, 8), actions (T,), annotation (T,))``;
        ``choose(q (1, A)) -> (1,)`` replaces the planned key (a noisy demonstrator) when given."""
        if drink not in DRINKS:
            raise ConfigError(f"unknown drink {drink!r}; drinks: {', '.join(DRINKS)}")
        p = self.params
        current = self.to_lattice(self.reset(rng)[0])
        path, actions, labels = [current], [], []

        def press(action, label):
            nonlocal current
            current = self.successors_lattice(current, action)
            path.append(current)
            actions.append(int(action))
            labels.append(label)

        for skill, _ in self._intent_plan(drink):
            k = self.skill_index(skill)
            w = self.true_weights[k]
            if skill == "G" and current[NUM_JOINTS] == 0:
                continue  # the hand is open already
            pending = []  # wrong keys to take back later: (action to undo, steps until noticed)
            for _ in range(p.max_segment):
                if skill == "B" and self.features_lattice(current)[5] >= p.pour_tilt:
                    break
                q, _ = self.lookahead(current[None], w)
                if self.done(q, self.features_lattice(current[None]) @ w)[0]:
                    break
                due = [i for i, (_, wait) in enumerate(pending) if wait <= 0]
                if due:
                    press(pending.pop(due[0])[0], k)
                    continue
                pending = [(a, wait - 1) for a, wait in pending]
                u = rng.random()
                joint_key = 2 * int(rng.integers(NUM_JOINTS)) + int(rng.integers(2))
                if u < p.hesitation_prob:
                    press(joint_key, k)
                    press(joint_key ^ 1, k)  # take it back
                elif u < p.hesitation_prob + p.wrong_key_prob:
                    press(joint_key, k)
                    pending.append((joint_key ^ 1, int(rng.integers(1, 4))))
                else:
                    press(int((self.greedy if choose is None else choose)(q)[0]), k)
            for action, _ in pending:
                press(action, k)
            if skill in "ACDE" and actions and labels[-1] == k and rng.random() < p.overshoot_prob:
                last = actions[-1]
                if last < OPEN:
                    press(last, k)  # one step too far
                    press(last ^ 1, k)  # and back
        return np.array(path), np.array(actions, dtype=np.int64), np.array(labels, dtype=np.int64)

    def simulate(self, num_trajectories: int | None = None, seed: int = 0,
                 max_length: int | None = None, *, epsilon: float = 0.0, temperature: float | None = None,
                 distractors: int = 0) -> xr.Dataset:
        """The teleoperated demonstrations of ``params.demonstrations`` (the first ``num_trajectories`` of
        them when given), as a Dataset like :meth:`npbrs.domains.arm.ArmDomain.simulate` with the
        annotations as ``true_skill`` and the drink of each demonstration in ``drink`` (``epsilon``,
        ``temperature``, ``distractors``: :func:`npbrs.domains.arm.noisy_demonstrator`)."""
        drinks = [d for d, n in self.params.demonstrations for _ in range(n)]
        if num_trajectories is not None:
            if not _is_int(num_trajectories) or num_trajectories < 1:
                raise ConfigError(f"num_trajectories must be a positive integer, got {num_trajectories!r}")
            drinks = [drinks[i % len(drinks)] for i in range(int(num_trajectories))]
        if not _is_int(seed) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        choose, finish = noisy_demonstrator(self, seed, epsilon, temperature, distractors)
        rngs = np.random.default_rng(int(seed)).spawn(len(drinks))
        lattice, actions, labels = [], [], []
        for drink, rng in zip(drinks, rngs):
            path, acts, lab = self.teleoperate(drink, rng, choose)
            if max_length is not None:
                path, acts, lab = path[: max_length + 1], acts[:max_length], lab[:max_length]
            lattice.append(path)
            actions.append(acts)
            labels.append(lab)
        attrs = {**self.base_attrs(), "seed": int(seed),
                 "skill_meaning": ",".join(f"{k}={v}" for k, v in SKILL_MEANING.items())}
        ds = self._dataset(lattice, actions, labels, attrs)
        ds["drink"] = (("trajectory",), np.array(drinks, dtype=object).astype(str))
        return finish(ds)

    def drink_made(self, lattice: np.ndarray) -> tuple[str, ...]:
        """The ingredients poured along a lattice path, in order."""
        return tuple(DrinkTracker(self).run(np.asarray(lattice)).poured)
