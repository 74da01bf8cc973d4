"""Held-out evaluation (npbrs.analysis.heldout): a hand-made run directory whose draws hold the true skills,
scored on its own training data and on files whose labels are shuffled or whose shapes are wrong; and the
command line end to end on a tiny real run (npbrs run --holdout, npbrs evaluate)."""

import json
from pathlib import Path

import numpy as np
import pytest
import tiny
import xarray as xr

from npbrs.analysis.heldout import evaluate_heldout, heldout_columns
from npbrs.domains import get_domain
from npbrs.domains.experts import simulate_switching
from npbrs.errors import ConfigError, InputError
from npbrs.io import save_demonstrations



def _fake_run(path: Path, demos: Path, z, mask, theta: dict, emission="irl", chains=1, draws=4, **config):
    """A run directory as the driver writes it, with the given z (N, T) and parameters in every kept draw."""
    path.mkdir()
    cfg = {"demos": str(demos), "emission": emission, "chains": chains, "num_modes": 3, "z_thin": 1, **config}
    (path / "config.json").write_text(json.dumps(cfg))
    zs = np.broadcast_to(np.asarray(z, np.int32), (chains, draws) + np.shape(z))
    zds = xr.Dataset({"z": (("chain", "zdraw", "trajectory", "time"), zs.copy()),
                      "mask": (("trajectory", "time"), mask)}, attrs={"z_thin": 1, "time_offset": 0})
    for name, arr in theta.items():
        arr = np.broadcast_to(arr, (chains, draws) + np.shape(arr)).copy()
        zds[f"theta_{name}"] = (("chain", "thetadraw") + tuple(f"{name}_dim{i}" for i in range(arr.ndim - 2)), arr)
    zds.to_netcdf(path / "z_draws.nc", engine="h5netcdf")
    post = xr.Dataset({"gamma": (("chain", "draw"), np.ones((chains, draws))),
                       "kappa": (("chain", "draw"), np.full((chains, draws), 50.0))})
    xr.DataTree.from_dict({"posterior": post}).to_netcdf(path / "draws.nc", engine="h5netcdf")
    (path / "summary.json").write_text(json.dumps({"sweeps": draws}))
    return path


@pytest.fixture(scope="module")
def highway_run(tmp_path_factory):
    """Highway demonstrations, and a 'run' whose every draw is the true segmentation with the true rewards."""
    root = tmp_path_factory.mktemp("heldout")
    domain = get_domain("highway")
    train = simulate_switching(domain, 3, 80, 0.04, seed=0)
    held = simulate_switching(domain, 3, 80, 0.04, seed=1)
    save_demonstrations(train, root / "train.nc")
    save_demonstrations(held, root / "held.nc")
    mask = np.ones(train["state_index"].shape, bool)
    theta = {"w": np.asarray(domain.true_weights) * 3.0, "tau": np.ones(3)}
    run = _fake_run(root / "run", root / "train.nc", train["true_skill"].values, mask, theta)
    return root, run, train, held


def _shuffled(ds, rng):
    """The same states and actions with the labels of every trajectory permuted over time."""
    out = ds.copy(deep=True)
    out["true_skill"] = (("trajectory", "time"), rng.permuted(ds["true_skill"].values, axis=1))
    return out


def test_training_data_scores_well_and_shuffled_labels_do_not(highway_run):
    root, run, train, _ = highway_run
    own = evaluate_heldout(run, root / "train.nc")
    save_demonstrations(_shuffled(train, np.random.default_rng(0)), root / "shuffled.nc")
    shuffled = evaluate_heldout(run, root / "shuffled.nc")
    # the labels never enter the inference: every likelihood figure is the same
    for key in ("action_log_lik_per_step", "action_accuracy"):
        assert own[key] == shuffled[key]
    assert own["action_log_lik_per_step"] > own["uniform_action_log_lik_per_step"] + 0.3
    assert own["action_accuracy"] > 0.8
    assert own["hamming"] < 0.15 and shuffled["hamming"] > 0.4
    assert own["change_point_f1"] > 0.6 and shuffled["change_point_f1"] < 0.2
    assert own["draws"] == 2 and own["kept_draws"] == 2  # the second half of 4 thinned draws
    on_disk = json.loads((run / "heldout.json").read_text())
    assert on_disk == shuffled and json.loads((run / "summary.json").read_text())["heldout"] == shuffled


