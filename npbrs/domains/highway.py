"""The highway driving domain (thesis 3.4.2, and its chapter 4 form in 4.3.1).

The agent drives on a highway of ``num_lanes`` lanes (3 in the thesis) with a verge on either side where no
cars drive; it is faster than every other car, so the cars ahead of it only ever come closer. Its position
``p`` is 0 (left verge), 1..L (lanes, left to right) or L + 1 (right verge); the actions stay, left and
right change ``p`` by 0, -1, +1, clipped at the verges.

Exogenous state: the distance ``d_i`` in {0, ..., D-1} (D = ``num_distances`` = 6) to the nearest car ahead
in each lane i. The lanes' traffic moves at different speeds, so each lane closes at its own rate; per step
and lane, independently (the discrete version of 4.3.1's "decrease d_i; when it hits 0, reset at random")::

    d_i > 0:  d_i' = d_i - 1 with probability closing_prob[i], else d_i' = d_i
    d_i = 0:  the car is passed, and the next one appears at d_i' ~ Uniform{spawn_min, ..., D-1}

``d_i = 0`` means a car is level with the agent: a collision ("hit") when the agent is in lane i. Cars
appear at random, so all lanes can be blocked at once; the verges are always free.

Features phi(s) (F = L + 3): ``collision``, then a one-hot of the position (``left_verge``,
``lane_0`` (the left lane), ..., ``lane_{L-1}`` (the right lane), ``right_verge``). True skills:

- collide (A): ``hit_reward`` (500) per hit;
- right (B): ``lane_reward`` (10) in the right lane, ``-hit_reward`` per hit;
- left (C): ``lane_reward`` in the left lane, ``-hit_reward`` per hit.

State index: ``s = p * D**L + e`` with ``e = ravel_multi_index(d_0..d_{L-1}, (D,) * L)`` (lane 0 most
significant). The defaults give S = 5 * 6**3 = 1080 states, A = 3, F = 6, B = 125 branches.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np

from npbrs.domains.factored import DomainEnv, FactoredDomain
from npbrs.domains.variables import StateVariables
from npbrs.errors import ConfigError, InputError

__all__ = ["HighwayDomain", "HighwayEnv", "HighwayParams"]

# successor arrays above this many entries (S * A * B) are too large for tabular planning
_MAX_ENTRIES = 50_000_000


@dataclasses.dataclass(frozen=True)
class HighwayParams:
    """Every choice the thesis leaves open in the highway domain, with its default.

    Attributes
    ----------
    num_lanes : int
        L, lanes between the verges (thesis: 3).
    num_distances : int
        D, the values of a discretised distance to the car ahead, 0 (level: a hit) to D-1 (thesis: 6).
    closing_prob : tuple of L float in (0, 1]
        Per lane, left to right, the chance per step that the agent gains one distance unit on the car ahead:
        the lane's relative speed. Default (0.6, 0.8, 1.0): the left lane's traffic is fastest, the right
        lane's slowest, and the agent is faster than all of it.
    spawn_min : int
        New cars appear uniformly at distances spawn_min..D-1 (default 1: never level with the agent on
        arrival, so every hit could have been avoided).
    hit_reward : float
        The magnitude of the reward for a hit (thesis: 500; +500 for collide, -500 for left and right).
    lane_reward : float
        The reward per step in the preferred lane of the left and right skills (thesis: 10).
    """

    num_lanes: int = 3
    num_distances: int = 6
    closing_prob: tuple[float, ...] = (0.6, 0.8, 1.0)
    spawn_min: int = 1
    hit_reward: float = 500.0
    lane_reward: float = 10.0

    def __post_init__(self):
        if not _is_int(self.num_lanes) or self.num_lanes < 2:
            raise ConfigError(f"highway num_lanes must be an integer >= 2, got {self.num_lanes!r}")
        if not _is_int(self.num_distances) or self.num_distances < 2:
            raise ConfigError(f"highway num_distances must be an integer >= 2, got {self.num_distances!r}")
        try:
            closing = tuple(float(p) for p in self.closing_prob)
        except (TypeError, ValueError):
            raise ConfigError("highway closing_prob must be a sequence of numbers, "
                              f"got {self.closing_prob!r}") from None
        if len(closing) != self.num_lanes or not all(0.0 < p <= 1.0 for p in closing):
            raise ConfigError(f"highway closing_prob must hold num_lanes = {self.num_lanes} probabilities "
                              f"in (0, 1], got {self.closing_prob!r}")
        object.__setattr__(self, "closing_prob", closing)
        if not _is_int(self.spawn_min) or not 0 <= self.spawn_min < self.num_distances:
            raise ConfigError("highway spawn_min must be an integer in [0, num_distances), "
                              f"got {self.spawn_min!r}")
        for name in ("hit_reward", "lane_reward"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"highway {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        positions, exo = self.num_lanes + 2, self.num_distances ** self.num_lanes
        branches = max(self.num_distances - self.spawn_min, 2) ** self.num_lanes
        if positions * exo * 3 * branches > _MAX_ENTRIES:
            raise ConfigError(f"a highway of {self.num_lanes} lanes and {self.num_distances} distances has "
                              f"{positions * exo} states and up to {branches} successors each: too large for "
                              "tabular planning")


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _lane_kernel(params: HighwayParams, lane: int) -> tuple[np.ndarray, np.ndarray]:
    """One lane's distance chain as successor arrays (D, W) and probabilities (D, W)."""
    num_d = params.num_distances
    spawn = np.arange(params.spawn_min, num_d)
    width = max(spawn.size, 2)
    succ = np.repeat(np.arange(num_d)[:, None], width, axis=1)  # padding: the distance itself, probability 0
    prob = np.zeros((num_d, width))
    succ[0, : spawn.size] = spawn
    prob[0, : spawn.size] = 1.0 / spawn.size
    closing = params.closing_prob[lane]
    succ[1:, 0] = np.arange(num_d - 1)
    prob[1:, 0] = closing
    prob[1:, 1] = 1.0 - closing
    return succ, prob


