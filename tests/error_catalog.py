"""The catalogue of bad inputs behind ``docs/errors.md``: every case is run by ``tests/test_errors_doc.py``,
which checks that it raises a user error (InputError or ConfigError, or a command-line usage error) with the
message shown in the document, so the document cannot go stale.

Regenerate the document after changing a message: ``python tests/error_catalog.py`` (writes
``docs/errors.md``). Paths in messages are shown relative to the folder the cases run in (``DIR/``).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "errors.md"


@dataclass(frozen=True)
class Case:
    area: str
    bad: str
    call: Callable[[Path], object]  # given the case folder, does the bad thing


def _demos(d: Path, name: str = "demos.nc", **change) -> Path:
    """A valid continuous demonstrations file in ``d``, with variables replaced or removed (None)."""
    rng = np.random.default_rng(0)
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), rng.normal(size=(2, 6, 2))),
                     "length": ("trajectory", np.array([6, 4])),
                     "true_skill": (("trajectory", "time"), np.zeros((2, 6), np.int64))})
    for var, value in change.items():
        if value is None:
            ds = ds.drop_vars(var)
        elif callable(value):
            ds = value(ds)
        else:
            ds[var] = value
    path = d / name
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _discrete(d: Path, state=None, action=None, name: str = "grid_demos.nc") -> Path:
    ds = xr.Dataset({"state_index": (("trajectory", "time"), np.array([[0, 1, 2, 3]]) if state is None else state),
                     "action": (("trajectory", "time"), np.array([[1, 1, 0, 3]]) if action is None else action),
                     "length": ("trajectory", np.array([4]))})
    path = d / name
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _mdp(d: Path, **change) -> Path:
    from npbrs.domains.tabular import gridworld

    mdp = gridworld(3)
    arrays = {"next_state": np.array(mdp.next_state), "prob": np.array(mdp.prob), "features": np.array(mdp.features)}
    dims = {"next_state": ("state", "action", "branch"), "prob": ("state", "action", "branch"),
            "features": ("state", "feature")}
    for name, fn in change.items():
        if fn is None:
            del arrays[name]
        else:
            arrays[name] = fn(arrays[name])
    path = d / "mdp.nc"
    xr.Dataset({k: (dims[k] if v.ndim == len(dims[k]) else tuple(f"d{i}" for i in range(v.ndim)), v)
                for k, v in arrays.items()}).to_netcdf(path, engine="h5netcdf")
    return path


def _text(d: Path, name: str, text: str | bytes) -> Path:
    path = d / name
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


def _run(d: Path, demos=None, **options):
    from npbrs.inference.run import RunConfig, run

    cfg = RunConfig(demos=str(demos if demos is not None else _demos(d)), chains=1, sweeps=1, num_modes=3,
                    **options)
    return run(cfg, d / "run", progress=False)


def _toml(d: Path, text: str):
    from npbrs.inference.run import load_config

    path = _text(d, "run.toml", text)
    return load_config(path).validate()


def _cli(*args):
    """Run the command line in-process; raise SystemExit-free: returns (status, stderr)."""
    from npbrs.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main([str(a) for a in args])
    return status, err.getvalue()


class CommandLineError(Exception):
    """What the command line printed on stderr with a non-zero status (for the table)."""


def _cli_case(*args):
    def call(d: Path):
        status, err = _cli(*[a(d) if callable(a) else a for a in args])
        if status != 0:
            lines = [line.strip(" │╭╰─") for line in err.strip().splitlines() if line.strip(" │╭╰─")]
            raise CommandLineError(lines[-1] if lines else f"status {status}")
        return status

    return call


def _policies(d: Path) -> str:
    """A user's module of skill policies in the case folder (the current directory), named for --policies."""
    _text(d, "catalogue_skills.py", "SKILLS = {'left': lambda obs: 0, 'right': lambda obs: 1}\n")
    return "catalogue_skills:SKILLS"


def _record(env_id: str, policies):
    from npbrs.domains.gym import record

    return record(env_id, policies, 1, 3, 0.1, 0)


def _image_space():
    import gymnasium

    from npbrs.domains.gym import flat_dimension

    return flat_dimension(gymnasium.spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8))


