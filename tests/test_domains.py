"""The highway and quadcopter domains, their experts, switching demonstrations and replay."""

import json

import numpy as np
import pytest
import xarray as xr

from npbrs.domains import DOMAIN_NAMES, domain_from_dataset, get_domain
from npbrs.domains.experts import expert_policies, greedy_policy, simulate_switching, value_iteration
from npbrs.domains.highway import HighwayDomain, HighwayEnv, HighwayParams
from npbrs.domains.quadcopter import QuadcopterDomain, QuadcopterEnv, QuadcopterParams
from npbrs.domains.replay import replay_experts, replay_segmentation
from npbrs.domains.tabular import TabularMDP
from npbrs.errors import ConfigError, InputError


@pytest.fixture(scope="module", params=DOMAIN_NAMES)
def domain(request):
    return get_domain(request.param)


@pytest.fixture(scope="module")
def experts(domain):
    return expert_policies(domain)


@pytest.fixture(scope="module")
def demos(domain, experts):
    return simulate_switching(domain, 6, 120, 0.05, seed=3, policies=experts)


def single_skill_rollout(domain, policies, skill, num_trajectories=16, length=300, seed=0):
    """Next states (N, T) of an expert acting alone."""
    rng = np.random.default_rng(seed)
    exogenous = domain.sample_exogenous(rng, num_trajectories, length + 1)
    position = domain.sample_initial_position(rng, num_trajectories)
    skills = np.full((num_trajectories, length), skill)
    return domain.rollout(exogenous, position, policies, skills).next_state_index


# --- the models -----------------------------------------------------------------------------------------

def test_sizes():
    highway, quadcopter = get_domain("highway"), get_domain("quadcopter")
    assert (highway.num_states, highway.num_actions, highway.num_features) == (5 * 6**3, 3, 6)
    assert (quadcopter.num_states, quadcopter.num_actions, quadcopter.num_features) == (9 * 6**4, 4, 7)
    assert highway.skill_names == ("collide", "right", "left")
    assert quadcopter.skill_names == ("hoop", "top", "bottom")


def test_transition_model_is_valid(domain):
    mdp = domain.mdp
    assert isinstance(mdp, TabularMDP)
    num_s, num_a = domain.num_states, domain.num_actions
    assert mdp.next_state.shape[:2] == (num_s, num_a) and mdp.prob.shape == mdp.next_state.shape
    assert np.issubdtype(mdp.next_state.dtype, np.integer)
    assert mdp.next_state.min() >= 0 and mdp.next_state.max() < num_s
    assert mdp.prob.min() >= 0
    np.testing.assert_allclose(mdp.prob.sum(axis=2), 1.0, atol=1e-12)
    assert mdp.features.shape == (num_s, domain.num_features) == (num_s, len(domain.feature_names))
    np.testing.assert_allclose(domain.exo_initial.sum(), 1.0)


def test_highway_dynamics():
    domain = HighwayDomain()
    mdp, params = domain.mdp, domain.params
    rng = np.random.default_rng(0)
    for s in rng.integers(domain.num_states, size=200):
        position, distances = domain.decode_state(s)
        for a, delta in enumerate((0, -1, 1)):
            live = mdp.prob[s, a] > 0
            next_position, next_distances = domain.decode_state(mdp.next_state[s, a, live])
            assert np.all(next_position == np.clip(position + delta, 0, params.num_lanes + 1))
            for lane, d in enumerate(distances):
                if d == 0:
                    assert np.all(next_distances[:, lane] >= params.spawn_min)
                elif params.closing_prob[lane] == 1.0:
                    assert np.all(next_distances[:, lane] == d - 1)
                else:
                    assert set(next_distances[:, lane]) == {d - 1, d}
                    closing = mdp.prob[s, a, live][next_distances[:, lane] == d - 1].sum()
                    np.testing.assert_allclose(closing, params.closing_prob[lane])


def test_quadcopter_dynamics():
    domain = QuadcopterDomain()
    mdp = domain.mdp
    rng = np.random.default_rng(0)
    for s in rng.integers(domain.num_states, size=200):
        row, col, hoops = domain.decode_state(s)
        for a, (dr, dc) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
            next_row, next_col, next_hoops = domain.decode_state(mdp.next_state[s, a])
            assert np.all(next_row == np.clip(row + dr, 0, 2)) and np.all(next_col == np.clip(col + dc, 0, 2))
            np.testing.assert_array_equal(next_hoops[:, :3], np.broadcast_to(hoops[1:], (6, 3)))
            assert sorted(next_hoops[:, 3]) == list(range(6))