def _stationary(succ: np.ndarray, prob: np.ndarray) -> np.ndarray:
    """The stationary distribution of a chain given as successor arrays (the chain is irreducible)."""
    n = succ.shape[0]
    matrix = np.zeros((n, n))
    np.add.at(matrix, (np.repeat(np.arange(n), succ.shape[1]), succ.ravel()), prob.ravel())
    system = matrix.T - np.eye(n)
    system[-1] = 1.0
    rhs = np.zeros(n)
    rhs[-1] = 1.0
    return np.linalg.solve(system, rhs)


class HighwayDomain(FactoredDomain):
    """The highway domain (module docstring) for given :class:`HighwayParams` (None: the defaults)."""

    name = "highway"
    params_type = HighwayParams
    action_names = ("stay", "left", "right")
    skill_names = ("collide", "right", "left")
    #: one lane's distance chain ``(params, lane) -> (successors (D, W), probabilities (D, W))``
    lane_kernel = staticmethod(_lane_kernel)

    def __init__(self, params: HighwayParams | None = None):
        params = HighwayParams() if params is None else params
        num_l, num_d = params.num_lanes, params.num_distances
        num_p = num_l + 2
        shape = (num_d,) * num_l
        move = np.clip(np.arange(num_p)[:, None] + np.array([0, -1, 1])[None, :], 0, num_p - 1)

        # the joint chain is the product of the independent lanes: one branch per combination of lane branches
        distances = np.stack(np.unravel_index(np.arange(num_d ** num_l), shape), axis=1)  # (E, L)
        kernels = [self.lane_kernel(params, lane) for lane in range(num_l)]
        combos = np.array(list(itertools.product(*(range(k[0].shape[1]) for k in kernels))))  # (W^L, L)
        next_d = np.stack([kernels[i][0][distances[:, i]][:, combos[:, i]] for i in range(num_l)], axis=-1)
        prob = np.prod([kernels[i][1][distances[:, i]][:, combos[:, i]] for i in range(num_l)], axis=0)
        # positive branches first, then drop the columns that are zero in every row
        order = np.argsort(-prob, axis=1, kind="stable")
        prob = np.take_along_axis(prob, order, axis=1)
        keep = int((prob > 0).sum(axis=1).max())
        exo_next = np.ravel_multi_index(tuple(np.take_along_axis(next_d[..., i], order, axis=1)[:, :keep]
                                              for i in range(num_l)), shape)
        exo_initial = np.prod([_stationary(*kernels[i])[distances[:, i]] for i in range(num_l)], axis=0)

        position = np.repeat(np.arange(num_p), num_d ** num_l)
        lane_d = np.tile(np.concatenate([np.full((len(distances), 1), -1), distances,
                                         np.full((len(distances), 1), -1)], axis=1), (num_p, 1))
        collision = lane_d[np.arange(len(position)), position] == 0
        features = np.concatenate([collision[:, None], np.eye(num_p)[position]], axis=1)
        feature_names = ("collision", "left_verge", *(f"lane_{i}" for i in range(num_l)), "right_verge")

        hit, lane = params.hit_reward, params.lane_reward
        weights = np.zeros((3, len(feature_names)))
        weights[0, 0] = hit
        weights[1, 0] = weights[2, 0] = -hit
        weights[1, feature_names.index(f"lane_{num_l - 1}")] = lane
        weights[2, feature_names.index("lane_0")] = lane
        super().__init__(params, move=move, exo_next=exo_next, exo_prob=prob[:, :keep],
                         exo_initial=exo_initial, features=features, true_weights=weights,
                         feature_names=feature_names)

    @property
    def position_names(self) -> tuple[str, ...]:
        """Names of the agent positions, left to right."""
        return ("left_verge", *(f"lane_{i}" for i in range(self.params.num_lanes)), "right_verge")

    def encode_state(self, position, distances) -> np.ndarray:
        """The state index of agent positions (...) and distances (..., L) to the car ahead in each lane."""
        return self.state_index(position, self._exogenous_index(distances))

    def decode_state(self, state_index) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`encode_state`: ``(position (...), distances (..., L))``."""
        position, exo = self.split_state_index(state_index)
        return position, self._distances(exo)

    def _exogenous_index(self, distances) -> np.ndarray:
        distances = np.asarray(distances, dtype=np.int64)
        shape = (self.params.num_distances,) * self.params.num_lanes
        return np.ravel_multi_index(tuple(np.moveaxis(distances, -1, 0)), shape)

    def _distances(self, exo) -> np.ndarray:
        shape = (self.params.num_distances,) * self.params.num_lanes
        return np.stack(np.unravel_index(exo, shape), axis=-1).astype(np.int64)

    def _state_variables(self, position: str) -> StateVariables:
        """``lane``, ``d_0`` .. ``d_{L-1}`` and ``collision`` (:mod:`npbrs.domains.variables`; ``position`` has
        no other form here)."""
        states = np.arange(self.num_states)
        collision = self.features[:, 0].astype(np.int64)
        lane, distances = self.decode_state(states)
        num_l, num_d = self.params.num_lanes, self.params.num_distances
        values = np.concatenate([lane[:, None], distances, collision[:, None]], axis=1)
        names = ("lane", *(f"d_{i}" for i in range(num_l)), "collision")
        radix = np.array([self.num_positions, *([num_d] * num_l)])
        return StateVariables.of(values, names, radix, np.zeros(len(names), dtype=bool))

    def describe_state(self, state_index: int) -> dict[str, Any]:
        """``position`` (0 = left verge), its name, and the ``distances`` ahead per lane (left to right)."""
        position, distances = self.decode_state(state_index)
        return {"position": int(position), "position_name": self.position_names[int(position)],
                "distances": tuple(int(d) for d in distances)}

    def exogenous_variables(self, exogenous: np.ndarray) -> dict[str, tuple[tuple[str, ...], np.ndarray]]:
        """``car_distance`` (trajectory, step, lane): d_i at steps 0..T (the cars every replay meets)."""
        return {"car_distance": (("trajectory", "step", "lane"), self._distances(exogenous))}

    def exogenous_from_dataset(self, dataset) -> np.ndarray:
        """The exogenous paths (N, T + 1) from the ``car_distance`` variable."""
        distances = self._dataset_variable(dataset, "car_distance", ("trajectory", "step", "lane"),
                                           self.params.num_distances)
        if distances.shape[2] != self.params.num_lanes:
            raise InputError(f"car_distance has {distances.shape[2]} lanes; "
                             f"the domain has {self.params.num_lanes}")
        return self._exogenous_index(distances)


class HighwayEnv(DomainEnv):
    """A Gymnasium-style highway environment paying the true reward of ``skill`` (see :class:`DomainEnv`);
    episodes are truncated after ``max_steps`` steps."""

    def __init__(self, skill: int | str, params: HighwayParams | None = None, max_steps: int = 500):
        super().__init__(HighwayDomain(params), skill, max_steps)