def _minari(d: Path, env_id: str | None):
    """Import a Minari dataset (under d/minari) of one short episode of ``env_id`` (None: no dataset at all)."""
    import gymnasium

    from npbrs.domains.minari import read_minari

    saved = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(d / "minari")
    try:
        if env_id is not None:
            import minari

            collector = minari.DataCollector(gymnasium.make(env_id, max_episode_steps=3))
            collector.reset(seed=0)
            for _ in range(3):
                collector.step(collector.action_space.sample())
            first_tmp = collector._tmp_dir
            collector.create_dataset(dataset_id="me/data-v0", algorithm_name="random", author="npbrs",
                                     author_email="npbrs@example.org", code_permalink="https://example.org",
                                     description="catalogue", eval_env=env_id)
            first_tmp.cleanup()  # minari 0.5.4 leaves its TemporaryDirectory objects to warn (tests/test_minari.py)
            collector._tmp_dir.cleanup()
            gymnasium.Wrapper.close(collector)
        return read_minari("me/data-v0")
    finally:
        if saved is None:
            os.environ.pop("MINARI_DATASETS_PATH")
        else:
            os.environ["MINARI_DATASETS_PATH"] = saved


def _truncated(d: Path) -> Path:
    path = _demos(d)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return path


def _finished_run(d: Path) -> Path:
    (d / "run").mkdir()
    (d / "run" / "config.json").write_text(json.dumps({"demos": "x.nc"}))
    return d / "run"


