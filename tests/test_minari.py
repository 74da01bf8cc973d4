"""Minari import (npbrs.domains.minari, ``npbrs import --minari``): small datasets created here with minari's
own DataCollector on Gymnasium environments (MINARI_DATASETS_PATH in tmp_path, nothing downloaded), read
back by id and by directory, against the episodes minari itself returns; and the bad inputs."""

import contextlib
import io

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="the 'gym' extra is not installed (pip install 'npbrs[gym]')")
minari = pytest.importorskip("minari", reason="the 'gym' extra is not installed (pip install 'npbrs[gym]')")

from npbrs.cli import main  # noqa: E402
from npbrs.domains.minari import import_minari, read_minari  # noqa: E402
from npbrs.errors import InputError  # noqa: E402
from npbrs.io import load_demonstrations  # noqa: E402


def _cli(*args):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = main([str(a) for a in args])
    return status, out.getvalue(), err.getvalue()


@pytest.fixture
def datasets(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _collect(env, dataset_id, episodes, policy, steps=500, eval_env="CartPole-v1"):
    """A Minari dataset of ``episodes`` episodes of ``policy`` recorded with minari.DataCollector."""
    collector = minari.DataCollector(env)
    for seed in range(episodes):
        obs, _ = collector.reset(seed=seed)
        for _ in range(steps):
            obs, _, terminated, truncated, _ = collector.step(policy(obs))
            if terminated or truncated:
                break
    first_tmp = collector._tmp_dir
    dataset = collector.create_dataset(dataset_id=dataset_id, algorithm_name="scripted", author="npbrs tests",
                                       author_email="tests@example.org", code_permalink="https://example.org/npbrs",
                                       description="npbrs test data", eval_env=eval_env)
    # minari 0.5.4 drops its temporary folder's TemporaryDirectory when create_dataset starts a new one, and
    # close() deletes the new folder behind its TemporaryDirectory's back: both then warn when collected
    # (ResourceWarning, an error in these tests); cleaning them up the TemporaryDirectory's way keeps it quiet
    first_tmp.cleanup()
    collector._tmp_dir.cleanup()
    gym.Wrapper.close(collector)
    return dataset


def balance(obs):
    return int(obs[2] + 0.5 * obs[3] > 0)


def test_a_minari_dataset_becomes_demonstrations(datasets, tmp_path):
    dataset = _collect(gym.make("CartPole-v1", max_episode_steps=30), "npbrs/cartpole-v0", 3,
                       lambda obs: int(obs[2] > 0))
    by_id = read_minari("npbrs/cartpole-v0")
    by_dir = read_minari(datasets / "npbrs" / "cartpole-v0")
    assert by_id.equals(by_dir) and by_id.equals(import_minari(datasets / "npbrs" / "cartpole-v0" / "data"))
    assert "domain" not in by_id.attrs and "true_skill" not in by_id
    assert by_id.attrs["dataset_id"] == "npbrs/cartpole-v0" and by_id.attrs["env_id"] == "CartPole-v1"
    assert by_id.attrs["num_actions"] == 2 and by_id.sizes["state_dim"] == 4
    episodes = list(dataset.iterate_episodes())
    np.testing.assert_array_equal(by_id["length"].values, [len(e.actions) for e in episodes])
    assert by_id.sizes["time"] == max(len(e.actions) for e in episodes)
    for i, episode in enumerate(episodes):
        steps = len(episode.actions)
        np.testing.assert_array_equal(by_id["state"].values[i, :steps], episode.observations[:-1])  # T + 1 rows
        np.testing.assert_array_equal(by_id["final_state"].values[i], episode.observations[-1])
        np.testing.assert_array_equal(by_id["action"].values[i, :steps], episode.actions)
        assert (by_id["action"].values[i, steps:] == -1).all()
        assert by_id["terminated"].values[i] == episode.terminations[-1]
        assert by_id["truncated"].values[i] == (episode.truncations[-1] and not episode.terminations[-1])
    assert by_id["truncated"].values.any()  # the 30-step limit cut some episodes


def test_import_on_the_command_line(datasets, tmp_path):
    _collect(gym.make("CartPole-v1", max_episode_steps=25), "npbrs/balance-v1", 2, balance)
    out = tmp_path / "demos.nc"
    status, stdout, stderr = _cli("import", "--minari", "npbrs/balance-v1", "--out", out)
    assert status == 0, stderr
    assert stdout.startswith(f"wrote {out}: 2 episodes of npbrs/balance-v1") and "2 actions" in stdout
    ds = load_demonstrations(out)
    assert ds.equals(read_minari("npbrs/balance-v1"))
    from npbrs.inference.run import RunConfig, prepare_data

    _, _, data, _ = prepare_data(RunConfig(demos=str(out), emission="ar"), ds)  # the run path reads it
    np.testing.assert_array_equal(np.asarray(data.mask).sum(axis=1), ds["length"].values - 1)


# a wrapped environment with a lambda has a spec minari cannot store (it warns, and keeps no env_spec)
@pytest.mark.filterwarnings("ignore:env_spec is not serializable:UserWarning")
def test_dict_observations_are_flattened(datasets):
    spaces = gym.spaces
    space = spaces.Dict({"cart": spaces.Box(-np.inf, np.inf, (2,)), "pole": spaces.Box(-np.inf, np.inf, (2,))})
    env = gym.wrappers.TransformObservation(gym.make("CartPole-v1", max_episode_steps=10),
                                            lambda o: {"cart": o[:2], "pole": o[2:]}, space)
    dataset = _collect(env, "npbrs/dict-v0", 2, lambda obs: int(obs["pole"][0] > 0))
    ds = read_minari("npbrs/dict-v0")
    assert list(ds["state_dim"].values) == ["obs.cart[0]", "obs.cart[1]", "obs.pole[0]", "obs.pole[1]"]
    episode = next(iter(dataset.iterate_episodes()))
    steps = len(episode.actions)
    expected = np.concatenate([episode.observations["cart"], episode.observations["pole"]], axis=1)
    np.testing.assert_array_equal(ds["state"].values[0, :steps], expected[:-1])


# a wrapped environment with a lambda has a spec minari cannot store (it warns, and keeps no env_spec)
@pytest.mark.filterwarnings("ignore:env_spec is not serializable:UserWarning")
def test_bad_datasets_are_one_line_errors(datasets, tmp_path):
    with pytest.raises(InputError, match=r"--minari npbrs/none-v0: no local Minari dataset there .*"
                                         r"MINARI_DATASETS_PATH=.*npbrs does not download datasets"):
        read_minari("npbrs/none-v0")
    _collect(gym.make("Pendulum-v1", max_episode_steps=5), "npbrs/pendulum-v0", 1,
             lambda obs: np.array([0.5], dtype=np.float32), eval_env="Pendulum-v1")
    with pytest.raises(InputError, match=r"--minari npbrs/pendulum-v0: the action space is Box.*discrete action space"):
        read_minari("npbrs/pendulum-v0")
    image = gym.spaces.Box(0, 255, (32, 32, 3), dtype=np.uint8)
    env = gym.wrappers.TransformObservation(gym.make("CartPole-v1", max_episode_steps=3),
                                            lambda o: np.zeros((32, 32, 3), dtype=np.uint8), image)
    _collect(env, "npbrs/image-v0", 1, lambda obs: 0)
    with pytest.raises(InputError, match=r"flatten to 3072 values a step, more than 1024 \(images\?\)"):
        read_minari("npbrs/image-v0")
    out = tmp_path / "demos.nc"
    for args, message in (
        (["--minari", "npbrs/pendulum-v0"], "the action space is Box"),
        (["--minari", str(tmp_path / "nowhere")], "no local Minari dataset there"),
        (["--minari", "npbrs/image-v0", str(tmp_path / "seq.txt")], "give no sequence files nor --labels with it"),
        ([], "no sequence files given (SEQ_FILE..., or --minari DATASET)"),
    ):
        status, _, stderr = _cli("import", *args, "--out", out)
        assert status == 2 and stderr.startswith("npbrs: error: ") and stderr.count("\n") == 1, stderr
        assert message in stderr
        assert not out.exists()
