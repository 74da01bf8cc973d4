"""Users' own demonstrations, no simulated domain and no MDP file (npbrs.domains.demonstrations): the models
learned from the files, the runs through the command line, and every bad input as one line with exit status 2
and no run directory left behind."""

import json
import re

import numpy as np
import pytest
import xarray as xr

from npbrs.domains.demonstrations import (
    demonstrations_lookahead,
    learned_tabular_mdp,
    min_transitions,
)
from npbrs.errors import ConfigError, InputError
from pointmass import ACTIONS, GOALS, simulate
from run_checks import assert_summary_hamming

# the smallest sweep that still runs every move the runs below use: depth-1 planning, no split-merge or
# births (their compilation is what an end-to-end test pays for)
TINY = ["--chains", "1", "--sweeps", "3", "--num-modes", "3", "--seed", "0", "--quiet"]


@pytest.fixture(scope="module")
def demos():
    return simulate(3, 40, switch_prob=0.05, seed=1, ragged=True)


def _visited(ds):
    return ds["state"].values[np.arange(ds.sizes["time"])[None, :] < ds["length"].values[:, None]]


def _cli(args, capsys):
    from npbrs.cli import main

    status = main([str(a) for a in args])
    return status, capsys.readouterr().err


def _save(ds, path):
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _tiny_config(path, **options):
    lines = ["split_merge = false", "birth_death = false",
             "emission_options = {horizon = 1, fit_steps = 3, propose_steps = 3}"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in options.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# --- the continuous model -------------------------------------------------------------------------------
def test_the_lookahead_model_is_learned_from_the_file_alone(demos):
    model, planned = demonstrations_lookahead(demos, num_features=6, seed=0)
    assert planned is demos and model.num_actions == len(ACTIONS) and model.num_features == 6
    visited = _visited(demos)
    np.testing.assert_allclose(model.standardisation.mean, visited.mean(0))
    np.testing.assert_allclose(model.standardisation.scale, visited.std(0))
    assert model.num_transitions == int(demos["length"].sum()) - 3
    # the forests learned the moves: "right" (4) from the middle of the square goes about +step in x
    nxt, prob = model.successors(np.array([[0.5, 0.5]]), np.arange(len(ACTIONS)), None)
    assert nxt.shape == (1, 5, 1, 2) and np.allclose(prob, 1.0)
    moves = nxt[0, :, 0] - 0.5
    assert moves[4, 0] > 0.02 and moves[3, 0] < -0.02 and moves[1, 1] > 0.02 and moves[2, 1] < -0.02
    # the radial basis functions are 1 at their centres and the same for the same seed
    phi = model.features(model.standardisation.invert(model.feature_map.centres))
    np.testing.assert_allclose(np.diag(phi), 1.0)
    again, _ = demonstrations_lookahead(demos, num_features=6, seed=0)
    np.testing.assert_array_equal(again.feature_map.centres, model.feature_map.centres)
    spec = model.describe()
    assert spec["features"]["names"] == [f"rbf{j}" for j in range(6)]
    assert len(spec["features"]["rbf"]["centres"]) == 6 and spec["features"]["rbf"]["bandwidth"] > 0
    assert spec["standardisation"]["scale"] == pytest.approx(list(visited.std(0)))
    json.dumps(spec)


def test_file_features_join_the_state_and_a_callable_gives_its_own(demos):
    from pointmass import goal_distances

    mine = goal_distances(demos["state"].values)
    with_file = demos.assign(features=(("trajectory", "time", "feature"), mine)).assign_coords(
        feature=["to_a", "to_b", "to_c"])
    model, planned = demonstrations_lookahead(with_file, seed=0)
    assert list(planned["state_dim"].values) == ["x", "y", "feature:to_a", "feature:to_b", "feature:to_c"]
    assert model.num_features == 3 and model.feature_names == ("to_a", "to_b", "to_c")
    row = planned["state"].values[0, :4]
    np.testing.assert_allclose(model.features(row), mine[0, :4])
    both, _ = demonstrations_lookahead(with_file, features="pointmass:goal_distances", seed=0)
    assert both.num_features == 6
    np.testing.assert_allclose(both.features(row)[:, 3:], mine[0, :4])
    rbf_too, _ = demonstrations_lookahead(with_file, features="rbf", num_features=4, seed=0)
    assert rbf_too.feature_names[3:] == ("rbf0", "rbf1", "rbf2", "rbf3")


# --- the discrete model ---------------------------------------------------------------------------------
def _discrete(states, actions, **attrs):
    states, actions = np.asarray(states), np.asarray(actions)
    return xr.Dataset({"state_index": (("trajectory", "time"), states),
                       "action": (("trajectory", "time"), actions),
                       "length": ("trajectory", np.full(len(states), states.shape[1]))}, attrs=attrs)


def test_the_tabular_model_counts_transitions_and_unseen_pairs_stay_in_place():
    # 0 -a0-> 1 twice, 0 -a0-> 2 once; 1 -a1-> 0 twice; 2 -a1-> 0; 0 -a1-> 3; then 3 -a1-> 3
    states = np.array([[0, 1, 0, 2, 0, 1, 0] + [3] * 17])
    actions = np.array([[0, 1, 0, 1, 0, 1, 1] + [1] * 17])
    mdp, info = learned_tabular_mdp(_discrete(states, actions, num_states=5))
    assert mdp.next_state.shape == (5, 2, 2) and mdp.num_features == 5
    np.testing.assert_array_equal(mdp.features, np.eye(5))
    p = np.zeros((5, 2, 5))
    np.add.at(p, (np.arange(5)[:, None, None], np.arange(2)[None, :, None], mdp.next_state), mdp.prob)
    np.testing.assert_allclose(p[0, 0], [0, 2 / 3, 1 / 3, 0, 0])
    np.testing.assert_allclose(p[1, 1], [1, 0, 0, 0, 0])
    np.testing.assert_allclose(p[0, 1], [0, 0, 0, 1, 0])
    np.testing.assert_allclose(p[3, 1], [0, 0, 0, 1, 0])
    for s, a in [(1, 0), (2, 0), (3, 0), (4, 0), (4, 1)]:  # never observed: stay in place
        assert p[s, a, s] == 1.0
    assert info["observed_pairs"] == 5 and info["unobserved_pairs"] == 5 and info["transitions"] == 23


def test_discrete_features_from_the_file_must_be_a_function_of_the_state():
    states = np.array([[0, 1, 2, 1] * 6])
    actions = np.zeros_like(states)
    phi = np.stack([states, 2 * states], -1).astype(float)
    ds = _discrete(states, actions).assign(features=(("trajectory", "time", "feature"), phi))
    mdp, info = learned_tabular_mdp(ds)
    np.testing.assert_allclose(mdp.features, [[0, 0], [1, 2], [2, 4]])
    onehot_too, _ = learned_tabular_mdp(ds, features="onehot")
    assert onehot_too.num_features == 2 + 3
    phi[0, 3, 0] = 7.0
    with pytest.raises(InputError, match=r"'features' differs between visits of state 1 \(first at trajectory 0, "
                                         r"time 3\)"):
        learned_tabular_mdp(ds.assign(features=(("trajectory", "time", "feature"), phi)))
    with pytest.raises(ConfigError, match="'rbf' needs continuous states"):
        learned_tabular_mdp(ds, features="rbf")


def test_too_few_transitions_say_how_many():
    assert min_transitions(2) == 20 and min_transitions(7) == 35
    with pytest.raises(InputError, match=r"demonstrations: 5 transitions .* found inside the trajectories' "
                                         r"lengths; learning the dynamics needs at least 20"):
        learned_tabular_mdp(_discrete([[0, 1, 0, 1, 0, 1]], [[0, 1, 0, 1, 0, 1]]))


# --- through the command line ---------------------------------------------------------------------------
def test_rhirl_on_continuous_demonstrations_without_a_domain(demos, tmp_path, capsys):
    path = _save(demos, tmp_path / "demos.nc")
    out = tmp_path / "run"
    config = _tiny_config(tmp_path / "tiny.toml", num_features=4)
    status, err = _cli(["run", path, "--emission", "rhirl", "--dynamics", "learned", "--config", config,
                        "--out", out, *TINY], capsys)
    assert status == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sweeps"] == 3 and summary["true_skills"] == 3
    assert_summary_hamming(out, path)  # the summary's Hamming is that of the written segmentation
    model = summary["demonstrations_model"]
    assert model["features"]["names"] == ["rbf0", "rbf1", "rbf2", "rbf3"] and model["num_actions"] == 5
    assert model["standardisation"]["mean"] == pytest.approx(list(_visited(demos).mean(0)))
    config_json = json.loads((out / "config.json").read_text())
    assert config_json["features"] == "auto" and config_json["num_features"] == 4
    seg = xr.load_dataset(out / "segmentation.nc", engine="h5netcdf")
    assert seg["theta_w"].shape[1] == 4
    # the skill library and the report of a run without a domain
    from npbrs.analysis.skills import load_library

    status, err = _cli(["skills", "export", out, "--out", tmp_path / "lib"], capsys)
    assert status == 0, err
    library = load_library(tmp_path / "lib")
    assert library["domain"] is None and library["features"] == ["rbf0", "rbf1", "rbf2", "rbf3"]
    assert library["feature_model"] == model and library["planner"]["depth"] == 1
    assert sum(skill["steps"] for skill in library["skills"]) == int(demos["length"].sum())
    with pytest.raises(ConfigError, match="without a simulated domain"):
        library.domain
    # the report labels the skills' weights with the learned features (npbrs report itself: the slow test below)
    from npbrs.analysis.report import _feature_names

    assert _feature_names(demos, summary) == ["rbf0", "rbf1", "rbf2", "rbf3"] and _feature_names(demos) is None


def _grid_walks():
    """Random walks on a 3 x 3 gridworld: 2 x 30 steps, no domain attribute, no MDP file."""
    from npbrs.domains.tabular import gridworld

    rng = np.random.default_rng(0)
    grid = gridworld(3)
    states, actions = np.zeros((2, 30), np.int64), rng.integers(0, 4, size=(2, 30))
    for n in range(2):
        for t in range(1, 30):
            states[n, t] = grid.next_state[states[n, t - 1], actions[n, t - 1], 0]
    truth = (np.arange(30) >= 15)[None].repeat(2, 0).astype(np.int64)
    return grid, _discrete(states, actions).assign(true_skill=(("trajectory", "time"), truth))


def test_the_run_driver_learns_the_mdp_of_discrete_demonstrations():
    from npbrs.inference.run import RunConfig, build_emission

    grid, ds = _grid_walks()
    emission, _ = build_emission(RunConfig(demos="grid.nc", emission="irl", dynamics="learned"), ds)
    info = emission.demonstrations_model
    assert info["num_states"] == 9 and info["num_actions"] == 4 and info["transitions"] == 58
    # every pair the walks tried moves as the gridworld does (deterministic moves: one branch)
    seen = np.zeros((9, 4), bool)
    seen[ds["state_index"].values[:, :-1], ds["action"].values[:, :-1]] = True
    assert emission.mdp.next_state.shape == (9, 4, 1) and (~seen).any()
    learned, true = np.asarray(emission.mdp.next_state)[..., 0], np.asarray(grid.next_state)[..., 0]
    np.testing.assert_array_equal(learned[seen], true[seen])
    np.testing.assert_array_equal(learned[~seen], np.nonzero(~seen)[0])  # the rest stay in place
    with pytest.raises(ConfigError, match="--features 'rbf' needs continuous states"):
        build_emission(RunConfig(demos="grid.nc", emission="irl", dynamics="learned", features="rbf"), ds)


@pytest.mark.slow  # compiles a whole irl sweep (about a minute on a loaded 2-core machine)
def test_irl_on_discrete_demonstrations_without_an_mdp(tmp_path, capsys):
    _, ds = _grid_walks()
    path = _save(ds, tmp_path / "grid.nc")
    out = tmp_path / "run"
    config = tmp_path / "tiny.toml"
    config.write_text("split_merge = false\nbirth_death = false\n")
    status, err = _cli(["run", path, "--emission", "irl", "--dynamics", "learned", "--config", config, "--out", out,
                        *TINY], capsys)
    assert status == 0, err
    summary = json.loads((out / "summary.json").read_text())
    model = summary["demonstrations_model"]
    assert model["num_states"] == 9 and model["num_actions"] == 4 and model["transitions"] == 58
    assert model["features"]["names"] == [f"state={s}" for s in range(9)] and "hamming" in summary
    status, err = _cli(["report", out], capsys)
    assert status == 0, err
    assert (out / "report" / "report.html").exists()


def _bad(args, match, tmp_path, capsys):
    out = tmp_path / "run"
    status, err = _cli(["run", *args, "--out", out, *TINY], capsys)
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("npbrs: error: "), err
    assert re.search(match, lines[0]), lines[0]
    assert not out.exists()
    return lines[0]


def test_continuous_actions_are_refused(demos, tmp_path, capsys):
    path = _save(demos.assign(action=demos["action"] + 0.5), tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl", "--dynamics", "learned"],
         r"demos\.nc: variable 'action' has dtype float64; npbrs needs discrete actions", tmp_path, capsys)


def test_a_state_of_another_dimension_than_the_callable_expects(demos, tmp_path, capsys):
    state = demos["state"].values
    three = demos.drop_vars(["state", "state_dim"]).assign(
        state=(("trajectory", "time", "state_dim"), np.concatenate([state, state[..., :1]], -1)))
    path = _save(three, tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl", "--dynamics", "learned", "--features", "pointmass:goal_distances"],
         r"demos\.nc: --features 'pointmass:goal_distances' fails on states of shape \(\d+, 3\) \(state_dim 3\): "
         r"ValueError: point-mass states have 2 coordinates", tmp_path, capsys)


def test_a_callable_that_cannot_be_imported(demos, tmp_path, capsys):
    path = _save(demos, tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl", "--dynamics", "learned", "--features", "no_such_module_here:phi"],
         r"demos\.nc: --features 'no_such_module_here:phi': cannot import module 'no_such_module_here' "
         r"\(ModuleNotFoundError", tmp_path, capsys)
    _bad([path, "--emission", "rhirl", "--dynamics", "learned", "--features", "pointmass:nothing"],
         r"--features 'pointmass:nothing': module 'pointmass' has no attribute 'nothing'", tmp_path, capsys)
    _bad([path, "--emission", "rhirl", "--dynamics", "learned", "--features", "gaussians"],
         r"--features 'gaussians': give auto, rbf, onehot or a Python function as package.module:function",
         tmp_path, capsys)


def test_a_callable_that_returns_nan(demos, tmp_path, capsys, monkeypatch):
    (tmp_path / "my_nan_features.py").write_text(
        "import numpy as np\n\ndef phi(states):\n    out = states.copy()\n    out[-1, 0] = np.nan\n    return out\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    path = _save(demos, tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl", "--dynamics", "learned", "--features", "my_nan_features:phi"],
         r"demos\.nc: --features 'my_nan_features:phi' returned NaN or infinite features at the state \[",
         tmp_path, capsys)


