"""A goal gridworld: experts switching between goal rewards on a size x size grid (the robustness study's
gridworld, ``scripts/robustness.py``; the same world as the irl segmentation test's ``tests/goal_gridworld.py``).

The agent moves up, down, left or right by one cell (a move into the border leaves it in place,
:func:`npbrs.domains.tabular.gridworld`). There is no exogenous chain (one exogenous state), so as a
:class:`~npbrs.domains.factored.FactoredDomain` the state is the cell ``s = row * size + col`` and every
simulator option of the factored domains applies: ``--epsilon``, ``--temperature`` and ``--distractors``
(:func:`npbrs.domains.experts.simulate_switching`).

Features phi(s): a one-hot of the cell (F = size * size, ``cell_R_C``), as the test's gridworld. True skills:
skill k rewards ``goal_reward`` (1) at its goal cell ``goals[k]`` and 0 elsewhere; by default the four
corners, clockwise from the top left (skills ``top_left``, ``top_right``, ``bottom_right``,
``bottom_left``), so an expert at its goal keeps bumping into the wall. The experts are those of every
factored domain: greedy on the Q of value iteration with discount 0.95.

The defaults give S = 49 states, A = 4, F = 49, B = 1 branch.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from npbrs.domains.factored import FactoredDomain
from npbrs.domains.tabular import GRID_ACTIONS, gridworld
from npbrs.errors import ConfigError

__all__ = ["GoalGridworldDomain", "GoalGridworldParams", "corners"]

_CORNER_NAMES = ("top_left", "top_right", "bottom_right", "bottom_left")


def corners(size: int) -> tuple[int, ...]:
    """The corner cells of a size x size gridworld, clockwise from the top left."""
    return (0, size - 1, size * size - 1, size * (size - 1))


@dataclasses.dataclass(frozen=True)
class GoalGridworldParams:
    """The goal gridworld's parameters.

    Attributes
    ----------
    size : int >= 2
        The grid's side (default 7: 49 cells).
    goals : tuple of int, or None
        The goal cell of each true skill (distinct cells in [0, size * size), at least 2); None (default):
        the four corners, clockwise from the top left.
    goal_reward : float > 0
        The reward at a skill's goal cell (default 1).
    """

    size: int = 7
    goals: tuple[int, ...] | None = None
    goal_reward: float = 1.0

    def __post_init__(self):
        if isinstance(self.size, bool) or not isinstance(self.size, (int, np.integer)) or self.size < 2:
            raise ConfigError(f"gridworld size must be an integer >= 2, got {self.size!r}")
        object.__setattr__(self, "size", int(self.size))
        if self.goals is not None:
            try:
                goals = tuple(int(g) for g in self.goals)
            except (TypeError, ValueError):
                raise ConfigError(f"gridworld goals must be a sequence of cells, got {self.goals!r}") from None
            if len(goals) < 2 or len(set(goals)) != len(goals) \
                    or not all(0 <= g < self.size * self.size for g in goals):
                raise ConfigError(f"gridworld goals must be at least 2 distinct cells in [0, {self.size ** 2}), "
                                  f"got {self.goals!r}")
            object.__setattr__(self, "goals", goals)
        value = self.goal_reward
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not value > 0:
            raise ConfigError(f"gridworld goal_reward must be a positive number, got {value!r}")
        object.__setattr__(self, "goal_reward", float(value))

    @property
    def goal_cells(self) -> tuple[int, ...]:
        """The goal cells (the corners unless ``goals`` is given)."""
        return corners(self.size) if self.goals is None else self.goals


class GoalGridworldDomain(FactoredDomain):
    """The goal gridworld (module docstring) for given :class:`GoalGridworldParams` (None: the defaults)."""

    name = "gridworld"
    params_type = GoalGridworldParams
    action_names = tuple(GRID_ACTIONS)
    skill_names = _CORNER_NAMES  # replaced per instance when the goals are not the corners

    def __init__(self, params: GoalGridworldParams | None = None):
        params = GoalGridworldParams() if params is None else params
        size = params.size
        grid = gridworld(size)
        move = np.asarray(grid.next_state)[:, :, 0]
        goals = params.goal_cells
        if params.goals is not None:
            self.skill_names = tuple(f"goal_{g}" for g in goals)
        features = np.eye(size * size)
        weights = np.zeros((len(goals), size * size))
        weights[np.arange(len(goals)), list(goals)] = params.goal_reward
        rows, cols = np.divmod(np.arange(size * size), size)
        super().__init__(params, move=move, exo_next=np.zeros((1, 1), dtype=np.int64), exo_prob=np.ones((1, 1)),
                         exo_initial=np.ones(1), features=features, true_weights=weights,
                         feature_names=tuple(f"cell_{r}_{c}" for r, c in zip(rows, cols)))

    def describe_state(self, state_index: int) -> dict[str, Any]:
        """``row`` (0 = top) and ``col`` (0 = left) of the cell."""
        position, _ = self.split_state_index(state_index)
        row, col = divmod(int(position), self.params.size)
        return {"row": row, "col": col}

    def exogenous_variables(self, exogenous: np.ndarray) -> dict[str, tuple[tuple[str, ...], np.ndarray]]:
        """None: the one exogenous state needs no variable."""
        return {}

    def exogenous_from_dataset(self, dataset) -> np.ndarray:
        """The exogenous paths (N, T + 1): all the one exogenous state."""
        return np.zeros((dataset.sizes["trajectory"], dataset.sizes["time"] + 1), dtype=np.int64)


def simulate_with_mdp(num_trajectories: int, length: int, switch_prob: float, seed: int, *,
                      params: GoalGridworldParams | None = None, epsilon: float = 0.0,
                      temperature: float | None = None, distractors: int = 0):
    """(demonstrations, MDP) of the goal gridworld for a run with ``--mdp``: the demonstrations of
    :func:`npbrs.domains.experts.simulate_switching` (with its noise options), and the TabularMDP a run plans
    with, whose features are the domain's one-hot cells followed by the file's ``distractor_features`` (the
    domain is not in npbrs's registry, so a run reads the model from the MDP file; the demonstrations'
    ``domain`` attribute is dropped by the run with a note)."""
    from npbrs.domains.experts import simulate_switching
    from npbrs.model.mdp import TabularMDP

    domain = GoalGridworldDomain(params)
    ds = simulate_switching(domain, num_trajectories, length, switch_prob, seed, epsilon=epsilon,
                            temperature=temperature, distractors=distractors)
    mdp = domain.mdp
    if distractors:
        features = np.concatenate([domain.features, ds["distractor_features"].values], axis=1)
        mdp = TabularMDP(np.asarray(mdp.next_state), np.asarray(mdp.prob), features)
    return ds, mdp
