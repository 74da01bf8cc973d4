"""The boat steering domain (thesis 4.4.1, Figure 4.6): a continuous version of the highway.

The agent's boat is carried down a river of width W (``river_width``) at a constant ``speed`` per step and
steers across it with its heading theta (degrees from straight downstream; positive towards the right
bank). Actions: ``keep`` the heading, turn ``left`` or ``right`` by ``turn_deg`` (10); the heading is
limited to +-``max_heading_deg`` (40). One step::

    theta' = clip(theta + turn_deg * delta_a, -max, max),  delta = (0, -1, +1) for (keep, left, right)
    x'     = clip(x + speed * sin(theta'), 0, W)            (x = 0 is the left bank)

and a boat that reaches a bank is straightened (theta' = 0), so it never sits against the bank with its
heading saturated: turning away from a bank moves it at once, which a short lookahead can see (a boat held
at -40 degrees against the left bank would need five turns before moving at all).

The other J boats go straight down the river, boat j at its own speed u_j < speed (``boat_speeds``), so the
agent overtakes them: boat j's lateral position x_j is fixed and its distance ahead of the agent shrinks,
d_j' = d_j - (speed - u_j). A boat more than ``despawn_behind`` behind is replaced by a new one
``spawn_ahead + despawn_behind`` further on, at a lateral position drawn uniformly from
[margin, W - margin] (``margin`` 1). The agent's downstream progress does not depend on its actions, so
the other boats' paths do not either: every policy meets the same boats in the same world (replay).

State (d = 2 + 2 J): ``x``, ``heading``, then ``boat{j}_x``, ``boat{j}_ahead`` for each boat.

Reward features (F = 3), radial basis functions much wider than a step (so a depth-3 planner feels them,
see :mod:`npbrs.model.emissions.receding_horizon_irl`):

- ``boats``: sum_j exp(-((x - x_j)^2 + d_j^2) / (2 sigma_b^2)), one Gaussian centred on every boat (summed:
  the boats are interchangeable), sigma_b = ``boat_width`` = 4, four times the distance a step covers, so
  a boat is felt 8 to 12 units away, 20 to 60 steps before the agent passes it (boat speeds 0.6 to 0.8);
- ``left``, ``right``: exp(-x^2 / (2 sigma_s^2)) and exp(-(W - x)^2 / (2 sigma_s^2)), the two sides of the
  river, sigma_s = ``side_width`` = 5 (W / 4): about 0.14 mid-river and 1 at the bank, so keeping to a side
  is worth the effort and the middle of the river is worth little to either side.

True skills (weights on (boats, left, right)): A ``safe`` (-boat_reward, 0, 0): steer far from other boats;
B ``ram_left`` (+boat_reward, side_reward, 0): steer into boats, preferring the left side; C ``ram_right``
(+boat_reward, 0, side_reward): the same preferring the right side (boat_reward 10, side_reward 2).

The true lookahead model (:meth:`BoatDomain.successors`) is the step above. The only randomness is where a
replacement boat appears, ``spawn_ahead`` (30) ahead, seven sigma_b beyond the reach of any feature: with
``lookahead_samples`` = 1 (the default) the planner puts it mid-river (C = 1, a deterministic tree);
with C > 1 it samples C positions (sparse sampling). Experts are the depth-``expert_horizon`` (6) hard-max
planner of this model with discount ``expert_discount`` (0.95) (:func:`npbrs.domains.continuous.planner_actions`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from npbrs.domains.continuous import SwitchingDomain, params_json
from npbrs.errors import ConfigError, InputError

__all__ = ["BoatDomain", "BoatParams"]


@dataclasses.dataclass(frozen=True)
class BoatParams:
    """Every choice the thesis leaves open in the boat domain, with its default (module docstring).

    Attributes
    ----------
    river_width : float
        W.
    speed : float
        The agent's downstream distance per step (and its steering speed).
    turn_deg, max_heading_deg : float
        The heading change of a turn, and its limit either side (thesis: 10 and 40).
    boat_speeds : tuple of float
        u_j of the other boats, each in [0, speed).
    spawn_ahead, despawn_behind, margin : float
        Where replacement boats appear, when boats are replaced, and how far from the banks they go.
    boat_width, side_width : float
        sigma_b and sigma_s of the reward features.
    boat_reward, side_reward : float
        The magnitudes of the true weights.
    lookahead_samples : int
        C of the true lookahead model.
    expert_horizon : int
        Depth of the experts' planner.
    expert_discount : float
        Discount of the experts' planner.
    """

    river_width: float = 20.0
    speed: float = 1.0
    turn_deg: float = 10.0
    max_heading_deg: float = 40.0
    boat_speeds: tuple[float, ...] = (0.6, 0.7, 0.8)
    spawn_ahead: float = 30.0
    despawn_behind: float = 6.0
    margin: float = 1.0
    boat_width: float = 4.0
    side_width: float = 5.0
    boat_reward: float = 10.0
    side_reward: float = 2.0
    lookahead_samples: int = 1
    expert_horizon: int = 6
    expert_discount: float = 0.95

    def __post_init__(self):
        try:
            speeds = tuple(float(u) for u in self.boat_speeds)
        except (TypeError, ValueError):
            raise ConfigError(f"boat boat_speeds must be a sequence of numbers, got {self.boat_speeds!r}") from None
        object.__setattr__(self, "boat_speeds", speeds)
        for name in ("river_width", "speed", "turn_deg", "max_heading_deg", "spawn_ahead", "despawn_behind",
                     "boat_width", "side_width", "expert_discount", "margin", "boat_reward", "side_reward"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0 or (value == 0 and name not in ("margin", "boat_reward", "side_reward")):
                raise ConfigError(f"boat {name} must be a positive number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not speeds or not all(0.0 <= u < self.speed for u in speeds):
            raise ConfigError(f"boat boat_speeds must be at least one speed in [0, speed = {self.speed}), "
                              f"got {self.boat_speeds!r}")
        if not 2 * self.margin < self.river_width:
            raise ConfigError(f"boat margin {self.margin} leaves no room on a river {self.river_width} wide")
        if not self.expert_discount <= 1.0:
            raise ConfigError(f"boat expert_discount must be in (0, 1], got {self.expert_discount}")
        for name in ("lookahead_samples", "expert_horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ConfigError(f"boat {name} must be a positive integer, got {value!r}")


class BoatDomain(SwitchingDomain):
    """The boat domain (module docstring): a continuous domain of :mod:`npbrs.domains.continuous`."""

    name = "boat"
    params_type = BoatParams
    action_names = ("keep", "left", "right")
    skill_names = ("safe", "ram_left", "ram_right")
    feature_names = ("boats", "left", "right")
    num_actions = 3
    num_features = 3

    def __init__(self, params: BoatParams | None = None):
        self.params = BoatParams() if params is None else params
        p = self.params
        self.num_boats = len(p.boat_speeds)
        self.state_names = ("x", "heading", *(f"boat{j}_{v}" for j in range(self.num_boats)
                                              for v in ("x", "ahead")))
        self.num_successors = p.lookahead_samples
        self.expert_horizon = p.expert_horizon
        self.expert_discount = p.expert_discount
        self.true_weights = np.array([[-p.boat_reward, 0.0, 0.0],
                                      [p.boat_reward, p.side_reward, 0.0],
                                      [p.boat_reward, 0.0, p.side_reward]])
        self.true_weights.flags.writeable = False
        self._closing = p.speed - np.asarray(p.boat_speeds)
        self._turn = np.array([0.0, -1.0, 1.0]) * p.turn_deg

    def __repr__(self) -> str:
        return f"BoatDomain({self.params!r})"

    @property
    def state_dim(self) -> int:
        """d = 2 + 2 J."""
        return len(self.state_names)

    def params_json(self) -> str:
        """The parameters as JSON (a Dataset's ``domain_params``)."""
        return params_json(self.params)

    def _check(self, states) -> np.ndarray:
        states = np.asarray(states, dtype=np.float64)
        if states.ndim < 1 or states.shape[-1] != self.state_dim:
            raise InputError(f"boat states must have {self.state_dim} values ({', '.join(self.state_names)}), "
                             f"got shape {states.shape}")
        return states

    # --- the dynamics ---------------------------------------------------------------------------
    def _advance(self, states, actions, lateral_u):
        """One step of states (..., d) under actions (...), replacement positions from uniforms (..., J)."""
        p = self.params
        heading = np.clip(states[..., 1] + self._turn[actions], -p.max_heading_deg, p.max_heading_deg)
        x = states[..., 0] + p.speed * np.sin(np.deg2rad(heading))
        # a bank straightens the boat: it slides along the bank with heading 0
        heading = np.where(((x <= 0.0) & (heading < 0)) | ((x >= p.river_width) & (heading > 0)), 0.0, heading)
        x = np.clip(x, 0.0, p.river_width)
        boats = states[..., 2:].reshape(states.shape[:-1] + (self.num_boats, 2))
        ahead = boats[..., 1] - self._closing
        replaced = ahead < -p.despawn_behind
        ahead = np.where(replaced, ahead + p.spawn_ahead + p.despawn_behind, ahead)
        lateral = np.where(replaced, p.margin + (p.river_width - 2 * p.margin) * lateral_u, boats[..., 0])
        out = np.empty(states.shape)
        out[..., 0], out[..., 1] = x, heading
        out[..., 2:] = np.stack([lateral, ahead], axis=-1).reshape(states.shape[:-1] + (2 * self.num_boats,))
        return out

    def step(self, states, actions, rng: np.random.Generator) -> np.ndarray:
        """The true dynamics (module docstring): (m, d), (m,) -> (m, d); draws (m, J) uniforms every call."""
        states = self._check(states)
        actions = np.asarray(actions)
        if actions.shape != states.shape[:-1] or not np.issubdtype(actions.dtype, np.integer) \
                or actions.min(initial=0) < 0 or actions.max(initial=0) >= self.num_actions:
            raise InputError(f"boat actions must be integers in [0, 3) ({', '.join(self.action_names)}) of "
                             f"shape {states.shape[:-1]}, got {actions.dtype} {actions.shape}")
        return self._advance(states, actions, rng.random(states.shape[:-1] + (self.num_boats,)))

    def reset(self, rng: np.random.Generator, num: int) -> np.ndarray:
        """Initial states: x ~ U(W/4, 3W/4), heading 0, boats at uniform lateral positions in the margins and
        uniform distances ahead in [5, spawn_ahead]."""
        p = self.params
        out = np.empty((num, self.state_dim))
        out[:, 0] = rng.uniform(0.25 * p.river_width, 0.75 * p.river_width, num)
        out[:, 1] = 0.0
        out[:, 2::2] = rng.uniform(p.margin, p.river_width - p.margin, (num, self.num_boats))
        out[:, 3::2] = rng.uniform(5.0, p.spawn_ahead, (num, self.num_boats))
        return out

    # --- the lookahead model --------------------------------------------------------------------
    def successors(self, states, actions, rng: np.random.Generator | None = None):
        """The true model's successors (m, A', C, d) and probabilities (m, A', C): C = ``lookahead_samples``
        (replacement boats mid-river when C = 1, at C positions drawn with ``rng`` otherwise)."""
        states = self._check(states)
        actions = np.asarray(actions, dtype=np.int64)
        m, num_a, num_c = states.shape[0], actions.shape[0], self.num_successors
        if num_c == 1:
            lateral_u = np.full((m, num_a, 1, self.num_boats), 0.5)
        else:
            rng = np.random.default_rng(0) if rng is None else rng
            lateral_u = rng.random((m, num_a, num_c, self.num_boats))
        grid = np.broadcast_to(states[:, None, None, :], (m, num_a, num_c, self.state_dim))
        acts = np.broadcast_to(actions[None, :, None], (m, num_a, num_c))
        return self._advance(grid, acts, lateral_u), np.full((m, num_a, num_c), 1.0 / num_c)

    def features(self, states) -> np.ndarray:
        """phi(s) = (boats, left, right) (module docstring): (m, d) -> (m, 3)."""
        states = self._check(states)
        p = self.params
        x = states[..., 0]
        boats = states[..., 2:].reshape(states.shape[:-1] + (self.num_boats, 2))
        dist2 = (x[..., None] - boats[..., 0]) ** 2 + boats[..., 1] ** 2
        near = np.exp(-dist2 / (2 * p.boat_width**2)).sum(-1)
        left = np.exp(-(x**2) / (2 * p.side_width**2))
        right = np.exp(-((p.river_width - x) ** 2) / (2 * p.side_width**2))
        return np.stack([near, left, right], axis=-1)
