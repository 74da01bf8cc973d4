"""The arm model (Pinocchio vs MuJoCo vs the DH table), its lattice, cached features, planner and task."""

import itertools
import json

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio", reason="the arm extra (pin) is not installed")
mujoco = pytest.importorskip("mujoco", reason="the arm extra (mujoco) is not installed")

from npbrs.domains import domain_from_dataset, get_domain  # noqa: E402
from npbrs.domains.arm import CLOSE, OPEN, ArmDomain, ArmParams  # noqa: E402
from npbrs.domains.arm_model import WAM, ArmKinematics, dh_forward, mujoco_model, pinocchio_model  # noqa: E402
from npbrs.errors import ConfigError, InputError  # noqa: E402


@pytest.fixture(scope="module")
def arm():
    return ArmDomain()


@pytest.fixture(scope="module")
def demos(arm):
    return arm.simulate(3, seed=2)


def test_pinocchio_mujoco_and_dh_agree_on_every_frame():
    model, data, tool = pinocchio_model()
    mj_model, mj_data = mujoco_model()
    assert model.nq == mj_model.nq == 9
    links = [f"link{i}" for i in range(1, 8)] + ["hand", "finger_left", "finger_right"]
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(300):
        q = np.concatenate([rng.uniform(WAM.lower, WAM.upper), rng.uniform(0, WAM.finger_travel, 2)])
        q[8] = q[7]  # MuJoCo couples the fingers
        pin.framesForwardKinematics(model, data, q)
        mj_data.qpos[:] = q
        mujoco.mj_kinematics(mj_model, mj_data)
        tool_pin = data.oMf[tool].translation
        worst = max(worst, np.abs(tool_pin - mj_data.site("tool").xpos).max(),
                    np.abs(tool_pin - dh_forward(q[:7])).max())
        for link in links:
            frame = data.oMf[model.getFrameId(link, pin.FrameType.BODY)]
            body = mj_data.body(link)
            worst = max(worst, np.abs(frame.translation - body.xpos).max(),
                        np.abs(frame.rotation - body.xmat.reshape(3, 3)).max())
    assert worst < 1e-9


def test_a_changed_table_breaks_the_agreement():
    """Negative control: the comparison sees a 1 mm change of one link."""
    moved = ArmKinematics(d=(0.0, 0.0, 0.551, 0.0, 0.3, 0.0, 0.06))
    model, data, tool = pinocchio_model(moved)
    q = np.zeros(9)
    q[:7] = (0.3, 0.5, -0.2, 1.2, 0.1, 0.4, 0.0)
    pin.framesForwardKinematics(model, data, q)
    assert np.abs(data.oMf[tool].translation - dh_forward(q[:7], WAM)).max() > 5e-4


def test_lattice_round_trip_and_limits(arm):
    rng = np.random.default_rng(1)
    lattice = np.column_stack([rng.integers(arm.low, arm.high + 1, size=(50, 8))])
    assert np.array_equal(arm.to_lattice(arm.to_state(lattice), tol=1e-9), lattice)
    off = arm.to_state(lattice[:1]).copy()
    off[0, 2] += 0.3 * arm.step_rad
    with pytest.raises(InputError, match="not on the action lattice"):
        arm.to_lattice(off, tol=1e-6)
    top = arm.high.copy()
    assert np.array_equal(arm.successors_lattice(top, 0), top)  # joint 1 at its upper limit stays
    assert arm.successors_lattice(top, 1)[0] == top[0] - 1
    assert arm.successors_lattice(np.zeros(8, int), OPEN)[7] == 0
    assert arm.successors_lattice(np.zeros(8, int), CLOSE)[7] == 1
    with pytest.raises(InputError, match="actions must be integers"):
        arm.successors_lattice(top, 16)


