"""Learned transition models (npbrs.model.dynamics): exact learning of deterministic dynamics, constant
variables, accuracy computed by hand on a tiny model, tabular successors of the highway, bad input, and
``npbrs run --dynamics learned`` on a tiny problem."""

import json

import numpy as np
import pytest

from npbrs.cli import main
from npbrs.domains import get_domain
from npbrs.domains.experts import simulate_switching
from npbrs.domains.tabular import TabularMDP, validate_mdp
from npbrs.domains.variables import StateVariables, state_variables
from npbrs.errors import ConfigError, InputError
from npbrs.model.dynamics import (ForestDynamics, learned_mdp, marginals, model_accuracy, tabular,
                                  transitions_from_dataset)

MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])  # up, down, left, right on a 4 x 5 grid


def grid_step(states, actions):
    return np.clip(states + MOVES[actions], 0, [3, 4])


@pytest.fixture(scope="module")
def grid_data():
    """Every (cell, action) of a deterministic 4 x 5 grid three times, plus a variable that never changes."""
    cells = np.stack(np.meshgrid(np.arange(4), np.arange(5), indexing="ij"), axis=-1).reshape(-1, 2)
    states = np.repeat(cells, 4 * 3, axis=0)
    actions = np.tile(np.repeat(np.arange(4), 3), len(cells))
    const = np.full((len(states), 1), 7.0)
    return np.hstack([states, const]), actions, np.hstack([grid_step(states, actions), const])


def test_a_deterministic_domain_is_learned_exactly(grid_data):
    states, actions, next_states = grid_data
    model = ForestDynamics(seed=3).fit(states, actions, next_states, discrete=True)
    np.testing.assert_array_equal(model.expected(states, actions), next_states)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(model.sample(rng, states, actions), next_states)
    succ = model.successors(states[:7], actions[:7], num=5, rng=rng)
    assert succ.shape == (7, 5, 3)
    np.testing.assert_array_equal(succ, np.repeat(next_states[:7, None], 5, axis=1))
    for v, dist in enumerate(model.predict_effects(states, actions)):
        np.testing.assert_allclose(dist.probs.sum(axis=1), 1.0)
        predicted = dist.effects[dist.probs.argmax(axis=1)]
        np.testing.assert_array_equal(predicted, next_states[:, v] - states[:, v])
        assert dist.probs.max(axis=1).min() == 1.0


def test_a_variable_that_never_changes_has_zero_effect(grid_data):
    states, actions, next_states = grid_data
    model = ForestDynamics().fit(states, actions, next_states, discrete=[True, True, False])
    dist = model.predict_effects(states[:4], actions[:4])
    assert dist[2] is None  # continuous
    model = ForestDynamics().fit(states, actions, next_states, discrete=True)
    effects = model.predict_effects(states[:4], actions[:4])[2]
    np.testing.assert_array_equal(effects.effects, [0.0])
    np.testing.assert_array_equal(effects.probs, np.ones((4, 1)))
    assert model.expected(np.array([[1.0, 1.0, -3.5]]), np.array([0]))[0, 2] == -3.5  # s + 0, even unseen


def test_continuous_variables_regress_the_relative_effect():
    rng = np.random.default_rng(1)
    states = rng.uniform(-5, 5, size=(400, 2))
    actions = rng.integers(2, size=400)
    next_states = states + np.where(actions[:, None] == 1, [0.5, -0.25], [-0.5, 0.0])
    model = ForestDynamics(n_estimators=5).fit(states, actions, next_states, discrete=False)
    test = rng.uniform(-5, 5, size=(50, 2))  # unseen states: the relative effect generalises
    test_a = rng.integers(2, size=50)
    truth = test + np.where(test_a[:, None] == 1, [0.5, -0.25], [-0.5, 0.0])
    np.testing.assert_allclose(model.expected(test, test_a), truth, atol=1e-12)
    np.testing.assert_allclose(model.successors(test, test_a, num=3, rng=rng),
                               np.repeat(truth[:, None], 3, axis=1), atol=1e-12)


def _tiny():
    """4 states = two binary variables (x, y), one action; the true successor of every state is (1, 0) or
    (1, 1) with probability 1/2 each; the learned marginals: P(x' = 1) = 0.8, P(y' = 1) = 0.5."""
    values = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
    variables = StateVariables(values, ("x", "y"), np.array([2, 2]), np.array([False, False]))
    mdp = TabularMDP(np.tile([[[2, 3]]], (4, 1, 1)), np.full((4, 1, 2), 0.5), np.eye(4))
    predicted = [np.tile([0.2, 0.8], (4, 1)), np.tile([0.5, 0.5], (4, 1))]
    return mdp, predicted, variables