CASES: list[Case] = [
    # demonstrations files
    Case("demonstrations file", "file missing", lambda d: _load(d / "missing.nc")),
    Case("demonstrations file", "truncated netCDF", lambda d: _load(_truncated(d))),
    Case("demonstrations file", "damaged netCDF on which HDF5 loops forever", lambda d: _hanging(d)),
    Case("demonstrations file", "not netCDF (a text file)", lambda d: _load(_text(d, "demos.nc", "1 2 3\n"))),
    Case("demonstrations file", "no `length`", lambda d: _load(_demos(d, length=None))),
    Case("demonstrations file", "no `state` nor `state_index`", lambda d: _load(_demos(d, state=None))),
    Case("demonstrations file", "`state_index` without `action`",
         lambda d: _load(_demos(d, state_index=(("trajectory", "time"), np.zeros((2, 6), np.int64))))),
    Case("demonstrations file", "`state` of the wrong dims",
         lambda d: _load(_demos(d, state=(("trajectory", "time"), np.zeros((2, 6)))))),
    Case("demonstrations file", "no trajectories", lambda d: _load(_demos(d, x=lambda ds: ds.isel(trajectory=[])))),
    Case("demonstrations file", "`length` 0", lambda d: _load(_demos(d, length=("trajectory", np.array([6, 0]))))),
    Case("demonstrations file", "`length` beyond the time axis",
         lambda d: _load(_demos(d, length=("trajectory", np.array([6, 9]))))),
    Case("demonstrations file", "`length` not integer",
         lambda d: _load(_demos(d, length=("trajectory", np.array([6.0, 4.0]))))),
    Case("demonstrations file", "NaN in `state`",
         lambda d: _load(_demos(d, x=lambda ds: ds.assign(state=ds.state.where(ds.time != 2))))),
    Case("demonstrations file", "inf in `state`",
         lambda d: _load(_demos(d, x=lambda ds: ds.assign(state=ds.state.where(ds.time != 3, np.inf))))),
    Case("demonstrations file", "`state` of integers",
         lambda d: _load(_demos(d, state=(("trajectory", "time", "state_dim"), np.zeros((2, 6, 2), np.int64))))),
    Case("demonstrations file", "negative `true_skill`",
         lambda d: _load(_demos(d, true_skill=(("trajectory", "time"), -np.ones((2, 6), np.int64))))),
    Case("demonstrations file", "attribute `domain` not a string",
         lambda d: _load(_demos(d, x=lambda ds: ds.assign_attrs(domain=3)))),
    Case("demonstrations file", "constant sequences (no variation for the AR prior)",
         lambda d: _run(d, _demos(d, state=(("trajectory", "time", "state_dim"), np.ones((2, 6, 2)))))),
    Case("demonstrations file", "trajectory too short for the AR order",
         lambda d: _run(d, _demos(d, length=("trajectory", np.array([6, 1]))))),
    Case("demonstrations file", "discrete emission on continuous data",
         lambda d: _run(d, emission="irl")),
    Case("demonstrations file", "unknown simulated domain",
         lambda d: _run(d, _discrete_with_attrs(d, domain="boatyard"), emission="irl")),
    Case("demonstrations file", "unknown domain parameter",
         lambda d: _run(d, _discrete_with_attrs(d, domain="highway", domain_params='{"lanes": 3, "speed": 9}'),
                        emission="irl")),
    Case("demonstrations file", "`domain_params` not JSON",
         lambda d: _run(d, _discrete_with_attrs(d, domain="highway", domain_params="{lanes"), emission="irl")),
    # demonstrations on an MDP
    Case("demonstrations on an MDP", "action out of range",
         lambda d: _run(d, _discrete(d, action=np.array([[1, 1, 4, 0]])), emission="irl", mdp=str(_mdp(d)))),
    Case("demonstrations on an MDP", "state out of range",
         lambda d: _run(d, _discrete(d, state=np.array([[0, 9, 2, 3]])), emission="irl", mdp=str(_mdp(d)))),
    # users' own demonstrations: no simulated domain, no MDP file (npbrs.domains.demonstrations)
    Case("demonstrations without a domain", "continuous (float) actions",
         lambda d: _load(_pointmass(d, action=lambda a: a + 0.5))),
    Case("demonstrations without a domain", "rhirl without `--dynamics learned`",
         lambda d: _run(d, _pointmass(d), emission="rhirl")),
    Case("demonstrations without a domain", "`--features` neither a choice nor module:function",
         lambda d: _toml(d, 'features = "gaussians"\n')),
    Case("demonstrations without a domain", "`--features` callable that cannot be imported",
         lambda d: _run(d, _pointmass(d), emission="rhirl", dynamics="learned", features="no_such_module:phi")),
    Case("demonstrations without a domain", "`--features` callable missing from its module",
         lambda d: _run(d, _pointmass(d), emission="rhirl", dynamics="learned", features="pointmass:phi")),
    Case("demonstrations without a domain", "`--features` callable for states of another dimension",
         lambda d: _run(d, _pointmass(d, state=lambda x: np.concatenate([x, x[..., :1]], -1)), emission="rhirl",
                        dynamics="learned", features="pointmass:goal_distances")),
    Case("demonstrations without a domain", "`--features` callable that returns NaN",
         lambda d: _run(d, _pointmass(d), emission="rhirl", dynamics="learned", features=_nan_features(d))),
    Case("demonstrations without a domain", "too few transitions to learn the dynamics (continuous)",
         lambda d: _run(d, _pointmass(d, length=8), emission="rhirl", dynamics="learned")),
    Case("demonstrations without a domain", "too few transitions to learn the MDP (discrete)",
         lambda d: _run(d, _discrete(d), emission="irl", dynamics="learned")),
    Case("demonstrations without a domain", "discrete, no `--mdp` and no `--dynamics learned`",
         lambda d: _run(d, _discrete(d), emission="irl")),
    Case("demonstrations without a domain", "discrete `features` that differ between visits of a state",
         lambda d: _run(d, _discrete_features(d), emission="irl", dynamics="learned")),
    Case("demonstrations without a domain", "`--features rbf` for discrete states",
         lambda d: _run(d, _discrete(d, state=np.zeros((1, 30), np.int64), action=np.zeros((1, 30), np.int64)),
                        emission="irl", dynamics="learned", features="rbf")),
    # tabular MDP files
    Case("tabular MDP file", "file missing", lambda d: _load_mdp(d / "none.nc")),
    Case("tabular MDP file", "truncated netCDF",
         lambda d: _load_mdp(_text(d, "mdp.nc", _mdp(d).read_bytes()[:300]))),
    Case("tabular MDP file", "no `prob`", lambda d: _load_mdp(_mdp(d, prob=None))),
    Case("tabular MDP file", "`features` of the wrong dims", lambda d: _load_mdp(_mdp(d, features=lambda f: f[None]))),
    Case("tabular MDP file", "`next_state` out of range",
         lambda d: _load_mdp(_mdp(d, next_state=lambda x: np.where(x == 4, 9, x)))),
    Case("tabular MDP file", "`next_state` not integer", lambda d: _load_mdp(_mdp(d, next_state=lambda x: x + 0.5))),
    Case("tabular MDP file", "unnormalised `prob`", lambda d: _load_mdp(_mdp(d, prob=lambda p: p * 0.9))),
    Case("tabular MDP file", "negative `prob`", lambda d: _load_mdp(_mdp_negative_branch(d))),
    Case("tabular MDP file", "NaN in `prob`", lambda d: _load_mdp(_mdp(d, prob=lambda p: np.where(p > 0, np.nan, p)))),
    Case("tabular MDP file", "inf in `features`",
         lambda d: _load_mdp(_mdp(d, features=lambda f: np.where(f > 0, np.inf, f)))),
    # imported text sequences
    Case("imported text sequence", "file missing", lambda d: _import([d / "seq.txt"])),
    Case("imported text sequence", "empty file", lambda d: _import([_text(d, "seq.txt", "# only a comment\n\n")])),
    Case("imported text sequence", "not a number", lambda d: _import([_text(d, "seq.txt", "1 2\n3 x\n")])),
    Case("imported text sequence", "empty cell", lambda d: _import([_text(d, "seq.txt", "1,,2\n")])),
    Case("imported text sequence", "ragged rows", lambda d: _import([_text(d, "seq.txt", "1 2\n3 4 5\n")])),
    Case("imported text sequence", "NaN or inf value", lambda d: _import([_text(d, "seq.txt", "1 2\n3 inf\n")])),
    Case("imported text sequence", "files of different widths",
         lambda d: _import([_text(d, "a.txt", "1 2\n"), _text(d, "b.txt", "1 2 3\n")])),
    Case("imported text sequence", "binary file", lambda d: _import([_text(d, "seq.txt", b"\x89PNG\xff\xfe\x00")])),
    Case("imported text sequence", "labels: wrong number of lines",
         lambda d: _import([_text(d, "a.txt", "1\n2\n")], _text(d, "labels.txt", "0 0\n1 1\n"))),
    Case("imported text sequence", "labels: wrong length",
         lambda d: _import([_text(d, "a.txt", "1\n2\n")], _text(d, "labels.txt", "0 0 1\n"))),
    Case("imported text sequence", "labels: not an integer",
         lambda d: _import([_text(d, "a.txt", "1\n2\n")], _text(d, "labels.txt", "0 1.5\n"))),
    Case("imported text sequence", "labels: negative",
         lambda d: _import([_text(d, "a.txt", "1\n2\n")], _text(d, "labels.txt", "0 -1\n"))),
    # TOML configs
    Case("TOML config", "file missing", lambda d: _toml_missing(d)),
    Case("TOML config", "not TOML", lambda d: _toml(d, "chains = \n")),
    Case("TOML config", "unknown option", lambda d: _toml(d, 'colour = "red"\n')),
    Case("TOML config", "wrong type", lambda d: _toml(d, 'chains = "2"\n')),
    Case("TOML config", "NaN seconds", lambda d: _toml(d, "checkpoint_every = nan\n")),
    Case("TOML config", "unknown emission", lambda d: _toml(d, 'emission = "lds"\n')),
    Case("TOML config", "truncation too small", lambda d: _toml(d, "num_modes = 1\n")),
    Case("TOML config", "bad annealing range", lambda d: _toml(d, "anneal = [10, 5]\n")),
    Case("TOML config", "unknown emission option", lambda d: _run(d, emission_options={"temperature": 2.0})),
    Case("TOML config", "AR prior degrees of freedom `nu` <= D + 1",
         lambda d: _run(d, emission_options={"nu": 3.0})),
    Case("TOML config", "unknown precision", lambda d: _toml(d, 'precision = "float16"\n')),
    Case("TOML config", "bad emission option value",
         lambda d: _run(d, _discrete(d), emission="irl", mdp=str(_mdp(d)), emission_options={"tau": -1.0})),
    # command-line flags
    Case("command line", "a flag's value of the wrong type", _cli_case("run", "x.nc", "--chains", "two", "--out", "r")),
    Case("command line", "`--chains 0`", _cli_case("run", _demos, "--chains", "0", "--out", lambda d: d / "r")),
    Case("command line", "no demonstrations", _cli_case("run", "--out", "r")),
    Case("command line", "no `--out`", _cli_case("run", "x.nc")),
    Case("command line", "unknown domain to simulate", _cli_case("simulate", "boatyard", "--out", "x.nc")),
    Case("command line", "negative switch probability",
         _cli_case("simulate", "highway", "--switch-prob", "-0.1", "--out", lambda d: d / "x.nc")),
    Case("command line", "`npbrs simulate --param` naming no parameter of the domain",
         _cli_case("simulate", "drinks", "--param", "planner=deep", "--out", lambda d: d / "x.nc")),
    Case("command line", "report of a folder that is not a run", _cli_case("report", lambda d: d)),
    # Gymnasium recordings and Minari datasets (the gym extra)
    Case("Gymnasium recording", "unknown environment id",
         _cli_case("record", "NoSuchEnv-v0", "--policies", lambda d: _policies(d), "--out", "x.nc")),
    Case("Gymnasium recording", "policies that cannot be imported",
         _cli_case("record", "CartPole-v1", "--policies", "no_such_module:SKILLS", "--out", "x.nc")),
    Case("Gymnasium recording", "a continuous action space", lambda d: _record("Pendulum-v1", {"zero": lambda o: 0})),
    Case("Gymnasium recording", "a policy's action outside the action space",
         lambda d: _record("CartPole-v1", {"push": lambda o: 2})),
    Case("Gymnasium recording", "image observations", lambda d: _image_space()),
    Case("Minari dataset", "not on disk", lambda d: _minari(d, None)),
    Case("Minari dataset", "continuous actions", lambda d: _minari(d, "Pendulum-v1")),
    # run directories and output
    Case("run directory", "exists and is not empty", lambda d: (_finished_run(d), _run(d))),
    Case("run directory", "cannot be created (a file is in the way)",
         lambda d: _run_into(d, _text(d, "blocker", "") / "run")),
    Case("run directory", "`--resume` of a folder that is not a run", lambda d: _resume(d)),
    Case("run directory", "`--resume` with a corrupt checkpoint", lambda d: _resume(_corrupt_checkpoint(d))),
    Case("run directory", "demonstrations written into a missing folder",
         lambda d: _save(d / "no" / "such" / "folder" / "demos.nc")),
    # Python API arguments
    Case("Python API", "`make_demonstrations` with inconsistent lengths", lambda d: _make_inconsistent()),
    Case("Python API", "`validate_demonstrations` of a non-Dataset", lambda d: _validate_non_dataset()),
    Case("Python API", "`RunConfig` with a wrong type", lambda d: _runconfig_bad_type()),
    Case("Python API", "`get_domain` of an unknown name", lambda d: _get_domain("boatyard")),
    Case("Python API", "`import_sequences` of one path instead of a list", lambda d: _import("seq.txt")),
    Case("Python API", "`run` of something that is not a RunConfig", lambda d: _run_not_config(d)),
    Case("Python API", "`validate_mdp` with mismatched shapes", lambda d: _validate_mdp_mismatch()),
    # held-out demonstrations (npbrs evaluate RUN --demos FILE, npbrs run --holdout FILE)
    Case("held-out demonstrations", "another state dimension than the run's",
         _cli_case("evaluate", lambda d: _ar_run(d), "--demos", lambda d: _demos(d, state=(
             ("trajectory", "time", "state_dim"), np.zeros((2, 6, 3))), name="held.nc"))),
    Case("held-out demonstrations", "an action the run's model does not have",
         lambda d: _evaluate(_irl_run(d), _discrete(d, action=np.array([[1, 7, 0, 3]]), name="held.nc"))),
    Case("held-out demonstrations", "missing the variable the run's model reads (`state_index`)",
         lambda d: _evaluate(_irl_run(d), _demos(d, name="held.nc"))),
    Case("held-out demonstrations", "from another domain than the run's",
         lambda d: _evaluate(_irl_run(d), _held_with_attrs(d, domain="highway"))),
    Case("held-out demonstrations", "`--tolerance` below 0",
         _cli_case("evaluate", lambda d: _ar_run(d), "--demos", lambda d: _demos(d, name="held.nc"), "--tolerance", "-1")),
    Case("held-out demonstrations", "`npbrs evaluate` of a folder that is not a run",
         _cli_case("evaluate", lambda d: d, "--demos", lambda d: _demos(d))),
    Case("noisy demonstrators", "`--epsilon` outside [0, 1]",
         _cli_case("simulate", "highway", "--trajectories", "1", "--length", "5", "--epsilon", "1.5", "--out", "x.nc")),
    Case("noisy demonstrators", "`--temperature` not positive",
         _cli_case("simulate", "boat", "--trajectories", "1", "--length", "5", "--temperature", "0", "--out", "x.nc")),
    Case("noisy demonstrators", "`--distractors` below 0",
         _cli_case("simulate", "arm", "--trajectories", "1", "--distractors", "-2", "--out", "x.nc")),
    Case("run options", "`--discount` with the ar emission",
         _cli_case("run", lambda d: _demos(d), "--emission", "ar", "--discount", "0.9", "--out", "r")),
    Case("run options", "`--min-duration` 0",
         _cli_case("run", lambda d: _demos(d), "--emission", "ar", "--min-duration", "0", "--out", "r")),
    Case("run options", "`--min-duration` longer than every sequence",
         lambda d: _run(d, emission="ar", min_duration=9)),
]


