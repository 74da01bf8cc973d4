"""The experiment of Tables 4.1 and 4.2 (with Figures 4.3 and 4.5): NPBRS with the true transition model
against a model learned from the demonstrations (``scripts/table_4_1.py`` describes it; ``table_4_2.py`` runs
it on the quadcopter)."""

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
                     parse_options, plot_segmentations, read_segmentation, run_or_reuse, save_heldout, start_jax,
                     stat, thesis_reference, table_lines)

__all__ = ["HIGHWAY", "QUADCOPTER", "ROWS", "THESIS", "Experiment", "main", "run_experiment"]

#: the emissions whose options ``--option`` accepts (those of Table 3.1; only irl's are used)
_EMISSIONS = ("irl", "subgoal", "single", "ar")

#: dynamics -> table row
ROWS = {"true": "True model", "learned": "Learned model"}

#: The thesis's figures (Ranchod 2017, 4.3.1): reward and skill switches per trajectory and skills found,
#: averaged over 10 runs.
THESIS = {
    "table_4_1": {  # Table 4.1, highway
        "Expert": {"reward": 39093, "switches": 7.13, "skills": 3},
        "True model": {"reward": 37554, "switches": 9.88, "skills": 9.5},
        "Learned model": {"reward": 35418, "switches": 12.19, "skills": 9},
    },
    "table_4_2": {  # Table 4.2, quadcopter gate
        "Expert": {"reward": 82616, "switches": 6.81, "skills": 3},
        "True model": {"reward": 79488, "switches": 7.06, "skills": 6},
        "Learned model": {"reward": 78235, "switches": 7.13, "skills": 6.1},
    },
}


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One of the chapter's tables: name (file stem), domain, caption, figure (file stem) and the key of its
    figures in :data:`THESIS`."""

    name: str
    domain: str
    caption: str
    figure: str
    thesis: str


HIGHWAY = Experiment("table_4_1", "highway", "Table 4.1: the highway domain", "figure_4_3", "table_4_1")
QUADCOPTER = Experiment("table_4_2", "quadcopter", "Table 4.2: the quadcopter gate domain", "figure_4_5",
                        "table_4_2")

_FIGURES = ("inferred_reward_per_trajectory", "expert_reward_per_trajectory", "reward_ratio",
            "switches_per_trajectory", "true_switches_per_trajectory", "skills_found", "true_skills", "hamming",
            "wall_s", "sweeps", "stopped_by_time_limit")


def parse_args(argv, experiment: Experiment) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=f"Reproduce thesis {experiment.caption} (true against "
                                                 "learned dynamics).")
    parser.add_argument("--runs", type=int, default=10, help="independent runs (seeds 0..R-1); thesis: 10")
    parser.add_argument("--first-run", type=int, default=0, help="seed of the first run")
    add_demonstration_arguments(parser, trajectories=16, length=500)
    add_run_arguments(parser, sweeps=100, chains=1)
    parser.add_argument("--option", action="append", default=[], metavar="irl:KEY=VALUE",
                        help="an option of the irl emission (VALUE as JSON), e.g. irl:tau=2; repeatable")
    parser.add_argument("--domain", default=experiment.domain,
                        help=f"domain (default {experiment.domain}; e.g. highway_continuous)")
    parser.add_argument("--show", type=int, default=3, help="trajectories drawn in the figure")
    parser.add_argument("--out", type=Path, default=RESULTS,
                        help="directory of the table (.md), the per-run figures (.csv) and the figure (.png)")
    parser.add_argument("--work", type=Path, default=None,
                        help=f"directory of the run directories (default runs/{experiment.name})")
    add_heldout_arguments(parser)
    parser.add_argument("--reuse", action="store_true", help="keep finished runs whose configuration is unchanged")
    args = parser.parse_args(argv)
    args.options = parse_options(parser, args.option, _EMISSIONS)["irl"]
    if args.work is None:
        args.work = Path("runs") / (experiment.name if args.domain == experiment.domain
                                    else f"{experiment.name}_{args.domain}")
    return args


def run_dynamics(demos_path: Path, dynamics: str, args, seed: int, out: Path, holdout: Path | None = None) -> dict:
    """One NPBRS run with the true or the learned model (or its finished run, with ``--reuse``), scored on
    ``holdout`` at its end when given."""
    from npbrs.inference.run import RunConfig

    cfg = RunConfig(demos=str(demos_path), emission="irl", dynamics=dynamics, chains=args.chains,
                    sweeps=args.sweeps, time_limit=args.time_limit, seed=seed, num_modes=args.num_modes,
                    emission_options=args.options, holdout=None if holdout is None else str(holdout))
    return run_or_reuse(cfg, out, args.reuse)


def markdown_table(records: list[dict], args, experiment: Experiment, calibrations=()) -> str:
    """The table: measured means (± sd over runs) beside the thesis's figures, with the settings, then the
    calibration rows of the runs' demonstrations (when given)."""
    thesis = THESIS[experiment.thesis]
    by_row = {d: [rec for rec in records if rec["dynamics"] == d] for d in ROWS}
    first = by_row["true"] or by_row["learned"]
    header = ["", "Reward / traj", "Reward ratio", "Switches / traj", "Skills", "Hamming", "Wall s / run",
              "Thesis reward", "Thesis ratio", "Thesis switches", "Thesis skills"]
    extra = heldout_names(records)
    header += extra
    rows = [["Expert", stat([rec["expert_reward_per_trajectory"] for rec in first], 1), "1.000",
             stat([rec["true_switches_per_trajectory"] for rec in first], 2),
             stat([rec["true_skills"] for rec in first], 1), "0", "—", *thesis_reference(thesis, "Expert"),
             *(["—"] * len(extra))]]
    for dynamics, recs in by_row.items():
        row = ROWS[dynamics]
        rows.append([row, stat([rec["inferred_reward_per_trajectory"] for rec in recs], 1),
                     stat([rec["reward_ratio"] for rec in recs], 3),
                     stat([rec["switches_per_trajectory"] for rec in recs], 2),
                     stat([rec["skills_found"] for rec in recs], 1), stat([rec["hamming"] for rec in recs], 3),
                     stat([rec["wall_s"] for rec in recs], 0),
                     *thesis_reference(thesis, row), *heldout_cells(recs, extra)])
    pairs = {}
    for rec in records:
        pairs.setdefault(rec["run"], {})[rec["dynamics"]] = rec["inferred_reward_per_trajectory"]
    ratios = [p["learned"] / p["true"] for p in pairs.values() if len(p) == 2 and p["true"]]
    thesis_ratio = thesis["Learned model"]["reward"] / thesis["True model"]["reward"]
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    runs_done = len({rec["run"] for rec in records})
    lines = [
        f"# {experiment.caption} (NPBRS with the true and the learned transition model)",
        "",
        f"{runs_done} run(s) of {args.trajectories} trajectories x {args.length} steps, switch probability "
        f"{args.switch_prob}; {args.chains} chain(s) x {args.sweeps} sweeps"
        + (f", time limit {args.time_limit:g} s" if args.time_limit else "")
        + f", K = {args.num_modes}. irl options: {json.dumps(args.options)}. Learned model: "
        "npbrs.model.dynamics.learned_mdp defaults (10 trees per variable on 55% of the demonstrations' "
        "transitions, next values below probability 0.01 dropped, at most 128 successors).",
        f"Measured {datetime.datetime.now().isoformat(timespec='minutes')} on {os.cpu_count()} CPU core(s); "
        f"load average (1, 5, 15 min) at the end: {load}.",
        "",
        "Reward: per trajectory, of the inferred skills replayed along the inferred segmentation in the true "
        "domain, in the demonstrations' own exogenous randomness, rewarded by the true skills (the expert row: "
        "the experts along the true segmentation); the ratio is to the expert's reward of the same run, mean "
        "± sd over runs. Hamming: after the best one-to-one matching of inferred to true skills. Wall time: "
        "per run, compilation and (learned model) model learning included. Thesis columns: 4.3.1 (10 runs); "
        "its domains were built differently, so compare ratios rather than absolute rewards.",
        "",
        *table_lines(header, rows),
        "",
        f"Learned-model reward / true-model reward, per run: "
        + (", ".join(f"{x:.3f}" for x in ratios) + f" (mean {sum(ratios) / len(ratios):.3f})" if ratios else "—")
        + f"; thesis {thesis_ratio:.3f} (target: within 5%, >= 0.950).",
        "",
        heldout_note(records, f"{args.heldout_trajectories} trajectories x {args.length} steps simulated like "
                              "the run's own (one file per run, scored by each model run on it)"),
    ]
    if calibrations:
        lines.append(calibration_section(calibrations))
    return "\n".join(lines)


