"""Real labelled recordings (.ts files, sktime's BasicMotions), the hyperprior option and the held-out choice
of granularity (npbrs.io.tsfile, RunConfig.hyper, npbrs.analysis.granularity); cheap: no sampling."""

import importlib.util
import math

import numpy as np
import pytest

from npbrs import RunConfig
from npbrs.analysis.granularity import choose_by_heldout
from npbrs.errors import ConfigError, InputError
from npbrs.inference.config import sampler_config
from npbrs.io.tsfile import basicmotions, concatenate_recordings, read_ts, sktime_data_file
from npbrs.model.bp_hmm import HyperPrior

HAS_SKTIME = importlib.util.find_spec("sktime") is not None

TS = """# a comment
@problemName Tiny
@univariate false
@dimensions 2
@equalLength true
@seriesLength 3
@classLabel true Sit Jump
@data
1,2,3:4,5,6:Jump
0.5,0.25,0:-1,-2,-3:Sit
"""


def test_read_ts_by_hand(tmp_path):
    path = tmp_path / "tiny.ts"
    path.write_text(TS)
    X, y, classes = read_ts(path)
    assert classes == ["Sit", "Jump"]
    assert y.tolist() == [1, 0]
    assert X.shape == (2, 2, 3)
    assert X[0].tolist() == [[1, 2, 3], [4, 5, 6]] and X[1, 1].tolist() == [-1, -2, -3]


@pytest.mark.parametrize("text, message", [
    (TS.replace("@classLabel true Sit Jump", "@classLabel false"), "no class labels"),
    (TS.replace(":Sit", ":Fly"), "'Fly' is not one of"),
    (TS.replace("0.5,0.25,0:", "0.5,0.25:"), "unequal length"),
    (TS.replace("0.5,0.25,0:", "?,0.25,0:"), "not a number"),
    (TS.split("@data")[0] + "@data\n", "no recordings"),
])
def test_read_ts_refuses_what_it_cannot_read(tmp_path, text, message):
    path = tmp_path / "bad.ts"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_ts(path)
    with pytest.raises(InputError, match="no such file"):
        read_ts(tmp_path / "missing.ts")


def test_concatenate_recordings():
    # 3 classes, 4 recordings each of 1 channel and 5 steps; recording j holds the value j everywhere
    y = np.repeat(np.arange(3), 4)
    X = np.broadcast_to(np.arange(12.0)[:, None, None], (12, 1, 5)).copy()
    ds = concatenate_recordings(X, y, ["a", "b", "c"], n_sequences=4, per_sequence=3, seed=7)
    assert ds["state"].shape == (4, 15, 1) and ds["length"].values.tolist() == [15] * 4
    used = [list(map(int, s.split(","))) for s in ds.attrs["recordings"].split(";")]
    assert sorted(sum(used, [])) == list(range(12))  # every recording once
    for i, picks in enumerate(used):
        state, truth = ds["state"].values[i, :, 0], ds["true_skill"].values[i]
        assert sorted(y[picks].tolist()) == [0, 1, 2]  # distinct classes
        assert state.tolist() == np.repeat(picks, 5).tolist()
        assert truth.tolist() == np.repeat(y[picks], 5).tolist()
    again = concatenate_recordings(X, y, ["a", "b", "c"], n_sequences=4, per_sequence=3, seed=7)
    assert again.attrs["recordings"] == ds.attrs["recordings"]
    assert concatenate_recordings(X, y, ["a", "b", "c"], 4, 3, seed=8).attrs["recordings"] != ds.attrs["recordings"]
    with pytest.raises(InputError, match="not enough recordings"):
        concatenate_recordings(X, y, ["a", "b", "c"], n_sequences=5, per_sequence=3)
    with pytest.raises(InputError, match="per_sequence"):
        concatenate_recordings(X, y, ["a", "b", "c"], n_sequences=1, per_sequence=4)


def test_missing_sktime_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(InputError, match=r"sktime, which is not installed: pip install 'npbrs\[real\]'"):
        sktime_data_file("BasicMotions", "TRAIN")


