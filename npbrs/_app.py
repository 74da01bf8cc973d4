"""The typer application behind ``npbrs`` (see :mod:`npbrs.cli` for the entry point)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from npbrs.errors import ConfigError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Discover the skills hidden in unstructured demonstrations (NPBRS on JAX).")

__all__ = ["app"]


@app.command("import")
def import_cmd(
    seq_files: Optional[list[Path]] = typer.Argument(None, help="one text file per sequence, a row of numbers per step"),
    labels: Optional[Path] = typer.Option(None, "--labels", help="one line of integer labels per sequence"),
    minari: Optional[str] = typer.Option(
        None, "--minari", help="a local Minari dataset instead: its directory, or its id under $MINARI_DATASETS_PATH "
                               "(default ~/.minari/datasets); nothing is downloaded"),
    out: Path = typer.Option(..., "--out", help="demonstrations netCDF file to write"),
):
    """Convert users' own time series (text files), or a local Minari dataset, into a demonstrations file."""
    if minari is not None:
        if seq_files or labels is not None:
            raise ConfigError("--minari reads a Minari dataset: give no sequence files nor --labels with it")
        from npbrs.domains.minari import import_minari

        ds = import_minari(minari, out=str(out))
        typer.echo(f"wrote {out}: {ds.sizes['trajectory']} episodes of {ds.attrs['dataset_id']}, "
                   f"{int(ds['length'].sum())} steps, {ds.sizes['state_dim']} state dimensions, "
                   f"{ds.attrs['num_actions']} actions")
        return
    if not seq_files:
        raise ConfigError("no sequence files given (SEQ_FILE..., or --minari DATASET)")
    from npbrs.io import import_sequences

    ds = import_sequences([str(p) for p in seq_files], labels_file=str(labels) if labels else None, out=str(out))
    typer.echo(f"wrote {out}: {ds.sizes['trajectory']} sequences, {int(ds['length'].sum())} steps, "
               f"{ds.sizes['state_dim']} dimensions")


@app.command()
def record(
    env_id: str = typer.Argument(..., help="a Gymnasium environment id (or module:EnvId) with a discrete action space"),
    policies: str = typer.Option(..., "--policies",
                                 help="package.module:name, a mapping of skill names to policy(observation) -> action"),
    out: Path = typer.Option(..., "--out", help="demonstrations netCDF file to write"),
    trajectories: int = typer.Option(16, "--trajectories", help="number of episodes"),
    length: int = typer.Option(200, "--length", help="most steps per episode (an episode the environment ends is shorter)"),
    switch_prob: float = typer.Option(0.02, "--switch-prob", help="per-step chance of switching skill"),
    seed: int = typer.Option(0, "--seed"),
    env_kwargs: Optional[str] = typer.Option(None, "--env-kwargs",
                                             help='JSON object of gymnasium.make keyword arguments, e.g. \'{"config": {...}}\''),
):
    """Record demonstrations from a Gymnasium environment driven by labelled skill policies (extra 'gym')."""
    from npbrs.domains.gym import load_policies, make_env
    from npbrs.domains.gym import record as record_env
    from npbrs.io import save_demonstrations

    kwargs = {}
    if env_kwargs is not None:
        try:
            kwargs = json.loads(env_kwargs)
        except json.JSONDecodeError as err:
            raise ConfigError(f"--env-kwargs: not JSON ({err})") from None
        if not isinstance(kwargs, dict):
            raise ConfigError(f"--env-kwargs: expected a JSON object, got {type(kwargs).__name__}")
    table = load_policies(policies)  # first: importing the user's module may register the environment
    env = make_env(env_id, kwargs)
    try:
        ds = record_env(env, table, trajectories, length, switch_prob, seed)
    finally:
        env.close()
    ds.attrs["env_id"] = env_id
    ds.attrs["env_kwargs"] = json.dumps(kwargs, sort_keys=True)
    ds.attrs["policies"] = policies
    save_demonstrations(ds, out)
    typer.echo(f"wrote {out}: {ds.sizes['trajectory']} episodes of {env_id}, {int(ds['length'].sum())} steps "
               f"({int(ds['length'].min())}-{int(ds['length'].max())} per episode), "
               f"{ds.sizes['state_dim']} state dimensions, skills {ds.attrs['skill_names']}")