def _fake_run(d: Path, cfg: dict, z, mask, theta: dict) -> Path:
    """A finished run directory as the driver writes it (config, two thinned draws, gamma and kappa), without
    running the sampler: what the held-out cases evaluate."""
    run = d / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"chains": 1, "num_modes": 3, "z_thin": 1, **cfg}))
    zs = np.broadcast_to(np.asarray(z, np.int32), (1, 2) + np.shape(z)).copy()
    zds = xr.Dataset({"z": (("chain", "zdraw", "trajectory", "time"), zs), "mask": (("trajectory", "time"), mask)},
                     attrs={"z_thin": 1, "time_offset": 0})
    for name, arr in theta.items():
        arr = np.broadcast_to(arr, (1, 2) + np.shape(arr)).copy()
        zds[f"theta_{name}"] = (("chain", "thetadraw") + tuple(f"{name}_dim{i}" for i in range(arr.ndim - 2)), arr)
    zds.to_netcdf(run / "z_draws.nc", engine="h5netcdf")
    post = xr.Dataset({"gamma": (("chain", "draw"), np.ones((1, 2))), "kappa": (("chain", "draw"), np.ones((1, 2)))})
    xr.DataTree.from_dict({"posterior": post}).to_netcdf(run / "draws.nc", engine="h5netcdf")
    return run


