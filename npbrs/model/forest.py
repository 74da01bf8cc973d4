"""Factored decision-forest transition models on arrays, as in RL-DT and TEXPLORE (thesis 4.2.2, 4.3).

For every state variable v a forest predicts the effect ``s'_v - s_v`` from the input ``[s, onehot(a)]``,
and the variables' predictions are independent given (s, a)::

    P(s' | s, a) = prod_v P_v(s'_v - s_v | s, a)

A discrete variable's forest is a classifier over the effects seen in training and its averaged class
probabilities are the predicted distribution; a continuous variable's forest is a regressor. Every tree is
grown on a random fraction ``max_samples`` (0.55 as in TEXPLORE) of the samples. A variable whose effect is
the same in every sample (e.g. it never changes) gets that constant effect exactly, with no forest.
:mod:`npbrs.model.dynamics` explains the choices and turns a model into tabular successor arrays; both
names are re-exported there.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from npbrs.errors import ConfigError, InputError

__all__ = ["EffectDistribution", "ForestDynamics"]


class EffectDistribution(NamedTuple):
    """The predicted distribution of one discrete variable's effect s'_v - s_v.

    Attributes
    ----------
    effects : float array (E,)
        The effects seen in training, increasing.
    probs : float array (m, E)
        Their probabilities per input row (rows sum to 1).
    """

    effects: np.ndarray
    probs: np.ndarray


class _Constant(NamedTuple):
    effect: float


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class ForestDynamics:
    """A factored, relative transition model learned by one forest per state variable (module docstring).

    Parameters
    ----------
    n_estimators : int >= 1
        Trees per variable (TEXPLORE: 5 to 10).
    max_samples : float in (0, 1]
        The fraction of the samples each tree is grown on.
    seed : int >= 0
        Seeds the forests (variable v's forest gets ``seed + v``).
    **forest_kwargs
        Passed to scikit-learn's RandomForestClassifier / RandomForestRegressor (default
        ``max_features=None``: every split considers every input).
    """

    def __init__(self, n_estimators: int = 10, max_samples: float = 0.55, seed: int = 0, **forest_kwargs):
        self.n_estimators = _positive_int("n_estimators", n_estimators)
        if isinstance(max_samples, bool) or not isinstance(max_samples, (int, float)) \
                or not 0.0 < max_samples <= 1.0:
            raise ConfigError(f"max_samples must be a fraction in (0, 1], got {max_samples!r}")
        self.max_samples = float(max_samples)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        reserved = {"n_estimators", "max_samples", "random_state", "bootstrap"} & set(forest_kwargs)
        if reserved:
            raise ConfigError(f"forest option(s) {', '.join(sorted(reserved))} are set by ForestDynamics itself")
        self.forest_kwargs = {"max_features": None, **forest_kwargs}
        self._models = None

    # --- fitting --------------------------------------------------------------------------------------
    def _inputs(self, states, actions, what: str = "states") -> np.ndarray:
        """[s, onehot(a)] (m, d + A), after checking the shapes against the fitted model."""
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions)
        if states.ndim != 2 or states.shape[1] != self.num_variables:
            raise InputError(f"{what} must have shape (m, {self.num_variables}), got {states.shape}")
        return np.concatenate([states, self._onehot(actions, states.shape[0])], axis=1)

    def _onehot(self, actions: np.ndarray, num_rows: int) -> np.ndarray:
        if actions.shape != (num_rows,) or not np.issubdtype(actions.dtype, np.integer):
            raise InputError(f"actions must be integers of shape ({num_rows},), got {actions.dtype} "
                             f"{actions.shape}")
        if num_rows and (actions.min() < 0 or actions.max() >= self.num_actions):
            bad = int(actions[(actions < 0) | (actions >= self.num_actions)][0])
            raise InputError(f"action {bad} is outside [0, {self.num_actions})")
        return np.eye(self.num_actions)[actions]

    def fit(self, states, actions, next_states, discrete: bool | Sequence[bool] = True,
            num_actions: int | None = None) -> "ForestDynamics":
        """Learn the model from transitions (s_i, a_i, s'_i).

        Parameters
        ----------
        states, next_states : float arrays (n, d)
        actions : int array (n,)
        discrete : bool or sequence of d bool
            Which variables are discrete (a classifier over their effects) rather than continuous (a
            regressor); one bool for all.
        num_actions : int, optional
            A, the number of actions (default: the largest action seen + 1).

        Returns
        -------
        self
        """
        states = np.asarray(states, dtype=np.float64)
        next_states = np.asarray(next_states, dtype=np.float64)
        actions = np.asarray(actions)
        if states.ndim != 2 or states.shape[0] < 1 or states.shape[1] < 1:
            raise InputError(f"states must have shape (n, d) with n, d >= 1, got {states.shape}")
        if next_states.shape != states.shape:
            raise InputError(f"next_states must have the shape of states {states.shape}, got {next_states.shape}")
        for name, array in (("states", states), ("next_states", next_states)):
            if not np.isfinite(array).all():
                raise InputError(f"{name} at row {int(np.argwhere(~np.isfinite(array))[0, 0])} is not finite")
        if actions.shape != (states.shape[0],) or not np.issubdtype(actions.dtype, np.integer):
            raise InputError(f"actions must be integers of shape ({states.shape[0]},), got {actions.dtype} "
                             f"{actions.shape}")
        if actions.min() < 0:
            raise InputError(f"actions must be >= 0, got {int(actions.min())}")
        self.num_actions = int(actions.max()) + 1 if num_actions is None else _positive_int("num_actions",
                                                                                            num_actions)
        self.num_variables = states.shape[1]
        if isinstance(discrete, (bool, np.bool_)):
            discrete = [bool(discrete)] * self.num_variables
        discrete = [bool(x) for x in discrete]
        if len(discrete) != self.num_variables:
            raise ConfigError(f"discrete must be one bool or {self.num_variables} of them, got {len(discrete)}")
        self.discrete = tuple(discrete)
        inputs = np.concatenate([states, self._onehot(actions, states.shape[0])], axis=1)
        effects = next_states - states

        from sklearn.ensemble import RandomForestClassifier, RandomForestRegressor

        models = []
        for v in range(self.num_variables):
            target = np.round(effects[:, v], 9) if self.discrete[v] else effects[:, v]
            if np.all(target == target[0]):
                models.append(_Constant(float(target[0])))
                continue
            cls = RandomForestClassifier if self.discrete[v] else RandomForestRegressor
            forest = cls(n_estimators=self.n_estimators, max_samples=self.max_samples, bootstrap=True,
                         random_state=self.seed + v, **self.forest_kwargs)
            models.append(forest.fit(inputs, target))
        self._models = models
        return self

    def _check_fitted(self):
        if self._models is None:
            raise ConfigError("the model is not fitted yet: call fit() first")

    # --- prediction -----------------------------------------------------------------------------------
    def predict_effects(self, states, actions) -> list[EffectDistribution | None]:
        """Per variable, the distribution of its effect at every input (None for continuous variables).

        Parameters
        ----------
        states : float array (m, d)
        actions : int array (m,)

        Returns
        -------
        list of d EffectDistribution or None
            ``probs[i, e]``, the forest's mean over trees of P(s'_v - s_v = effects[e] | s_i, a_i).
        """
        self._check_fitted()
        inputs = self._inputs(states, actions)
        out = []
        for v, model in enumerate(self._models):
            if not self.discrete[v]:
                out.append(None)
            elif isinstance(model, _Constant):
                out.append(EffectDistribution(np.array([model.effect]), np.ones((inputs.shape[0], 1))))
            else:
                out.append(EffectDistribution(np.asarray(model.classes_, dtype=np.float64),
                                              model.predict_proba(inputs)))
        return out

    def expected(self, states, actions) -> np.ndarray:
        """E[s' | s, a] = s + E[effect] per variable, shape (m, d)."""
        self._check_fitted()
        inputs = self._inputs(states, actions)
        mean = np.empty((inputs.shape[0], self.num_variables))
        for v, model in enumerate(self._models):
            if isinstance(model, _Constant):
                mean[:, v] = model.effect
            elif self.discrete[v]:
                mean[:, v] = model.predict_proba(inputs) @ np.asarray(model.classes_, dtype=np.float64)
            else:
                mean[:, v] = model.predict(inputs)
        return inputs[:, : self.num_variables] + mean

    def sample(self, rng: np.random.Generator, states, actions) -> np.ndarray:
        """One successor per input, shape (m, d): for every variable and input, a tree drawn uniformly gives
        the effect (its leaf's prediction; for a discrete variable, a draw from the leaf's class
        frequencies)."""
        self._check_fitted()
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        inputs = self._inputs(states, actions)
        num = inputs.shape[0]
        effect = np.empty((num, self.num_variables))
        for v, model in enumerate(self._models):
            if isinstance(model, _Constant):
                effect[:, v] = model.effect
                continue
            tree = rng.integers(len(model.estimators_), size=num)
            rows = np.arange(num)
            if self.discrete[v]:
                probs = np.stack([t.predict_proba(inputs) for t in model.estimators_])[tree, rows]  # (m, E)
                cdf = np.cumsum(probs, axis=1)
                cdf /= cdf[:, -1:]
                pick = (cdf <= rng.random(num)[:, None]).sum(axis=1)
                effect[:, v] = np.asarray(model.classes_, dtype=np.float64)[pick]
            else:
                effect[:, v] = np.stack([t.predict(inputs) for t in model.estimators_])[tree, rows]
        return inputs[:, : self.num_variables] + effect

    def successors(self, states, actions, num: int, rng: np.random.Generator) -> np.ndarray:
        """``num`` independent :meth:`sample` successors of every input, shape (m, num, d)."""
        num = _positive_int("num", num)
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions)
        if states.ndim != 2:
            raise InputError(f"states must have shape (m, {getattr(self, 'num_variables', 'd')}), "
                             f"got {states.shape}")
        tiled = self.sample(rng, np.repeat(states, num, axis=0), np.repeat(actions, num, axis=0))
        return tiled.reshape(states.shape[0], num, -1)
