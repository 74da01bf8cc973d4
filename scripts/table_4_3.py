"""Thesis Table 4.3 and Figure 4.7: NPBRS with receding-horizon IRL on the boat domain, true and learned model.

For each run r the script simulates N x T boat demonstrations whose depth-6 planner experts switch skill
with probability p per step (seed r; thesis: 8 x 500), runs NPBRS with the ``rhirl`` emission twice through
the Python API (:func:`npbrs.inference.run.run`): with the domain's true simulator as the planners'
lookahead model (``dynamics="true"``) and with a forest model learned from the same demonstrations
(``dynamics="learned"``, :func:`npbrs.domains.continuous.learned_lookahead`), and reads each run's
``summary.json``: the reward per trajectory of the inferred skills' planners replayed along the inferred
segmentation in the demonstrations' world and rewarded by the true skills (:mod:`npbrs.analysis.evaluate`),
switches per trajectory, skills found, the Hamming distance and the wall time (compilation included).

Runs can be split over processes (``--first``, ``--runs``); every finished run leaves ``record.json`` in its
directory under ``--work`` and the table (``OUT/table_4_3.md``, ``.csv``) is written from all the records
found there, beside the thesis's figures. ``--collect`` only writes the table. The figure
(``OUT/figure_4_7.png``: the true skills and both chosen segmentations of the first trajectories of run
``--figure-run``) is drawn when that run is finished.
Below the table, a Calibration section gives the true experts replayed in the same demonstrations with two
skills merged, one skill, and switches shifted 5 steps, greedy and Boltzmann
(:mod:`npbrs.analysis.calibration`): what the reward ratio can tell apart. Each run keeps its rows in
``WORK/r<r>/calibration.json``.

Smoke test: ``python scripts/table_4_3.py --runs 1 --trajectories 2 --length 30 --sweeps 2 --out /tmp/t --work /tmp/t/runs``.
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
from _common import (RESULTS, add_demonstration_arguments, add_heldout_arguments, add_run_arguments,  # noqa: E402
                     calibration_section, heldout_cells, heldout_names, heldout_note, heldout_record, heldout_seed,
                     plot_segmentations, run_calibration, save_heldout, start_jax, stat)

__all__ = ["THESIS", "main"]

#: Table 4.3 of the thesis (Ranchod 2017, section 4.4.1), averages over 10 runs
THESIS = {
    "Expert": {"reward": 20225, "switches": 3.75, "skills": 3},
    "True model": {"reward": 17724, "switches": 14.20, "skills": 12},
    "Learned model": {"reward": 16111, "switches": 12.13, "skills": 14.2},
}
ROWS = {"true": "True model", "learned": "Learned model"}
_FIGURES = ("inferred_reward_per_trajectory", "expert_reward_per_trajectory", "reward_ratio",
            "switches_per_trajectory", "true_switches_per_trajectory", "skills_found", "hamming", "wall_s",
            "sweeps")


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Reproduce thesis Table 4.3 and Figure 4.7 (boat domain).")
    parser.add_argument("--runs", type=int, default=10, help="runs to do in this process; thesis: 10")
    parser.add_argument("--first", type=int, default=0, help="seed of the first run")
    add_demonstration_arguments(parser, trajectories=8, length=500, switch_prob=0.008)
    add_run_arguments(parser, sweeps=100, chains=1)
    parser.add_argument("--dynamics", default="true,learned", help="comma-separated: true, learned")
    parser.add_argument("--out", type=Path, default=RESULTS, help="table and figure directory")
    parser.add_argument("--work", type=Path, default=Path("runs") / "table_4_3", help="run directories")
    parser.add_argument("--figure-run", type=int, default=0, help="the run whose segmentations Figure 4.7 shows")
    parser.add_argument("--collect", action="store_true", help="only write the table from finished runs")
    add_heldout_arguments(parser, how="boat demonstrations simulated like the run's own")
    args = parser.parse_args(argv)
    args.dynamics = [d.strip() for d in args.dynamics.split(",") if d.strip()]
    if not args.dynamics or set(args.dynamics) - set(ROWS):
        parser.error(f"--dynamics: choose from {', '.join(ROWS)}")
    return args


def run_one(args, r: int) -> None:
    """Simulate run r's demonstrations and run NPBRS with every requested model; write record.json files."""
    from npbrs.domains import get_domain
    from npbrs.domains.continuous import simulate_switching
    from npbrs import RunConfig, run
    from npbrs.io import save_demonstrations

    run_dir = args.work / f"r{r}"
    run_dir.mkdir(parents=True, exist_ok=True)
    demos_path = run_dir / "demos.nc"
    demos = simulate_switching(get_domain("boat"), args.trajectories, args.length, args.switch_prob, seed=r)
    if not demos_path.exists():  # another process doing the other model of the same run may have written it
        tmp = run_dir / f"demos.{os.getpid()}.nc"
        save_demonstrations(demos, tmp)
        os.replace(tmp, demos_path)
    run_calibration(run_dir, r, refresh=True)  # the calibration rows of the demonstrations the runs segment
    holdout = None
    if args.heldout_trajectories:
        holdout = save_heldout(run_dir, simulate_switching(get_domain("boat"), args.heldout_trajectories, args.length,
                                                           args.switch_prob, seed=heldout_seed(r)))
    for dynamics in args.dynamics:
        t0 = time.time()
        cfg = RunConfig(demos=str(demos_path), emission="rhirl", dynamics=dynamics, chains=args.chains,
                        sweeps=args.sweeps, time_limit=args.time_limit, seed=r, num_modes=args.num_modes,
                        holdout=None if holdout is None else str(holdout))
        summary = run(cfg, run_dir / dynamics, overwrite=True, progress=False)
        record = {"run": r, "dynamics": dynamics, **{k: summary.get(k) for k in _FIGURES},
                  "load_average": os.getloadavg()[0]}
        if holdout is not None:
            record.update(heldout_record(summary, run_dir / dynamics, demos_path if args.insample else None))
            record["heldout_trajectories"] = args.heldout_trajectories
        (run_dir / dynamics / "record.json").write_text(json.dumps(record, indent=2))
        print(f"[table_4_3] run {r} {ROWS[dynamics]}: ratio {record['reward_ratio']:.3f}, skills "
              f"{record['skills_found']}, switches {record['switches_per_trajectory']:.2f}, Hamming "
              f"{record['hamming']:.3f}, {record['sweeps']} sweeps, {time.time() - t0:.0f} s, load "
              f"{record['load_average']:.1f}", file=sys.stderr, flush=True)