def test_features_are_cached_per_configuration_and_match_pinocchio(arm):
    model, data, tool = pinocchio_model()
    rng = np.random.default_rng(2)
    lattice = rng.integers(-5, 6, size=(40, 8))
    lattice[:, 7] = rng.integers(0, arm.params.gripper_levels, size=40)
    lattice = np.concatenate([lattice, lattice[:10]])  # repeats
    lattice[-5:, 7] = 0  # the same arm configurations with another gripper state
    before = arm.cache.fk_calls
    phi = arm.features_lattice(lattice)
    distinct = len({row[:7].tobytes() for row in lattice})
    assert arm.cache.fk_calls - before <= distinct
    calls = arm.cache.fk_calls
    assert np.array_equal(arm.features_lattice(lattice), phi)
    assert arm.cache.fk_calls == calls  # the second pass computes nothing
    for row, f in zip(lattice, phi):
        q = np.zeros(9)
        q[:7] = arm.home + arm.step_rad * row[:7]
        pin.framesForwardKinematics(model, data, q)
        x = data.oMf[tool].translation
        expected = np.exp(-0.5 * np.sum((x - arm.locations) ** 2, axis=1) / arm.params.sigma ** 2)
        np.testing.assert_allclose(f[:3], expected, rtol=1e-12, atol=1e-15)
        assert f[3] == row[7] / (arm.params.gripper_levels - 1)


def test_lookahead_matches_brute_force_search(arm):
    rng = np.random.default_rng(3)
    lattice = rng.integers(-3, 4, size=(4, 8))
    lattice[:, 7] = rng.integers(0, arm.params.gripper_levels, size=4)
    w = np.array([0.7, -0.2, 1.1, 0.3])
    gamma = 0.8
    q, best = arm.lookahead(lattice, w, depth=3, discount=gamma)

    memo = {}

    def step(s, a):  # (successor, its reward), memoised: the brute force revisits lattice points
        key = (s.tobytes(), a)
        if key not in memo:
            nxt = arm.successors_lattice(s, a)
            memo[key] = nxt, float(arm.features_lattice(nxt) @ w)
        return memo[key]

    for n, s in enumerate(lattice):
        brute = np.full(16, -np.inf)
        top = float(arm.features_lattice(s) @ w)
        for path in itertools.product(range(16), repeat=3):
            state, total = s, 0.0
            for level, a in enumerate(path):
                state, r = step(state, a)
                total += gamma ** level * r
                top = max(top, r)
            brute[path[0]] = max(brute[path[0]], total)
        np.testing.assert_allclose(q[n], brute, rtol=1e-12)
        assert best[n] == pytest.approx(top, rel=1e-12)


def test_planning_never_calls_pinocchio_once_the_cache_is_warm(arm, monkeypatch):
    start = arm.to_lattice(arm.reset(np.random.default_rng(4))[0])
    first = arm.run_skill(start, arm.true_weights[0])
    monkeypatch.setattr(arm.cache, "_compute", lambda keys: pytest.fail("forward kinematics in the planner"))
    again = arm.run_skill(start, arm.true_weights[0])
    assert np.array_equal(first.actions, again.actions)


def test_demonstrations_follow_the_task_and_reach_the_goals(arm, demos):
    assert demos.attrs["domain"] == "arm"
    lattice = arm.lattice_from_dataset(demos)
    for i in range(demos.sizes["trajectory"]):
        length = int(demos["length"][i])
        skills = demos["true_skill"].values[i, :length]
        starts = np.flatnonzero(np.diff(skills)) + 1
        order = [arm.skill_names[k] for k in skills[np.r_[0, starts]]]
        assert order == list(arm.params.plan)  # 9 switches, at goal locations
        path = lattice[i, : length + 1]
        actions = demos["action"].values[i, :length]
        assert np.array_equal(arm.successors_lattice(path[:-1], actions), path[1:])
        ends = np.r_[starts, length]
        for k, end in zip(skills[np.r_[0, starts]], ends):
            name = arm.skill_names[k]
            if name in "ABC":
                assert np.linalg.norm(arm.tool(path[end]) - arm.locations["ABC".index(name)]) < 0.05
            else:
                assert path[end, 7] == (0 if name == "D" else arm.params.gripper_levels - 1)
        np.testing.assert_allclose(demos["reward"].values[i, :length],
                                   arm.rewards_lattice(path[1:], skills), rtol=1e-12)