def test_unseen_demonstrations_and_no_labels(highway_run):
    root, run, _, held = highway_run
    result = evaluate_heldout(run, root / "held.nc", tolerance=3, write=False)
    assert result["hamming"] < 0.2 and result["tolerance"] == 3
    assert 0.0 <= result["hamming_many_to_one"] <= result["hamming"] + 1e-12
    assert set(heldout_columns(result)) == {"held-out action log-lik/step", "held-out action accuracy",
                                            "held-out Hamming", "held-out change-point F1"}
    save_demonstrations(held.drop_vars("true_skill"), root / "unlabelled.nc")
    bare = evaluate_heldout(run, root / "unlabelled.nc", write=False)
    assert "hamming" not in bare and "hamming_many_to_one" not in bare and "change_point_f1" not in bare
    assert bare["action_log_lik_per_step"] == result["action_log_lik_per_step"]


def test_draws_are_thinned_to_max_draws(highway_run):
    root, run, _, _ = highway_run
    result = evaluate_heldout(run, root / "held.nc", max_draws=1, write=False)
    assert (result["draws"], result["kept_draws"]) == (1, 2)
    with pytest.raises(ConfigError, match="max_draws"):
        evaluate_heldout(run, root / "held.nc", max_draws=0, write=False)


def test_bad_heldout_files_name_file_variable_and_shape(highway_run):
    root, run, _, held = highway_run
    save_demonstrations(held.drop_vars(["state_index"]).assign(
        state=(("trajectory", "time", "state_dim"), np.zeros(held["state_index"].shape + (2,)))), root / "nostate.nc")
    with pytest.raises(InputError, match=r"nostate.nc: variable 'state_index' is missing .* shape \(3, 80\)"):
        evaluate_heldout(run, root / "nostate.nc", write=False)
    bad = held.copy(deep=True)
    bad["action"][0, 5] = 7
    bad.attrs.pop("num_actions")
    save_demonstrations(bad, root / "actions.nc")
    with pytest.raises(InputError, match=r"actions.nc: variable 'action' \(shape \(3, 80\)\) holds 7 at \[0, 5\]; "
                                         r"the run's model has 3 actions"):
        evaluate_heldout(run, root / "actions.nc", write=False)
    other = simulate_switching(get_domain("quadcopter"), 1, 10, 0.1, seed=0)
    save_demonstrations(other, root / "quad.nc")
    with pytest.raises(InputError, match="quad.nc: attribute 'domain' is 'quadcopter'"):
        evaluate_heldout(run, root / "quad.nc", write=False)


def test_ar_run_reports_log_density_and_state_dimension_errors(tmp_path):
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(2, 30, 2)), axis=1)
    truth = (np.arange(30)[None, :] >= 15).astype(np.int64).repeat(2, 0)
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), x), "length": ("trajectory", np.array([30, 30])),
                     "true_skill": (("trajectory", "time"), truth)})
    save_demonstrations(ds, tmp_path / "ar.nc")
    theta = {"A": np.stack([np.eye(2), 0.5 * np.eye(2), np.eye(2)]), "Sigma": np.stack([np.eye(2)] * 3)}
    run = _fake_run(tmp_path / "run", tmp_path / "ar.nc", truth[:, 1:], np.ones((2, 29), bool), theta,
                    emission="ar")
    result = evaluate_heldout(run, tmp_path / "ar.nc", write=False)
    assert result["observes"] == "continuous states" and "action_accuracy" not in result
    assert np.isfinite(result["state_log_density_per_step"]) and result["steps"] == 58
    wide = ds.assign(state=(("trajectory", "time", "state_dim"), np.zeros((2, 30, 3))))
    save_demonstrations(wide, tmp_path / "wide.nc")
    with pytest.raises(InputError, match=r"wide.nc: variable 'state' has shape \(2, 30, 3\), 3 state dimensions; "
                                         r"the run's demonstrations .*ar.nc have 2"):
        evaluate_heldout(run, tmp_path / "wide.nc", write=False)