def test_state_encoding_round_trips():
    highway = HighwayDomain()
    s = np.arange(highway.num_states)
    position, distances = highway.decode_state(s)
    np.testing.assert_array_equal(highway.encode_state(position, distances), s)
    assert highway.describe_state(highway.encode_state(4, [5, 0, 2])) == {
        "position": 4, "position_name": "right_verge", "distances": (5, 0, 2)}

    quadcopter = QuadcopterDomain()
    s = np.arange(quadcopter.num_states)
    np.testing.assert_array_equal(quadcopter.encode_state(*quadcopter.decode_state(s)), s)
    assert quadcopter.describe_state(quadcopter.encode_state(0, 2, [1, 2, 3, 4])) == {
        "row": 0, "col": 2, "hoops": (1, 2, 3, 4)}
    with pytest.raises(InputError, match=f"{quadcopter.num_states}"):
        quadcopter.decode_state(quadcopter.num_states)


def test_true_rewards():
    highway = HighwayDomain()
    collide, right, left = (highway.true_rewards[:, highway.encode_state(p, d)].tolist() for p, d in
                            ((3, [2, 2, 0]), (3, [0, 0, 1]), (1, [0, 3, 3])))
    assert collide == [500, -490, -500]  # in the right lane, level with a car
    assert right == [0, 10, 0]
    assert left == [500, -500, -490]
    assert highway.true_rewards[:, highway.encode_state(0, [0, 0, 0])].tolist() == [0, 0, 0]  # the verge

    quadcopter = QuadcopterDomain()  # hoop 0 is the top-left 2 x 2 square
    top_left, bottom_right = quadcopter.encode_state([0, 2], [0, 2], [[0, 1, 2, 3]] * 2)
    assert quadcopter.true_rewards[:, top_left].tolist() == [500, -490, -500]
    assert quadcopter.true_rewards[:, bottom_right].tolist() == [0, 0, 10]


# --- experts --------------------------------------------------------------------------------------------

