"""Learned transition models: factored decision forests as in RL-DT and TEXPLORE (thesis 4.2.2, 4.3).

Most robots come without a transition model, but every skill in a set of demonstrations runs on the same
dynamics, so the model is learned from the very demonstrations that are segmented. Following RL-DT
(Hester and Stone 2009) and TEXPLORE (Hester and Stone 2013), the model is *factored* and *relative*: for
every state variable v a forest predicts the effect ``s'_v - s_v`` from the input ``[s, onehot(a)]``, and the
variables' predictions are independent given (s, a)::

    P(s' | s, a) = prod_v P_v(s'_v - s_v | s, a)

A discrete variable's forest is a classifier over the effects seen in training and its averaged class
probabilities are the predicted distribution; a continuous variable's forest is a regressor. Every tree is
grown on a random fraction ``max_samples`` (0.55 as in TEXPLORE) of the samples. A variable whose effect is
the same in every sample (e.g. it never changes) gets that constant effect exactly, with no forest.

:class:`ForestDynamics` is the model on arrays, for any domain::

    model = ForestDynamics(n_estimators=10, max_samples=0.55, seed=0).fit(s, a, s_next, discrete=[...])
    model.predict_effects(s, a)   # discrete variables: EffectDistribution(effects (E,), probs (m, E))
    model.expected(s, a)          # (m, d): s + E[effect]
    model.sample(rng, s, a)       # (m, d): per variable, one random tree's prediction (TEXPLORE's sampling)
    model.successors(s, a, num=C, rng=rng)   # (m, C, d): C such samples per input

For the discrete domains (:mod:`npbrs.domains.variables` writes their states as variables), :func:`tabular`
turns a model into the successor arrays (:class:`~npbrs.domains.tabular.TabularMDP`) that the IRL and
subgoal emissions plan on, and :func:`learned_mdp` does all of it from a demonstrations Dataset (what
``npbrs run --dynamics learned`` uses). :func:`model_accuracy` compares a model with the domain's true one
over every state and action (thesis Figures 4.2 and 4.4).

Choices the thesis leaves open (each a parameter):

- Trees are scikit-learn's, bagged with ``bootstrap=True`` and ``max_samples`` (drawn with replacement,
  where TEXPLORE draws without); every split considers all inputs (``max_features=None``) unless
  ``forest_kwargs`` says otherwise.
- Tabular successors: a discrete variable's next value ``s_v + effect`` is clipped to the values it takes in
  the domain; per variable, next values of probability below ``min_prob`` are dropped (the rest
  renormalised); the product over variables keeps the ``max_branches`` most probable successors and is
  renormalised. Variables that do not name a state (the collision flag) are predicted but the state named
  by the others decides its value.
- Accuracy: ``measure="overlap"`` scores a prediction by ``sum_x min(P_learned(x), P_true(x))`` (1 minus
  the total-variation distance; 1 exactly when the predicted distribution is the true one);
  ``measure="agreement"`` by ``sum_x P_learned(x) P_true(x)``, the chance that a predicted successor equals
  a true one (the thesis's "probability of correctly predicting the successor state", which stays below 1
  where the true model is random). Variables the environment draws afresh (the quadcopter's newest hoop)
  are excluded, as in the thesis.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from npbrs.domains.tabular import TabularMDP, validate_demonstrations_fit
from npbrs.errors import ConfigError, InputError

__all__ = [
    "Accuracy",
    "EffectDistribution",
    "ForestDynamics",
    "learned_mdp",
    "marginals",
    "model_accuracy",
    "tabular",
    "transitions_from_dataset",
]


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


# --- discrete domains -------------------------------------------------------------------------------
def transitions_from_dataset(ds, num_states: int, num_actions: int) -> tuple[np.ndarray, ...]:
    """The observed transitions (s_t, a_t, s_{t+1}) of a discrete demonstrations Dataset, steps t + 1 inside
    each trajectory's length, as three int arrays (n,); InputError when there are none."""
    sizes = TabularMDP(np.zeros((num_states, num_actions, 1), np.int64), np.ones((num_states, num_actions, 1)),
                       np.zeros((num_states, 1)))
    state, action, mask = validate_demonstrations_fit(ds, sizes)
    keep = mask[:, 1:]
    if not keep.any():
        raise InputError("the demonstrations hold no transition (every trajectory has fewer than 2 steps), "
                         "so no transition model can be learned from them")
    return (state[:, :-1][keep].astype(np.int64), action[:, :-1][keep].astype(np.int64),
            state[:, 1:][keep].astype(np.int64))


