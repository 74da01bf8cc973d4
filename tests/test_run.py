"""The run driver: run directory contents, resume equivalence (also after SIGKILL), time limit, refusals."""

import itertools
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import tiny
import xarray as xr
from run_checks import assert_summary_hamming

from npbrs import RunConfig, resume, run
from npbrs.errors import ConfigError
from npbrs.io import save_demonstrations


@pytest.fixture(scope="module")
def demos(tiny_ar_demos):
    return tiny_ar_demos


def _cfg(demos, **kw):
    base = dict(demos=demos, **tiny.RUN, sweeps=8, seed=3, z_thin=2, checkpoint_every=0.0)
    base.update(kw)
    return RunConfig(**base)


def _posterior(path):
    tree = xr.open_datatree(os.path.join(path, "draws.nc"), engine="h5netcdf")
    return {k: np.asarray(v.values) for k, v in tree["posterior"].data_vars.items()}


def test_run_directory_and_summary(demos, tmp_path):
    from npbrs.inference import programs
    from npbrs.inference.shapes import CompileCounter

    programs.clear()  # earlier tests of this process may have shared the program already
    out = tmp_path / "r"
    before = CompileCounter.snapshot()
    summary = run(_cfg(demos), out, progress=False)
    # the chunk of sweeps is compiled (or fetched from the persistent cache) once for the whole run: two
    # chains split over two devices, whose placement must not change between the first and later calls
    assert CompileCounter.since(before, min_seconds=0.0)["programs"]["jit(one_chain)"]["count"] == 1
    for name in ("config.json", "draws.nc", "z_draws.nc", "segmentation.nc", "checkpoint.npz", "summary.json"):
        assert (out / name).exists(), name
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("sweeps", "wall_s", "log_joint", "best_log_joint", "n_skills", "hamming"):
        assert key in on_disk
    assert on_disk["sweeps"] == 8 and summary["sweeps"] == 8 and on_disk["precision"] == "float64"
    # the summary's Hamming distance is the chosen segmentation's against the truth, recomputed here by hand
    # (the best one-to-one relabelling of the found skills, by brute force over the 5 modes' assignments)
    seg = xr.open_dataset(out / "segmentation.nc", engine="h5netcdf")
    offset = int(seg.attrs["time_offset"])
    mask = seg["mask"].values
    found = seg["z"].values[mask]
    truth = tiny.dataset()["true_skill"].values[:, offset:][mask]
    best = max(sum(int(np.sum((found == k) & (truth == j))) for j, k in enumerate(perm))
               for perm in itertools.permutations(range(5), 2))
    assert on_disk["hamming"] == pytest.approx(1.0 - best / mask.sum(), abs=1e-12)
    # many-to-one: every found skill read as the true skill holding most of its steps
    most = sum(max(int(np.sum((found == k) & (truth == j))) for j in np.unique(truth)) for k in np.unique(found))
    assert on_disk["hamming_many_to_one"] == pytest.approx(1.0 - most / mask.sum(), abs=1e-12)
    assert on_disk["hamming_many_to_one"] <= on_disk["hamming"] + 1e-12
    assert on_disk["true_skills"] == np.unique(truth).size
    post = _posterior(out)
    assert post["log_joint"].shape == (2, 8)
    assert np.all(np.isfinite(post["log_joint"]))
    z = xr.open_dataset(out / "z_draws.nc", engine="h5netcdf")
    assert z["z"].shape[:2] == (2, 4)  # every second sweep
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["sweeps"] == 8 and cfg["num_modes"] == 5


def test_the_driver_writes_the_outputs_and_the_evaluation_stage_adds_its_figures(demos, tmp_path):
    """npbrs.inference.run.run writes the run directory without evaluating it; evaluate_run, called after it,
    adds the figures against the truth to summary.json, the same as the composed npbrs.run gives."""
    from npbrs.analysis.stage import evaluate_run
    from npbrs.inference.run import run as run_driver

    driven = run_driver(_cfg(demos), tmp_path / "driven", progress=False)
    assert "hamming" not in driven and "true_skills" not in driven
    assert json.loads((tmp_path / "driven" / "summary.json").read_text()) == driven
    evaluated = evaluate_run(tmp_path / "driven")  # the model built again from config.json
    composed = run(_cfg(demos), tmp_path / "composed", progress=False)
    assert json.loads((tmp_path / "driven" / "summary.json").read_text()) == evaluated
    assert list(evaluated) == list(composed)
    for key in evaluated:
        if key not in ("wall_s", "compile"):
            assert evaluated[key] == composed[key], key
    assert evaluated["true_skills"] == 2
    assert_summary_hamming(tmp_path / "driven") == pytest.approx(evaluated["hamming"])