def test_value_iteration_closed_form():
    # two states, action 0 stays, action 1 swaps; reward 1 in state 1 only
    mdp = TabularMDP(next_state=np.array([[[0], [1]], [[1], [0]]]), prob=np.ones((2, 2, 1)),
                     features=np.eye(2))
    values, q = value_iteration(mdp, np.array([0.0, 1.0]), discount=0.9, tol=1e-10)
    np.testing.assert_allclose(values, [9.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(q, [[8.1, 9.0], [10.0, 9.1]], atol=1e-9)
    np.testing.assert_array_equal(greedy_policy(q), [1, 0])
    np.testing.assert_array_equal(greedy_policy(np.array([[1.0, 1.0 + 1e-13, 0.0]])), [0])


def test_highway_experts_behave():
    domain = HighwayDomain()
    policies = expert_policies(domain)
    col = {name: domain.feature_names.index(name) for name in ("collision", "lane_0", "lane_2")}
    rate = {k: domain.features[single_skill_rollout(domain, policies, k)].mean(axis=(0, 1))
            for k in range(3)}
    collide, right, left = rate[0], rate[1], rate[2]
    assert collide[col["collision"]] > 0.3
    assert right[col["collision"]] < 0.01 and left[col["collision"]] < 0.01
    assert right[col["lane_2"]] > 0.6 and left[col["lane_0"]] > 0.6


def test_quadcopter_experts_behave():
    domain = QuadcopterDomain()
    policies = expert_policies(domain)
    col = {name: domain.feature_names.index(name) for name in ("through_hoop", "row_0", "row_2")}
    rate = {k: domain.features[single_skill_rollout(domain, policies, k)].mean(axis=(0, 1))
            for k in range(3)}
    hoop, top, bottom = rate[0], rate[1], rate[2]
    assert hoop[col["through_hoop"]] > 0.85
    assert top[col["through_hoop"]] < 0.02 and bottom[col["through_hoop"]] < 0.02
    assert top[col["row_0"]] > 0.6 and bottom[col["row_2"]] > 0.6


# --- demonstrations -------------------------------------------------------------------------------------

def test_dataset_format(domain, demos):
    assert dict(demos.sizes)["trajectory"] == 6 and dict(demos.sizes)["time"] == 120
    for name in ("state_index", "action", "true_skill", "reward"):
        assert demos[name].dims == ("trajectory", "time")
    assert demos["length"].dims == ("trajectory",) and np.all(demos["length"].values == 120)
    for name in ("state_index", "action", "true_skill", "length"):
        assert np.issubdtype(demos[name].dtype, np.integer)
    assert 0 <= demos.state_index.min() and demos.state_index.max() < domain.num_states
    assert 0 <= demos.action.min() and demos.action.max() < domain.num_actions
    assert 0 <= demos.true_skill.min() and demos.true_skill.max() < domain.num_skills
    assert demos.attrs["domain"] == domain.name and demos.attrs["seed"] == 3
    assert demos.attrs["switch_prob"] == 0.05
    assert json.loads(demos.attrs["domain_params"]) == json.loads(domain.params_json())
    assert demos.attrs["skill_names"].split(",") == list(domain.skill_names)
    if isinstance(domain, HighwayDomain):
        assert demos["car_distance"].dims == ("trajectory", "step", "lane")
        assert demos["car_distance"].shape == (6, 121, 3)
    else:
        assert demos["hoop"].dims == ("trajectory", "slice") and demos["hoop"].shape == (6, 124)


def test_demonstrations_are_consistent(domain, experts, demos):
    states, actions = demos.state_index.values, demos.action.values
    position, exogenous = domain.split_state_index(states)
    np.testing.assert_array_equal(exogenous, domain.exogenous_from_dataset(demos)[:, :-1])
    np.testing.assert_array_equal(position[:, 1:], domain.move[position[:, :-1], actions[:, :-1]])
    np.testing.assert_array_equal(actions, experts[demos.true_skill.values, states])
    np.testing.assert_array_equal(demos.reward.values[:, :-1],
                                  domain.true_rewards[demos.true_skill.values[:, :-1], states[:, 1:]])


def test_same_seed_same_demonstrations(domain, experts, demos):
    again = simulate_switching(domain, 6, 120, 0.05, seed=3, policies=experts)
    xr.testing.assert_identical(again, demos)
    other = simulate_switching(domain, 6, 120, 0.05, seed=4, policies=experts)
    assert not np.array_equal(other.state_index.values, demos.state_index.values)


def test_switching():
    domain = HighwayDomain()
    policies = expert_policies(domain)
    never = simulate_switching(domain, 8, 50, 0.0, seed=0, policies=policies).true_skill.values
    assert np.all(never == never[:, :1])
    always = simulate_switching(domain, 8, 50, 1.0, seed=0, policies=policies).true_skill.values
    assert np.all(np.diff(always, axis=1) != 0)
    sticky = simulate_switching(domain, 200, 100, 0.1, seed=0, policies=policies).true_skill.values
    switches = np.diff(sticky, axis=1) != 0
    assert abs(switches.mean() - 0.1) < 0.01  # sd of the mean is 0.0021


# --- replay ---------------------------------------------------------------------------------------------

def test_replaying_experts_reproduces_demonstrations(demos, experts, tmp_path):
    path = tmp_path / "demos.nc"
    demos.to_netcdf(path, engine="h5netcdf")
    with xr.open_dataset(path, engine="h5netcdf") as loaded:
        replay = replay_experts(loaded.load(), policies=experts)
    np.testing.assert_array_equal(replay.state_index, demos.state_index.values)
    np.testing.assert_array_equal(replay.action, demos.action.values)
    np.testing.assert_array_equal(replay.step_reward, demos.reward.values)
    np.testing.assert_allclose(replay.reward, demos.reward.sum("time").values)


def test_replay_of_one_hot_stochastic_policies_matches_greedy(domain, experts, demos):
    one_hot = np.eye(domain.num_actions)[experts]
    z = demos.true_skill.values
    stochastic = replay_segmentation(demos, one_hot, z, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(stochastic.action, demos.action.values)
    with pytest.raises(ConfigError, match="Generator"):
        replay_segmentation(demos, one_hot, z)


def test_replay_follows_its_own_states(domain, experts, demos):
    # a wrong segmentation (every skill shifted by one) acts differently and earns less
    z = (demos.true_skill.values + 1) % domain.num_skills
    replay = replay_segmentation(demos, experts, z)
    expert = replay_experts(demos, policies=experts)
    assert replay.reward.sum() < expert.reward.sum()
    position, exogenous = domain.split_state_index(replay.state_index)
    np.testing.assert_array_equal(exogenous, domain.split_state_index(demos.state_index.values)[1])
    np.testing.assert_array_equal(position[:, 1:], domain.move[position[:, :-1], replay.action[:, :-1]])
    np.testing.assert_array_equal(replay.action, experts[z, replay.state_index])


def test_replay_respects_lengths(experts, demos):
    short = demos.copy()
    short["length"] = short["length"].copy(data=np.array([120, 60, 1, 120, 30, 90]))
    z = np.where(np.arange(120) < short.length.values[:, None], short.true_skill.values, -1)
    replay = replay_segmentation(short, experts, z)
    mask = np.arange(120) < short.length.values[:, None]
    np.testing.assert_allclose(replay.reward, np.where(mask, demos.reward.values, 0).sum(axis=1))


def test_replay_rejects_bad_input(domain, experts, demos):
    z = demos.true_skill.values
    with pytest.raises(InputError, match="shape"):
        replay_segmentation(demos, experts[:, :-1], z)
    with pytest.raises(InputError, match="actions"):
        replay_segmentation(demos, experts + domain.num_actions, z)
    with pytest.raises(InputError, match="sum to 1"):
        replay_segmentation(demos, np.full((3, domain.num_states, domain.num_actions), 0.5), z)
    with pytest.raises(InputError, match="skill indices"):
        replay_segmentation(demos, experts, z + 3)
    with pytest.raises(InputError, match="segmentation"):
        replay_segmentation(demos, experts, z[:, :-1])
    with pytest.raises(InputError, match="exogenous|hoop|car_distance"):
        replay_segmentation(demos.drop_vars(["car_distance", "hoop"], errors="ignore"), experts, z)
    with pytest.raises(InputError, match="domain"):
        replay_experts(_without_attr(demos, "domain"))


def _without_attr(dataset, name):
    copy = dataset.copy()
    del copy.attrs[name]
    return copy


# --- registry, parameters, environments -----------------------------------------------------------------

def test_registry():
    assert set(DOMAIN_NAMES) == {"highway", "quadcopter", "highway_continuous"}
    with pytest.raises(ConfigError, match="highway, quadcopter, highway_continuous, boat, arm, drinks"):
        get_domain("boats")
    with pytest.raises(ConfigError, match="num_lanes"):
        get_domain("highway", {"lanes": 4})
    small = get_domain("highway", {"num_lanes": 2, "closing_prob": [1.0, 0.5]})
    assert small.num_states == 4 * 36 and small.params.closing_prob == (1.0, 0.5)
    ds = simulate_switching(small, 2, 5, 0.1, seed=0)
    assert domain_from_dataset(ds).params == small.params


def test_one_registry_of_every_kind():
    """Every registered domain declares its kind and what the CLI's simulate needs; the names of each kind
    are the registry's, in its order."""
    from npbrs.domains import CONTINUOUS_DOMAIN_NAMES, TASK_DOMAIN_NAMES
    from npbrs.domains.registry import KINDS, domain_class, domain_names

    assert domain_names() == ("highway", "quadcopter", "highway_continuous", "boat", "arm", "drinks")
    assert (DOMAIN_NAMES, CONTINUOUS_DOMAIN_NAMES, TASK_DOMAIN_NAMES) == tuple(domain_names(k) for k in KINDS)
    assert CONTINUOUS_DOMAIN_NAMES == ("boat",) and TASK_DOMAIN_NAMES == ("arm", "drinks")
    for name in domain_names():
        cls = domain_class(name)
        assert cls.name == name and cls.kind in KINDS
        assert callable(cls.simulate_demonstrations) and callable(cls.describe_demonstrations)
    with pytest.raises(ConfigError, match="known kinds: factored, continuous, task"):
        domain_names("tabular")
    ds = get_domain("highway").simulate_demonstrations(None, 4, 0.1, 0)
    assert ds.sizes["trajectory"] == 16 and get_domain("highway").describe_demonstrations(ds) == \
        "16 x 4 steps of highway"
    assert ds.identical(simulate_switching("highway", 16, 4, 0.1, seed=0))


@pytest.mark.parametrize(("params", "message"), [
    ({"num_lanes": 1, "closing_prob": (1.0,)}, r"^highway num_lanes must be an integer >= 2, got 1"),
    ({"closing_prob": (1.0, 1.0)}, r"^highway closing_prob must hold num_lanes = 3 probabilities in \(0, 1\], "
                                   r"got \(1.0, 1.0\)"),
    ({"closing_prob": (0.0, 0.5, 1.0)}, r"^highway closing_prob must hold .* got \(0.0, 0.5, 1.0\)"),
    ({"spawn_min": 6}, r"^highway spawn_min must be an integer in \[0, num_distances\), got 6"),
    ({"num_distances": 1}, r"^highway num_distances must be an integer >= 2, got 1"),
    ({"hit_reward": float("nan")}, r"^highway hit_reward must be a finite number, got nan"),
    ({"num_lanes": 6, "closing_prob": (1.0,) * 6}, r"6 lanes and 6 distances has 373248 states .* too large"),
])
def test_bad_highway_params(params, message):
    with pytest.raises(ConfigError, match=message):
        HighwayParams(**params)


@pytest.mark.parametrize(("params", "message"), [
    ({"hoops": ("##/##",)}, r"hoop '##/##' must be 3 rows of 3 '#' or '.' characters joined by '/'"),
    ({"hoops": ("##x/##./...",)}, r"hoop '##x/##./...' must be 3 rows"),
    ({"hoops": "##./##./..."}, r"hoops must be a non-empty sequence of strings, got '##./##./...'"),
    ({"lookahead": 0}, r"lookahead must be an integer >= 1, got 0"),
    ({"rows": 1}, r"rows must be an integer >= 2, got 1"),
    ({"corridor_length": -5}, r"corridor_length must be an integer >= 1, got -5"),
    ({"lookahead": 9}, r"6 hoops and look-ahead 9 has 90699264 states: too large for tabular planning"),
])
def test_bad_quadcopter_params(params, message):
    with pytest.raises(ConfigError, match=message):
        QuadcopterParams(**params)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"num_trajectories": 0}, r"^num_trajectories must be a positive integer, got 0$"),
    ({"length": -1}, r"^length must be a positive integer, got -1$"),
    ({"length": 0}, r"^length must be a positive integer, got 0$"),
    ({"switch_prob": 1.5}, r"^switch_prob must be a probability in \[0, 1\], got 1.5$"),
    ({"switch_prob": -0.1}, r"^switch_prob must be a probability in \[0, 1\], got -0.1$"),
    ({"seed": -1}, r"^seed must be a non-negative integer, got -1$"),
    ({"discount": 1.0}, r"^discount must be in \[0, 1\), got 1.0$"),
])
def test_bad_simulation_params(kwargs, message):
    args = {"num_trajectories": 2, "length": 5, "switch_prob": 0.1, "seed": 0, **kwargs}
    with pytest.raises(ConfigError, match=message):
        simulate_switching("highway", **args)