@app.command()
def simulate(
    domain: str = typer.Argument(..., help="highway, quadcopter, highway_continuous, boat, arm or drinks"),
    trajectories: Optional[int] = typer.Option(
        None, "--trajectories", help="number of demonstrations  [default: 16; arm 8; drinks: its 8 recipes' demos]"),
    length: int = typer.Option(500, "--length", help="steps per demonstration"),
    switch_prob: float = typer.Option(0.02, "--switch-prob", help="per-step chance of switching skill"),
    seed: int = typer.Option(0, "--seed"),
    epsilon: float = typer.Option(0.0, "--epsilon", help="a uniformly random action with this probability per step"),
    temperature: Optional[float] = typer.Option(
        None, "--temperature", help="Boltzmann experts exp(Q/T) instead of greedy ones  [default: greedy]"),
    distractors: int = typer.Option(0, "--distractors",
                                    help="extra reward features the true rewards do not use, written into the file"),
    param: Optional[list[str]] = typer.Option(
        None, "--param", help="NAME=VALUE: a domain parameter (a JSON value, else text), repeatable; e.g. drinks "
                              "depth=3 for a teleoperator planning deeper than the rhirl emission"),
    out: Path = typer.Option(..., "--out", help="demonstrations netCDF file to write"),
):
    """Simulate experts switching between the true skills of a domain.

    The arm and drinks domains switch at goal locations instead (the task's plan; --switch-prob is not
    used) and --length is the most steps a demonstration keeps. --epsilon, --temperature and --distractors
    make noisy or misspecified demonstrators in every domain (the world is the one --seed gives without them);
    --param sets the domain's own parameters (written into the file's domain_params)."""
    from npbrs.domains import get_domain
    from npbrs.io import save_demonstrations

    dom = get_domain(domain, _domain_params(param or []))
    ds = dom.simulate_demonstrations(trajectories, length, switch_prob, seed, epsilon=epsilon,
                                     temperature=temperature, distractors=distractors)
    save_demonstrations(ds, out)
    typer.echo(f"wrote {out}: {dom.describe_demonstrations(ds)}")


def _domain_params(items: list[str]) -> dict | None:
    """``--param NAME=VALUE`` items as a mapping (VALUE read as JSON, else kept as text); None when there are none."""
    params = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"--param {item!r}: expected NAME=VALUE, e.g. --param depth=3")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        params[name.strip()] = tuple(value) if isinstance(value, list) else value
    return params or None


@app.command()
def run(
    demos: Optional[Path] = typer.Argument(None, help="demonstrations netCDF file"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file of options (flags override it)"),
    emission: Optional[str] = typer.Option(None, "--emission",
                                           help="ar | irl | subgoal | single | rhirl  [default: ar]"),
    mdp: Optional[Path] = typer.Option(None, "--mdp", help="tabular MDP netCDF (discrete domains)"),
    dynamics: Optional[str] = typer.Option(None, "--dynamics", help="true | learned  [default: true]"),
    chains: Optional[int] = typer.Option(None, "--chains", help="number of chains  [default: one per CPU core]"),
    sweeps: Optional[int] = typer.Option(
        None, "--sweeps", help="sweeps per chain  [default: 200; with --time-limit, as many as fit in the time]"),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="seconds, compile included"),
    seed: Optional[int] = typer.Option(None, "--seed", help="random seed  [default: 0]"),
    num_modes: Optional[int] = typer.Option(None, "--num-modes", help="truncation K  [default: 20]"),
    features: Optional[str] = typer.Option(
        None, "--features", help="reward features of demonstrations without a domain or --mdp: auto | rbf | onehot | "
                                 "package.module:function  [default: auto]"),
    num_features: Optional[int] = typer.Option(
        None, "--num-features", help="radial basis functions of continuous demonstrations  [default: 0, automatic: "
                                      "min(16, max(4, 2 x state_dim))]"),
    discount: Optional[float] = typer.Option(
        None, "--discount", help="the reward emissions' planner discount (may differ from the demonstrator's)  "
                                 "[default: the emission's, 0.95]"),
    holdout: Optional[Path] = typer.Option(
        None, "--holdout", help="held-out demonstrations scored at the end (heldout.json; a failure only warns)"),
    init: Optional[str] = typer.Option(
        None, "--init", help="where the chains start: auto (agglomerative for ar, fitted for irl, subgoal and rhirl, "
                             "unique for single) | agglomerative | fitted | unique  [default: auto]"),
    min_duration: Optional[int] = typer.Option(
        None, "--min-duration", help="the shortest behaviour in steps (a skill, once entered, is kept this long; "
                                     "a longer minimum makes the sweep slower)  [default: 1, none]"),
    init_spread: Optional[str] = typer.Option(
        None, "--init-spread", help="overdispersed (every chain from its own start, chain 0 from the usual one) | "
                                    "same (every chain from one start)  [default: overdispersed]"),
    out: Optional[Path] = typer.Option(None, "--out", help="run directory"),
    resume: Optional[Path] = typer.Option(None, "--resume", help="continue the run in this directory"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing run directory"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    drop_failed_chains: bool = typer.Option(
        False, "--drop-failed-chains", help="leave chains that go non-finite out of the outputs (with a warning) "
                                            "instead of failing an exact run; with --resume, also for a finished run"),
):
    """Run C chains of the BP-AR-HMM sampler and write the run directory."""
    from npbrs.analysis.stage import resume as resume_run
    from npbrs.analysis.stage import run as run_chains
    from npbrs.inference.config import RunConfig, load_config

    if resume is not None:
        summary = resume_run(resume, progress=not quiet, sweeps=sweeps, drop_failed_chains=drop_failed_chains or None)
        _print_summary(resume, summary)
        return
    cfg = load_config(config) if config else RunConfig()
    overrides = dict(emission=emission, dynamics=dynamics, chains=chains, sweeps=sweeps, time_limit=time_limit,
                     seed=seed, num_modes=num_modes, features=features, num_features=num_features,
                     discount=discount, holdout=None if holdout is None else str(holdout), init=init,
                     init_spread=init_spread, min_duration=min_duration)
    for k, v in overrides.items():
        if v is not None:
            setattr(cfg, k, v)
    if demos is not None:
        cfg.demos = str(demos)
    if mdp is not None:
        cfg.mdp = str(mdp)
    if drop_failed_chains:
        cfg.drop_failed_chains = True
    if not cfg.demos:
        raise ConfigError("no demonstrations file given (argument DEMOS or 'demos' in the config)")
    if out is None:
        raise ConfigError("no run directory given (--out RUN)")
    summary = run_chains(cfg, out, overwrite=overwrite, progress=not quiet)
    _print_summary(out, summary)


