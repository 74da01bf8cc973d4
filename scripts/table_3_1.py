"""Thesis Table 3.1: NPBRS against subgoal states, single-reward IRL and the LDS (AR) model on the highway.

For each run r = 0..R-1 the script simulates N x T highway demonstrations that switch skill with
probability p per step (seed r; thesis: 16 x 500, p = 0.02), runs every method on them through the Python
API (:func:`npbrs.inference.run.run`; NPBRS is ``--emission irl``, the others ``subgoal``, ``single`` and
``ar``, which reads the demonstrations' continuous view), and reads each run's ``summary.json``: the reward
per trajectory of the inferred skills replayed along the inferred segmentation and rewarded by the true
skills (the thesis's measure, :mod:`npbrs.analysis.evaluate`), switches per trajectory, skills found, the
Hamming distance to the true segmentation and the run's wall time (compilation included).

It prints a Markdown table of the means (and standard deviations) over runs beside the thesis's figures
(:data:`THESIS`), writes it to ``OUT/table_3_1.md`` and every run's figures to ``OUT/table_3_1.csv``. The
domains here are reimplementations, so the absolute rewards differ from the thesis's; the ratio to the
expert's reward is the comparable figure. Run directories go to ``--work`` (default ``runs/table_3_1``);
``--reuse`` keeps a finished run whose configuration is unchanged.

Smoke test: ``python scripts/table_3_1.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
:mod:`table_3_2` runs the same experiment on the quadcopter (``main(..., experiment=QUADCOPTER)``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

# one XLA host device per core so that chains run in parallel (before the first jax import)
os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import numpy as np  # noqa: E402

from npbrs.analysis.heldout import HELDOUT_COLUMNS, heldout_columns  # noqa: E402

__all__ = ["HIGHWAY", "METHODS", "QUADCOPTER", "THESIS", "Experiment", "main", "run_experiment"]

REPO = Path(__file__).resolve().parent.parent

#: emission name -> table row
METHODS = {"irl": "NPBRS", "subgoal": "Subgoal", "single": "Single-reward IRL", "ar": "LDS (AR)"}

#: The thesis's figures (Ranchod 2017, section 3.4): reward and skill switches per trajectory and skills
#: found, averaged over 10 runs. The thesis gives no LDS row (the model is uncontrolled).
THESIS = {
    "table_3_1": {  # Table 3.1, highway, 16 trajectories of 500 steps
        "Expert": {"reward": 39093, "switches": 7.13, "skills": 3},
        "NPBRS": {"reward": 37832, "switches": 9.2, "skills": 7.8},
        "Subgoal": {"reward": -5660, "switches": 45.11, "skills": 3.4},
        "Single-reward IRL": {"reward": -14453, "switches": 0, "skills": 1},
    },
    "table_3_2": {  # Table 3.2, quadcopter gate, 16 trajectories of 500 steps
        "Expert": {"reward": 82616, "switches": 6.81, "skills": 3},
        "NPBRS": {"reward": 79501, "switches": 9.47, "skills": 8.2},
        "Subgoal": {"reward": -30045, "switches": 88.95, "skills": 2.6},
        "Single-reward IRL": {"reward": 139, "switches": 0, "skills": 1},
    },
}


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One of the chapter's tables: its name (file stem, key of :data:`THESIS`), domain and caption."""

    name: str
    domain: str
    caption: str


HIGHWAY = Experiment("table_3_1", "highway", "Table 3.1: the highway domain")
QUADCOPTER = Experiment("table_3_2", "quadcopter", "Table 3.2: the quadcopter gate domain")

# summary.json figures collected per run and method
_FIGURES = ("inferred_reward_per_trajectory", "expert_reward_per_trajectory", "reward_ratio",
            "switches_per_trajectory", "true_switches_per_trajectory", "skills_found", "true_skills", "hamming",
            "wall_s",
            "sweeps", "stopped_by_time_limit")


# notes under the table, for the methods whose figures need reading with care
_NOTES = {
    "single": "- Single-reward IRL: every mode holds the one shared reward, so its segmentation (switches, "
              "skills, Hamming) is arbitrary and its reward does not depend on it; the thesis counts it as 1 "
              "skill and 0 switches.",
    "ar": "- LDS (AR): its modes have no policy; each acts by the most frequent action of its own steps in "
          "the state (else its most frequent action overall), a lookup of the demonstrations it segments, "
          "replayed in those same demonstrations (npbrs.analysis.evaluate).",
}