def test_highway_env():
    env = HighwayEnv("right", max_steps=5)
    domain = env.domain
    obs, info = env.reset(seed=7)
    assert obs == int(domain.encode_state(info["position"], info["distances"]))
    assert env.reset(seed=7)[0] == obs
    for t in range(5):
        obs, reward, terminated, truncated, info = env.step(2)
        assert reward == domain.true_rewards[1, obs]
        assert not terminated and truncated == (t == 4)
    with pytest.raises(ConfigError, match=r"^the episode has ended; call reset\(\)$"):
        env.step(0)
    env.reset()
    with pytest.raises(InputError, match=r"action must be an integer in \[0, 3\) \(stay, left, right\), got 3"):
        env.step(3)
    with pytest.raises(ConfigError, match="collide"):
        HighwayEnv("fast")


def test_quadcopter_env():
    env = QuadcopterEnv("hoop", QuadcopterParams(corridor_length=3))
    obs, info = env.reset(seed=0)
    for t in range(3):
        previous = info
        obs, reward, terminated, truncated, info = env.step(0)  # up
        assert info["hoops"][:3] == previous["hoops"][1:] and info["row"] == max(previous["row"] - 1, 0)
        assert reward == env.domain.true_rewards[0, obs]
        assert terminated == (t == 2) and not truncated
