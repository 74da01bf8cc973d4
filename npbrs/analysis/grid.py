"""A grid of runs on Ray: variants x seeds of :func:`npbrs.analysis.stage.run` (the run and its evaluation),
gathered in one folder, ready for ``npbrs compare``.

(A grid, not :func:`npbrs.inference.sampler.sweep`, one iteration of the MCMC sampler; the command that runs
a grid is ``npbrs sweep``, as in a parameter sweep.)

``npbrs sweep DEMOS --variants grid.toml --seed 0 --seed 1 --out runs/grid`` runs every (variant, seed) pair as
one Ray task and writes each run directory to ``runs/grid/<variant>_s<seed>/``, ready for
``npbrs compare runs/grid/*``. Ray is local by default (``ray.init`` on this machine, one CPU per chain); given
``--address`` (e.g. ``auto`` or ``ray://head:10001``) the tasks go to that cluster.

Nothing assumes a shared file system: the driver ships the demonstrations (and the tabular MDP, if one is
named) to the tasks as bytes, each task runs into a private temporary directory on its own node, and
returns the files of its run directory, which the driver writes under ``--out``. A run that fails
(bad input, a crash of its worker) is reported with its error and does not stop the others.

The variants file is TOML: an optional ``[base]`` table of :class:`~npbrs.inference.run.RunConfig` options
shared by all runs, and one table per variant under ``[variants.NAME]`` with the options that differ::

    [base]
    sweeps = 300
    chains = 1

    [variants.npbrs]
    emission = "irl"

    [variants.subgoal]
    emission = "subgoal"

Options given on the command line (``--chains``, ``--sweeps``, ``--time-limit``) override both.
Inside a task, XLA sees one host device per CPU the task holds, so a task's chains run in parallel.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import tempfile
import time
import tomllib
import warnings
from pathlib import Path

from npbrs.errors import ConfigError, InputError

__all__ = ["load_variants", "run_grid", "run_task"]

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def load_variants(path) -> tuple[dict, dict[str, dict]]:
    """(base options, {variant name: options}) from a variants TOML file, checked against RunConfig."""
    from npbrs.inference.run import RunConfig

    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such variants file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    extra = sorted(set(raw) - {"base", "variants"})
    if extra:
        raise ConfigError(f"{path}: unknown table(s) {', '.join(extra)}; expected [base] and [variants.NAME]")
    base = raw.get("base", {})
    variants = raw.get("variants", {})
    if not isinstance(variants, dict) or not variants:
        raise ConfigError(f"{path}: no variants; add at least one [variants.NAME] table")
    known = {f.name for f in dataclasses.fields(RunConfig)} - {"demos", "seed"}
    for where, table in [("base", base)] + [(f"variants.{k}", v) for k, v in variants.items()]:
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{where}] must be a table of options")
        unknown = sorted(set(table) - known)
        if unknown:
            raise ConfigError(f"{path}: [{where}] has unknown option(s) {', '.join(unknown)} "
                              f"('demos' and 'seed' come from the command line); known: {', '.join(sorted(known))}")
    for name in variants:
        if not _NAME.match(name):
            raise ConfigError(f"{path}: variant name {name!r} must use only letters, digits, '_', '-' and '.'")
    return base, variants


def run_task(demos_bytes: bytes, mdp_bytes: bytes | None, options: dict, names: dict | None = None) -> dict:
    """One run in a private temporary directory; returns {"summary", "files": {name: bytes}} or {"error"}.

    Called inside a Ray worker (and directly by tests): sets up JAX for the CPUs the worker holds before
    importing it, so it must run in a process that has not imported JAX with other settings. ``names``
    ({"demos": ..., "mdp": ...}) are the driver's file names, which error messages show instead of the copies.
    """
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices=None)  # the task's XLA_FLAGS come with it (runtime_env, see _run_on_ray)
    configure_jax()
    import numpyro  # noqa: F401  (before arviz)

    from npbrs.analysis.stage import RunConfig, run
    from npbrs.errors import NpbrsError

    with tempfile.TemporaryDirectory(prefix="npbrs-task-") as tmp:
        tmp = Path(tmp)
        (tmp / "demos.nc").write_bytes(demos_bytes)
        opts = dict(options, demos=str(tmp / "demos.nc"))
        if mdp_bytes is not None:
            (tmp / "mdp.nc").write_bytes(mdp_bytes)
            opts["mdp"] = str(tmp / "mdp.nc")
        out = tmp / "run"
        try:
            summary = run(RunConfig(**opts), out, progress=False)
        except NpbrsError as exc:
            message = str(exc)
            for key, name in (names or {}).items():
                if name:
                    message = message.replace(str(tmp / f"{key}.nc"), name)
            return {"error": message}
        files = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}
    return {"summary": summary, "files": files}


def run_grid(demos, out, variants: dict[str, dict], seeds, base: dict | None = None, mdp=None,
             address: str | None = None, overrides: dict | None = None, overwrite: bool = False,
             num_cpus: int | None = None, echo=print) -> dict:
    """Run every (variant, seed) on Ray and gather the run directories under ``out``.

    Parameters
    ----------
    demos : demonstrations netCDF file (read here and shipped to the tasks)
    out : folder of the gathered run directories, ``<variant>_s<seed>/``, and ``sweep.json``
    variants : {name: RunConfig options}; base : options shared by all; overrides : options over both
    seeds : random seeds, one run per variant and seed
    mdp : tabular MDP netCDF for the discrete emissions (shipped like the demonstrations)
    address : a Ray cluster's address; None starts Ray on this machine
    num_cpus : CPUs of the local Ray (default: all); ignored with an address

    Returns the index written to ``out/sweep.json``: every run's directory, options, summary or error.
    """
    from npbrs.inference.run import RunConfig

    try:
        import ray
    except ImportError:
        raise ConfigError("npbrs sweep needs Ray: pip install 'npbrs[ray]'") from None
    base, overrides = dict(base or {}), dict(overrides or {})
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("no seeds given")
    if not variants:
        raise ConfigError("no variants given")
    demos, out = Path(demos), Path(out)
    try:
        demos_bytes = demos.read_bytes()
    except OSError as exc:
        raise InputError(f"{demos}: cannot read the demonstrations ({exc.strerror})") from None
    mdp_bytes = None
    if mdp is not None:
        try:
            mdp_bytes = Path(mdp).read_bytes()
        except OSError as exc:
            raise InputError(f"{mdp}: cannot read the MDP ({exc.strerror})") from None
    jobs = []
    for name, opts in variants.items():
        for seed in seeds:
            options = {**base, **opts, **overrides, "seed": seed}
            try:
                RunConfig(**options).validate()
            except TypeError as exc:
                raise ConfigError(f"variant {name!r}: {exc}") from None
            jobs.append((f"{name}_s{seed}", name, options))
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ConfigError(f"{out}: folder exists and is not empty; use --overwrite")
    out.mkdir(parents=True, exist_ok=True)

    with warnings.catch_warnings():
        # Ray starts its processes by fork + exec; JAX's fork warning (a deadlock risk for a fork without
        # exec) does not apply to them
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        index = _run_on_ray(ray, jobs, demos, mdp, demos_bytes, mdp_bytes, out, address, num_cpus, echo)
    (out / "sweep.json").write_text(json.dumps(index, indent=2))
    return index


def _run_on_ray(ray, jobs, demos, mdp, demos_bytes, mdp_bytes, out, address, num_cpus, echo):
    from npbrs._jaxsetup import xla_flags
    from npbrs.inference import rundir
    from npbrs.inference.run import RunConfig

    started_here = not ray.is_initialized()
    if started_here:
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address is None:
            ray.init(num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    t0 = time.time()
    try:
        pending = {}
        demos_ref = ray.put(demos_bytes)
        mdp_ref = ray.put(mdp_bytes)
        for run_name, variant, options in jobs:
            chains = int(options.get("chains", RunConfig().chains))
            # the driver's own XLA flags travel with the task (an optimisation level, say), with the worker's
            # host device count set for its chains
            env = {"JAX_PLATFORMS": "cpu",
                   "XLA_FLAGS": xla_flags(os.environ.get("XLA_FLAGS", ""), devices=chains, replace_devices=True)}
            if os.environ.get("NPBRS_CACHE_DIR"):
                env["NPBRS_CACHE_DIR"] = os.environ["NPBRS_CACHE_DIR"]
            task = ray.remote(num_cpus=chains, max_retries=0, runtime_env={"env_vars": env})(run_task)
            names = {"demos": str(demos), "mdp": None if mdp is None else str(mdp)}
            pending[task.remote(demos_ref, mdp_ref, options, names)] = (run_name, variant, options)
        index = {"demos": str(demos), "seeds": sorted({o["seed"] for _, _, o in jobs}), "runs": {}}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            run_name, variant, options = pending.pop(ref)
            entry = {"variant": variant, "options": options, "dir": run_name}
            try:
                result = ray.get(ref)
            except Exception as exc:  # a crashed worker or an unexpected error inside the task
                result = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
            if "error" in result:
                entry["error"] = result["error"]
                echo(f"{run_name}: failed: {result['error']}")
            else:
                target = out / run_name
                if target.exists():
                    for p in target.iterdir():
                        p.unlink()
                target.mkdir(exist_ok=True)
                rundir.write_files(target, result["files"])
                # the task ran on a private copy: name the driver's files, for npbrs compare and --resume
                cfg = rundir.read_config_json(target)
                cfg["demos"] = str(demos.resolve())
                cfg["mdp"] = str(Path(mdp).resolve()) if mdp is not None else None
                rundir.write_config_json(target, cfg)
                entry["summary"] = result["summary"]
                s = result["summary"]
                echo(f"{run_name}: {s['sweeps']} sweeps in {s['wall_s']:.1f} s" +
                     (f", hamming {s['hamming']:.3f}" if "hamming" in s else ""))
            index["runs"][run_name] = entry
    finally:
        if started_here:
            ray.shutdown()
    index["wall_s"] = round(time.time() - t0, 3)
    index["runs"] = dict(sorted(index["runs"].items()))
    return index