def collect(args) -> list[dict]:
    """Every record.json under --work."""
    return [json.loads(p.read_text()) for p in sorted(args.work.glob("r*/*/record.json"))]


def write_table(args, records: list[dict]) -> Path:
    """The Markdown table (means ± sd over runs, beside the thesis) and the per-run CSV."""
    args.out.mkdir(parents=True, exist_ok=True)
    extra = heldout_names(records)
    header = ("| | reward / trajectory | ratio to expert | switches / trajectory | skills | Hamming | runs | "
              "thesis reward | thesis ratio | thesis switches | thesis skills |" + "".join(f" {n} |" for n in extra))
    lines = ["# Table 4.3: the boat domain (rhirl emission)", "", header, "|" + "---|" * (11 + len(extra))]
    by_run = {}
    for rec in records:
        by_run.setdefault(rec["run"], rec)
    expert = [rec["expert_reward_per_trajectory"] for rec in by_run.values()]
    true_sw = [rec["true_switches_per_trajectory"] for rec in by_run.values()]
    ref = THESIS["Expert"]
    lines.append(f"| Expert | {stat(expert, 1)} | 1 | {stat(true_sw, 2)} | 3 | 0 | {len(by_run)} | "
                 f"{ref['reward']} | 1 | {ref['switches']} | {ref['skills']} |" + " — |" * len(extra))
    for dynamics, row in ROWS.items():
        recs = [rec for rec in records if rec["dynamics"] == dynamics]
        if not recs:
            continue
        ref = THESIS[row]
        lines.append(
            f"| {row} | {stat([r['inferred_reward_per_trajectory'] for r in recs], 1)} | "
            f"{stat([r['reward_ratio'] for r in recs], 3)} | {stat([r['switches_per_trajectory'] for r in recs], 2)} | "
            f"{stat([r['skills_found'] for r in recs], 1)} | {stat([r['hamming'] for r in recs], 3)} | {len(recs)} | "
            f"{ref['reward']} | {ref['reward'] / THESIS['Expert']['reward']:.3f} | {ref['switches']} | "
            f"{ref['skills']} |" + "".join(f" {cell} |" for cell in heldout_cells(recs, extra)))
    walls = [r["wall_s"] for r in records]
    sweeps = [r["sweeps"] for r in records]
    loads = [r.get("load_average") for r in records]
    lines += ["", f"Per run: {stat(sweeps, 0)} sweeps of one chain, {stat(walls, 0)} s wall time (compile "
              f"included), load average {stat(loads, 1)} on 2 cores. The domain is a reimplementation, so "
              "absolute rewards differ from the thesis's; the ratio to the expert's reward is the comparable "
              "figure. Hamming: after one-to-one alignment of inferred to true skills, unmatched steps count "
              "as errors.", ""]
    sizes = sorted({rec["heldout_trajectories"] for rec in records if rec.get("heldout_trajectories")})
    note = heldout_note(records, f"{'/'.join(map(str, sizes)) or '?'} boat trajectories per run simulated like the "
                                 "run's own (one file per run, scored by each model run on it)")
    if note:
        lines += [note]
    lines.append(calibration_section(run_calibration(args.work / f"r{r}", r) for r in sorted(by_run)))
    md = args.out / "table_4_3.md"
    md.write_text("\n".join(lines) + "\n")
    with open(args.out / "table_4_3.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["run", "dynamics", *_FIGURES, "load_average",
                                                *heldout_names(records, table=False)])
        writer.writeheader()
        for rec in records:
            writer.writerow({k: rec.get(k) for k in writer.fieldnames})
    return md


