"""The boat domain: dynamics by hand, the protocol, exact replay of the experts, the learned lookahead model,
and `npbrs simulate boat` + `npbrs run --emission rhirl` end to end."""

import json

import numpy as np
import pytest
import xarray as xr

from npbrs.domains import domain_from_dataset, get_domain
from npbrs.domains.boat import BoatDomain
from npbrs.domains.continuous import (
    ContinuousDomain,
    LookaheadModel,
    expert_policy,
    learned_lookahead,
    lookahead_tree,
    rollout,
    simulate_switching,
    world_rngs,
)
from npbrs.domains.replay import replay_continuous, replay_continuous_experts
from npbrs.errors import ConfigError, InputError


def state(x, heading, boats):
    return np.array([x, heading, *np.ravel(boats)], dtype=float)


def test_dynamics_by_hand():
    boat = BoatDomain()
    rng = np.random.default_rng(0)
    s = state(10.0, 0.0, [[5.0, 10.0], [12.0, 20.0], [15.0, 3.0]])
    right = boat.step(s[None], np.array([2]), rng)[0]
    assert right[1] == 10.0 and right[0] == pytest.approx(10.0 + np.sin(np.deg2rad(10.0)))
    np.testing.assert_allclose(right[3::2], [10.0 - 0.4, 20.0 - 0.3, 3.0 - 0.2])  # overtaken at 1 - u_j
    np.testing.assert_allclose(right[2::2], [5.0, 12.0, 15.0])
    # the heading is limited to +-40 degrees
    s40 = state(10.0, 40.0, [[5.0, 10.0]] * 3)
    assert boat.step(s40[None], np.array([2]), rng)[0, 1] == 40.0
    assert boat.step(s40[None], np.array([1]), rng)[0, 1] == 30.0
    # a bank straightens the boat
    at_bank = boat.step(state(0.1, -40.0, [[5.0, 10.0]] * 3)[None], np.array([0]), rng)[0]
    assert at_bank[0] == 0.0 and at_bank[1] == 0.0
    # a boat far behind is replaced far ahead, at a lateral position inside the margins
    behind = boat.step(state(10.0, 0.0, [[5.0, -5.9], [5.0, 10.0], [5.0, 10.0]])[None], np.array([0]), rng)[0]
    assert behind[3] == pytest.approx(-5.9 - 0.4 + 36.0) and 1.0 <= behind[2] <= 19.0
    with pytest.raises(InputError, match="actions"):
        boat.step(s[None], np.array([3]), rng)
    with pytest.raises(InputError, match="8 values"):
        boat.features(np.zeros((2, 5)))


def test_features_and_true_rewards():
    boat = BoatDomain()
    on_boat = state(5.0, 0.0, [[5.0, 0.0], [50.0, 0.0], [50.0, 0.0]])
    phi = boat.features(on_boat[None])[0]
    assert phi[0] == pytest.approx(1.0) and phi[1] == pytest.approx(np.exp(-25 / 50))
    assert phi[2] == pytest.approx(np.exp(-225 / 50))
    rewards = boat.true_weights @ phi
    assert rewards[0] < 0 < rewards[2] < rewards[1]  # safe pays for the boat; ram_left likes the left side


def test_protocol_and_registry():
    boat = get_domain("boat", {"river_width": 16.0})
    assert isinstance(boat, ContinuousDomain) and isinstance(boat, LookaheadModel)
    assert boat.params.river_width == 16.0
    with pytest.raises(ConfigError, match="boat_speeds"):
        get_domain("boat", {"boat_speeds": [1.5]})
    with pytest.raises(ConfigError, match="unknown boat parameter"):
        get_domain("boat", {"width": 3})
    tree = lookahead_tree(boat, boat.reset(np.random.default_rng(0), 4), 2)
    assert [f.shape for f in tree.features] == [(4, 3, 3), (4, 9, 3)]
    assert all(np.allclose(p, 1.0) for p in tree.prob)


def test_world_randomness_does_not_depend_on_the_actions():
    boat = BoatDomain()
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    s = boat.reset(np.random.default_rng(1), 3)
    a, b = s.copy(), s.copy()
    for t in range(120):  # long enough for boats to be replaced
        a = boat.step(a, np.zeros(3, int), rng_a)
        b = boat.step(b, np.full(3, t % 3), rng_b)
        np.testing.assert_array_equal(a[:, 2:], b[:, 2:])
    assert not np.allclose(a[:, 0], b[:, 0])