@app.command()
def evaluate(
    run_dir: Path = typer.Argument(..., help="run directory written by `npbrs run`"),
    demos: Path = typer.Option(..., "--demos", help="held-out demonstrations (netCDF) the run never saw"),
    tolerance: int = typer.Option(5, "--tolerance", help="steps within which a change point counts as found"),
    max_draws: int = typer.Option(20, "--max-draws", help="kept draws used at most (evenly spaced over the kept ones)"),
):
    """Score a run on held-out demonstrations: z inferred under the run's skills (forward-backward, averaged over
    kept draws); action log-likelihood and accuracy (ar: log predictive density), and with true skills in the
    file Hamming and change-point precision/recall/F1. Writes RUN/heldout.json and 'heldout' in summary.json."""
    from npbrs.analysis.heldout import evaluate_heldout

    result = evaluate_heldout(run_dir, demos, max_draws=max_draws, tolerance=tolerance)
    typer.echo(f"wrote {Path(run_dir) / 'heldout.json'}: " + _heldout_line(result))


def _heldout_line(result: dict) -> str:
    keys = ("action_log_lik_per_step", "uniform_action_log_lik_per_step", "action_accuracy",
            "state_log_density_per_step", "hamming", "change_point_precision", "change_point_recall",
            "change_point_f1")
    parts = [f"{result['trajectories']} trajectories, {result['steps']} steps, {result['draws']} draws"]
    parts += [f"{k}={result[k]:.4g}" for k in keys if k in result]
    return ", ".join(parts)


@app.command()
def report(
    run_dir: Path = typer.Argument(..., help="run directory written by `npbrs run`"),
    out: Optional[Path] = typer.Option(None, "--out", help="HTML file  [default: RUN/report/report.html]"),
    burn_in: Optional[int] = typer.Option(None, "--burn-in", help="sweeps discarded per chain  [default: half]"),
):
    """Diagnose a run's convergence and write its HTML report (figures also as PNGs in RUN/report/)."""
    from rich.console import Console

    from npbrs.analysis.diagnostics import diagnose, load_run
    from npbrs.analysis.report import summary_table, write_report

    loaded = load_run(run_dir)
    path = write_report(loaded, out, burn_in=burn_in)
    Console().print(summary_table(loaded, diagnose(loaded, burn_in=burn_in)))
    typer.echo(f"wrote {path} (figures in {loaded.path / 'report'})")


@app.command()
def compare(
    runs: list[Path] = typer.Argument(..., help="two or more run directories on the same demonstrations"),
    out: Optional[Path] = typer.Option(None, "--out", help="Markdown file; FILE.csv and FILE.loo.csv beside it"),
    burn_in: Optional[int] = typer.Option(None, "--burn-in", help="sweeps discarded per chain  [default: half]"),
):
    """The thesis's table (reward, switches, skills, Hamming) and a PSIS-LOO comparison of runs."""
    from npbrs.analysis.compare import compare_runs, to_markdown, write_comparison

    table, loo = compare_runs(runs, burn_in=burn_in)
    typer.echo(to_markdown(table, loo))
    if out is not None:
        typer.echo("wrote " + ", ".join(str(p) for p in write_comparison(table, loo, out)))