def test_simulation_is_seeded_and_rebuilds_its_domain(arm, demos):
    again = arm.simulate(3, seed=2)
    assert np.array_equal(again["action"].values, demos["action"].values)
    other = arm.simulate(3, seed=3)
    assert not np.array_equal(other["state"].values[:, 0], demos["state"].values[:, 0])
    rebuilt = domain_from_dataset(demos)
    assert isinstance(rebuilt, ArmDomain) and rebuilt.params == arm.params
    assert json.loads(demos.attrs["domain_params"])["step_deg"] == 5.0
    short = arm.simulate(2, seed=2, max_length=30)
    assert short.sizes["time"] == 30


def test_bad_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="unknown arm parameter"):
        get_domain("arm", {"steps": 3})
    with pytest.raises(ConfigError, match="depth must be <= 4"):
        ArmParams(depth=6)
    with pytest.raises(ConfigError, match="locations A, B, C"):
        ArmDomain(ArmParams(locations=(("X", (0.5, 0, 0.5)),)))
    with pytest.raises(ConfigError, match="unknown arm skill"):
        ArmDomain(ArmParams(plan=("A", "Z")))
    with pytest.raises(InputError, match="7 joint angles and the gripper"):
        ArmDomain().features(np.zeros((2, 7)))


def test_the_arm_is_a_continuous_domain_and_its_experts_replay_exactly(arm, demos):
    from npbrs.domains.continuous import is_continuous_domain, lookahead_tree, planner_actions
    from npbrs.domains.replay import replay_continuous_experts

    assert is_continuous_domain(arm)
    states = demos["state"].values[0, :5]
    tree = lookahead_tree(arm, states, 2)
    lattice = arm.to_lattice(states, tol=1e-6)
    level2 = arm.successors_lattice(arm.successors_lattice(lattice[:, None, :], np.arange(16))[:, :, None, :],
                                    np.arange(16)).reshape(5, 256, 8)
    np.testing.assert_allclose(tree.features[1], arm.features_lattice(level2), rtol=1e-12)
    w = arm.true_weights[2]
    q, _ = arm.lookahead(lattice, w)
    assert np.array_equal(planner_actions(arm, states, w, arm.expert_horizon, arm.expert_discount),
                          arm.greedy(q))
    replay = replay_continuous_experts(demos, domain=arm)
    mask = np.arange(demos.sizes["time"]) < demos["length"].values[:, None]
    assert np.array_equal(replay.action[mask], demos["action"].values[mask])
    np.testing.assert_allclose(replay.reward, demos["reward"].values.sum(axis=1), rtol=1e-12)


def test_learned_model_predicts_the_moves_it_saw_and_memoises(arm, demos, monkeypatch):
    from npbrs.domains.continuous import is_continuous_domain

    model = arm.learned_model(demos, seed=0)
    assert not is_continuous_domain(model) and model.num_successors == 1
    lattice = arm.lattice_from_dataset(demos)
    mask = np.arange(demos.sizes["time"]) < demos["length"].values[:, None]
    seen = np.unique(demos["action"].values[mask])
    visited = lattice[:, :-1][mask]
    rep, acts = np.repeat(visited, len(seen), axis=0), np.tile(seen, len(visited))
    predicted = model.successors_lattice(rep, acts)
    assert np.mean(np.all(predicted == arm.successors_lattice(rep, acts), axis=1)) > 0.98
    unseen = np.setdiff1d(np.arange(16), seen)
    if len(unseen):  # never demonstrated: nothing to learn from, predicted to change nothing
        assert np.array_equal(model.successors_lattice(visited[:3], np.full(3, unseen[0])), visited[:3])
    monkeypatch.setattr(model, "_predict", lambda *a: pytest.fail("the forests were asked again"))
    again, prob = model.successors(arm.to_state(visited[:4]), seen)
    assert again.shape == (4, len(seen), 1, 8) and np.all(prob == 1)
    assert np.array_equal(arm.to_lattice(again[:, :, 0]), predicted.reshape(len(visited), len(seen), 8)[:4])