def test_resume_gives_the_same_draws(demos, tmp_path):
    full = tmp_path / "full"
    run(_cfg(demos), full, progress=False)
    part = tmp_path / "part"
    run(_cfg(demos, sweeps=5), part, progress=False)
    resume(part, progress=False, sweeps=8)
    a, b = _posterior(full), _posterior(part)
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    za = xr.open_dataset(full / "z_draws.nc", engine="h5netcdf")["z"].values
    zb = xr.open_dataset(part / "z_draws.nc", engine="h5netcdf")["z"].values
    np.testing.assert_array_equal(za, zb)


def test_sigkill_then_resume_gives_the_same_draws(demos, tmp_path):
    """A run killed with SIGKILL (possibly inside a checkpoint write) resumes to an uninterrupted run's draws."""
    config = tmp_path / "run.toml"
    config.write_text(tiny.toml(demos, sweeps=100000, seed=3, z_thin=2, checkpoint_every=0.0))
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = tmp_path / "stderr.log"
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "npbrs.cli", "run", "--config", str(config), "--out",
                                 str(out), "--quiet"], env=env, stdout=subprocess.DEVNULL, stderr=err)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            if ckpt.exists():
                try:
                    with np.load(ckpt) as f:
                        if int(f["sweeps_done"]) >= 9:
                            break
                except (OSError, ValueError, KeyError):
                    pass
            if proc.poll() is not None:
                pytest.fail(f"run ended early: {log.read_text()[-2000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("no checkpoint with 9 sweeps within 240 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with np.load(ckpt) as f:
        done = int(f["sweeps_done"])
    assert done >= 9
    total = done + 4
    resume(out, progress=False, sweeps=total)
    ref = tmp_path / "ref"
    run(_cfg(demos, sweeps=total), ref, progress=False)
    a, b = _posterior(ref), _posterior(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_time_limit_ends_cleanly(demos, tmp_path):
    run(_cfg(demos, sweeps=2), tmp_path / "warm", progress=False)  # compiled, so the limit governs the sweeps
    out = tmp_path / "limited"
    t0 = time.time()
    summary = run(_cfg(demos, sweeps=10**6, time_limit=6.0), out, progress=False)
    assert summary["stopped_by_time_limit"] is True
    assert 3 * 3 < summary["sweeps"] < 10**6  # more than a few chunks of 3 sweeps ran before the limit
    assert time.time() - t0 < 6.0 + 10.0  # writing the outputs after the limit takes a few seconds
    assert (out / "summary.json").exists() and (out / "segmentation.nc").exists()


def test_refuses_to_overwrite_and_bad_options(demos, tmp_path):
    out = tmp_path / "once"
    run(_cfg(demos, sweeps=2), out, progress=False)
    with pytest.raises(ConfigError, match="exists"):
        run(_cfg(demos, sweeps=2), out, progress=False)
    run(_cfg(demos, sweeps=2), out, progress=False, overwrite=True)
    with pytest.raises(ConfigError, match="unknown emission"):
        run(_cfg(demos, emission="lds"), tmp_path / "x", progress=False)
    with pytest.raises(ConfigError, match="num_modes"):
        run(_cfg(demos, num_modes=1), tmp_path / "y", progress=False)


def test_runs_of_an_equal_sampler_share_the_compiled_chunk(demos, tmp_path):
    """A second run of the same configuration in one process reuses the jitted chunk (nothing traced, lowered
    or compiled again) and its draws are those of a run that built its own (samplers that differ get their
    own programs: tests/test_programs.py)."""
    from npbrs.inference import programs
    from npbrs.inference.shapes import CompileCounter

    programs.clear()
    run(_cfg(demos, seed=5), tmp_path / "own", progress=False)
    before = CompileCounter.snapshot()
    t0 = time.process_time()
    run(_cfg(demos, seed=5), tmp_path / "shared", progress=False)
    compiled = CompileCounter.since(before, min_seconds=0.0)["programs"]
    assert compiled.get("jit(one_chain)", {"count": 0})["count"] == 0, compiled
    assert time.process_time() - t0 < 5.0
    a, b = _posterior(tmp_path / "own"), _posterior(tmp_path / "shared")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="counts the process's memory maps (Linux)")
def test_runs_in_one_process_release_their_compiled_programs(demos, tmp_path):
    """Chains split over the host devices: a run's compiled programs go when the run is over. Under pmap each
    run kept them, about 2,400 memory maps per run here and 2,000 for the arm, so a process that looped over
    runs hit the kernel's limit of 65,530 maps and LLVM aborted ("Cannot allocate memory")."""
    import jax

    assert jax.local_device_count() >= 2  # conftest: two host devices, so the 2 chains are split

    def maps():
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)

    counts = []
    for i in range(4):
        run(_cfg(demos, sweeps=2, seed=i), tmp_path / f"r{i}", progress=False)
        counts.append(maps())
    growth = (counts[-1] - counts[1]) / 2
    assert growth < 300, f"memory maps per run: {growth:.0f} ({counts})"
    print(f"memory maps per run: {growth:.0f} ({counts})")