def test_too_few_transitions_through_the_command_line(demos, tmp_path, capsys):
    short = demos.isel(trajectory=[0], time=slice(0, 8)).assign(length=("trajectory", np.array([8])))
    path = _save(short, tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl", "--dynamics", "learned"],
         r"demos\.nc: 7 transitions \(s_t, a_t, s_t\+1\) found inside the trajectories' lengths; learning the "
         r"dynamics needs at least 25 \(5 per action for 5 actions, and 20 in all\)", tmp_path, capsys)
    grid = _save(_discrete([[0, 1, 2, 1, 0]], [[1, 1, 0, 0, 1]]), tmp_path / "grid.nc")
    _bad([grid, "--emission", "irl", "--dynamics", "learned"],
         r"grid\.nc: 4 transitions .* needs at least 20", tmp_path, capsys)


def test_without_learned_dynamics_there_is_no_model(demos, tmp_path, capsys):
    path = _save(demos, tmp_path / "demos.nc")
    _bad([path, "--emission", "rhirl"], r"demos\.nc: the file names no simulated domain \(attribute 'domain'\), "
         r"so there is no true model to plan with; use --dynamics learned", tmp_path, capsys)
    grid = _save(_discrete([[0, 1, 2, 1, 0]], [[1, 1, 0, 0, 1]]), tmp_path / "grid.nc")
    _bad([grid, "--emission", "irl"], r"grid\.nc: no --mdp given and the file names no simulated domain; give "
         r"the MDP file \(--mdp\) or learn the model from the demonstrations \(--dynamics learned\)", tmp_path, capsys)


def test_goals_are_where_the_skills_hover():
    ds = simulate(2, 120, switch_prob=0.0, random_prob=0.0, seed=4)
    for n in range(2):
        goal = GOALS[int(ds["true_skill"].values[n, 0])]
        assert np.linalg.norm(ds["state"].values[n, -1] - goal) < 0.06
    assert "domain" not in ds.attrs and set(ds.data_vars) == {"state", "action", "true_skill", "length"}