def marginals(model: ForestDynamics, variables) -> list[np.ndarray]:
    """The predicted distribution of every variable's next value at every (state, action).

    Parameters
    ----------
    model : ForestDynamics
        Fitted on ``variables.values`` rows, every variable discrete.
    variables : npbrs.domains.variables.StateVariables

    Returns
    -------
    list of V float arrays (S * A, R_v)
        Row ``s * A + a``; column x: P(s'_v = x | s, a), the next value ``s_v + effect`` clipped to the
        variable's values 0..R_v - 1 (R_v = the largest value in the domain + 1).
    """
    values = variables.values
    num_s, num_a = values.shape[0], model.num_actions
    inputs = np.repeat(values, num_a, axis=0)
    actions = np.tile(np.arange(num_a), num_s)
    ranges = values.max(axis=0) + 1
    out = []
    for v, dist in enumerate(model.predict_effects(inputs, actions)):
        if dist is None:
            raise ConfigError(f"variable {variables.names[v]!r} was learned as continuous; a tabular model "
                              "needs every variable discrete")
        nxt = np.clip(inputs[:, v, None] + np.round(dist.effects).astype(np.int64)[None, :], 0, ranges[v] - 1)
        table = np.zeros((inputs.shape[0], int(ranges[v])))
        np.add.at(table, (np.repeat(np.arange(inputs.shape[0]), nxt.shape[1]), nxt.ravel()), dist.probs.ravel())
        out.append(table)
    return out


def _prune(table: np.ndarray, min_prob: float) -> tuple[np.ndarray, np.ndarray]:
    """Values (M, W) and probabilities (M, W) of a marginal table (M, R): entries below ``min_prob`` dropped
    (each row's largest always kept), rows renormalised, most probable first, all-zero columns removed."""
    keep = (table >= min_prob) | (table == table.max(axis=1, keepdims=True))
    table = np.where(keep, table, 0.0)
    table = table / table.sum(axis=1, keepdims=True)
    order = np.argsort(-table, axis=1, kind="stable")
    probs = np.take_along_axis(table, order, axis=1)
    width = int((probs > 0).sum(axis=1).max())
    return order[:, :width], probs[:, :width]


def tabular(model: ForestDynamics, variables, features, *, min_prob: float = 0.01,
            max_branches: int = 128) -> TabularMDP:
    """A fitted model as successor arrays over a discrete domain's states (module docstring).

    Parameters
    ----------
    model : ForestDynamics
        Fitted on rows of ``variables.values``.
    variables : npbrs.domains.variables.StateVariables
    features : float array (S, F)
        The reward features of the MDP (not learned).
    min_prob : float in [0, 1)
        Next values of a variable below this probability are dropped.
    max_branches : int >= 1
        The most successors kept per (state, action).

    Returns
    -------
    TabularMDP
        ``next_state`` (S, A, B), ``prob`` (S, A, B), ``features``.
    """
    if isinstance(min_prob, bool) or not isinstance(min_prob, (int, float)) or not 0.0 <= min_prob < 1.0:
        raise ConfigError(f"min_prob must be in [0, 1), got {min_prob!r}")
    max_branches = _positive_int("max_branches", max_branches)
    tables = marginals(model, variables)
    num_rows = tables[0].shape[0]
    index = np.zeros((num_rows, 1), np.int64)
    prob = np.ones((num_rows, 1))
    for v in range(variables.num_index):
        vals, p = _prune(tables[v], min_prob)
        index = (index[:, :, None] * int(variables.radix[v]) + vals[:, None, :]).reshape(num_rows, -1)
        prob = (prob[:, :, None] * p[:, None, :]).reshape(num_rows, -1)
        if prob.shape[1] > max_branches:
            top = np.argpartition(-prob, max_branches - 1, axis=1)[:, :max_branches]
            index = np.take_along_axis(index, top, axis=1)
            prob = np.take_along_axis(prob, top, axis=1)
    order = np.argsort(-prob, axis=1, kind="stable")
    index = np.take_along_axis(index, order, axis=1)
    prob = np.take_along_axis(prob, order, axis=1)
    width = int((prob > 0).sum(axis=1).max())
    index, prob = index[:, :width], prob[:, :width]
    prob = prob / prob.sum(axis=1, keepdims=True)
    index = np.where(prob > 0, index, index[:, :1])  # padding branches: a valid state, probability 0
    num_s, num_a = variables.values.shape[0], model.num_actions
    return TabularMDP(index.reshape(num_s, num_a, width).astype(np.int32), prob.reshape(num_s, num_a, width),
                      np.asarray(features, dtype=np.float64))