def _ar_run(d: Path) -> Path:
    _demos(d)
    theta = {"A": np.stack([np.eye(2)] * 3), "Sigma": np.stack([np.eye(2)] * 3)}
    return _fake_run(d, {"demos": "demos.nc", "emission": "ar"}, np.zeros((2, 5), int),
                     np.array([[True] * 5, [True] * 3 + [False] * 2]), theta)


def _irl_run(d: Path) -> Path:
    _discrete(d)
    _mdp(d)
    theta = {"w": np.zeros((3, 9)), "tau": np.ones(3)}
    return _fake_run(d, {"demos": "grid_demos.nc", "emission": "irl", "mdp": "mdp.nc"}, np.zeros((1, 4), int),
                     np.ones((1, 4), bool), theta)


def _held_with_attrs(d: Path, **attrs) -> Path:
    path = _discrete(d, name="held.nc")
    ds = xr.load_dataset(path, engine="h5netcdf").assign_attrs(**attrs)
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _evaluate(run: Path, demos: Path):
    from npbrs.analysis.heldout import evaluate_heldout

    return evaluate_heldout(run, demos)


def _pointmass(d: Path, length: int | None = None, **change) -> Path:
    """Point-mass demonstrations (tests/pointmass.py: no domain attribute), variables changed by functions."""
    from pointmass import simulate

    ds = simulate(2, 30, seed=0)
    if length is not None:
        ds = ds.isel(trajectory=[0], time=slice(0, length)).assign(length=("trajectory", np.array([length])))
    for name, fn in change.items():
        values = fn(ds[name].values)
        ds = ds.drop_vars([name] + (["state_dim"] if name == "state" else []))
        ds[name] = (("trajectory", "time", "state_dim") if values.ndim == 3 else ("trajectory", "time"), values)
    path = d / "demos.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _nan_features(d: Path) -> str:
    """A user's feature module in ``d`` whose function returns NaN for the last state it is given."""
    (d / "catalogue_nan_features.py").write_text(
        "import numpy as np\n\n\ndef phi(states):\n    out = np.array(states)\n    out[-1, 0] = np.nan\n"
        "    return out\n")
    if str(d) not in sys.path:
        sys.path.insert(0, str(d))
    sys.modules.pop("catalogue_nan_features", None)
    return "catalogue_nan_features:phi"


