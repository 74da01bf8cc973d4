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

(:mod:`npbrs.model.forest` holds the forests; both names are re-exported here.) For the discrete domains
(:mod:`npbrs.domains.variables` writes their states as variables), :func:`tabular`
turns a model into the successor arrays (:class:`~npbrs.model.mdp.TabularMDP`) that the IRL and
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
- The quadcopter's position is learned as two variables, row and column (``position="row_col"``), rather
  than the thesis's single cell index p (``position="cell"``): a relative effect on p cannot express the
  walls (up from the top row does nothing, but -3 elsewhere), so a forest gets p wrong at the (cell,
  action) pairs the experts never tried, while clipping row and column to the grid gets every wall right.
  Measured on 16 x 500 mixed demonstrations (seed 0): the experts planned on the learned model earn 0.913
  of the expert's reward with p and 0.995 with row and column.
- Trees are grown out (scikit-learn's ``min_samples_leaf=1``), so a random effect's distribution is
  estimated from few samples per leaf. Larger leaves smooth it: on the highway (16 x 500 mixed
  demonstrations, seed 0) ``min_samples_leaf=10`` raises the state accuracy from 0.69 to 0.76 and the
  variable accuracy from 0.91 to 0.94 (the collision flag, a deterministic but intricate function, drops
  from 0.92 to 0.85), and the experts planned on the model earn 0.994 instead of 0.989 of the expert's
  reward. Pass it through ``forest_kwargs``.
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

from npbrs.errors import ConfigError, InputError
from npbrs.model.forest import EffectDistribution, ForestDynamics, _positive_int
from npbrs.model.mdp import TabularMDP, validate_demonstrations_fit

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
                min_prob: float = 0.01, max_branches: int = 128, position: str = "row_col",
                **forest_kwargs) -> TabularMDP:
    """The tabular transition model of a discrete domain learned from its demonstrations alone.

    The forests (:class:`ForestDynamics`) learn from the transitions (s_t, a_t, s_{t+1}) of ``ds``, with states
    written as the domain's chapter 4 state variables (:func:`npbrs.domains.variables.state_variables`),
    and :func:`tabular` turns them into successor arrays with the domain's reward features.

    Parameters
    ----------
    domain : FactoredDomain
        Names the state variables (its ``state_variables(position)``, which the domain layer defines) and
        the features (its transition model is not used).
    ds : xarray.Dataset
        Demonstrations with ``state_index``, ``action``, ``length``.
    n_estimators, max_samples, seed, **forest_kwargs
        As for :class:`ForestDynamics`.
    min_prob, max_branches
        As for :func:`tabular`.
    position : "row_col" or "cell"
        How the quadcopter's position is written (:func:`~npbrs.domains.variables.state_variables`): as
        row and column (default; the walls then come from clipping, and the position is learned exactly
        from the demonstrations) or as the thesis's single cell index p.

    Returns
    -------
    TabularMDP
    """
    variables = domain.state_variables(position)
    s, a, s_next = transitions_from_dataset(ds, domain.num_states, domain.num_actions)
    model = ForestDynamics(n_estimators=n_estimators, max_samples=max_samples, seed=seed, **forest_kwargs)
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
    # P_true of each branch's successor: sum the branches of a row that name the same kept variables
    width = int(key.max()) + 1
    _, group = np.unique(rows * width + key, return_inverse=True)
    true_at = np.bincount(group.ravel(), weights=true_prob.ravel())[group].reshape(true_prob.shape)
    if measure == "overlap":
        weight = np.divide(true_prob, true_at, out=np.zeros_like(true_prob), where=true_at > 0)
        state = (weight * np.minimum(learned_at_true, true_at)).sum(axis=1).mean()
    else:
        state = (true_prob * learned_at_true).sum(axis=1).mean()
    return Accuracy(float(state), float(np.nanmean(per_variable)), per_variable)