def learned_mdp(domain, ds, *, n_estimators: int = 10, max_samples: float = 0.55, seed: int = 0,
                min_prob: float = 0.01, max_branches: int = 128) -> TabularMDP:
    """The tabular transition model of a discrete domain learned from its demonstrations alone.

    The forests (:class:`ForestDynamics`) learn from the transitions (s_t, a_t, s_{t+1}) of ``ds``, with states
    written as the domain's chapter 4 state variables (:func:`npbrs.domains.variables.state_variables`),
    and :func:`tabular` turns them into successor arrays with the domain's reward features.

    Parameters
    ----------
    domain : FactoredDomain
        Names the state variables and the features (its transition model is not used).
    ds : xarray.Dataset
        Demonstrations with ``state_index``, ``action``, ``length``.
    n_estimators, max_samples, seed
        As for :class:`ForestDynamics`.
    min_prob, max_branches
        As for :func:`tabular`.

    Returns
    -------
    TabularMDP
    """
    from npbrs.domains.variables import state_variables

    variables = state_variables(domain)
    s, a, s_next = transitions_from_dataset(ds, domain.num_states, domain.num_actions)
    model = ForestDynamics(n_estimators=n_estimators, max_samples=max_samples, seed=seed)
    model.fit(variables.values[s], a, variables.values[s_next], discrete=True, num_actions=domain.num_actions)
    return tabular(model, variables, domain.features, min_prob=min_prob, max_branches=max_branches)


class Accuracy(NamedTuple):
    """A learned model's accuracy against the true one, averaged over every state and action.

    Attributes
    ----------
    state : float
        Successor states, over the variables not drawn afresh (a prediction counts only when all of
        them are right).
    variable : float
        State variables, each counted on its own, averaged over the variables not drawn afresh.
    per_variable : float array (V,)
        Each variable's accuracy (NaN for the excluded ones).
    """

    state: float
    variable: float
    per_variable: np.ndarray


def model_accuracy(mdp: TabularMDP, predicted: Sequence[np.ndarray], variables, *, measure: str = "overlap",
                   exclude=None) -> Accuracy:
    """Accuracy of a factored model's predictions against a true tabular model (module docstring).

    Parameters
    ----------
    mdp : TabularMDP
        The true model, (S, A, B).
    predicted : list of V float arrays (S * A, R_v)
        The learned model's next-value distributions per variable (:func:`marginals`).
    variables : npbrs.domains.variables.StateVariables
    measure : "overlap" or "agreement"
        overlap: sum_x min(P_learned(x), P_true(x)); agreement: sum_x P_learned(x) P_true(x).
    exclude : bool array (V,), optional
        Variables left out (default: ``variables.random``).

    Returns
    -------
    Accuracy
    """
    if measure not in ("overlap", "agreement"):
        raise ConfigError(f"measure must be 'overlap' or 'agreement', got {measure!r}")
    exclude = variables.random if exclude is None else np.asarray(exclude, dtype=bool)
    num_s, num_a, num_b = mdp.next_state.shape
    if len(predicted) != len(variables.names) or any(p.shape[0] != num_s * num_a for p in predicted):
        raise InputError(f"predicted must hold {len(variables.names)} arrays of {num_s * num_a} rows")
    if exclude.shape != (len(variables.names),) or exclude.all():
        raise ConfigError(f"exclude must be {len(variables.names)} bools leaving at least one variable")
    true_values = variables.values[mdp.next_state.reshape(num_s * num_a, num_b)]  # (M, B, V)
    true_prob = mdp.prob.reshape(num_s * num_a, num_b)
    rows = np.arange(num_s * num_a)[:, None]
    per_variable = np.full(len(variables.names), np.nan)
    learned_at_true = np.ones_like(true_prob)  # prod over kept variables of P_learned(x_v) at each true branch
    for v, table in enumerate(predicted):
        if exclude[v]:
            continue
        truth = np.zeros_like(table)
        np.add.at(truth, (np.broadcast_to(rows, true_prob.shape), np.minimum(true_values[:, :, v],
                                                                              table.shape[1] - 1)), true_prob)
        score = np.minimum(table, truth) if measure == "overlap" else table * truth
        per_variable[v] = score.sum(axis=1).mean()
        learned_at_true *= table[rows, np.minimum(true_values[:, :, v], table.shape[1] - 1)]
    kept = ~exclude
    key = np.ravel_multi_index(tuple(np.moveaxis(true_values[:, :, kept], -1, 0)),
                               tuple(int(r) for r in variables.values[:, kept].max(axis=0) + 1))
    same = key[:, :, None] == key[:, None, :]
    true_at = (same * true_prob[:, None, :]).sum(axis=2)  # P_true of each branch's successor
    if measure == "overlap":
        weight = np.divide(true_prob, true_at, out=np.zeros_like(true_prob), where=true_at > 0)
        state = (weight * np.minimum(learned_at_true, true_at)).sum(axis=1).mean()
    else:
        state = (true_prob * learned_at_true).sum(axis=1).mean()
    return Accuracy(float(state), float(np.nanmean(per_variable)), per_variable)
