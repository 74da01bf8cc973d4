"""The experiment of Tables 3.1 and 3.2: NPBRS against subgoal states, single-reward IRL and the LDS (AR)
model on simulated switching demonstrations (``scripts/table_3_1.py`` describes it; ``table_3_2.py`` runs it on
the quadcopter)."""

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

from _common import (RESULTS, add_demonstration_arguments, add_heldout_arguments, add_run_arguments, calibrate,
                     calibration_section, heldout_cells, heldout_names, heldout_note, heldout_record, heldout_seed,
                     parse_options, run_or_reuse, save_heldout, start_jax, stat, thesis_reference, table_lines)

__all__ = ["HIGHWAY", "METHODS", "QUADCOPTER", "THESIS", "Experiment", "main", "run_experiment"]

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
    add_demonstration_arguments(parser, trajectories=16, length=500)
    add_run_arguments(parser, sweeps=200, chains=2)
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated emissions among {', '.join(METHODS)}")
    parser.add_argument("--option", action="append", default=[], metavar="EMISSION:KEY=VALUE",
                        help="an emission option (VALUE as JSON), e.g. irl:tau=2; repeatable")
    parser.add_argument("--out", type=Path, default=RESULTS,
                        help="directory of the table (.md) and the per-run figures (.csv)")
    parser.add_argument("--work", type=Path, default=None,
                        help=f"directory of the run directories (default runs/{experiment.name})")
    add_heldout_arguments(parser)
    parser.add_argument("--reuse", action="store_true",
                        help="keep finished runs whose configuration is unchanged")
    args = parser.parse_args(argv)
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(args.methods) - set(METHODS))
    if unknown or not args.methods:
        parser.error(f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}")
    args.options = parse_options(parser, args.option, METHODS)
    if args.work is None:
        args.work = Path("runs") / experiment.name
    return args


def run_method(demos_path: Path, method: str, args, seed: int, out: Path, holdout: Path | None = None) -> dict:
    """One run of one method (or its finished run, with ``--reuse``): its summary."""
    from npbrs.inference.run import RunConfig

    cfg = RunConfig(demos=str(demos_path), emission=method, chains=args.chains, sweeps=args.sweeps,
                    time_limit=args.time_limit, seed=seed, num_modes=args.num_modes,
                    emission_options=args.options[method], holdout=None if holdout is None else str(holdout))
    return run_or_reuse(cfg, out, args.reuse)


def run_experiment(args, experiment: Experiment, calibrations: list | None = None) -> list[dict]:
    """Simulate and run every method for every run; one record (a dict of figures) per run and method.
    Every run's calibration rows (:func:`_common.calibrate`, at the irl emission's tau) are appended to
    ``calibrations`` when given."""
    from npbrs.domains.experts import simulate_switching
    from npbrs.io import save_demonstrations

    heldout = getattr(args, "heldout_trajectories", 0)
    records = []
    for r in range(args.runs):
        run_dir = args.work / f"r{r}"
        run_dir.mkdir(parents=True, exist_ok=True)
        demos_path = run_dir / "demos.nc"
        demos = simulate_switching(experiment.domain, args.trajectories, args.length, args.switch_prob, seed=r)
        save_demonstrations(demos, demos_path)
        if calibrations is not None:
            calibrations.append(calibrate(demos, tau=args.options["irl"].get("tau"), seed=r))
        holdout = None
        if heldout:
            holdout = save_heldout(run_dir, simulate_switching(experiment.domain, heldout, args.length,
                                                               args.switch_prob, seed=heldout_seed(r)))
        for method in args.methods:
            if method != "irl" and args.comparator_runs is not None and r >= args.comparator_runs:
                continue
            t0 = time.time()
            summary = run_method(demos_path, method, args, seed=r, out=run_dir / method, holdout=holdout)
            record = {"run": r, "method": method, **{k: summary.get(k) for k in _FIGURES}}
            if holdout is not None:
                record.update(heldout_record(summary, run_dir / method,
                                             demos_path if getattr(args, "insample", False) else None))
            records.append(record)
            print(f"[{experiment.name}] run {r} {METHODS[method]}: reward/traj "
                  f"{record['inferred_reward_per_trajectory']:.1f} (expert "
                  f"{record['expert_reward_per_trajectory']:.1f}), skills {record['skills_found']}, "
                  f"switches {record['switches_per_trajectory']:.2f}, Hamming {record['hamming']:.3f}, "
                  f"{time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    return records


def markdown_table(records: list[dict], args, experiment: Experiment, calibrations=()) -> str:
    """The table: measured means (± sd over runs) beside the thesis's figures, with the settings, then the
    calibration rows of the runs' demonstrations (when given)."""
    thesis = THESIS[experiment.name]
    by_method = {m: [rec for rec in records if rec["method"] == m] for m in args.methods}
    first = next(iter(by_method.values()))
    header = ["", "Runs", "Reward / traj", "Reward ratio", "Switches / traj", "Skills", "Hamming", "Wall s / run",
              "Thesis reward", "Thesis ratio", "Thesis switches", "Thesis skills"]
    extra = heldout_names(records)
    header += extra
    rows = [["Expert", str(len(first)), stat([rec["expert_reward_per_trajectory"] for rec in first], 1), "1.000",
             stat([rec["true_switches_per_trajectory"] for rec in first], 2),
             stat([rec["true_skills"] for rec in first], 1), "0", "—",
             *thesis_reference(thesis, "Expert"), *(["—"] * len(extra))]]
    for method, recs in by_method.items():
        row = METHODS[method]
        rows.append([row, str(len(recs)), stat([rec["inferred_reward_per_trajectory"] for rec in recs], 1),
                     stat([rec["reward_ratio"] for rec in recs], 3),
                     stat([rec["switches_per_trajectory"] for rec in recs], 2),
                     stat([rec["skills_found"] for rec in recs], 1), stat([rec["hamming"] for rec in recs], 3),
                     stat([rec["wall_s"] for rec in recs], 0), *thesis_reference(thesis, row),
                     *heldout_cells(recs, extra)])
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
        *table_lines(header, rows),
        "",
        *(_NOTES[m] for m in args.methods if m in _NOTES),
        "",
        heldout_note(records, f"{getattr(args, 'heldout_trajectories', 0)} trajectories x {args.length} steps "
                              "simulated like the run's own"),
    ]
    if calibrations:
        lines.append(calibration_section(calibrations))
    return "\n".join(lines)


def write_csv(records: list[dict], path: Path) -> None:
    """Every run's figures, one row per run and method."""
    with open(path, "w", newline="") as fh:
        extra = heldout_names(records, table=False)
        writer = csv.DictWriter(fh, fieldnames=["run", "method", *_FIGURES, *extra])
        writer.writeheader()
        writer.writerows(records)


def main(argv=None, experiment: Experiment = HIGHWAY) -> int:
    """Run the experiment and write its table; returns the exit status."""
    args = parse_args(argv, experiment)
    start_jax()

    calibrations = []
    records = run_experiment(args, experiment, calibrations)
    args.out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(records, args, experiment, calibrations)
    (args.out / f"{experiment.name}.md").write_text(table)
    write_csv(records, args.out / f"{experiment.name}.csv")
    print(table)
    return 0