def _discrete_features(d: Path) -> Path:
    states = np.array([[0, 1, 2, 1] * 6])
    phi = np.stack([states, 2 * states], -1).astype(float)
    phi[0, 3, 0] = 7.0
    ds = xr.Dataset({"state_index": (("trajectory", "time"), states),
                     "action": (("trajectory", "time"), np.zeros_like(states)),
                     "features": (("trajectory", "time", "feature"), phi),
                     "length": ("trajectory", np.array([24]))})
    path = d / "grid_demos.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _hanging(d: Path):
    import npbrs.io as npbrs_io

    path = d / "demos.nc"
    path.write_bytes((REPO / "tests" / "data" / "hanging_attribute.nc").read_bytes())
    saved, npbrs_io.READ_TIMEOUT = npbrs_io.READ_TIMEOUT, 2.0
    try:
        return _load(path)
    finally:
        npbrs_io.READ_TIMEOUT = saved


def _load(path):
    from npbrs.io import load_demonstrations

    return load_demonstrations(path)


def _load_mdp(path):
    from npbrs.domains.tabular import load_mdp

    return load_mdp(path)


def _mdp_negative_branch(d: Path) -> Path:
    """A slippery gridworld whose first (state, action) row has one negative branch (still summing to 1)."""
    from npbrs.domains.tabular import gridworld

    mdp = gridworld(3, slip=0.2)
    prob = np.array(mdp.prob)
    prob[0, 0, 1] += prob[0, 0, 0] + 0.1
    prob[0, 0, 0] = -0.1
    path = d / "mdp.nc"
    xr.Dataset({"next_state": (("state", "action", "branch"), np.array(mdp.next_state)),
                "prob": (("state", "action", "branch"), prob),
                "features": (("state", "feature"), np.array(mdp.features))}).to_netcdf(path, engine="h5netcdf")
    return path


