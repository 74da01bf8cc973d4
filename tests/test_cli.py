"""The command line end to end, as the README uses it: import with labels, run from a config with flags over it,
refusing to overwrite, --overwrite, --time-limit, --resume, compare, skills export, sweep's refusals. Every
run uses the suite's shared tiny shape (tests/tiny.py), so one compiled program serves the whole file."""

import json
import subprocess
import sys

import numpy as np
import pytest
import tiny
import xarray as xr

from npbrs.cli import main
from npbrs.io import save_demonstrations


def _cli(capsys, *args):
    capsys.readouterr()
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def config(tiny_ar_demos, tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "run.toml"
    path.write_text(tiny.toml(tiny_ar_demos, sweeps=6, seed=2, z_thin=1, checkpoint_every=0.0))
    return path


def test_import_with_labels_writes_states_lengths_and_truth(tmp_path, capsys):
    rng = np.random.default_rng(0)
    seqs = [rng.normal(size=(7, 2)), rng.normal(size=(5, 2))]
    files = []
    for i, x in enumerate(seqs):
        files.append(tmp_path / f"seq{i}.txt")
        files[-1].write_text("# x y\n" + "\n".join(f"{a:.6f}, {b:.6f}" for a, b in x) + "\n")
    labels = tmp_path / "labels.txt"
    labels.write_text("0 0 0 1 1 1 1\n2 2 0 0 0\n")
    status, out, err = _cli(capsys, "import", *files, "--labels", labels, "--out", tmp_path / "mine.nc")
    assert status == 0, err
    assert out.strip() == f"wrote {tmp_path / 'mine.nc'}: 2 sequences, 12 steps, 2 dimensions"
    ds = xr.load_dataset(tmp_path / "mine.nc")
    np.testing.assert_array_equal(ds["length"].values, [7, 5])
    np.testing.assert_allclose(ds["state"].values[1, :5], seqs[1], atol=1e-6)
    np.testing.assert_array_equal(ds["true_skill"].values[0], [0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(ds["true_skill"].values[1, :5], [2, 2, 0, 0, 0])
    # a labels line of the wrong length names the file, the line and both lengths
    labels.write_text("0 0 0 1 1 1 1\n2 2 0 0\n")
    status, _, err = _cli(capsys, "import", *files, "--labels", labels, "--out", tmp_path / "bad.nc")
    assert status == 2 and err.startswith("npbrs: error: ") and "labels.txt" in err and err.count("\n") == 1
    assert not (tmp_path / "bad.nc").exists()


def test_flags_override_the_config_and_a_run_directory_is_never_overwritten_silently(config, tmp_path, capsys):
    out = tmp_path / "r"
    status, stdout, err = _cli(capsys, "run", "--config", config, "--sweeps", "3", "--seed", "7", "--out", out,
                               "--quiet")
    assert status == 0, err
    summary = json.loads((out / "summary.json").read_text())
    cfg = json.loads((out / "config.json").read_text())
    assert summary["sweeps"] == 3 and cfg["sweeps"] == 3 and cfg["seed"] == 7  # the flags won
    assert cfg["chunk"] == 3 and cfg["num_modes"] == 5 and cfg["z_thin"] == 1  # the rest from the config
    assert stdout.startswith(f"{out}: sweeps=3, ")
    status, _, err = _cli(capsys, "run", "--config", config, "--out", out, "--quiet")
    assert status == 2 and "run directory exists and is not empty; use --overwrite or --resume" in err
    assert json.loads((out / "summary.json").read_text())["sweeps"] == 3  # untouched
    status, _, err = _cli(capsys, "run", "--config", config, "--out", out, "--overwrite", "--quiet")
    assert status == 0, err
    assert json.loads((out / "summary.json").read_text())["sweeps"] == 6


def test_resume_from_the_command_line_gives_an_uninterrupted_runs_draws(config, tmp_path, capsys):
    full, part = tmp_path / "full", tmp_path / "part"
    assert _cli(capsys, "run", "--config", config, "--out", full, "--quiet")[0] == 0
    assert _cli(capsys, "run", "--config", config, "--sweeps", "3", "--out", part, "--quiet")[0] == 0
    status, stdout, err = _cli(capsys, "run", "--resume", part, "--sweeps", "6", "--quiet")
    assert status == 0, err
    assert stdout.startswith(f"{part}: sweeps=6, ")
    for name in ("draws.nc", "z_draws.nc"):
        a = xr.open_datatree(full / name, engine="h5netcdf") if name == "draws.nc" else None
        if a is not None:
            b = xr.open_datatree(part / name, engine="h5netcdf")
            for var in a["posterior"].data_vars:
                if var != "elapsed_s":
                    np.testing.assert_array_equal(a["posterior"][var].values, b["posterior"][var].values,
                                                  err_msg=var)
        else:
            za = xr.open_dataset(full / name, engine="h5netcdf")["z"].values
            zb = xr.open_dataset(part / name, engine="h5netcdf")["z"].values
            np.testing.assert_array_equal(za, zb)
    status, _, err = _cli(capsys, "run", "--resume", tmp_path / "nowhere", "--quiet")
    assert status == 2 and "not a run directory (no config.json)" in err


def test_time_limit_from_the_command_line(config, tmp_path, capsys):
    assert _cli(capsys, "run", "--config", config, "--sweeps", "2", "--out", tmp_path / "warm", "--quiet")[0] == 0
    status, _, err = _cli(capsys, "run", "--config", config, "--sweeps", "1000000", "--time-limit", "4",
                          "--out", tmp_path / "t", "--quiet")
    assert status == 0, err
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert summary["stopped_by_time_limit"] is True and 3 < summary["sweeps"] < 1000000
    status, _, err = _cli(capsys, "run", "--config", config, "--time-limit", "-1", "--out", tmp_path / "n")
    assert status == 2 and "time_limit must be positive, got -1.0" in err and not (tmp_path / "n").exists()


def test_compare_and_skills_export_refusals(config, tiny_ar_demos, tmp_path, capsys):
    one = tmp_path / "one"
    assert _cli(capsys, "run", "--config", config, "--sweeps", "2", "--out", one, "--quiet")[0] == 0
    status, _, err = _cli(capsys, "compare", one)
    assert status == 2 and err == "npbrs: error: compare needs at least two runs\n"
    # runs on different demonstrations are not compared
    other = tmp_path / "other.nc"
    ds = tiny.dataset()
    save_demonstrations(ds.assign(state=ds["state"] * 1.5), other)  # the same shape: the same program
    two = tmp_path / "two"
    assert _cli(capsys, "run", other, "--config", config, "--sweeps", "2", "--out", two, "--quiet")[0] == 0
    status, _, err = _cli(capsys, "compare", one, two)
    assert status == 2 and err.startswith("npbrs: error: ") and err.count("\n") == 1 and "Traceback" not in err
    status, _, err = _cli(capsys, "compare", one, tmp_path / "missing")
    assert status == 2 and "missing" in err and err.count("\n") == 1
    # skills export wants a reward emission's run, and a run directory
    status, _, err = _cli(capsys, "skills", "export", one, "--out", tmp_path / "lib")
    assert status == 2 and err.startswith("npbrs: error: ") and err.count("\n") == 1
    status, _, err = _cli(capsys, "skills", "export", tmp_path / "missing", "--out", tmp_path / "lib")
    assert status == 2 and "missing" in err and err.count("\n") == 1


def test_sweep_refusals(tiny_ar_demos, tmp_path, capsys):
    variants = tmp_path / "v.toml"
    variants.write_text("[variants.a]\nsweeps = 2\n")
    status, _, err = _cli(capsys, "sweep", tiny_ar_demos, "--variants", variants, "--emission", "ar",
                          "--out", tmp_path / "s")
    assert status == 2 and err == "npbrs: error: give either --variants FILE or --emission, not both\n"
    variants.write_text("[variants.a]\ncolour = 1\n")
    status, _, err = _cli(capsys, "sweep", tiny_ar_demos, "--variants", variants, "--out", tmp_path / "s")
    assert status == 2 and r"[variants.a] has unknown option(s) colour" in err
    status, _, err = _cli(capsys, "sweep", tmp_path / "none.nc", "--out", tmp_path / "s")
    assert status == 2 and "none.nc" in err and err.count("\n") == 1


def test_help_prints_without_importing_jax():
    """`npbrs --help` and a command's --help print at once: JAX is set up only for a command that runs."""
    code = ("import sys\nfrom npbrs.cli import main\n"
            "assert main(['--help']) == 0 and main(['run', '--help']) == 0\n"
            "assert 'jax' not in sys.modules, 'help imported jax'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("Usage:") == 2 and "--time-limit" in proc.stdout
