"""The quadcopter gate domain (thesis 3.4.3, and its chapter 4 form in 4.3.1).

A quadcopter flies down a corridor of 3 x 3 cross-sections ("slices"), one slice forward per step, and
steers within the slice with the actions up, down, left and right (one cell; a move into a wall leaves it
where it is, so there is no explicit "stay"). Every slice holds one of six hoop configurations; a hoop
configuration is the set of cells of the slice that lie inside a square hoop, and the quadcopter flies
through the hoop when it enters the slice in one of them. Configurations are drawn independently and
uniformly per slice.

The thesis's Figure 3.6 is not available, so the default configurations are chosen here (``#`` = inside
the hoop; rows top to bottom)::

    ##.   .##   ...   ...   .#.   ...
    ##.   .##   ##.   .##   ...   ...
    ...   ...   ##.   .##   ...   .#.

four 2 x 2 hoops in the corners and 1 x 1 hoops at the top and the bottom centre, a set symmetric under
top-bottom (and left-right) reflection so the top and bottom skills face the same problem.

State: the position ``p = row * cols + col`` (row 0 = top) in the current slice and the configurations
``h_1..h_n`` (n = ``lookahead`` = 4) of the current slice and the next n - 1; each step the window shifts,
``(h_1, ..., h_n) -> (h_2, ..., h_n, new)``, with ``new`` uniform. The exogenous index is
``e = ravel_multi_index(h_1..h_n, (H,) * n)`` (h_1 most significant), and ``s = p * H**n + e``.

Features phi(s) (F = 1 + rows + cols): ``through_hoop`` (p inside hoop h_1), then one-hots ``row_0`` (top)
... ``row_{rows-1}`` (bottom) and ``col_0`` (left) ... True skills:

- hoop (A): ``hoop_reward`` (500) for flying through a hoop;
- top (B): ``row_reward`` (10) in the top row, ``-hoop_reward`` for flying through a hoop;
- bottom (C): ``row_reward`` in the bottom row, ``-hoop_reward`` for flying through a hoop.

The defaults give S = 9 * 6**4 = 11664 states, A = 4, F = 7, B = 6 branches.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from npbrs.domains.factored import DomainEnv, FactoredDomain
from npbrs.domains.variables import StateVariables
from npbrs.errors import ConfigError, InputError

__all__ = ["QuadcopterDomain", "QuadcopterEnv", "QuadcopterParams"]

# successor arrays above this many entries (S * A * B) are too large for tabular planning
_MAX_ENTRIES = 50_000_000


@dataclasses.dataclass(frozen=True)
class QuadcopterParams:
    """Every choice the thesis leaves open in the quadcopter domain, with its default.

    Attributes
    ----------
    rows, cols : int
        The slice's cross-section (thesis: 3 x 3).
    lookahead : int
        n, the hoop configurations in the state: the current slice's and the next n - 1 (thesis: 4).
    hoops : tuple of str
        The hoop configurations (thesis: 6), each ``rows`` strings of ``cols`` characters joined by "/",
        top row first, "#" inside the hoop and "." outside (default: the module docstring's figure).
    corridor_length : int
        Slices in the corridor, the length of an episode of :class:`QuadcopterEnv` (thesis: 500).
    hoop_reward : float
        The magnitude of the reward for flying through a hoop (thesis: 500).
    row_reward : float
        The reward per step in the preferred row of the top and bottom skills (thesis: 10).
    """

    rows: int = 3
    cols: int = 3
    lookahead: int = 4
    hoops: tuple[str, ...] = ("##./##./...", ".##/.##/...", ".../##./##.", ".../.##/.##", ".#./.../...",
                              ".../.../.#.")
    corridor_length: int = 500
    hoop_reward: float = 500.0
    row_reward: float = 10.0

    def __post_init__(self):
        for name, low in (("rows", 2), ("cols", 1), ("lookahead", 1), ("corridor_length", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ConfigError(f"quadcopter {name} must be an integer >= {low}, got {value!r}")
        if isinstance(self.hoops, str) or not self.hoops or not all(isinstance(h, str) for h in self.hoops):
            raise ConfigError(f"quadcopter hoops must be a non-empty sequence of strings, got {self.hoops!r}")
        object.__setattr__(self, "hoops", tuple(self.hoops))
        for hoop in self.hoops:
            grid = hoop.split("/")
            if len(grid) != self.rows or any(len(row) != self.cols or set(row) - {"#", "."} for row in grid):
                raise ConfigError(f"quadcopter hoop {hoop!r} must be {self.rows} rows of {self.cols} "
                                  "'#' or '.' characters joined by '/'")
        for name in ("hoop_reward", "row_reward"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"quadcopter {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        states = self.rows * self.cols * len(self.hoops) ** self.lookahead
        if states * 4 * len(self.hoops) > _MAX_ENTRIES:
            raise ConfigError(f"a quadcopter domain with {len(self.hoops)} hoops and look-ahead "
                              f"{self.lookahead} has {states} states: too large for tabular planning")

    def hoop_masks(self) -> np.ndarray:
        """The hoop configurations as a boolean array (H, rows, cols), True inside the hoop."""
        return np.array([[[c == "#" for c in row] for row in hoop.split("/")] for hoop in self.hoops])


class QuadcopterDomain(FactoredDomain):
    """The quadcopter gate domain (module docstring) for given :class:`QuadcopterParams` (None: defaults)."""

    name = "quadcopter"
    params_type = QuadcopterParams
    action_names = ("up", "down", "left", "right")
    skill_names = ("hoop", "top", "bottom")
    episode_terminates = True

    def __init__(self, params: QuadcopterParams | None = None):
        params = QuadcopterParams() if params is None else params
        rows, cols, num_h, n = params.rows, params.cols, len(params.hoops), params.lookahead
        num_e = num_h ** n
        row, col = np.divmod(np.arange(rows * cols), cols)
        new_row = np.clip(row[:, None] + np.array([-1, 1, 0, 0]), 0, rows - 1)
        new_col = np.clip(col[:, None] + np.array([0, 0, -1, 1]), 0, cols - 1)
        move = new_row * cols + new_col

        exo = np.arange(num_e)
        exo_next = (exo % num_h ** (n - 1))[:, None] * num_h + np.arange(num_h)[None, :]
        exo_prob = np.full((num_e, num_h), 1.0 / num_h)

        position = np.repeat(np.arange(rows * cols), num_e)
        current = np.tile(exo // num_h ** (n - 1), rows * cols)
        through = params.hoop_masks()[current, row[position], col[position]]
        features = np.concatenate(
            [through[:, None], np.eye(rows)[row[position]], np.eye(cols)[col[position]]], axis=1)
        feature_names = ("through_hoop", *(f"row_{i}" for i in range(rows)),
                         *(f"col_{j}" for j in range(cols)))

        weights = np.zeros((3, len(feature_names)))
        weights[0, 0] = params.hoop_reward
        weights[1, 0] = weights[2, 0] = -params.hoop_reward
        weights[1, feature_names.index("row_0")] = params.row_reward
        weights[2, feature_names.index(f"row_{rows - 1}")] = params.row_reward
        super().__init__(params, move=move, exo_next=exo_next, exo_prob=exo_prob,
                         exo_initial=np.full(num_e, 1.0 / num_e), features=features, true_weights=weights,
                         feature_names=feature_names)

    def encode_state(self, row, col, hoops) -> np.ndarray:
        """The state index of positions (row (...), col (...)) and hoop windows (..., lookahead)."""
        p = self.params
        position = np.asarray(row, dtype=np.int64) * p.cols + np.asarray(col, dtype=np.int64)
        window = np.asarray(hoops, dtype=np.int64)
        exo = np.ravel_multi_index(tuple(np.moveaxis(window, -1, 0)), (len(p.hoops),) * p.lookahead)
        return self.state_index(position, exo)

    def decode_state(self, state_index) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The inverse of :meth:`encode_state`: ``(row (...), col (...), hoops (..., lookahead))``."""
        position, exo = self.split_state_index(state_index)
        row, col = np.divmod(position, self.params.cols)
        return row, col, self._window(exo)

    def _window(self, exo) -> np.ndarray:
        shape = (len(self.params.hoops),) * self.params.lookahead
        return np.stack(np.unravel_index(exo, shape), axis=-1).astype(np.int64)

    def _state_variables(self, position: str) -> StateVariables:
        """The position (``position`` ``"cell"``: one variable p, ``"row_col"``: ``row`` and ``col``), ``h_1`` ..
        ``h_n`` and ``collision`` (:mod:`npbrs.domains.variables`); h_n, the newly drawn slice, is random."""
        states = np.arange(self.num_states)
        collision = self.features[:, 0].astype(np.int64)
        row, col, hoops = self.decode_state(states)
        p = self.params
        if position == "cell":
            where, where_names, where_radix = (row * p.cols + col)[:, None], ("position",), [self.num_positions]
        else:
            where, where_names, where_radix = np.stack([row, col], axis=1), ("row", "col"), [p.rows, p.cols]
        values = np.concatenate([where, hoops, collision[:, None]], axis=1)
        names = (*where_names, *(f"h_{k + 1}" for k in range(p.lookahead)), "collision")
        radix = np.array([*where_radix, *([len(p.hoops)] * p.lookahead)])
        random = np.zeros(len(names), dtype=bool)
        random[len(where_names) + p.lookahead - 1] = True  # h_n: the newly drawn slice
        return StateVariables.of(values, names, radix, random)

    def describe_state(self, state_index: int) -> dict[str, Any]:
        """``row`` (0 = top), ``col`` (0 = left) and the ``hoops`` of the current and next slices."""
        row, col, hoops = self.decode_state(state_index)
        return {"row": int(row), "col": int(col), "hoops": tuple(int(h) for h in hoops)}

    def exogenous_variables(self, exogenous: np.ndarray) -> dict[str, tuple[tuple[str, ...], np.ndarray]]:
        """``hoop`` (trajectory, slice): the configuration of slices 0..T + lookahead - 1, where the windows
        of steps 0..T are ``hoop[:, t : t + lookahead]``."""
        windows = self._window(exogenous)  # (N, T + 1, n)
        hoops = np.concatenate([windows[:, :, 0], windows[:, -1, 1:]], axis=1)
        return {"hoop": (("trajectory", "slice"), hoops)}

    def exogenous_from_dataset(self, dataset) -> np.ndarray:
        """The exogenous paths (N, T + 1) from the ``hoop`` variable."""
        p = self.params
        hoops = self._dataset_variable(dataset, "hoop", ("trajectory", "slice"), len(p.hoops))
        num_steps = hoops.shape[1] - p.lookahead + 1
        if num_steps < 1:
            raise InputError(f"variable 'hoop' must have at least lookahead = {p.lookahead} slices")
        windows = np.stack([hoops[:, k : k + num_steps] for k in range(p.lookahead)], axis=-1)
        return np.ravel_multi_index(tuple(np.moveaxis(windows, -1, 0)), (len(p.hoops),) * p.lookahead)


class QuadcopterEnv(DomainEnv):
    """A Gymnasium-style quadcopter environment paying the true reward of ``skill`` (see
    :class:`DomainEnv`); an episode is one corridor and ends, terminated, after ``corridor_length`` slices."""

    def __init__(self, skill: int | str, params: QuadcopterParams | None = None):
        domain = QuadcopterDomain(params)
        super().__init__(domain, skill, domain.params.corridor_length)
