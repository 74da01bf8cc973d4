"""Recording Gymnasium environments (npbrs.domains.gym, ``npbrs record``), with tiny episodes of CartPole and
highway-env: the recording's contents against the environment replayed, reproducibility, sticky switching,
flattening against gymnasium's own, the bad inputs, and the command line end to end (record, then run)."""

import contextlib
import io
import json
import textwrap

import numpy as np
import pytest
import xarray as xr

gym = pytest.importorskip("gymnasium", reason="the 'gym' extra is not installed (pip install 'npbrs[gym]')")

from npbrs.cli import main  # noqa: E402
from npbrs.domains.gym import MAX_STATE_DIM, flat_dimension, flatten_observations, record, state_names  # noqa: E402
from npbrs.errors import ConfigError, InputError  # noqa: E402
from npbrs.io import load_demonstrations  # noqa: E402
from run_checks import assert_summary_hamming  # noqa: E402


def push_left(obs):
    return 0


def push_right(obs):
    return 1


def balance(obs):
    return int(obs[2] + 0.5 * obs[3] > 0)


CARTPOLE = {"left": push_left, "right": push_right, "balance": balance}


def _cli(*args):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = main([str(a) for a in args])
    return status, out.getvalue(), err.getvalue()


def test_a_recording_is_the_environment_driven_by_the_labelled_policies():
    ds = record("CartPole-v1", CARTPOLE, 4, 40, 0.2, 7)
    lengths = ds["length"].values
    assert ds.sizes["time"] == lengths.max() and (lengths >= 1).all() and (lengths <= 40).all()
    assert ds.attrs["skill_names"] == "left,right,balance" and "domain" not in ds.attrs
    assert ds.attrs["num_actions"] == 2 and list(ds["state_dim"].values) == ["obs[0]", "obs[1]", "obs[2]", "obs[3]"]
    # episodes that fell over before 40 steps are terminated and ragged; the padding is the format's
    np.testing.assert_array_equal(ds["terminated"].values + ds["truncated"].values <= 1, True)
    assert ((lengths < 40) == (ds["terminated"].values == 1)).all()
    mask = np.arange(ds.sizes["time"])[None] < lengths[:, None]
    assert (ds["action"].values[~mask] == -1).all() and (ds["true_skill"].values[~mask] == -1).all()
    # replay each episode in a fresh environment from its first observation: same actions, same states
    env = gym.make("CartPole-v1")
    policies = list(CARTPOLE.values())
    for i, length in enumerate(lengths):
        states, actions, skills = ds["state"].values[i], ds["action"].values[i], ds["true_skill"].values[i]
        for t in range(length):
            assert actions[t] == policies[skills[t]](states[t])
        env.reset(seed=0)
        env.unwrapped.state = states[0].copy()
        for t in range(length):
            obs, reward, term, _, _ = env.step(int(actions[t]))
            expected = states[t + 1] if t + 1 < length else ds["final_state"].values[i]
            np.testing.assert_allclose(obs, expected, atol=1e-4)  # from a float32 state
        assert bool(term) == bool(ds["terminated"].values[i])
    env.close()


def test_recordings_are_reproducible_and_the_seed_matters():
    a = record("CartPole-v1", CARTPOLE, 3, 25, 0.1, 3)
    xr.testing.assert_identical(a, record("CartPole-v1", CARTPOLE, 3, 25, 0.1, 3))
    assert not a["state"].equals(record("CartPole-v1", CARTPOLE, 3, 25, 0.1, 4)["state"])


def test_sticky_switching_keeps_or_changes_the_skill_as_asked():
    """switch_prob 0: one skill per episode; 1: a different skill at every step."""
    env = gym.make("CartPole-v1", max_episode_steps=12)
    stay = record(env, [push_left, balance], 6, 30, 0.0, 0)
    always = record(env, [push_left, balance], 6, 30, 1.0, 0)
    env.close()
    assert stay.attrs["skill_names"] == "push_left,balance"
    for ds, same in ((stay, True), (always, False)):
        for i, length in enumerate(ds["length"].values):
            z = ds["true_skill"].values[i, :length]
            assert ((np.diff(z) == 0) == same).all()
    assert (always["truncated"].values + always["terminated"].values == 1).all()  # 12 steps at most, ended


def test_flattening_agrees_with_gymnasium():
    spaces = gym.spaces
    space = spaces.Dict({"pos": spaces.Box(-1.0, 1.0, (2, 3)), "mode": spaces.Discrete(3, start=1),
                         "parts": spaces.Tuple((spaces.MultiBinary(2), spaces.MultiDiscrete([2, 3])))})
    space.seed(0)
    samples = [space.sample() for _ in range(4)]
    batch = {"pos": np.stack([s["pos"] for s in samples]), "mode": np.array([s["mode"] for s in samples]),
             "parts": [np.stack([s["parts"][0] for s in samples]), np.stack([s["parts"][1] for s in samples])]}
    ours = flatten_observations(space, batch, 4)
    theirs = np.stack([spaces.flatten(space, s) for s in samples]).astype(np.float64)
    np.testing.assert_array_equal(ours, theirs)
    assert flat_dimension(space) == ours.shape[1] == len(state_names(space)) == 6 + 3 + 2 + 5
    assert state_names(space)[:4] == ["obs.mode=1", "obs.mode=2", "obs.mode=3", "obs.parts.0[0]"]  # keys sorted


