"""Faults during a run: a chain that goes NaN, a full or unwritable disk, SIGKILL inside a checkpoint write,
corrupt checkpoints and run configurations."""

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import tiny
import xarray as xr

import npbrs.inference.run as run_mod
from npbrs import RunConfig, resume, run
from npbrs.cli import main as cli_main
from npbrs.errors import ConfigError, InputError, NumericalError
from npbrs.inference import guards

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def demos(tiny_ar_demos):
    return tiny_ar_demos  # the suite's shared run shape (tests/tiny.py): one compiled program for every run here


def _cfg(demos, **kw):
    base = dict(demos=demos, **tiny.RUN, sweeps=12, seed=5, z_thin=3, checkpoint_every=0.0)
    base.update(kw)
    return RunConfig(**base)


def _posterior(path):
    with xr.open_datatree(os.path.join(path, "draws.nc"), engine="h5netcdf") as tree:
        return {k: np.asarray(v.values) for k, v in tree["posterior"].data_vars.items()}


def _strict_json(path):
    def refuse(name):
        raise AssertionError(f"{path} holds {name}, which is not JSON")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


def _poison(monkeypatch, at_start: int, chains: tuple[int, ...]):
    """Make the chunk that starts at sweep ``at_start`` begin with gamma = NaN in the given chains."""
    real = run_mod._make_chunk

    def make(*args, **kwargs):
        fn = real(*args, **kwargs)

        def call(states, keys, start, n):
            if int(start) == at_start:
                bad = jnp.zeros(states.gamma.shape, bool).at[jnp.asarray(chains)].set(True)
                states = states._replace(gamma=jnp.where(bad, jnp.nan, states.gamma))
            return fn(states, keys, start, n)

        return call

    monkeypatch.setattr(run_mod, "_make_chunk", make)


# --- a chain that goes NaN ------------------------------------------------------------------------------
def test_nan_chain_is_frozen_reported_and_does_not_touch_the_others(demos, tmp_path, monkeypatch):
    clean = tmp_path / "clean"
    run(_cfg(demos), clean, progress=False)
    _poison(monkeypatch, at_start=6, chains=(1,))
    sick = tmp_path / "sick"
    with pytest.raises(NumericalError, match=r"chain 1 at sweep 7.*--drop-failed-chains"):  # the AR chains are exact
        run(_cfg(demos), tmp_path / "exact", progress=False)
    summary = run(_cfg(demos, drop_failed_chains=True), sick, progress=False)
    assert summary["failed_chains"] == [{"chain": 1, "sweep": 7}]
    assert summary["healthy_chains"] == [0]
    assert "chain 1 at sweep 7" in summary["warning"]
    on_disk = _strict_json(sick / "summary.json")
    assert on_disk["failed_chains"] == [{"chain": 1, "sweep": 7}]
    assert np.isfinite(on_disk["log_joint"]) and np.isfinite(on_disk["best_log_joint"])
    # the healthy chain's draws are exactly those of the clean run's chain 0
    a, b = _posterior(clean), _posterior(sick)
    for k in a:
        assert b[k].shape[0] == 1, k
        np.testing.assert_array_equal(a[k][0], b[k][0], err_msg=k)
    # the checkpoint keeps both chains: the failed one frozen at its last finite state, its records blank
    with np.load(sick / "checkpoint.npz") as f:
        lj = f["rec_log_joint"]
    assert lj.shape == (2, 12)
    assert np.isfinite(lj[0]).all() and np.isfinite(lj[1, :6]).all() and np.isnan(lj[1, 6:]).all()