def parse_args(argv, experiment: Experiment) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=f"Reproduce thesis {experiment.caption}.")
    parser.add_argument("--runs", type=int, default=10, help="independent runs (seeds 0..R-1); thesis: 10")
    parser.add_argument("--comparator-runs", type=int, default=None,
                        help="runs of the comparators (subgoal, single, ar): the first R' of the runs "
                             "(default: all)")
    parser.add_argument("--trajectories", type=int, default=16, help="demonstrations per run; thesis: 16")
    parser.add_argument("--length", type=int, default=500, help="steps per demonstration; thesis: 500")
    parser.add_argument("--switch-prob", type=float, default=0.02, help="skill switch chance per step")
    parser.add_argument("--sweeps", type=int, default=200, help="sweeps per chain")
    parser.add_argument("--chains", type=int, default=2, help="chains per run")
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per run, compile included")
    parser.add_argument("--num-modes", type=int, default=20, help="truncation K of the beta process")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated emissions among {', '.join(METHODS)}")
    parser.add_argument("--option", action="append", default=[], metavar="EMISSION:KEY=VALUE",
                        help="an emission option (VALUE as JSON), e.g. irl:tau=2; repeatable")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results",
                        help="directory of the table (.md) and the per-run figures (.csv)")
    parser.add_argument("--work", type=Path, default=None,
                        help=f"directory of the run directories (default runs/{experiment.name})")
    parser.add_argument("--heldout-trajectories", type=int, default=0,
                        help="also simulate this many held-out demonstrations per run (seed 1000 + r) and score "
                             "every run on them (npbrs.analysis.heldout): held-out columns in the table")
    parser.add_argument("--reuse", action="store_true",
                        help="keep finished runs whose configuration is unchanged")
    args = parser.parse_args(argv)
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(args.methods) - set(METHODS))
    if unknown or not args.methods:
        parser.error(f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}")
    args.options = parse_options(parser, args.option)
    if args.work is None:
        args.work = Path("runs") / experiment.name
    return args


def parse_options(parser: argparse.ArgumentParser, items) -> dict[str, dict]:
    """``EMISSION:KEY=VALUE`` strings -> {emission: {key: value}} (VALUE read as JSON, else a string)."""
    options: dict[str, dict] = {m: {} for m in METHODS}
    for item in items:
        method, _, assignment = item.partition(":")
        key, eq, raw = assignment.partition("=")
        if method not in METHODS or not eq or not key:
            parser.error(f"--option {item!r}: expected EMISSION:KEY=VALUE with EMISSION in {', '.join(METHODS)}")
        try:
            options[method][key] = json.loads(raw)
        except json.JSONDecodeError:
            options[method][key] = raw
    return options


def run_method(demos_path: Path, method: str, args, seed: int, out: Path, holdout: Path | None = None) -> dict:
    """One run of one method (or its finished run, with ``--reuse``): its summary."""
    from npbrs import RunConfig, run

    cfg = RunConfig(demos=str(demos_path), emission=method, chains=args.chains, sweeps=args.sweeps,
                    time_limit=args.time_limit, seed=seed, num_modes=args.num_modes,
                    emission_options=args.options[method], holdout=None if holdout is None else str(holdout))
    summary_path = out / "summary.json"
    if args.reuse and summary_path.exists() and (out / "config.json").exists():
        if json.loads((out / "config.json").read_text()) == dataclasses.asdict(cfg):
            return json.loads(summary_path.read_text())
    return run(cfg, out, overwrite=True, progress=False)