def test_bad_inputs_are_one_line_errors():
    spaces = gym.spaces
    with pytest.raises(InputError, match=r"action space is Box.*discrete action space"):
        record("Pendulum-v1", {"a": lambda o: 0}, 1, 3, 0.1, 0)
    with pytest.raises(InputError, match=r"policy 'bad' returned action 5 at trajectory 0, time 0, outside Discrete\(2"):
        record("CartPole-v1", {"bad": lambda o: 5}, 1, 3, 0.1, 0)
    with pytest.raises(InputError, match=r"policy 'float' returned 0.5 at trajectory 0, time 0; expected an integer"):
        record("CartPole-v1", {"float": lambda o: 0.5}, 1, 3, 0.1, 0)
    with pytest.raises(InputError, match=rf"flatten to 12288 values a step, more than {MAX_STATE_DIM} \(images"):
        flat_dimension(spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8))
    with pytest.raises(InputError, match="cannot be flattened"):
        flat_dimension(spaces.Text(5))
    with pytest.raises(ConfigError, match="switch_prob must be a probability"):
        record("CartPole-v1", CARTPOLE, 1, 3, 1.5, 0)
    with pytest.raises(ConfigError, match="policy 'x' is not callable"):
        record("CartPole-v1", {"x": 3}, 1, 3, 0.1, 0)
    with pytest.raises(ConfigError, match="environment 'NoSuchEnv-v0'"):
        record("NoSuchEnv-v0", CARTPOLE, 1, 3, 0.1, 0)


@pytest.fixture
def policies_module(tmp_path, monkeypatch):
    """A user's module of skill policies in the current directory (importable as with python -m)."""
    (tmp_path / "my_skills.py").write_text(textwrap.dedent("""
        def left(obs):
            return 0

        def right(obs):
            return 1

        SKILLS = {"left": left, "right": right, "balance": lambda obs: int(obs[2] + 0.5 * obs[3] > 0)}
        PENDULUM = {"zero": lambda obs: 0}
        NOT_POLICIES = 3
    """))
    monkeypatch.chdir(tmp_path)
    yield "my_skills"


def test_record_then_run_on_the_command_line(tmp_path, policies_module):
    out = tmp_path / "demos.nc"
    status, stdout, stderr = _cli("record", "CartPole-v1", "--policies", "my_skills:SKILLS", "--out", out,
                                  "--trajectories", 3, "--length", 30, "--switch-prob", 0.1, "--seed", 2,
                                  "--env-kwargs", json.dumps({"max_episode_steps": 20}))
    assert status == 0, stderr
    assert "3 episodes of CartPole-v1" in stdout and "skills left,right,balance" in stdout
    ds = load_demonstrations(out)
    assert ds.attrs["policies"] == "my_skills:SKILLS" and json.loads(ds.attrs["env_kwargs"]) == {"max_episode_steps": 20}
    assert ds["length"].values.max() <= 20
    # the same recording as the Python API's
    xr.testing.assert_equal(ds.drop_attrs(), record("CartPole-v1", _skills(), 3, 30, 0.1, 2,
                                                    env_kwargs={"max_episode_steps": 20}).drop_attrs())
    # the run path reads it as any continuous demonstrations: the steps it scores are the episodes' own
    from npbrs.inference.run import RunConfig, prepare_data

    _, _, data, _ = prepare_data(RunConfig(demos=str(out), emission="ar"), ds)
    np.testing.assert_array_equal(np.asarray(data.mask).sum(axis=1), ds["length"].values - 1)  # AR(1): from t = 1
    # and the reward emission on a model learned from it: every step is a transition, the last one's
    # successor being final_state
    emission, _, data, _ = prepare_data(RunConfig(demos=str(out), emission="rhirl", dynamics="learned",
                                                  num_features=4), ds)
    np.testing.assert_array_equal(np.asarray(data.mask).sum(axis=1), ds["length"].values)
    assert emission.demonstrations_model["transitions"] == int(ds["length"].sum())


@pytest.mark.slow
def test_a_recording_segments_on_the_command_line(tmp_path, policies_module):
    """record, then run the sampler on it (the sweep's compilation takes minutes on 2 loaded cores)."""
    out = tmp_path / "demos.nc"
    assert _cli("record", "CartPole-v1", "--policies", "my_skills:SKILLS", "--out", out, "--trajectories", 3,
                "--length", 30, "--switch-prob", 0.1, "--env-kwargs", '{"max_episode_steps": 20}')[0] == 0
    status, _, stderr = _cli("run", out, "--emission", "ar", "--chains", 1, "--sweeps", 2, "--num-modes", 4,
                             "--seed", 0, "--out", tmp_path / "run", "--quiet")
    assert status == 0, stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["sweeps"] == 2 and summary["true_skills"] >= 1
    assert_summary_hamming(tmp_path / "run", out)


