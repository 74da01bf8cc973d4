"""Replaying inferred skills under the true rewards (npbrs.analysis.evaluate) and the continuous view of
discrete demonstrations for the ar comparator (npbrs.domains.replay.continuous_view)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from npbrs.analysis.evaluate import dataset_segmentation, evaluate_segmentation, mode_policies
from npbrs.domains import get_domain
from npbrs.domains.experts import expert_policies, simulate_switching
from npbrs.domains.replay import continuous_view
from npbrs.errors import ConfigError, InputError
from npbrs.inference.run import RunConfig, build_emission
from npbrs.model.emissions.ar_gaussian import ARGaussian, ARParams
from npbrs.model.emissions.maxent_irl import IRLParams, MaxEntIRL
from npbrs.model.emissions.single import SingleReward
from npbrs.model.emissions.subgoal import Subgoal, SubgoalParams


@pytest.fixture(scope="module")
def highway():
    return get_domain("highway")


@pytest.fixture(scope="module")
def experts(highway):
    return expert_policies(highway)


@pytest.fixture(scope="module")
def demos(highway, experts):
    return simulate_switching(highway, 4, 200, 0.03, seed=5, policies=experts)


@pytest.fixture(scope="module")
def irl(highway):
    return MaxEntIRL(highway.mdp)


def greedy_theta(policies, num_actions):
    """IRLParams whose log-policies put (almost) all mass on the given actions (K, S)."""
    onehot = np.eye(num_actions)[policies]
    log_pi = np.log(0.98 * onehot + 0.01)
    num_modes, num_states = policies.shape
    return IRLParams(jnp.zeros((num_modes, 6)), jnp.ones(num_modes), jnp.zeros((num_modes, num_states)),
                     jnp.asarray(log_pi))


def full_mask(demos):
    return np.ones(demos["state_index"].shape, dtype=bool)


def test_true_segmentation_with_expert_policies_has_ratio_one(demos, irl, experts, highway):
    z = demos["true_skill"].values
    result = evaluate_segmentation(demos, irl, z, greedy_theta(experts, highway.num_actions), full_mask(demos))
    assert abs(result["reward_ratio"] - 1.0) < 1e-9
    expected = demos["reward"].values.sum(axis=1).mean()
    assert result["expert_reward_per_trajectory"] == pytest.approx(expected, rel=1e-12)
    assert result["inferred_reward_per_trajectory"] == pytest.approx(expected, rel=1e-12)
    assert result["skills_found"] == 3
    assert result["skill_labels"] == {0: "collide", 1: "right", 2: "left"}
    assert result["switches_per_trajectory"] == result["true_switches_per_trajectory"]
    json.dumps(result)  # the run's summary.json holds it


def test_true_rewards_through_the_irl_emission_nearly_match_the_experts(demos, irl, highway):
    """Boltzmann policies of the true rewards (soft value iteration), acting greedily."""
    theta = irl.params(jnp.asarray(highway.true_weights), jnp.full(3, 1.0))
    result = evaluate_segmentation(demos, irl, demos["true_skill"].values, theta, full_mask(demos))
    assert result["reward_ratio"] > 0.95


@pytest.mark.parametrize("skill", [0, 1, 2])
def test_one_skill_everywhere_loses_reward(demos, irl, experts, highway, skill):
    z = np.full(demos["state_index"].shape, skill)
    result = evaluate_segmentation(demos, irl, z, greedy_theta(experts, highway.num_actions), full_mask(demos))
    assert result["reward_ratio"] < 0.8
    assert result["skills_found"] == 1 and result["switches_per_trajectory"] == 0.0


def test_counts_and_labels_of_a_constructed_segmentation(demos, irl, experts, highway):
    true_skill = np.array([[0] * 100 + [1] * 100, [2] * 200, [0] * 50 + [2] * 150, [1] * 200])
    crafted = demos.assign(true_skill=(("trajectory", "time"), true_skill))
    z = np.array([[7] * 100 + [3] * 100, [9] * 200, [4] * 100 + [9] * 100, [3] * 120 + [5] * 80])
    policies = np.zeros((10, highway.num_states), dtype=np.int64)
    policies[[7, 3, 9, 4, 5]] = experts[[0, 1, 2, 2, 1]]
    result = evaluate_segmentation(crafted, irl, z, greedy_theta(policies, highway.num_actions),
                                   full_mask(demos))
    assert result["skills_found"] == 5
    assert result["switches_per_trajectory"] == 0.75
    assert result["true_switches_per_trajectory"] == 0.5
    # mode 4 holds 50 steps of each of two skills: not more than 50%, so unlabelled
    assert result["skill_labels"] == {3: "right", 4: None, 5: "right", 7: "collide", 9: "left"}


def test_ragged_lengths_count_only_steps_inside(demos, irl, experts, highway):
    short = demos.copy()
    short["length"] = xr.DataArray(np.array([200, 120, 200, 60]), dims="trajectory")
    mask = np.arange(200)[None, :] < short["length"].values[:, None]
    z = np.where(mask, short["true_skill"].values, 0)
    z[1, 150:] = 2  # beyond the length: ignored
    z[3, 100] = 1
    result = evaluate_segmentation(short, irl, z, greedy_theta(experts, highway.num_actions), mask)
    assert abs(result["reward_ratio"] - 1.0) < 1e-9
    rewards = np.where(mask, short["reward"].values, 0.0).sum(axis=1).mean()
    assert result["expert_reward_per_trajectory"] == pytest.approx(rewards)


def test_stochastic_policies_use_the_seed(demos, irl, highway):
    theta = irl.params(jnp.asarray(highway.true_weights), jnp.full(3, 0.05))
    z, mask = demos["true_skill"].values, full_mask(demos)
    first = evaluate_segmentation(demos, irl, z, theta, mask, greedy=False, seed=1)
    again = evaluate_segmentation(demos, irl, z, theta, mask, greedy=False, seed=1)
    greedy = evaluate_segmentation(demos, irl, z, theta, mask)
    assert first == again
    assert first["inferred_reward_per_trajectory"] < greedy["inferred_reward_per_trajectory"]


def test_single_reward_emission_uses_its_policies(demos, highway):
    emission = SingleReward(highway.mdp)
    theta = emission.params(jnp.tile(jnp.asarray(highway.true_weights[1:2]), (2, 1)), jnp.ones(2))
    policies = mode_policies(demos, emission, np.zeros((4, 200), np.int64), theta, full_mask(demos))
    assert policies.shape == (2, highway.num_states)
    np.testing.assert_array_equal(policies, np.argmax(np.asarray(theta.log_pi), axis=-1))


def test_subgoal_policies_agree_with_the_emission_table(demos, highway):
    emission = Subgoal.from_dataset(highway.mdp, demos)
    data = emission.prepare(demos)
    theta = SubgoalParams(jnp.asarray([3, emission.num_goals - 1, 0], dtype=jnp.int32))
    z = np.zeros((4, 200), np.int64)
    z[:, 100:] = 1  # mode 2 never used
    policies = mode_policies(demos, emission, z, theta, full_mask(demos), greedy=False)
    visited = np.unique(demos["state_index"].values)
    for k in (0, 1):
        np.testing.assert_allclose(np.log(policies[k][visited]), np.asarray(data.table[theta.goal[k]]),
                                   atol=1e-9)
    np.testing.assert_allclose(policies[2], 1.0 / highway.num_actions)
    greedy = mode_policies(demos, emission, z, theta, full_mask(demos))
    np.testing.assert_array_equal(greedy[:2], policies[:2].argmax(axis=-1))


# --- the ar comparator -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny_demos():
    """Two hand-made highway trajectories of 4 steps (only state_index, action, length are read)."""
    return xr.Dataset(
        {"state_index": (("trajectory", "time"), np.array([[5, 5, 5, 7], [5, 9, 9, 9]])),
         "action": (("trajectory", "time"), np.array([[1, 1, 2, 0], [2, 0, 0, 2]])),
         "length": ("trajectory", np.array([4, 4]))},
        attrs={"domain": "highway", "domain_params": "{}"})


def ar_theta(num_modes, dim=2):
    return ARParams(jnp.zeros((num_modes, dim, dim)), jnp.tile(jnp.eye(dim), (num_modes, 1, 1)))


def test_ar_policy_is_the_most_frequent_action_per_state(tiny_demos, highway):
    emission = ARGaussian(dim=2, order=1)
    z = np.array([[0, 0, 0], [1, 1, 1]])  # the AR steps are dataset steps 1..3; step 0 takes z[:, 0]
    policies = mode_policies(tiny_demos, emission, z, ar_theta(3), np.ones((2, 3), bool))
    assert policies.shape == (3, highway.num_states)
    assert policies[0, 5] == 1 and policies[0, 7] == 0
    assert (np.delete(policies[0], [5, 7]) == 1).all()  # mode 0 overall: action 1 twice
    assert policies[1, 5] == 2 and policies[1, 9] == 0
    assert (np.delete(policies[1], [5, 9]) == 0).all()  # a tie of actions 0 and 2: the lowest
    assert (policies[2] == 0).all()  # never used


def test_ar_policy_follows_the_time_offset(tiny_demos):
    emission = ARGaussian(dim=2, order=1)
    z = np.array([[1, 0, 0], [1, 1, 1]])  # trajectory 0: dataset steps 0 and 1 in mode 1
    probs = mode_policies(tiny_demos, emission, z, ar_theta(2), np.ones((2, 3), bool), greedy=False)
    np.testing.assert_allclose(probs[0, 5], [0.0, 0.0, 1.0])  # only step 2 of trajectory 0
    np.testing.assert_allclose(probs[1, 5], [0.0, 2 / 3, 1 / 3])
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0)
    np.testing.assert_array_equal(dataset_segmentation(z, 1, 4), [[1, 1, 0, 0], [1, 1, 1, 1]])


def test_continuous_view_is_standardised_and_non_degenerate(demos):
    view = continuous_view(demos)
    state = view["state"].values
    assert view["state"].dims == ("trajectory", "time", "state_dim")
    assert np.isfinite(state).all()
    names = list(view["state_dim"].values)
    assert names[0] == "collision" and "right_verge" not in names and "action_right" not in names
    np.testing.assert_allclose(state.reshape(-1, state.shape[-1]).mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(state.reshape(-1, state.shape[-1]).std(0), 1.0)
    diffs = np.diff(state, axis=1).reshape(-1, state.shape[-1])
    eigenvalues = np.linalg.eigvalsh(np.cov(diffs, rowvar=False))
    assert eigenvalues.min() > 1e-6 * eigenvalues.max()
    for name in ("state_index", "action", "true_skill", "car_distance"):
        assert name in view
    with pytest.raises(InputError, match="already"):
        continuous_view(view)


def test_ar_on_discrete_demonstrations_through_build_emission(demos):
    emission, view = build_emission(RunConfig(demos="demos.nc", emission="ar"), demos)
    assert isinstance(emission, ARGaussian) and "state" in view and emission.dim == view.sizes["state_dim"]
    data = emission.prepare(view)
    theta = ar_theta(4, emission.dim)
    assert np.isfinite(np.asarray(emission.log_likelihood(theta, data))).all()
    z = np.zeros(data.mask.shape, np.int64)
    z[:, 100:] = 2
    result = evaluate_segmentation(view, emission, z, theta, np.asarray(data.mask))
    assert result["skills_found"] == 2 and result["switches_per_trajectory"] == 1.0
    assert result["reward_ratio"] < 1.0


def test_errors(demos, irl, experts, highway):
    theta = greedy_theta(experts, highway.num_actions)
    with pytest.raises(InputError, match="shape"):
        evaluate_segmentation(demos, irl, demos["true_skill"].values[:, 1:], theta, full_mask(demos))
    with pytest.raises(InputError, match="domain"):
        evaluate_segmentation(demos.drop_vars("true_skill"), irl, demos["true_skill"].values, theta,
                              full_mask(demos))

    class Unknown:
        name, time_offset = "mystery", 0

    with pytest.raises(ConfigError, match="mystery"):
        evaluate_segmentation(demos, Unknown(), demos["true_skill"].values, theta, full_mask(demos))