def _discrete_with_attrs(d: Path, **attrs) -> Path:
    path = _discrete(d)
    ds = xr.load_dataset(path, engine="h5netcdf").assign_attrs(**attrs)
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def _import(files, labels=None):
    from npbrs.io import import_sequences

    return import_sequences(files, labels_file=labels)


def _toml_missing(d: Path):
    from npbrs.inference.run import load_config

    return load_config(d / "none.toml")


def _run_into(d: Path, out: Path):
    from npbrs.inference.run import RunConfig, run

    return run(RunConfig(demos=str(_demos(d)), chains=1, sweeps=1, num_modes=3), out, progress=False)


def _resume(d: Path):
    from npbrs.inference.run import resume

    return resume(d, progress=False)


def _corrupt_checkpoint(d: Path) -> Path:
    out = d / "run"
    out.mkdir()
    cfg = {"demos": str(_demos(d)), "chains": 1, "sweeps": 2, "num_modes": 3}
    (out / "config.json").write_text(json.dumps(cfg))
    (out / "checkpoint.npz").write_bytes(b"PK\x03\x04 truncated")
    return out


def _save(path: Path):
    from npbrs.io import make_demonstrations, save_demonstrations

    return save_demonstrations(make_demonstrations(state=[np.zeros((3, 1))]), path)


def _make_inconsistent():
    from npbrs.io import make_demonstrations

    return make_demonstrations(state_index=[np.array([0, 1, 2])], action=[np.array([0, 1])])


def _validate_non_dataset():
    from npbrs.io import validate_demonstrations

    return validate_demonstrations({"state": [1, 2]}, source="my_data")


def _runconfig_bad_type():
    from npbrs.inference.run import RunConfig

    return RunConfig(demos="d.nc", sweeps=10.5).validate()


