"""The robustness study's gridworld (npbrs.domains.gridworld) and a smoke test of scripts/robustness.py."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from npbrs.domains.experts import expert_policies, simulate_switching
from npbrs.domains.gridworld import GoalGridworldDomain, GoalGridworldParams, corners, simulate_with_mdp
from npbrs.domains.tabular import gridworld
from npbrs.errors import ConfigError

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def test_gridworld_is_the_goal_gridworld_of_the_irl_test():
    domain = GoalGridworldDomain()
    assert (domain.num_states, domain.num_actions, domain.num_features, domain.num_skills) == (49, 4, 49, 4)
    np.testing.assert_array_equal(domain.mdp.next_state, gridworld(7).next_state)
    np.testing.assert_array_equal(domain.mdp.features, np.eye(49))
    assert corners(7) == (0, 6, 48, 42) and domain.skill_names[0] == "top_left"
    rewards = domain.true_rewards
    assert all(rewards[k, g] == 1.0 and rewards[k].sum() == 1.0 for k, g in enumerate(corners(7)))
    policy = expert_policies(domain)
    # every expert reaches its goal and stays there (bumping into the wall)
    ds = simulate_switching(domain, 3, 40, 0.0, seed=1)
    for i in range(3):
        k = int(ds["true_skill"].values[i, 0])
        assert ds["state_index"].values[i, -1] == corners(7)[k]
    assert policy.shape == (4, 49)
    other = GoalGridworldDomain(GoalGridworldParams(size=4, goals=[0, 5]))
    assert other.skill_names == ("goal_0", "goal_5") and other.num_states == 16


@pytest.mark.parametrize("params", [dict(size=1), dict(goals=[0]), dict(goals=[0, 0]), dict(goals=[0, 49]),
                                    dict(goal_reward=0.0)])
def test_bad_gridworld_params(params):
    with pytest.raises(ConfigError, match="gridworld"):
        GoalGridworldParams(**params)


def test_noise_and_distractors_reach_the_demonstrations_and_the_mdp():
    clean, mdp = simulate_with_mdp(2, 50, 0.03, 0)
    assert mdp.features.shape == (49, 49) and "epsilon" not in clean.attrs
    noisy, mdp = simulate_with_mdp(2, 50, 0.03, 0, epsilon=0.25, distractors=8)
    assert noisy.attrs["epsilon"] == 0.25 and noisy.attrs["distractors"] == 8
    np.testing.assert_array_equal(noisy["true_skill"], clean["true_skill"])  # the same world
    assert (noisy["action"].values != clean["action"].values).any()
    assert mdp.features.shape == (49, 57)
    np.testing.assert_array_equal(mdp.features[:, 49:], noisy["distractor_features"].values)


def test_points_and_schedule():
    sys.path.insert(0, str(SCRIPTS))
    try:
        import robustness
    finally:
        sys.path.remove(str(SCRIPTS))
    args = robustness.parse_args([])
    labels = [p[2] for p in robustness.points("gridworld", args)]
    assert labels.count("clean") == 4 and "eps0.25_d8" in labels and "g0.8" in labels and "d16" in labels
    order = robustness.schedule(args)
    assert [order[0][1][2], order[1][1][2]] == ["eps0.2", "eps0.25_d8"]  # the goal points first
    assert order[-1][0] == "quadcopter"


def test_combined_axis_alone_has_no_plots(tmp_path):
    sys.path.insert(0, str(SCRIPTS))
    try:
        import robustness
    finally:
        sys.path.remove(str(SCRIPTS))
    args = robustness.parse_args(["--domains", "gridworld", "--axes", "combined", "--work", str(tmp_path)])
    robustness.plot(args, {}, "hamming", "Hamming", tmp_path / "h.png")
    assert not (tmp_path / "h.png").exists()
    assert "## Plots" not in robustness.report(args, {}, "cmd")


@pytest.mark.slow
def test_robustness_script_smoke(tmp_path):
    """One gridworld point and the clean one, one seed, tiny sizes: the doc, CSV and plots are written."""
    proc = subprocess.run([sys.executable, str(SCRIPTS / "robustness.py"), "--domains", "gridworld", "--axes",
                           "combined,distractors", "--distractors", "0", "--seeds", "1", "--gridworld-size", "2x20",
                           "--heldout-trajectories", "1", "--sweeps", "2", "--num-modes", "5",
                           "--out", str(tmp_path), "--work", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = (tmp_path / "robustness.md").read_text()
    assert "gridworld, 25% random actions + 8 distractors: Hamming" in doc and "uptime" in doc
    assert "| gridworld | eps 0.25 + 8 distractors | 1 |" in doc
    for name in ("robustness_hamming.png", "robustness_accuracy.png", "robustness.csv"):
        assert (tmp_path / name).stat().st_size > 0
    record = json.loads(next((tmp_path / "work").glob("gridworld/eps0.25_d8/s0/record.json")).read_text())
    assert 0 <= record["hamming"] <= 1 and 0 <= record["held-out action accuracy"] <= 1
    assert 0 < record["suboptimal"] < 0.5