def run_experiment(args, experiment: Experiment) -> list[dict]:
    """Simulate and run every method for every run; one record (a dict of figures) per run and method."""
    from npbrs.domains.experts import simulate_switching
    from npbrs.io import save_demonstrations

    records = []
    for r in range(args.runs):
        run_dir = args.work / f"r{r}"
        run_dir.mkdir(parents=True, exist_ok=True)
        demos_path = run_dir / "demos.nc"
        demos = simulate_switching(experiment.domain, args.trajectories, args.length, args.switch_prob, seed=r)
        save_demonstrations(demos, demos_path)
        holdout = None
        if getattr(args, "heldout_trajectories", 0):
            holdout = run_dir / "heldout.nc"
            save_demonstrations(simulate_switching(experiment.domain, args.heldout_trajectories, args.length,
                                                   args.switch_prob, seed=1000 + r), holdout)
        for method in args.methods:
            if method != "irl" and args.comparator_runs is not None and r >= args.comparator_runs:
                continue
            t0 = time.time()
            summary = run_method(demos_path, method, args, seed=r, out=run_dir / method, holdout=holdout)
            record = {"run": r, "method": method, **{k: summary.get(k) for k in _FIGURES}}
            if holdout is not None:
                record.update(heldout_columns(summary))
            records.append(record)
            print(f"[{experiment.name}] run {r} {METHODS[method]}: reward/traj "
                  f"{record['inferred_reward_per_trajectory']:.1f} (expert "
                  f"{record['expert_reward_per_trajectory']:.1f}), skills {record['skills_found']}, "
                  f"switches {record['switches_per_trajectory']:.2f}, Hamming {record['hamming']:.3f}, "
                  f"{time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    return records


def _stat(values, digits: int) -> str:
    """'mean' or 'mean ± sd' of the non-missing values; '—' when there are none."""
    values = np.array([v for v in values if v is not None], dtype=float)
    if values.size == 0:
        return "—"
    if values.size == 1:
        return f"{values[0]:.{digits}f}"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def _reference(thesis: dict, row: str) -> list[str]:
    ref = thesis.get(row)
    if ref is None:
        return ["—"] * 4
    ratio = ref["reward"] / thesis["Expert"]["reward"]
    return [f"{ref['reward']:g}", f"{ratio:.3f}", f"{ref['switches']:g}", f"{ref['skills']:g}"]


def markdown_table(records: list[dict], args, experiment: Experiment) -> str:
    """The table: measured means (± sd over runs) beside the thesis's figures, with the settings."""
    thesis = THESIS[experiment.name]
    by_method = {m: [rec for rec in records if rec["method"] == m] for m in args.methods}
    first = next(iter(by_method.values()))
    header = ["", "Runs", "Reward / traj", "Reward ratio", "Switches / traj", "Skills", "Hamming", "Wall s / run",
              "Thesis reward", "Thesis ratio", "Thesis switches", "Thesis skills"]
    extra = [name for _, name in HELDOUT_COLUMNS if any(name in rec for rec in records)]
    header += extra
    rows = [["Expert", str(len(first)), _stat([rec["expert_reward_per_trajectory"] for rec in first], 1), "1.000",
             _stat([rec["true_switches_per_trajectory"] for rec in first], 2),
             _stat([rec["true_skills"] for rec in first], 1), "0", "—",
             *_reference(thesis, "Expert"), *(["—"] * len(extra))]]
    for method, recs in by_method.items():
        row = METHODS[method]
        rows.append([row, str(len(recs)), _stat([rec["inferred_reward_per_trajectory"] for rec in recs], 1),
                     _stat([rec["reward_ratio"] for rec in recs], 3),
                     _stat([rec["switches_per_trajectory"] for rec in recs], 2),
                     _stat([rec["skills_found"] for rec in recs], 1), _stat([rec["hamming"] for rec in recs], 3),
                     _stat([rec["wall_s"] for rec in recs], 0), *_reference(thesis, row),
                     *(_stat([rec.get(name) for rec in recs], 3) for name in extra)])
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    lines = [
        f"# {experiment.caption} (NPBRS and comparators)",
        "",
        f"{args.runs} run(s) (the comparators: the first "
        f"{args.runs if args.comparator_runs is None else min(args.runs, args.comparator_runs)}) of "
        f"{args.trajectories} trajectories x {args.length} steps, switch probability "
        f"{args.switch_prob}; {args.chains} chain(s) x {args.sweeps} sweeps"
        + (f", time limit {args.time_limit:g} s" if args.time_limit else "")
        + f", K = {args.num_modes}. Emission options: "
        + json.dumps({m: o for m, o in args.options.items() if o and m in args.methods})
        + ".",
        f"Measured {datetime.datetime.now().isoformat(timespec='minutes')} on {os.cpu_count()} CPU core(s); "
        f"load average (1, 5, 15 min) at the end: {load}.",
        "",
        "Reward: per trajectory, of the inferred skills replayed along the inferred segmentation in the "
        "demonstrations' own exogenous randomness and rewarded by the true skills (the expert row: the "
        "experts along the true segmentation); the ratio is to the expert's reward of the same run, mean "
        "± sd over runs. Hamming: after the best one-to-one matching of inferred to true skills. Wall time: "
        "per run of the method, compilation included. Thesis columns: section 3.4 (10 runs of 40 min); "
        "its domains were built differently, so compare the ratios rather than the absolute rewards.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---"] * len(header)) + "|",
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        *(_NOTES[m] for m in args.methods if m in _NOTES),
        "",
    ]
    return "\n".join(lines)


def write_csv(records: list[dict], path: Path) -> None:
    """Every run's figures, one row per run and method."""
    with open(path, "w", newline="") as fh:
        extra = [name for _, name in HELDOUT_COLUMNS if any(name in rec for rec in records)]
        writer = csv.DictWriter(fh, fieldnames=["run", "method", *_FIGURES, *extra])
        writer.writeheader()
        writer.writerows(records)


def main(argv=None, experiment: Experiment = HIGHWAY) -> int:
    """Run the experiment and write its table; returns the exit status."""
    args = parse_args(argv, experiment)
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401  (numpyro before arviz, which the run driver imports)

    records = run_experiment(args, experiment)
    args.out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(records, args, experiment)
    (args.out / f"{experiment.name}.md").write_text(table)
    write_csv(records, args.out / f"{experiment.name}.csv")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