def _skills():
    import my_skills

    return my_skills.SKILLS


@pytest.mark.parametrize("args, message", [
    (["NoSuchEnv-v0", "--policies", "my_skills:SKILLS"], "environment 'NoSuchEnv-v0'"),
    (["CartPole-v1", "--policies", "no_such_module:SKILLS"],
     "--policies 'no_such_module:SKILLS': cannot import module 'no_such_module' (ModuleNotFoundError"),
    (["CartPole-v1", "--policies", "my_skills:MISSING"], "module 'my_skills' has no attribute 'MISSING'"),
    (["CartPole-v1", "--policies", "my_skills"], "expected package.module:name"),
    (["CartPole-v1", "--policies", "my_skills:NOT_POLICIES"], "expected a mapping of skill names to policies"),
    (["Pendulum-v1", "--policies", "my_skills:PENDULUM"], "the action space is Box"),
    (["CartPole-v1", "--policies", "my_skills:SKILLS", "--env-kwargs", "{bad"], "--env-kwargs: not JSON"),
    (["CartPole-v1", "--policies", "my_skills:SKILLS", "--length", "0"], "length must be a positive integer"),
])
def test_record_errors_on_the_command_line(tmp_path, policies_module, args, message):
    out = tmp_path / "demos.nc"
    status, _, stderr = _cli("record", *args, "--out", out)
    assert status == 2
    assert stderr.startswith("npbrs: error: ") and stderr.count("\n") == 1 and message in stderr, stderr
    assert not out.exists() and not list(tmp_path.glob(".demos.nc*"))


def test_highway_env_records_kinematics_and_meta_actions():
    """The showcase's skills in a few steps of highway-env: (V, C) Kinematics flattened, 5 meta-actions."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("highway_env", reason="the 'gym' extra is not installed")
    path = Path(__file__).resolve().parent.parent / "scripts" / "highway_showcase.py"
    spec = importlib.util.spec_from_file_location("highway_showcase", path)
    showcase = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(showcase)
    env = showcase.make_env(duration=6, vehicles=6)
    ds = record(env, showcase.SKILLS, 2, 6, 0.3, 0)
    env.close()
    vehicles = showcase.CONFIG["observation"]["vehicles_count"]
    assert ds.sizes["state_dim"] == showcase.COLUMNS * vehicles and ds.attrs["action_names"] == "LANE_LEFT,IDLE,LANE_RIGHT,FASTER,SLOWER"
    assert ds.attrs["skill_names"] == ",".join(showcase.SKILLS)
    assert (ds["state"].values[:, 0, 0] == 1.0).all()  # the ego vehicle is present
    first = ds["state"].values[:, 0]
    lane, speed = showcase.ego(first[0].reshape(vehicles, showcase.COLUMNS))
    assert lane in range(showcase.LANES) and speed == pytest.approx(25.0, abs=5.0)
    # the driving features: one lane bump near 1 at the start, the lateral speed and headway hinges in [0, 1]
    phi = showcase.driving_features(first)
    assert phi.shape == (2, 8 + len(showcase.HEADWAY_KNOTS))
    assert np.isclose(phi[:, :3].max(axis=1), 1.0, atol=0.1).all()
    assert ((phi[:, 7:] >= 0) & (phi[:, 7:] <= 1)).all()
    # the hinges fall with the headway: a car 5 m ahead at 20 m/s (0.25 s) costs at every knot, none beyond 3 s
    close = np.zeros((showcase.CONFIG["observation"]["vehicles_count"], showcase.COLUMNS))
    close[0, :4] = 1.0, 0.0, 0.0, 20.0 / 40.0
    close[1, :3] = 1.0, 5.0 / 100.0, 0.0
    far = close.copy()
    far[1, 1] = 80.0 / 100.0
    hinges = showcase.driving_features(np.stack([close.ravel(), far.ravel()]))[:, 8:]
    assert (hinges[0] > 0).all() and (hinges[1] == 0).all()


@pytest.mark.slow
def test_the_highway_showcase_script(tmp_path):
    """The showcase end to end with tiny arguments: record, segment with rhirl + learned dynamics (three feature
    sets) and ar, write the table and the figure (four sweep compilations: minutes on 2 loaded cores)."""
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("highway_env", reason="the 'gym' extra is not installed")
    script = Path(__file__).resolve().parent.parent / "scripts" / "highway_showcase.py"
    args = [sys.executable, str(script), "--trajectories", "2", "--length", "20", "--sweeps", "2", "--chains", "1",
            "--num-modes", "4", "--out", str(tmp_path / "out"), "--work", str(tmp_path / "work")]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "recorded" in proc.stdout
    rows = (tmp_path / "out" / "highway_env.csv").read_text().splitlines()
    assert rows[0].startswith("method,hamming,many_to_one_error,skills_found,true_skills") and len(rows) == 5
    assert "refit_truth_log_lik" in rows[0]
    assert (tmp_path / "out" / "highway_env.png").stat().st_size > 0
    proc = subprocess.run(args + ["--methods", "ar"], capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0 and "reusing the recording" in proc.stdout, proc.stderr[-3000:]