def test_nan_chain_survives_resume(demos, tmp_path, monkeypatch):
    _poison(monkeypatch, at_start=6, chains=(1,))
    full = tmp_path / "full"
    run(_cfg(demos, drop_failed_chains=True), full, progress=False)
    part = tmp_path / "part"
    run(_cfg(demos, sweeps=9, drop_failed_chains=True), part, progress=False)
    summary = resume(part, progress=False, sweeps=12)
    assert summary["failed_chains"] == [{"chain": 1, "sweep": 7}]
    a, b = _posterior(full), _posterior(part)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_every_chain_failing_is_an_error_on_the_command_line(demos, tmp_path, monkeypatch, capsys):
    _poison(monkeypatch, at_start=3, chains=(0, 1))
    with pytest.raises(NumericalError, match="every chain went non-finite.*chain 0 at sweep 4.*chain 1 at sweep 4"):
        run(_cfg(demos, sweeps=6), tmp_path / "dead", progress=False)
    assert (tmp_path / "dead" / "checkpoint.npz").exists()
    cfg = tmp_path / "run.toml"
    cfg.write_text(tiny.toml(demos, sweeps=6, seed=5))
    assert cli_main(["run", "--config", str(cfg), "--out", str(tmp_path / "dead2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("npbrs: error:") and "every chain went non-finite" in err and "Traceback" not in err


def test_first_failures_and_blanking():
    records = {"log_joint": np.array([[1.0, 2.0, 3.0], [1.0, np.inf, 3.0], [1.0, 2.0, 3.0]]),
               "alpha": np.array([[1.0, 1.0, np.nan], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]),
               "seq_log_lik": np.ones((3, 3, 2)), "n_skills": np.ones((3, 3), np.int64)}
    records["seq_log_lik"][2, 1, 1] = np.nan
    failed = guards.first_failures(records)
    np.testing.assert_array_equal(failed, [2, 1, 1])
    blank = guards.blank_failed_records(records, np.array([-1, 1, -1]))
    assert np.isnan(blank["log_joint"][1, 1:]).all() and np.isfinite(blank["log_joint"][0]).all()
    np.testing.assert_array_equal(blank["n_skills"], records["n_skills"])
    np.testing.assert_array_equal(guards.first_failures({"log_joint": np.zeros((2, 4))}), [-1, -1])


# --- full and unwritable disks --------------------------------------------------------------------------
def _enospc_after(monkeypatch, calls_ok: int):
    """np.savez writes some bytes, then fails with ENOSPC, from its (calls_ok + 1)-th call on."""
    real = np.savez
    count = {"n": 0}

    def savez(fh, **arrays):
        count["n"] += 1
        if count["n"] <= calls_ok:
            return real(fh, **arrays)
        fh.write(b"PK\x03\x04 partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", savez)


def test_full_disk_during_a_checkpoint_is_reported_and_the_last_checkpoint_survives(demos, tmp_path, monkeypatch):
    out = tmp_path / "full"
    _enospc_after(monkeypatch, calls_ok=2)
    with pytest.raises(InputError, match=r"checkpoint\.npz: could not write \(No space left on device\)"):
        run(_cfg(demos), out, progress=False)
    assert not (out / "checkpoint.npz.tmp").exists()
    with np.load(out / "checkpoint.npz") as f:
        assert int(f["sweeps_done"]) == 6  # the second checkpoint, whole
    monkeypatch.undo()
    resume(out, progress=False, sweeps=12)
    ref = tmp_path / "ref"
    run(_cfg(demos), ref, progress=False)
    a, b = _posterior(ref), _posterior(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_full_disk_while_writing_the_draws(demos, tmp_path, monkeypatch, capsys):
    def to_netcdf(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(xr.DataTree, "to_netcdf", to_netcdf)
    cfg = tmp_path / "run.toml"
    cfg.write_text(tiny.toml(demos, sweeps=3))
    assert cli_main(["run", "--config", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "draws.nc: could not write (No space left on device)" in err and "Traceback" not in err
    assert (tmp_path / "r" / "checkpoint.npz").exists()  # the draws are not lost: --resume writes them
    assert not (tmp_path / "r" / "draws.nc.tmp").exists()


def test_unwritable_run_directory(demos, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(InputError, match="cannot create the run directory"):
        run(_cfg(demos), blocker / "run", progress=False)


def test_bad_demonstrations_leave_no_run_directory(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        run(_cfg(str(tmp_path / "missing.nc")), tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()


# --- corrupt checkpoints and run configurations ----------------------------------------------------------
@pytest.fixture(scope="module")
def finished(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "r"
    run(_cfg(demos, sweeps=3), out, progress=False)
    return out


def _copy_run(src, dst):
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


@pytest.mark.parametrize(
    ("corrupt", "error", "words"),
    [
        (lambda d: (d / "checkpoint.npz").write_bytes((d / "checkpoint.npz").read_bytes()[:200]),
         InputError, ["checkpoint.npz", "unreadable checkpoint"]),
        (lambda d: (d / "checkpoint.npz").write_bytes(b"not a zip file at all"),
         InputError, ["checkpoint.npz", "unreadable checkpoint"]),
        (lambda d: np.savez(d / "checkpoint.npz", sweeps_done=np.asarray(3)),
         InputError, ["checkpoint.npz", "not a complete checkpoint"]),
        (lambda d: (d / "config.json").write_text("{not json"), ConfigError, ["config.json", "unreadable"]),
        (lambda d: (d / "config.json").write_text('{"sweeps": 3, "colour": "red"}'),
         ConfigError, ["config.json", "colour"]),
        (lambda d: (d / "config.json").write_text('{"demos": 3}'), ConfigError, ["'demos'", "string"]),
        (lambda d: (d / "config.json").unlink(), ConfigError, ["not a run directory"]),
    ],
)


def test_corrupt_run_directories(finished, tmp_path, corrupt, error, words):
    d = _copy_run(finished, tmp_path / "copy")
    corrupt(d)
    with pytest.raises(error) as info:
        resume(d, progress=False, sweeps=6)
    for w in words:
        assert w in str(info.value)


def test_checkpoint_of_another_configuration_is_refused(demos, finished, tmp_path):
    d = _copy_run(finished, tmp_path / "copy")
    cfg = json.loads((d / "config.json").read_text())
    cfg["num_modes"] = 6
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(InputError, match="has shape .* the demonstrations or options changed"):
        resume(d, progress=False, sweeps=6)


def test_no_pickles_anywhere():
    """No module loads pickles: np.load always with allow_pickle=False, no pickle/joblib/dill imports."""
    offenders = []
    for path in (REPO / "npbrs").rglob("*.py"):
        text = path.read_text()
        for needle in ("import pickle", "from pickle", "import dill", "joblib", "allow_pickle=True",
                       "cloudpickle", "pd.read_pickle", "torch.load"):
            if needle in text:
                offenders.append(f"{path}: {needle}")
        for line in text.splitlines():
            if "np.load(" in line and "allow_pickle=False" not in line:
                offenders.append(f"{path}: {line.strip()}")
    assert not offenders, offenders


def test_checkpoint_with_an_object_array_is_refused(finished, tmp_path):
    d = _copy_run(finished, tmp_path / "copy")
    with np.load(d / "checkpoint.npz") as f:
        arrays = {k: f[k] for k in f.files}
    arrays["state_0"] = np.array([object()], dtype=object)
    np.savez(d / "checkpoint.npz", **arrays)
    with pytest.raises(InputError, match="unreadable checkpoint"):
        resume(d, progress=False, sweeps=6)


# --- SIGKILL inside a checkpoint write --------------------------------------------------------------------
_PAUSING_RUN = textwrap.dedent("""
    import sys, time
    import numpy as np
    real = np.savez
    calls = {"n": 0}
    def savez(fh, **arrays):
        calls["n"] += 1
        if calls["n"] == 3:  # the third checkpoint: write half of it, then wait to be killed
            import io
            buf = io.BytesIO()
            real(buf, **arrays)
            data = buf.getvalue()
            fh.write(data[: len(data) // 2])
            fh.flush()
            open(sys.argv[1], "w").close()
            time.sleep(600)
        return real(fh, **arrays)
    np.savez = savez
    from npbrs.cli import main
    sys.exit(main(sys.argv[2:]))
""")


def test_sigkill_inside_a_checkpoint_write_then_resume(demos, tmp_path):
    config = tmp_path / "run.toml"
    config.write_text(tiny.toml(demos, sweeps=30, seed=5, z_thin=3, checkpoint_every=0.0))
    out = tmp_path / "killed"
    marker = tmp_path / "paused"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = tmp_path / "stderr.log"
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-c", _PAUSING_RUN, str(marker), "run", "--config", str(config),
                                 "--out", str(out), "--quiet"], env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.time() + 240
        while not marker.exists():
            if proc.poll() is not None:
                pytest.fail(f"run ended early: {log.read_text()[-2000:]}")
            if time.time() > deadline:
                pytest.fail("the checkpoint writer never paused")
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    tmp = out / "checkpoint.npz.tmp"
    assert tmp.exists() and tmp.stat().st_size > 0  # killed mid-write: a partial temporary file
    with pytest.raises(InputError, match="unreadable checkpoint"):
        guards.read_checkpoint(tmp, [])
    with np.load(out / "checkpoint.npz", allow_pickle=False) as f:
        assert int(f["sweeps_done"]) == 6  # the second checkpoint is whole
    resume(out, progress=False, sweeps=12)
    assert not tmp.exists()
    ref = tmp_path / "ref"
    run(_cfg(demos), ref, progress=False)
    a, b = _posterior(ref), _posterior(out)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    za = xr.open_dataset(ref / "z_draws.nc", engine="h5netcdf")["z"].values
    zb = xr.open_dataset(out / "z_draws.nc", engine="h5netcdf")["z"].values
    np.testing.assert_array_equal(za, zb)
