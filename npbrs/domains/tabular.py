"""Tabular MDPs given as successor arrays, so that large factored domains fit in memory.

``next_state[s, a, b]`` is the b-th possible successor of taking action a in state s and ``prob[s, a, b]`` its
probability (unused branches: probability 0, any valid state index); ``features[s, f]`` are the reward
features phi(s). The netCDF file format (variables ``next_state``, ``prob``, ``features`` with dims
(state, action, branch) and (state, feature)) is read and validated by :func:`load_mdp`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["TabularMDP"]


class TabularMDP(NamedTuple):
    """A discrete MDP as successor arrays.

    Attributes
    ----------
    next_state : int array (S, A, B)
    prob : float array (S, A, B), each (s, a) row sums to 1
    features : float array (S, F), reward features phi(s)
    """

    next_state: np.ndarray
    prob: np.ndarray
    features: np.ndarray

    @property
    def num_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def num_features(self) -> int:
        return int(self.features.shape[1])