def test_accuracy_by_hand_on_a_tiny_model():
    mdp, predicted, variables = _tiny()
    acc = model_accuracy(mdp, predicted, variables, measure="overlap")
    # x: min(0.8, 1) = 0.8; y: min(.5, .5) * 2 = 1; state: min(0.4, 0.5) + min(0.4, 0.5) = 0.8
    np.testing.assert_allclose(acc.per_variable, [0.8, 1.0])
    assert acc.variable == pytest.approx(0.9) and acc.state == pytest.approx(0.8)
    acc = model_accuracy(mdp, predicted, variables, measure="agreement")
    # x: 0.8 * 1; y: 0.5 * 0.5 * 2 = 0.5; state: 0.5 * 0.4 + 0.5 * 0.4 = 0.4
    np.testing.assert_allclose(acc.per_variable, [0.8, 0.5])
    assert acc.variable == pytest.approx(0.65) and acc.state == pytest.approx(0.4)
    # leaving y out merges the two true successors into x' = 1 with probability 1
    for measure in ("overlap", "agreement"):
        acc = model_accuracy(mdp, predicted, variables, measure=measure, exclude=[False, True])
        assert acc.state == pytest.approx(0.8) and acc.variable == pytest.approx(0.8)
        assert np.isnan(acc.per_variable[1])
    # the true model scores 1 under overlap
    perfect = [np.tile([0.0, 1.0], (4, 1)), np.tile([0.5, 0.5], (4, 1))]
    acc = model_accuracy(mdp, perfect, variables)
    assert acc.state == pytest.approx(1.0) and acc.variable == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="measure"):
        model_accuracy(mdp, predicted, variables, measure="mse")


def test_tabular_successors_from_a_fitted_model():
    mdp, _, variables = _tiny()
    # learn the tiny model's dynamics from samples: x' = 1 always, y' a fair coin
    rng = np.random.default_rng(0)
    s = rng.integers(4, size=400)
    s_next = 2 + rng.integers(2, size=400)
    model = ForestDynamics().fit(variables.values[s], np.zeros(400, np.int64), variables.values[s_next])
    learned = validate_mdp(tabular(model, variables, np.eye(4), min_prob=0.3))
    assert learned.next_state.shape[:2] == (4, 1) and learned.next_state.shape[2] <= 2
    # every branch goes to x' = 1; the coin's two outcomes (if kept) share the mass
    assert set(learned.next_state[learned.prob > 0].ravel()) <= {2, 3}
    acc = model_accuracy(mdp, marginals(model, variables), variables)
    assert acc.per_variable[0] == 1.0 and acc.state > 0.5
    capped = tabular(model, variables, np.eye(4), min_prob=0.0, max_branches=1)
    assert capped.next_state.shape == (4, 1, 1) and np.all(capped.prob == 1.0)


@pytest.fixture(scope="module")
def highway_demos():
    return simulate_switching("highway", 6, 150, 0.05, seed=0)


def test_learned_highway_model_is_a_valid_mdp_and_beats_a_shuffled_control(highway_demos):
    domain = get_domain("highway")
    mdp = validate_mdp(learned_mdp(domain, highway_demos))
    assert mdp.next_state.shape[:2] == (domain.num_states, domain.num_actions)
    np.testing.assert_array_equal(mdp.features, domain.features)
    variables = state_variables(domain)
    assert variables.names == ("lane", "d_0", "d_1", "d_2", "collision")
    np.testing.assert_array_equal(variables.encode(variables.values[:, :4]), np.arange(domain.num_states))
    s, a, s_next = transitions_from_dataset(highway_demos, domain.num_states, domain.num_actions)
    assert s.size == 6 * 149
    model = ForestDynamics().fit(variables.values[s], a, variables.values[s_next], num_actions=3)
    acc = model_accuracy(domain.mdp, marginals(model, variables), variables)
    shuffled = ForestDynamics().fit(variables.values[s], a, variables.values[np.random.default_rng(0).permutation(s_next)],
                                    num_actions=3)
    control = model_accuracy(domain.mdp, marginals(shuffled, variables), variables)
    assert acc.per_variable[0] > 0.95  # the lane follows the action
    assert acc.state > control.state + 0.2 and acc.variable > control.variable + 0.2


