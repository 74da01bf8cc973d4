"""Thesis Table 4.4 and Figure 4.9: NPBRS (rhirl emission) on the robot arm, true and learned model.

For each run r: ``npbrs simulate arm --trajectories N --seed r`` (the chapter 4 task: pick up A and B in turn,
bring each to C and back, the planner experts switching at goal locations), then ``npbrs run`` with the
rhirl emission given the true model and the model learned from the same demonstrations (forests on the
lattice, :mod:`npbrs.domains.arm_learned`). Reported per trajectory, mean ± sd over runs: the reward of the
inferred skills replayed from each demonstration's start following the inferred segmentation, scored by the
true skills' rewards (:func:`npbrs.analysis.evaluate.evaluate_segmentation`), beside the experts'; skill
switches; skills found; Hamming distance.

Every finished run leaves ``WORK/r<r>/<dynamics>/record.json``; the table (``OUT/table_4_4.md``/``.csv``)
is rewritten from all records under ``--work`` after every run, so runs can be split across processes
(``--first``) and an interrupted experiment keeps what it finished; ``--collect`` only rewrites the table
and ``OUT/figure_4_9.png`` (from run ``--figure-run``).
Below the table, a Calibration section gives the true experts replayed in the same demonstrations with two
skills merged, one skill, and switches shifted 5 steps, greedy and Boltzmann
(:mod:`npbrs.analysis.calibration`): what the reward ratio can tell apart. Each run keeps its rows in
``WORK/r<r>/calibration.json``.

Smoke test: ``python scripts/table_4_4.py --runs 1 --trajectories 2 --sweeps 2 --out /tmp/t44``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

import numpy as np  # noqa: E402
from _common import (RESULTS, add_heldout_arguments, arm_segmentation_figure, calibration_section,  # noqa: E402
                     heldout_names, heldout_note, heldout_record, heldout_seed, run_calibration, save_heldout,
                     start_jax, stat)

__all__ = ["THESIS", "main"]

#: the thesis's Table 4.4 (Ranchod 2017, 4.4.1), averages over 10 runs: (expert, true model, learned model)
THESIS = {"reward": (82616, 62314, 22112), "switches": (9, 9.12, 8.6), "skills": (5, 15.4, 10.8)}
ROWS = {"true": "True model", "learned": "Learned model"}
_FIELDS = ("run", "dynamics", "sweeps", "seconds", "stopped_by_time_limit", "expert_reward", "reward",
           "reward_ratio", "switches", "expert_switches", "skills", "hamming", "load_average", "rhat_log_joint")


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="runs to do in this process; thesis: 10")
    parser.add_argument("--first", type=int, default=0, help="seed of the first run")
    parser.add_argument("--trajectories", type=int, default=8, help="demonstrations per run; thesis: 8")
    parser.add_argument("--sweeps", type=int, default=100, help="sweeps per chain")
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per run, compile included")
    parser.add_argument("--dynamics", nargs="+", default=["true", "learned"], choices=list(ROWS))
    parser.add_argument("--horizon", type=int, default=2, help="lookahead depth of the rhirl emission")
    parser.add_argument("--chunk", type=int, default=10, help="sweeps per jitted call")
    parser.add_argument("--work", type=Path, default=Path("runs/table_4_4"))
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--figure-run", type=int, default=None, help="the run Figure 4.9 shows (default: --first)")
    parser.add_argument("--collect", action="store_true", help="only write the table and figure from finished runs")
    add_heldout_arguments(parser, how="arm demonstrations of the same task by the same planner experts, another "
                                      "seed drawing their starts")
    args = parser.parse_args(argv)
    if args.figure_run is None:
        args.figure_run = args.first
    return args


def run_one(args, arm, r: int) -> None:
    """Simulate run r's demonstrations and run NPBRS on them with each model; writes record.json."""
    from npbrs import RunConfig, run
    from npbrs.io import save_demonstrations

    work = args.work / f"r{r}"
    work.mkdir(parents=True, exist_ok=True)
    demos = work / "demos.nc"
    save_demonstrations(arm.simulate(args.trajectories, seed=r), demos)
    run_calibration(work, r, refresh=True)  # the calibration rows of the demonstrations the runs segment
    holdout = None
    if args.heldout_trajectories:  # the task is fixed; another seed draws other demonstrations of it
        holdout = save_heldout(work, arm.simulate(args.heldout_trajectories, seed=heldout_seed(r))).resolve()
    for dynamics in args.dynamics:
        cfg = RunConfig(demos=str(demos.resolve()), emission="rhirl", dynamics=dynamics, chains=args.chains,
                        sweeps=args.sweeps, time_limit=args.time_limit, seed=r, chunk=args.chunk,
                        emission_options={"horizon": args.horizon, "discount": arm.params.discount},
                        holdout=None if holdout is None else str(holdout))
        start = time.perf_counter()
        summary = run(cfg, work / dynamics, overwrite=True, progress=False)
        record = {"run": r, "dynamics": dynamics, "sweeps": summary["sweeps"],
                  "seconds": round(time.perf_counter() - start, 1),
                  "stopped_by_time_limit": summary.get("stopped_by_time_limit"),
                  "expert_reward": summary.get("expert_reward_per_trajectory"),
                  "reward": summary.get("inferred_reward_per_trajectory"),
                  "reward_ratio": summary.get("reward_ratio"),
                  "switches": summary.get("switches_per_trajectory"),
                  "expert_switches": summary.get("true_switches_per_trajectory"),
                  "skills": summary.get("skills_found", summary.get("n_skills")),
                  "hamming": summary.get("hamming"), "load_average": os.getloadavg()[0]}
        if holdout is not None:
            record.update(heldout_record(summary, work / dynamics, demos.resolve() if args.insample else None))
            record["heldout_trajectories"] = args.heldout_trajectories
        (work / dynamics / "record.json").write_text(json.dumps(record, indent=2))
        print(json.dumps(record), flush=True)