@app.command("sweep")
def sweep_cmd(
    demos: Path = typer.Argument(..., help="demonstrations netCDF file"),
    out: Path = typer.Option(..., "--out", help="folder of the gathered run directories"),
    variants: Optional[Path] = typer.Option(None, "--variants", help="TOML file: a base table and a variants.NAME table per variant"),
    emission: Optional[list[str]] = typer.Option(None, "--emission", help="a variant per emission (repeatable)"),
    seeds: list[int] = typer.Option([0], "--seed", help="random seed (repeatable: one run per variant and seed)"),
    mdp: Optional[Path] = typer.Option(None, "--mdp", help="tabular MDP netCDF (discrete domains)"),
    chains: Optional[int] = typer.Option(None, "--chains", help="chains per run (CPUs per task)"),
    sweeps: Optional[int] = typer.Option(None, "--sweeps", help="sweeps per chain"),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="seconds per run, compile included"),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address (default: a local Ray)"),
    num_cpus: Optional[int] = typer.Option(None, "--num-cpus", help="CPUs of the local Ray (default: all)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace the runs in an existing folder"),
):
    """Run variants x seeds on Ray (local, or a cluster with --address) and gather the run directories."""
    from npbrs.analysis.grid import load_variants, run_grid

    if variants is not None and emission:
        raise ConfigError("give either --variants FILE or --emission, not both")
    if variants is not None:
        base, table = load_variants(variants)
    else:
        base, table = {}, {e: {"emission": e} for e in (emission or ["ar"])}
    overrides = {k: v for k, v in dict(chains=chains, sweeps=sweeps, time_limit=time_limit).items() if v is not None}
    index = run_grid(demos, out, table, seeds, base=base, mdp=mdp, address=address, overrides=overrides,
                     overwrite=overwrite, num_cpus=num_cpus, echo=typer.echo)
    failed = [k for k, v in index["runs"].items() if "error" in v]
    typer.echo(f"wrote {out}/sweep.json: {len(index['runs']) - len(failed)} run(s) in {index['wall_s']:.1f} s; "
               f"compare them with: npbrs compare {out}/*_s*")
    if failed:
        raise ConfigError(f"{len(failed)} run(s) failed: {', '.join(failed)}")


@app.command()
def demo(
    out: Path = typer.Option(Path("npbrs-demo"), "--out", help="directory of the demo's files"),
    sweeps: Optional[int] = typer.Option(None, "--sweeps", help="sweeps per chain  [default: 60]"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
):
    """A small highway problem end to end: simulate, run two chains of the irl sampler, report."""
    from npbrs.analysis.demo import DEMO, run_demo

    typer.echo(f"simulating {DEMO['trajectories']} {DEMO['domain']} demonstrations of {DEMO['length']} steps and "
               f"segmenting them with {DEMO['chains']} chains of the {DEMO['emission']} sampler into {out}")
    overrides = {} if sweeps is None else {"sweeps": sweeps}
    path = run_demo(out, progress=not quiet, **overrides)
    typer.echo(f"the demo's report is {path}: open it in a browser")


skills_app = typer.Typer(no_args_is_help=True, help="The inferred skill library of a run.")
app.add_typer(skills_app, name="skills")


@skills_app.command("export")
def skills_export(
    run_dir: Path = typer.Argument(..., help="run directory written by `npbrs run` (a reward emission)"),
    out: Path = typer.Option(..., "--out", help="directory to write skills.json into"),
):
    """Write every skill of the run's chosen segmentation (reward weights, features, planner settings) to
    DIR/skills.json (format: npbrs.analysis.skills)."""
    from npbrs.analysis.skills import export_skills, load_library

    path = export_skills(run_dir, out)
    library = load_library(path)
    labels = ", ".join(f"{s['name']}={s.get('label') or '-'}" for s in library["skills"])
    where = f"the {library['domain']} domain" if library.get('domain') else "the run's demonstrations"
    typer.echo(f"wrote {path}: {len(library['skills'])} skills of {where} ({labels})")


def _print_summary(out, summary):
    keys = ("sweeps", "wall_s", "log_joint", "best_log_joint", "n_skills", "hamming", "reward_ratio")
    parts = [f"{k}={summary[k]:.4g}" if isinstance(summary[k], float) else f"{k}={summary[k]}"
             for k in keys if k in summary]
    typer.echo(f"{out}: " + ", ".join(parts))
    if isinstance(summary.get("heldout"), dict) and "error" not in summary["heldout"]:
        typer.echo(f"held-out {summary['heldout']['demos']}: " + _heldout_line(summary["heldout"]))
    if "warning" in summary:
        typer.echo(f"warning: {summary['warning']}", err=True)


def _json(obj) -> str:
    return json.dumps(obj, indent=2)