def test_quadcopter_variables_exclude_the_newest_hoop():
    domain = get_domain("quadcopter")
    variables = state_variables(domain)
    assert variables.names == ("position", "h_1", "h_2", "h_3", "h_4", "collision")
    np.testing.assert_array_equal(variables.random, [False, False, False, False, True, False])
    np.testing.assert_array_equal(variables.encode(variables.values[:, :5]), np.arange(variables.values.shape[0]))
    split = state_variables(domain, "row_col")
    assert split.names == ("row", "col", "h_1", "h_2", "h_3", "h_4", "collision")
    np.testing.assert_array_equal(split.random, [False] * 5 + [True, False])
    np.testing.assert_array_equal(split.encode(split.values[:, :6]), np.arange(domain.num_states))
    np.testing.assert_array_equal(split.values[:, 0] * 3 + split.values[:, 1], variables.values[:, 0])
    with pytest.raises(ConfigError, match="position"):
        state_variables(domain, "xy")


def test_bad_input_is_named():
    model = ForestDynamics()
    with pytest.raises(ConfigError, match="not fitted"):
        model.expected(np.zeros((1, 2)), np.zeros(1, int))
    with pytest.raises(InputError, match="next_states must have the shape"):
        model.fit(np.zeros((3, 2)), np.zeros(3, int), np.zeros((3, 1)))
    with pytest.raises(InputError, match="not finite"):
        model.fit(np.array([[0.0], [np.nan]]), np.zeros(2, int), np.zeros((2, 1)))
    with pytest.raises(InputError, match="actions must be integers of shape"):
        model.fit(np.zeros((3, 1)), np.zeros(3), np.zeros((3, 1)))
    with pytest.raises(ConfigError, match="discrete must be one bool or 2"):
        model.fit(np.zeros((3, 2)), np.zeros(3, int), np.zeros((3, 2)), discrete=[True])
    with pytest.raises(ConfigError, match="max_samples"):
        ForestDynamics(max_samples=1.5)
    with pytest.raises(ConfigError, match="set by ForestDynamics"):
        ForestDynamics(bootstrap=False)
    model.fit(np.zeros((3, 2)), np.array([0, 1, 1]), np.ones((3, 2)))
    with pytest.raises(InputError, match=r"states must have shape \(m, 2\)"):
        model.expected(np.zeros((2, 3)), np.zeros(2, int))
    with pytest.raises(InputError, match=r"action 2 is outside \[0, 2\)"):
        model.sample(np.random.default_rng(0), np.zeros((1, 2)), np.array([2]))


def test_no_transitions_is_an_input_error(highway_demos):
    one_step = highway_demos.assign(length=highway_demos["length"] * 0 + 1)
    with pytest.raises(InputError, match="no transition"):
        learned_mdp(get_domain("highway"), one_step)


@pytest.fixture(scope="module")
def tiny_demos(tmp_path_factory):
    demos = tmp_path_factory.mktemp("cli") / "demos.nc"
    assert main(["simulate", "highway", "--trajectories", "2", "--length", "25", "--seed", "1",
                 "--out", str(demos)]) == 0
    return demos


@pytest.mark.slow
def test_cli_run_with_learned_dynamics(tiny_demos, tmp_path):
    """About 1 to 3 minutes on 2 loaded cores, compilation of the irl sweep included."""
    assert main(["run", str(tiny_demos), "--emission", "irl", "--dynamics", "learned", "--chains", "1",
                 "--sweeps", "2", "--num-modes", "3", "--seed", "0", "--out", str(tmp_path / "run"), "--quiet"]) == 0
    assert json.loads((tmp_path / "run" / "config.json").read_text())["dynamics"] == "learned"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["sweeps"] == 2 and np.isfinite(summary["inferred_reward_per_trajectory"])


def test_cli_learned_dynamics_without_transitions_is_one_line(tiny_demos, tmp_path, capsys):
    import xarray as xr

    from npbrs.io import save_demonstrations

    with xr.open_dataset(tiny_demos, engine="h5netcdf") as ds:
        short = ds.load().assign(length=ds["length"] * 0 + 1)
    save_demonstrations(short, tmp_path / "short.nc")
    capsys.readouterr()
    assert main(["run", str(tmp_path / "short.nc"), "--emission", "irl", "--dynamics", "learned",
                 "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no transition" in err and "Traceback" not in err