def log_joint_rhat(run_dir: Path) -> float | None:
    """R-hat (ArviZ, rank-normalised split) of the log joint over the second half of a run's sweeps; None
    with one chain or fewer than 4 sweeps."""
    import arviz as az
    import xarray as xr

    with xr.open_datatree(run_dir / "draws.nc", engine="h5netcdf") as tree:
        lj = np.asarray(tree["posterior"]["log_joint"].values)
    if lj.shape[0] < 2 or lj.shape[1] < 4:
        return None
    return float(az.rhat(lj[:, lj.shape[1] // 2:]))


def collect(args) -> list[dict]:
    """Every record.json under --work, by run and model, with the R-hat of the run's log joint."""
    records = []
    for path in args.work.glob("r*/*/record.json"):
        rec = json.loads(path.read_text())
        rec["rhat_log_joint"] = log_joint_rhat(path.parent)
        records.append(rec)
    return sorted(records, key=lambda rec: (rec["run"], list(ROWS).index(rec["dynamics"])))


def write_table(args, records: list[dict]) -> Path:
    """The Markdown table (mean ± sd over runs beside the thesis) and the per-run CSV."""
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "table_4_4.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[*_FIELDS, *heldout_names(records, table=False)])
        writer.writeheader()
        for rec in records:
            writer.writerow({k: rec.get(k) for k in writer.fieldnames})
    present = [d for d in ROWS if any(rec["dynamics"] == d for rec in records)]
    by = {d: [rec for rec in records if rec["dynamics"] == d] for d in present}
    first = {rec["run"]: rec for rec in records}.values()  # one record per run for the expert's figures

    def col(key, dynamics):
        digits = {"reward_ratio": 3, "hamming": 3, "skills": 1, "rhat_log_joint": 2}.get(key, 2)
        return stat([rec.get(key) for rec in by[dynamics]], 3 if key.startswith(("held-out", "in-sample")) else digits)

    runs = len({rec["run"] for rec in records})
    lines = ["# Table 4.4: NPBRS (rhirl) on the robot arm", "",
             f"{runs} run(s) x {args.trajectories} demonstrations, at most {args.sweeps} sweeps of {args.chains} "
             f"chain(s)" + (f" or {args.time_limit:g} s" if args.time_limit else "")
             + f", lookahead depth {args.horizon}; per trajectory, mean ± sd over runs.", "",
             "| | Expert | " + " | ".join(f"{ROWS[d]}" for d in present) + " | thesis expert | thesis true "
             "| thesis learned |", "|---|---|" + "---|" * len(present) + "---|---|---|"]
    lines.append(f"| Reward | {stat([rec['expert_reward'] for rec in first], 2)} | "
                 + " | ".join(col("reward", d) for d in present) + " | 82616 | 62314 | 22112 |")
    lines.append("| Reward ratio | 1 | " + " | ".join(col("reward_ratio", d) for d in present)
                 + " | 1 | 0.754 | 0.268 |")
    lines.append(f"| Skill switches | {stat([rec['expert_switches'] for rec in first], 2)} | "
                 + " | ".join(col("switches", d) for d in present) + " | 9 | 9.12 | 8.6 |")
    lines.append("| Skills | 5 | " + " | ".join(col("skills", d) for d in present) + " | 5 | 15.4 | 10.8 |")
    lines.append("| Hamming | 0 | " + " | ".join(col("hamming", d) for d in present) + " | | | |")
    lines.append("| R-hat of the log joint (second half) | | " + " | ".join(col("rhat_log_joint", d) for d in present)
                 + " | | | |")
    for name in heldout_names(records):
        lines.append(f"| {name[0].upper()}{name[1:]} | | " + " | ".join(col(name, d) for d in present) + " | | | |")
    lines.append("| Runs | " + str(runs) + " | " + " | ".join(str(len(by[d])) for d in present) + " | 10 | 10 | 10 |")
    lines.append("")
    lines.append(f"Per run: {stat([rec['sweeps'] for rec in records], 1)} sweeps, "
                 f"{stat([rec['seconds'] for rec in records], 0)} s wall time (compile included), load average "
                 f"{stat([rec.get('load_average') for rec in records], 1)} on {os.cpu_count()} cores; "
                 f"{sum(bool(rec.get('stopped_by_time_limit')) for rec in records)} of {len(records)} stopped by "
                 "the time limit. Per run and model: [table_4_4.csv](table_4_4.csv).")
    lines.append("")
    sizes = sorted({rec["heldout_trajectories"] for rec in records if rec.get("heldout_trajectories")})
    note = heldout_note(records, f"{'/'.join(map(str, sizes)) or '?'} arm demonstrations per run of the same task by "
                                 "the same planner experts from other starts (the task is fixed), one file per run "
                                 "scored by both models")
    if note:
        lines += [note]
    lines.append(calibration_section(run_calibration(args.work / f"r{r}", r)
                                     for r in sorted({rec["run"] for rec in records})))
    md = args.out / "table_4_4.md"
    md.write_text("\n".join(lines) + "\n")
    return md


def write_figure(args) -> None:
    """Figure 4.9 from the run ``--figure-run`` (the models finished in it), if any."""
    source = args.work / f"r{args.figure_run}"
    done = [d for d in ROWS if (source / d / "record.json").exists()]
    if not done:
        return
    arm_segmentation_figure(source / "demos.nc", [(ROWS[d], source / d) for d in done], args.out, show=3)


def main(argv=None) -> int:
    args = parse_args(argv)
    start_jax()
    if not args.collect:
        from npbrs.domains.arm import ArmDomain

        arm = ArmDomain()
        for r in range(args.first, args.first + args.runs):
            run_one(args, arm, r)
            write_table(args, collect(args))
    records = collect(args)
    if not records:
        print(f"no finished runs under {args.work}", file=sys.stderr)
        return 1
    md = write_table(args, records)
    write_figure(args)
    print(md.read_text())
    print(f"wrote {md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