def write_outputs(records: list[dict], args, experiment: Experiment, calibrations=()) -> str:
    """Write the table (with the runs' calibration rows) and the per-run CSV; returns the table."""
    args.out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(records, args, experiment, calibrations)
    (args.out / f"{experiment.name}.md").write_text(table)
    with open(args.out / f"{experiment.name}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["run", "dynamics", *_FIGURES,
                                                *heldout_names(records, table=False)])
        writer.writeheader()
        writer.writerows(records)
    return table


def run_experiment(args, experiment: Experiment, calibrations: list | None = None) -> list[dict]:
    """Simulate and run both models for every run, rewriting the outputs after each run; the records. Every
    run's calibration rows (:func:`_common.calibrate`, at the irl emission's tau) are appended to
    ``calibrations`` (a new list when None)."""
    calibrations = [] if calibrations is None else calibrations
    from npbrs.domains.experts import simulate_switching
    from npbrs.io import save_demonstrations

    records = []
    for r in range(args.first_run, args.first_run + args.runs):
        run_dir = args.work / f"r{r}"
        run_dir.mkdir(parents=True, exist_ok=True)
        demos_path = run_dir / "demos.nc"
        demos = simulate_switching(args.domain, args.trajectories, args.length, args.switch_prob, seed=r)
        save_demonstrations(demos, demos_path)
        calibrations.append(calibrate(demos, tau=args.options.get("tau"), seed=r))
        holdout = None
        if args.heldout_trajectories:
            holdout = save_heldout(run_dir, simulate_switching(args.domain, args.heldout_trajectories, args.length,
                                                               args.switch_prob, seed=heldout_seed(r)))
        for dynamics in ROWS:
            t0 = time.time()
            summary = run_dynamics(demos_path, dynamics, args, seed=r, out=run_dir / dynamics, holdout=holdout)
            record = {"run": r, "dynamics": dynamics, **{k: summary.get(k) for k in _FIGURES}}
            if holdout is not None:
                record.update(heldout_record(summary, run_dir / dynamics, demos_path if args.insample else None))
            records.append(record)
            print(f"[{experiment.name}] run {r} {ROWS[dynamics]}: reward/traj "
                  f"{record['inferred_reward_per_trajectory']:.1f} (expert "
                  f"{record['expert_reward_per_trajectory']:.1f}), skills {record['skills_found']}, "
                  f"switches {record['switches_per_trajectory']:.2f}, Hamming {record['hamming']:.3f}, "
                  f"{time.time() - t0:.0f} s, load {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)
        write_outputs(records, args, experiment, calibrations)
    return records


def draw_figure(args, experiment: Experiment) -> Path:
    """Figure 4.3 / 4.5: the true segmentation and both inferred ones of the first run."""
    from npbrs.io import load_demonstrations

    source = args.work / f"r{args.first_run}"
    demos = load_demonstrations(source / "demos.nc")
    result = {dynamics: read_segmentation(source / dynamics, demos) for dynamics in ROWS}
    number = experiment.figure.split("_")[1] + "." + experiment.figure.split("_")[2]
    path = args.out / f"{experiment.figure}.png"
    plot_segmentations(demos, result, args.show, f"Figure {number}: {args.domain} segmentations, "
                       "true and learned model", path, labels=ROWS)
    return path


def main(argv=None, experiment: Experiment = HIGHWAY) -> int:
    """Run the experiment, write its table and draw its figure; returns the exit status."""
    args = parse_args(argv, experiment)
    if args.domain != experiment.domain:  # its own file names, the same thesis reference
        experiment = dataclasses.replace(experiment, name=f"{experiment.name}_{args.domain}",
                                         figure=f"{experiment.figure}_{args.domain}",
                                         caption=f"{experiment.caption} ({args.domain})")
    start_jax()

    calibrations = []
    records = run_experiment(args, experiment, calibrations)
    table = write_outputs(records, args, experiment, calibrations)
    print(table)
    print(f"wrote {draw_figure(args, experiment)}")
    return 0