@pytest.fixture(scope="module")
def small_demos():
    boat = get_domain("boat", {"expert_horizon": 3})
    return boat, simulate_switching(boat, 2, 40, 0.05, seed=3)


def test_simulation_and_exact_replay_of_the_experts(small_demos):
    boat, ds = small_demos
    assert ds["state"].shape == (2, 40, 8) and ds["action"].shape == (2, 40)
    assert ds.attrs["domain"] == "boat" and json.loads(ds.attrs["domain_params"])["expert_horizon"] == 3
    assert isinstance(domain_from_dataset(ds), BoatDomain)
    replay = replay_continuous_experts(ds, domain=boat)
    np.testing.assert_array_equal(replay.action, ds["action"].values)
    np.testing.assert_allclose(replay.state[:, :-1], ds["state"].values)
    np.testing.assert_allclose(replay.step_reward, ds["reward"].values)
    # a different policy in the same world meets the same boats but earns less
    keep = replay_continuous(ds, lambda s, m: np.zeros(len(s), int), ds["true_skill"].values, domain=boat)
    np.testing.assert_allclose(keep.state[:, :, 2:], replay.state[:, :, 2:])
    assert keep.reward.sum() < replay.reward.sum()


def test_learned_lookahead_predicts_the_steering(small_demos):
    boat, ds = small_demos
    model = learned_lookahead(boat, ds, n_estimators=5)
    states = ds["state"].values.reshape(-1, 8)[:30]
    nxt, prob = model.successors(states, np.arange(3))
    true_nxt, _ = boat.successors(states, np.arange(3))
    assert nxt.shape == (30, 3, 1, 8) and np.allclose(prob, 1.0)
    taken = ds["action"].values.reshape(-1)[:30]
    rows = np.arange(30)
    # the overtaking of the boats is learned almost exactly, the steering of the taken actions well
    np.testing.assert_allclose(nxt[rows, taken, 0, 3::2], true_nxt[rows, taken, 0, 3::2], atol=0.05)
    assert np.mean(np.abs(nxt[rows, taken, 0, 0] - true_nxt[rows, taken, 0, 0])) < 0.3
    sampled = learned_lookahead(boat, ds, n_estimators=5, num_successors=3)
    s_nxt, s_prob = sampled.successors(states, np.arange(3), np.random.default_rng(0))
    assert s_nxt.shape == (30, 3, 3, 8) and np.allclose(s_prob, 1 / 3)


@pytest.mark.slow  # compiles a whole sweep (1 to 3 minutes on a loaded 2-core machine)
def test_simulate_and_run_rhirl_end_to_end(tmp_path, capsys):
    from typer.testing import CliRunner

    from npbrs._app import app

    runner = CliRunner()
    demos = tmp_path / "boat.nc"
    result = runner.invoke(app, ["simulate", "boat", "--trajectories", "2", "--length", "30", "--switch-prob",
                                 "0.05", "--seed", "1", "--out", str(demos)])
    assert result.exit_code == 0, result.output
    ds = xr.load_dataset(demos)
    assert ds["state"].dims == ("trajectory", "time", "state_dim")
    out = tmp_path / "run"
    result = runner.invoke(app, ["run", str(demos), "--emission", "rhirl", "--chains", "1", "--sweeps", "2",
                                 "--num-modes", "4", "--seed", "0", "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sweeps"] == 2 and summary["emission"] == "rhirl"
    assert summary["expert_reward_per_trajectory"] == pytest.approx(float(ds["reward"].sum("time").mean()))
    assert summary["reward_ratio"] == pytest.approx(summary["inferred_reward_per_trajectory"]
                                                    / summary["expert_reward_per_trajectory"], rel=1e-12)
    assert 0.0 < summary["reward_ratio"] < 2.0 and 1 <= summary["skills_found"] <= 4
    # rhirl on discrete demonstrations is refused with a clear message
    hw = tmp_path / "hw.nc"
    assert runner.invoke(app, ["simulate", "highway", "--trajectories", "1", "--length", "5", "--out",
                               str(hw)]).exit_code == 0
    from npbrs.cli import main

    assert main(["run", str(hw), "--emission", "rhirl", "--out", str(tmp_path / "r2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"npbrs: error: {hw}: the rhirl emission needs continuous demonstrations")
    assert err.count("\n") == 1 and not (tmp_path / "r2").exists()