def _run_not_config(d: Path):
    from npbrs.inference.run import run

    return run({"demos": "d.nc"}, d / "run", progress=False)


def _get_domain(name):
    from npbrs.domains import get_domain

    return get_domain(name)


def _validate_mdp_mismatch():
    from npbrs.domains.tabular import TabularMDP, validate_mdp

    return validate_mdp(TabularMDP(np.zeros((2, 2, 1), np.int64), np.ones((2, 2, 2)) / 2, np.zeros((2, 3))))


def mask_library_numbers(message: str) -> str:
    """``message`` with the numbers that a library's own text carries (HDF5's ``eof = 2832``, ``stored_eof =
    8496``: byte counts that vary with the HDF5 build and the file's layout) shown as N, so that the document
    does not change from one machine to another. npbrs's own part of the message is kept as it is."""
    start = min((i for i in (message.find("OSError: "), message.find("[Errno")) if i >= 0), default=-1)
    if start < 0:
        return message
    return message[:start] + re.sub(r"(\w) = \d+", r"\1 = N", message[start:])


def run_case(case: Case, folder: Path) -> tuple[str, str]:
    """Run one case in ``folder``; (error type, message with ``folder`` shown as DIR). Raises AssertionError if
    the case does not end with a user error."""
    from npbrs.errors import NpbrsError

    folder.mkdir(parents=True, exist_ok=True)
    cwd = os.getcwd()
    os.chdir(folder)  # relative paths of the command-line cases land here
    try:
        case.call(folder)
    except (NpbrsError, CommandLineError) as err:
        kind = "stderr, exit status 2" if isinstance(err, CommandLineError) else type(err).__name__
        message = str(err).replace(str(folder.resolve()), "DIR").replace(str(folder), "DIR")
        return kind, mask_library_numbers(message)
    except Exception as err:  # noqa: BLE001
        raise AssertionError(f"{case.area} / {case.bad}: {type(err).__name__} instead of a user error: {err}") from err
    finally:
        os.chdir(cwd)
    raise AssertionError(f"{case.area} / {case.bad}: no error")


def render(results: list[tuple[Case, str, str]]) -> str:
    lines = [
        "# Errors: every bad input and its message",
        "",
        "npbrs checks everything a user gives it and stops with one message that names the file, the variable,",
        "the position and the problem. The command line prints `npbrs: error: MESSAGE` on stderr and exits with",
        "status 2, without a Python traceback; from Python the same message comes as `npbrs.errors.InputError`",
        "(bad data or files) or `npbrs.errors.ConfigError` (bad options), both subclasses of `ValueError`. A run",
        "whose every chain went non-finite ends with `NumericalError`, and so does an exact run (an emission that",
        "samples its parameters exactly, such as `ar`, without annealing) in which any chain went non-finite,",
        "unless `--drop-failed-chains` (option `drop_failed_chains`) is given: then, as always for point fits and",
        "annealed runs, such a chain is frozen and reported in `summary.json` (`failed_chains`) and on the command",
        "line, and the outputs hold the healthy chains. `npbrs run --resume RUN --drop-failed-chains` writes them",
        "for a finished run that failed so, without sampling again. A run that finished sampling is never lost to",
        "its evaluation: a failing evaluation is a warning in `summary.json` (`evaluation_error`).",
        "",
        "This table is produced by running each case (`tests/error_catalog.py`; `tests/test_errors_doc.py`",
        "checks that it is current). `DIR` stands for the folder the files are in.",
        "",
        "| input | bad input | error | message |",
        "|---|---|---|---|",
    ]
    for case, kind, message in results:
        cell = message.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {case.area} | {case.bad} | {kind} | {cell} |")
    return "\n".join(lines) + "\n"


def generate(root: Path) -> str:
    results = []
    for n, case in enumerate(CASES):
        kind, message = run_case(case, root / f"case{n:02d}")
        results.append((case, kind, message))
    return render(results)


if __name__ == "__main__":
    import tempfile

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    sys.path.insert(0, str(REPO))
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401

    with tempfile.TemporaryDirectory() as tmp:
        DOC.write_text(generate(Path(tmp) / "cases"))
    print(f"wrote {DOC}")
