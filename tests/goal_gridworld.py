"""Demonstrations of experts switching between goal rewards in a gridworld (the irl segmentation test and
benchmarks/irl_start.py).

Skill k rewards 1 at its goal state ``goals[k]`` and 0 elsewhere; its expert acts greedily on the Q of value
iteration (discount 0.9), so at its goal it keeps bumping into the wall. Every sequence starts in a random
state with a random skill and switches, with probability ``switch`` per step, to one of the other skills.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from npbrs.domains.tabular import gridworld
from npbrs.model.planning import value_iteration

__all__ = ["corners", "demonstrations"]


def corners(size: int) -> list[int]:
    """The corner states of a size x size gridworld, clockwise from the top left."""
    return [0, size - 1, size * size - 1, size * (size - 1)]


def demonstrations(rng: np.random.Generator, size: int, goals, N: int = 6, T: int = 120,
                   switch: float = 0.03) -> xr.Dataset:
    """N sequences of T steps on ``gridworld(size)`` with ``true_skill``."""
    mdp = gridworld(size)
    S = mdp.num_states
    rewards = np.zeros((len(goals), S))
    for k, g in enumerate(goals):
        rewards[k, g] = 1.0
    q, _ = value_iteration(rewards, mdp.next_state, mdp.prob, 0.9, 200)
    policy = np.asarray(q).argmax(-1)  # (K, S)
    states = np.zeros((N, T), int)
    actions = np.zeros((N, T), int)
    skills = np.zeros((N, T), int)
    for i in range(N):
        s, k = rng.integers(S), rng.integers(len(goals))
        for t in range(T):
            if t > 0 and rng.random() < switch:
                k = (k + rng.integers(1, len(goals))) % len(goals)
            a = policy[k, s]
            states[i, t], actions[i, t], skills[i, t] = s, a, k
            s = mdp.next_state[s, a, 0]
    return xr.Dataset({
        "state_index": (("trajectory", "time"), states),
        "action": (("trajectory", "time"), actions),
        "length": ("trajectory", np.full(N, T)),
        "true_skill": (("trajectory", "time"), skills),
    })
