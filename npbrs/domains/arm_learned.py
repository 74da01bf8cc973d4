"""The arm's dynamics learned from its demonstrations, as a lookahead model (thesis 4.4.1, "learned model").

The model is the factored relative forest of :class:`npbrs.model.dynamics.ForestDynamics` (RL-DT/TEXPLORE)
on the lattice coordinates: for each of the 8 variables (7 joints in lattice steps and the gripper level) a
forest classifies the effect ``s'_v - s_v`` from ``[s, onehot(a)]``, trained on the demonstrations' own
transitions. The lookahead model is deterministic: each variable takes its most probable effect (the
forest's mean class probabilities; ties to the smaller effect) and the result is clipped to the lattice, so
``num_successors`` = 1. (With few demonstrations most (joint, action) pairs are never seen at most
configurations; the forests generalise from the moves they did see.) Predictions are memoised per distinct
(lattice point, action), so that building lookahead trees calls the forests once per new pair, and the
features of predicted states come from the domain's kinematics cache.
"""

from __future__ import annotations

import numpy as np

from npbrs.errors import InputError

__all__ = ["LearnedArmModel"]


class LearnedArmModel:
    """A lookahead model of a lattice arm domain learned from demonstrations (module docstring).

    Parameters
    ----------
    domain : npbrs.domains.arm.LatticeArm
        Supplies the lattice, the features and the action count (not the dynamics).
    dataset : xarray.Dataset
        Demonstrations of the domain (``lattice`` or on-lattice ``state``, ``action``, ``length``).
    n_estimators, max_samples, seed : the forests' settings
    """

    num_successors = 1

    def __init__(self, domain, dataset, *, n_estimators: int = 10, max_samples: float = 0.55, seed: int = 0):
        from npbrs.model.dynamics import ForestDynamics

        self.domain = domain
        self.num_actions = domain.num_actions
        self.num_features = domain.num_features
        lattice = domain.lattice_from_dataset(dataset)
        actions = np.asarray(dataset["action"].values)
        lengths = np.asarray(dataset["length"].values)
        mask = np.arange(actions.shape[1])[None, :] < lengths[:, None]
        if lattice.shape[1] < actions.shape[1] + 1:
            # states only (no final lattice point): the last step of each trajectory has no successor
            lattice = np.concatenate([lattice, lattice[:, -1:]], axis=1)
            mask &= np.arange(actions.shape[1])[None, :] < lengths[:, None] - 1
        s, s_next, a = lattice[:, :-1][mask], lattice[:, 1:][mask], actions[mask]
        if len(a) == 0:
            raise InputError("the demonstrations hold no transitions to learn the arm's dynamics from")
        self.forest = ForestDynamics(n_estimators=n_estimators, max_samples=max_samples, seed=seed).fit(
            s.astype(np.float64), a, s_next.astype(np.float64), discrete=True, num_actions=domain.num_actions)
        self.num_samples = int(len(a))
        self.radix = (domain.high - domain.low + 1).astype(np.int64)
        self._keys = np.zeros(0, dtype=np.int64)
        self._next = np.zeros((0, domain.state_dim), dtype=np.int64)

    def features(self, states) -> np.ndarray:
        return self.domain.features(states)

    def _key(self, lattice, actions) -> np.ndarray:
        key = np.zeros(lattice.shape[:-1], dtype=np.int64)
        shifted = lattice - self.domain.low
        for v in range(lattice.shape[-1]):
            key = key * self.radix[v] + shifted[..., v]
        return key * self.num_actions + actions

    def _predict(self, lattice: np.ndarray, actions: np.ndarray) -> np.ndarray:
        effects = self.forest.predict_effects(lattice.astype(np.float64), actions)
        out = lattice.copy()
        for v, dist in enumerate(effects):
            out[:, v] += np.rint(dist.effects[np.argmax(dist.probs, axis=1)]).astype(np.int64)
        return np.clip(out, self.domain.low, self.domain.high)

    def successors_lattice(self, lattice, actions) -> np.ndarray:
        """Predicted lattice points (m, 8) of lattice points (m, 8) and actions (m,) (memoised)."""
        lattice = np.asarray(lattice, dtype=np.int64)
        actions = np.asarray(actions, dtype=np.int64)
        key = self._key(lattice, actions)
        unique, first = np.unique(key, return_index=True)
        pos = np.searchsorted(self._keys, unique)
        known = np.zeros(len(unique), dtype=bool)
        if len(self._keys):
            known = self._keys[np.minimum(pos, len(self._keys) - 1)] == unique
        if (~known).any():
            rows = first[~known]
            keys = np.concatenate([self._keys, unique[~known]])
            nxt = np.concatenate([self._next, self._predict(lattice[rows], actions[rows])])
            order = np.argsort(keys, kind="stable")
            self._keys, self._next = keys[order], nxt[order]
        return self._next[np.searchsorted(self._keys, key)]

    def successors(self, states, actions, rng=None):
        """``(next_states (m, A', 1, 8), prob (m, A', 1))`` as the domain's, from the learned model."""
        lattice = self.domain.to_lattice(states)
        actions = np.asarray(actions, dtype=np.int64)
        m, n = lattice.shape[0], actions.shape[0]
        pairs = self.successors_lattice(np.repeat(lattice, n, axis=0), np.tile(actions, m))
        return self.domain.to_state(pairs).reshape(m, n, 1, -1), np.ones((m, n, 1))

    def accuracy(self, lattice) -> float:
        """The fraction of (state, action) pairs at lattice points (m, 8) whose predicted successor is the
        true one."""
        lattice = np.asarray(lattice, dtype=np.int64)
        m = len(lattice)
        rep, acts = np.repeat(lattice, self.num_actions, axis=0), np.tile(np.arange(self.num_actions), m)
        return float(np.mean(np.all(self.successors_lattice(rep, acts)
                                    == self.domain.successors_lattice(rep, acts), axis=1)))