# --- a finished run is never lost; a chain that goes non-finite in an exact run fails it -----------------
def _poison_chain(monkeypatch, at_start, chain):
    """The chunk that starts at sweep ``at_start`` begins with gamma = NaN in ``chain``."""
    import jax.numpy as jnp

    import npbrs.inference.run as run_mod

    real = run_mod._make_chunk

    def make(*args, **kwargs):
        fn = real(*args, **kwargs)

        def call(states, keys, start, n):
            if int(start) == at_start:
                states = states._replace(gamma=states.gamma.at[chain].set(jnp.nan))
            return fn(states, keys, start, n)

        return call

    monkeypatch.setattr(run_mod, "_make_chunk", make)


def test_a_non_finite_chain_fails_an_exact_run_unless_dropped(demos, tmp_path, monkeypatch, capsys):
    """The AR emission samples exactly: a chain that goes NaN fails the command (exit 2, the checkpoint kept);
    ``--resume RUN --drop-failed-chains`` then writes the healthy chain's outputs without sampling again."""
    from npbrs.cli import main as cli_main

    _poison_chain(monkeypatch, at_start=3, chain=1)
    config = tmp_path / "run.toml"
    config.write_text(f'demos = "{demos}"\nemission = "ar"\nchains = 2\nsweeps = 8\nseed = 3\nnum_modes = 5\n'
                      f'chunk = 3\nz_thin = 2\ncheckpoint_every = 0.0\n')
    out = tmp_path / "sick"
    assert cli_main(["run", "--config", str(config), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "npbrs: error:" in err and "chain 1 at sweep 4" in err and "--drop-failed-chains" in err
    assert (out / "checkpoint.npz").exists() and not (out / "summary.json").exists()
    assert cli_main(["run", "--resume", str(out), "--drop-failed-chains", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_chains"] == [{"chain": 1, "sweep": 4}] and summary["sweeps"] == 8
    assert "chain 1 at sweep 4" in summary["warning"] and (out / "segmentation.nc").exists()
    assert "chain 1 at sweep 4" in capsys.readouterr().err  # the warning on the command line


def test_a_failing_evaluation_is_a_warning_not_a_lost_run(demos, tmp_path, monkeypatch):
    import npbrs.analysis.stage as stage

    def broken(*args, **kwargs):
        raise RuntimeError("replay exploded")

    monkeypatch.setattr(stage, "_extend_summary", broken)
    out = tmp_path / "r"
    summary = run(_cfg(demos), out, progress=False)
    on_disk = json.loads((out / "summary.json").read_text())
    for s in (summary, on_disk):
        assert s["evaluation_error"] == "RuntimeError: replay exploded"
        assert "evaluation of the segmentation failed" in s["warning"] and s["sweeps"] == 8
    for name in ("draws.nc", "z_draws.nc", "segmentation.nc", "checkpoint.npz"):
        assert (out / name).exists(), name


@pytest.mark.xdist_group("highway_irl")  # the report's highway irl program (tests/conftest.py)
def test_an_unknown_domain_attribute_with_an_mdp_file_is_ignored_with_a_warning(tmp_path, capsys):
    """The new user's run: a tabular demonstrations file whose attributes say domain = "tabular", run with
    --mdp, sampled to the end and then lost to "unknown domain 'tabular'" from the evaluation step. (The
    highway's MDP written to a file, and the shape and options of tests/test_report.py's runs, whose compiled
    program this run reuses.)"""
    from npbrs.cli import main as cli_main
    from npbrs.domains.registry import get_domain
    from npbrs.domains.tabular import save_mdp
    from npbrs.io import load_demonstrations

    assert cli_main(["simulate", "highway", "--trajectories", "3", "--length", "40", "--seed", "0",
                     "--out", str(tmp_path / "highway.nc")]) == 0
    ds = load_demonstrations(tmp_path / "highway.nc")
    ds.attrs["domain"] = "tabular"
    save_demonstrations(ds, tmp_path / "demos.nc")
    save_mdp(get_domain("highway").mdp, tmp_path / "mdp.nc")
    capsys.readouterr()
    out = tmp_path / "r"
    status = cli_main(["run", str(tmp_path / "demos.nc"), "--mdp", str(tmp_path / "mdp.nc"), "--emission", "irl",
                       "--chains", "2", "--sweeps", "3", "--num-modes", "6", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 0, err
    assert "warning:" in err and "domain = 'tabular' names no domain npbrs knows; ignored" in err
    for name in ("draws.nc", "z_draws.nc", "segmentation.nc", "checkpoint.npz", "summary.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert "names no domain npbrs knows" in summary["warning"]
    # the evaluation ran on the file's own labels (no domain, so no reward ratio)
    assert 0.0 <= summary["hamming"] < 0.5
    assert summary.get("reward_ratio") is None


def test_the_python_api_runs_in_float64_whatever_the_caller_set(demos, tmp_path):
    """run() from a process with JAX's default float32 runs in float64, as the command line does, with the
    same draws, and leaves the caller's setting as it was."""
    import jax

    a = run(_cfg(demos, sweeps=3), tmp_path / "a", progress=False)
    with jax.enable_x64(False):
        b = run(_cfg(demos, sweeps=3), tmp_path / "b", progress=False)
        assert jax.numpy.result_type(float) == jax.numpy.float32
    assert a["precision"] == b["precision"] == "float64"
    pa, pb = _posterior(tmp_path / "a"), _posterior(tmp_path / "b")
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    with pytest.raises(ConfigError, match="precision must be 'float64' or 'float32'"):
        run(_cfg(demos, precision="float16"), tmp_path / "c", progress=False)


def test_a_run_made_with_relative_paths_is_read_from_another_directory(demos, tmp_path, monkeypatch):
    """config.json records the demonstrations (and held-out) files as absolute paths: a run started with
    relative ones is evaluated and scored on held-out data from another working directory."""
    import shutil

    from npbrs.analysis.heldout import evaluate_heldout
    from npbrs.analysis.stage import evaluate_run

    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(demos, work / "demos.nc")
    shutil.copy(demos, work / "held.nc")
    monkeypatch.chdir(work)
    run(_cfg("demos.nc", sweeps=2, holdout="held.nc"), "r", progress=False)
    config = json.loads((work / "r" / "config.json").read_text())
    assert config["demos"] == str(work / "demos.nc") and config["holdout"] == str(work / "held.nc")
    assert config["mdp"] is None
    monkeypatch.chdir(tmp_path)  # elsewhere: the relative names would not resolve here
    assert evaluate_run(work / "r")["true_skills"] == 2
    assert evaluate_heldout(work / "r", work / "held.nc")["trajectories"] == 3


@pytest.mark.slow  # it compiles the vectorised chunk, which no other run of the suite uses (about 18 s)
def test_chains_one_per_device_match_chains_vectorised_on_one_device(demos, tmp_path, monkeypatch):
    """With one chain per device the chunk traces the sweep of one chain as it is; with several chains per
    device it vectorises them (npbrs.inference.run._build_chunk). The two programs give the same draws."""
    import jax

    from npbrs.inference import programs

    assert jax.local_device_count() >= 2  # conftest: two host devices, one chain on each
    programs.clear()
    split = run(_cfg(demos, sweeps=4, z_thin=1), tmp_path / "split", progress=False)
    programs.clear()  # the shared chunk's key does not hold the device count
    monkeypatch.setattr(jax, "local_device_count", lambda *a, **k: 1)  # both chains vectorised on one device
    together = run(_cfg(demos, sweeps=4, z_thin=1), tmp_path / "together", progress=False)
    monkeypatch.undo()
    programs.clear()
    assert split["sweeps"] == together["sweeps"] == 4
    a, b = _posterior(tmp_path / "split"), _posterior(tmp_path / "together")
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-12, atol=1e-12, err_msg=name)
    za = xr.open_dataset(tmp_path / "split" / "z_draws.nc", engine="h5netcdf")["z"].values
    zb = xr.open_dataset(tmp_path / "together" / "z_draws.nc", engine="h5netcdf")["z"].values
    np.testing.assert_array_equal(za, zb)