def test_command_line_run_holdout_and_evaluate(tmp_path, capsys, monkeypatch):
    """A tiny AR run with --holdout, then npbrs evaluate on another file, and a held-out file that fails: a
    warning for the run (status 0), a one-line error (status 2) for evaluate. The command line's ``main`` in
    this process (a fresh process per command paid imports and tracing three times; the fresh-process path is
    tests/test_cli.py's and tests/test_errors_doc.py's)."""
    from types import SimpleNamespace

    from npbrs.cli import main

    ds = tiny.dataset()  # the suite's shared run shape (tests/tiny.py): its program is compiled once
    save_demonstrations(ds, tmp_path / "demos.nc")
    save_demonstrations(ds.isel(trajectory=[1]), tmp_path / "held.nc")
    save_demonstrations(ds.assign(state=(("trajectory", "time", "state_dim"), np.zeros((3, 40, 2)))),
                        tmp_path / "wide.nc")
    monkeypatch.chdir(tmp_path)

    def npbrs(*args):
        capsys.readouterr()
        status = main([str(a) for a in args])
        out = capsys.readouterr()
        return SimpleNamespace(returncode=status, stdout=out.out, stderr=out.err)

    (tmp_path / "run.toml").write_text(tiny.toml("demos.nc", sweeps=4))
    proc = npbrs("run", "--config", "run.toml", "--holdout", "wide.nc", "--quiet", "--out", "r")
    assert proc.returncode == 0, proc.stderr
    assert "warning: " in proc.stderr and "held-out evaluation of wide.nc failed: wide.nc: variable 'state'" in proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert "error" in summary["heldout"] and (tmp_path / "r" / "heldout.json").exists()
    proc = npbrs("evaluate", "r", "--demos", "held.nc")
    assert proc.returncode == 0, proc.stderr
    assert "state_log_density_per_step=" in proc.stdout and "hamming=" in proc.stdout
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["heldout"]["trajectories"] == 1 and summary["heldout"]["steps"] == 34  # 35 steps, AR order 1
    proc = npbrs("evaluate", "r", "--demos", "wide.nc")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("npbrs: error: wide.nc: variable 'state' has shape (3, 40, 2)")


def test_compare_table_and_report_show_the_heldout_figures(highway_run):
    from types import SimpleNamespace

    from npbrs.analysis.compare import _table
    from npbrs.analysis.report import _heldout_html

    root, run, _, _ = highway_run
    result = evaluate_heldout(run, root / "held.nc", write=False)
    runs = [SimpleNamespace(summary={"hamming": 0.1, "heldout": result}, num_draws=4, num_chains=1, emission="irl"),
            SimpleNamespace(summary={"hamming": 0.2}, num_draws=4, num_chains=1, emission="irl")]
    diag = SimpleNamespace(quantities=[], ok=True, verdict="chains agree", z=None, mode="map")
    table = _table(runs, ["a", "b"], [diag, diag])
    assert table.loc["Held-out Hamming distance", "a"] == result["hamming"]
    assert table.loc["Held-out action accuracy", "b"] is None
    assert "Held-out log density per step (ar)" not in table.index  # no run has it
    html = "\n".join(_heldout_html(result))
    assert "Held-out demonstrations" in html and "change_point_f1" in html
    assert "failed" in "\n".join(_heldout_html({"demos": "x.nc", "error": "x.nc: broken"}))