def write_figure(args) -> Path | None:
    """Figure 4.7 from the run ``--figure-run`` (both models finished), else None."""
    import xarray as xr

    from npbrs.analysis.metrics import majority_labels

    run_dir = args.work / f"r{args.figure_run}"
    done = [d for d in ROWS if (run_dir / d / "record.json").exists()]
    if not done:
        return None
    demos = xr.load_dataset(run_dir / "demos.nc")
    truth = demos["true_skill"].values.astype(np.int64)
    result = {}
    for dynamics in done:
        seg = xr.load_dataset(run_dir / dynamics / "segmentation.nc", engine="h5netcdf")
        z, mask = seg["z"].values.astype(np.int64), seg["mask"].values.astype(bool)
        result[dynamics] = (z, majority_labels(z, truth, mask))
    path = args.out / "figure_4_7.png"
    plot_segmentations(demos, result, 4, "Figure 4.7: boat domain, rhirl emission", path,
                       labels={d: f"NPBRS, {ROWS[d].lower()}" for d in result})
    return path


def main(argv=None) -> int:
    args = parse_args(argv)
    start_jax()  # float64, as the command line runs
    if not args.collect:
        for r in range(args.first, args.first + args.runs):
            run_one(args, r)
    records = collect(args)
    if records:
        print(f"wrote {write_table(args, records)}", file=sys.stderr)
    figure = write_figure(args)
    if figure is not None:
        print(f"wrote {figure}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
