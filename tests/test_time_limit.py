"""A run given a time limit and no sweeps runs until its time; a run that ends while its label-invariant traces
are still moving says so (npbrs.inference.stationarity), in summary.json and on the command line. The runs use
the suite's tiny AR problem (tests/tiny.py), so they share its one compiled program."""

import json
import types

import numpy as np
import pytest
import tiny

from npbrs.inference.config import DEFAULT_SWEEPS, MAX_TIMED_SWEEPS, RunConfig
from npbrs.inference.stationarity import moving_traces


def test_the_sweep_limit_of_a_run():
    assert RunConfig().sweep_limit() == DEFAULT_SWEEPS == 200
    assert RunConfig(time_limit=60.0).sweep_limit() == MAX_TIMED_SWEEPS
    assert RunConfig(time_limit=60.0, sweeps=50).sweep_limit() == 50 == RunConfig(sweeps=50).sweep_limit()


def test_a_time_limit_without_sweeps_runs_until_its_time(tiny_ar_demos, tmp_path, monkeypatch):
    """A virtual clock that advances 1 s whenever the driver reads it: 60 s of it are far more sweeps than a
    run without a time limit does (its default, 200, is set to 12 here, so that the test runs a few dozen
    sweeps instead of hundreds), and the run ends at its time, not at a count."""
    from npbrs.inference import config as config_mod
    from npbrs.inference import run as run_mod

    clock = {"now": 1000.0}

    def now():
        clock["now"] += 1.0
        return clock["now"]

    monkeypatch.setattr(run_mod, "time", types.SimpleNamespace(time=now))
    monkeypatch.setattr(config_mod, "DEFAULT_SWEEPS", 12)
    assert RunConfig().sweep_limit() == 12
    cfg = RunConfig(demos=tiny_ar_demos, **tiny.RUN, seed=1, time_limit=60.0, checkpoint_every=1e9)
    assert cfg.sweeps is None
    summary = run_mod.run(cfg, tmp_path / "timed", progress=False)
    assert summary["stopped_by_time_limit"] is True
    assert 12 < summary["sweeps"] < MAX_TIMED_SWEEPS
    assert 0.9 * 60.0 <= clock["now"] - 1000.0 <= 60.0 + 5.0  # it used its time and stopped there
    saved = json.loads((tmp_path / "timed" / "config.json").read_text())
    assert saved["sweeps"] is None and saved["time_limit"] == 60.0  # a resume runs until its time again


def _ar1(rng, shape, rho=0.8):
    x = np.zeros(shape)
    for t in range(1, shape[1]):
        x[:, t] = rho * x[:, t - 1] + rng.normal(size=shape[0])
    return x


def test_moving_traces_sees_trends_and_steps_but_not_noise():
    rng = np.random.default_rng(0)
    C, S = 2, 400
    traces = {
        "log_joint": _ar1(rng, (C, S)),  # stationary, autocorrelated
        "alpha": _ar1(rng, (C, S)) + np.linspace(0, 40, S),  # still climbing
        "n_skills": np.where(np.arange(S) < 300, 5.0, 4.0) * np.ones((C, 1)),  # a step inside the kept draws
        "kappa": np.full((C, S), 25.0),  # constant
        "not_a_trace": np.linspace(0, 1e6, S) * np.ones((C, 1)),
    }
    result = moving_traces(traces)
    assert set(result["z"]) == {"log_joint", "alpha", "n_skills", "kappa"}
    assert result["moving"] == ["n_skills", "alpha"] and result["draws_per_half"] == 100
    assert result["z"]["log_joint"] < 3 and result["z"]["kappa"] == 0.0 and result["z"]["n_skills"] is None
    # a map run's log joint keeps rising by design: left out of the test
    climbing = dict(traces, log_joint=np.linspace(0, 1e3, S) * np.ones((C, 1)))
    assert "log_joint" in moving_traces(climbing)["moving"]
    assert "log_joint" not in moving_traces(climbing, mode="map")["z"]
    assert moving_traces({k: v[:, :30] for k, v in traces.items()}) is None  # too few kept draws to tell
    # noise alone is rarely flagged: 200 stationary chains, at most a few percent moving
    flagged = [bool(moving_traces({"alpha": _ar1(np.random.default_rng(s), (C, S))})["moving"]) for s in range(200)]
    assert np.mean(flagged) <= 0.05, np.mean(flagged)


def test_a_run_still_moving_says_so_in_the_summary_and_on_the_command_line(tiny_ar_demos, tmp_path, monkeypatch,
                                                                          capsys):
    from npbrs.cli import main as cli_main
    from npbrs.inference import stationarity

    out = tmp_path / "settled"
    config = tmp_path / "run.toml"
    config.write_text(tiny.toml(tiny_ar_demos, sweeps=45, seed=2, z_thin=3))
    assert cli_main(["run", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    test = summary["stationarity"]
    assert test["draws_per_half"] == 11 and set(test["z"]) >= {"log_joint", "n_skills", "alpha", "hamming"}
    assert ("still moving" in summary.get("warning", "")) == bool(test["moving"])
    capsys.readouterr()
    # the same run judged with a threshold nothing passes: every trace that moves at all is moving
    monkeypatch.setattr(stationarity, "THRESHOLD", -1.0)
    assert cli_main(["run", "--config", str(config), "--out", str(out), "--quiet", "--overwrite"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stationarity"]["moving"] and "were still moving" in summary["warning"]
    err = capsys.readouterr().err
    assert "warning:" in err and "were still moving" in err and "npbrs run --resume" in err


@pytest.mark.parametrize("value", ["0", "-5", "2.5", '"many"'])
def test_bad_sweeps_are_config_errors_naming_them(tmp_path, value):
    from npbrs.errors import ConfigError
    from npbrs.inference.config import load_config

    path = tmp_path / "run.toml"
    path.write_text(f"sweeps = {value}\n")
    with pytest.raises(ConfigError, match="sweeps"):
        load_config(path)