@pytest.mark.skipif(not HAS_SKTIME, reason="sktime is not installed (the 'real' extra: pip install 'npbrs[real]')")
def test_basicmotions_from_the_installed_sktime():
    X, y, classes = read_ts(sktime_data_file("BasicMotions", "TRAIN"))
    assert X.shape == (40, 6, 100) and classes == ["Standing", "Running", "Walking", "Badminton"]
    assert np.bincount(y).tolist() == [10, 10, 10, 10]
    assert X[0, 0, 0] == pytest.approx(0.079106)  # the file's first number
    Xt, yt, _ = read_ts(sktime_data_file("BasicMotions", "TEST"))
    assert Xt.shape == (40, 6, 100) and np.bincount(yt).tolist() == [10, 10, 10, 10]
    ds = basicmotions("TRAIN", n_sequences=8, per_sequence=4, seed=0)
    assert ds["state"].shape == (8, 400, 6)
    assert all(sorted(set(row.tolist())) == [0, 1, 2, 3] for row in ds["true_skill"].values)
    assert ds.attrs["skill_names"] == "Standing,Running,Walking,Badminton"
    std = basicmotions("TRAIN", n_sequences=10, per_sequence=4, seed=0, standardise=True)  # all 40 recordings
    flat = std["state"].values.reshape(-1, 6)
    assert np.allclose(flat.mean(0), 0, atol=1e-9) and np.allclose(flat.std(0), 1, atol=1e-9)
    mean = np.array(std.attrs["channel_mean"].split(","), float)
    sd = np.array(std.attrs["channel_std"].split(","), float)
    held = basicmotions("TEST", 2, 4, seed=1, standardise=(mean, sd))
    raw = basicmotions("TEST", 2, 4, seed=1)
    assert np.allclose(held["state"].values, (raw["state"].values - mean) / sd, atol=1e-5)


def test_hyperprior_option():
    cfg = RunConfig(demos="x.nc", hyper={"kappa_rate": 0.002, "alpha_rate": 1})
    cfg.validate()
    assert sampler_config(cfg).hyper == HyperPrior(alpha_rate=1.0, kappa_rate=0.002)
    assert sampler_config(RunConfig(demos="x.nc")).hyper == HyperPrior()
    with pytest.raises(ConfigError, match="unknown hyperprior.*kappa_mean"):
        RunConfig(demos="x.nc", hyper={"kappa_mean": 3.0}).validate()
    for bad in (0, -1.0, math.inf, True, "1"):
        with pytest.raises(ConfigError, match="kappa_rate must be a positive finite number"):
            RunConfig(demos="x.nc", hyper={"kappa_rate": bad}).validate()


def test_choose_by_heldout():
    rows = [{"heldout_log_density": -3.0}, {"heldout_log_density": -1.5}, {"heldout_error": "failed"},
            {"heldout_log_density": float("nan")}, {"heldout_log_density": -1.5}, {"heldout_log_density": None}]
    assert choose_by_heldout(rows) == 1  # the largest; the first of a tie; failures never
    assert choose_by_heldout([{"x": 2.0}, {"x": 5.0}], key="x") == 1
    with pytest.raises(ValueError, match="no row has a finite"):
        choose_by_heldout(rows[2:4])


@pytest.mark.slow
def test_run_grid_scores_every_setting_and_marks_the_choice(tiny_ar_demos, tmp_path):
    """Two settings that share one compiled sweep (the prior scale S0 is an argument of the program), each
    scored on held-out demonstrations; the chosen row is the one with the best held-out density."""
    import json

    import tiny

    from npbrs.analysis.granularity import run_grid

    base = RunConfig(demos=tiny_ar_demos, **tiny.RUN, sweeps=4, seed=1, z_thin=1,
                     holdout=tiny_ar_demos)
    settings = {"fine": {"emission_options": {"scale": 0.1}}, "coarse": {"emission_options": {"scale": 50.0}}}
    rows = run_grid(base, settings, tmp_path, offsets={"coarse": -100.0})
    assert [r["setting"] for r in rows] == ["fine", "coarse"]
    for row in rows:
        held = json.loads((tmp_path / row["setting"] / "summary.json").read_text())["heldout"]
        offset = -100.0 if row["setting"] == "coarse" else 0.0
        assert row["heldout_log_density"] == pytest.approx(held["state_log_density_per_step"] + offset)
        assert row["true_skills"] == 2 and 0.0 <= row["hamming_many_to_one"] <= row["hamming"] <= 1.0
    assert [r["chosen"] for r in rows] == [True, False]  # the offset sinks "coarse"
    with pytest.raises(ValueError, match="offsets for settings not in the grid"):
        run_grid(base, {"fine": {}}, tmp_path, offsets={"other": 1.0})
