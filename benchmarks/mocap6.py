"""mocap6 benchmark (AR(1) emission): Hamming distance and number of behaviours against wall time.

Each run is ``npbrs run`` through the Python API with a time limit (compile time included); the Hamming
distance of every sweep's z to the human labels (Hungarian alignment, pooled, unmatched states counted as
errors) and the wall time at which it was reached come from the run's draws; beside the chosen draw's
one-to-one Hamming, its many-to-one Hamming (``hamming_m2o_chosen``: every inferred behaviour read as the human
label holding most of its steps) and the number of behaviours found and labelled. Prints a Markdown table and
writes it, a CSV and a plot into docs/results/.

    python benchmarks/mocap6.py --seeds 1 2 3 --time-limit 600 --chains 1

``--heldout``: leave one sequence out instead. Fold i trains on the other five sequences (the file keeps the
six-sequence time axis, so every fold has the same shapes and shares one compiled sweep) with the held-out
sequence i as the run's ``holdout`` (npbrs.analysis.heldout): its log predictive density per step under the
run's kept draws (the ``ar`` emission observes the states, so this is a density, not an accuracy; five of
the 12 behaviours occur in one sequence only, so a fold may hold out behaviours it never trained on) and the
Hamming distance of the segmentation inferred for it under the run's behaviours (Hungarian matching within
that one sequence), beside the same evaluation of the five training sequences (in-sample) and the run's own
Hamming on them. Writes docs/results/mocap6_heldout.{md,csv} (``--tag``); each fold keeps its row in its run
directory (``heldout_row.json``), from which ``--collect`` rewrites the table (after rerunning some folds).

    python benchmarks/mocap6.py --heldout --seeds 1 --time-limit 90 --chains 1
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "mocap6"))
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--chains", type=int, nargs="+", default=[1])
    p.add_argument("--time-limit", type=float, default=600.0)
    p.add_argument("--init", default="agglomerative", choices=["agglomerative", "unique"])
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--runs", default="/tmp/npbrs-mocap6-runs")
    p.add_argument("--tag", default="")
    p.add_argument("--min-duration", type=int, default=1, help="the runs' min_duration (npbrs.model.durations)")
    p.add_argument("--heldout", action="store_true",
                   help="leave-one-sequence-out folds (see the module docstring) instead of the full-data runs")
    p.add_argument("--folds", type=int, nargs="+", default=None,
                   help="with --heldout, the sequences (0-5) held out in turn (default: all)")
    p.add_argument("--collect", action="store_true",
                   help="with --heldout, only write the table from the folds' finished runs under --runs")
    args = p.parse_args(argv)
    if args.heldout:
        return heldout_folds(args)

    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment()
    configure_jax()
    import numpy as np
    import xarray as xr

    from npbrs import RunConfig, run
    from npbrs.io import load_mocap6, save_demonstrations

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    demos = runs / "mocap6.nc"
    save_demonstrations(load_mocap6(args.data), demos)
    checkpoints = [60, 120, 300, 600, 1200]
    rows = []
    curves = []
    for chains in args.chains:
        for seed in args.seeds:
            tail = f"_d{args.min_duration}" if args.min_duration > 1 else ""
            name = runs / f"c{chains}_s{seed}_{args.init}{tail}"
            cfg = RunConfig(demos=str(demos), emission="ar", chains=chains, sweeps=10**7, seed=seed,
                            time_limit=args.time_limit, init=args.init, min_duration=args.min_duration)
            summary = run(cfg, name, overwrite=True, progress=False)
            tree = xr.open_datatree(name / "draws.nc", engine="h5netcdf")
            ham = np.asarray(tree["posterior"]["hamming"].values)
            skills = np.asarray(tree["posterior"]["n_skills"].values)
            elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)
            row = {"chains": chains, "seed": seed, "sweeps": summary["sweeps"], "wall_s": summary["wall_s"],
                   "hamming_chosen": summary["hamming"], "skills_chosen": summary["n_skills"],
                   "sweeps_per_s": summary["sweeps"] / summary["wall_s"]}
            # many-to-one (every inferred behaviour read as its majority label) and the true behaviour count
            row["hamming_m2o_chosen"] = summary["hamming_many_to_one"]
            row["true_skills"] = summary["true_skills"]
            for t in checkpoints:
                if t <= args.time_limit + 1:
                    sel = elapsed[0] <= t
                    row[f"hamming@{t}s"] = float(np.mean(ham[:, sel][:, -1])) if sel.any() else float("nan")
            row["min_hamming"] = float(ham.min())
            rows.append(row)
            curves.append((chains, seed, elapsed[0], ham.mean(0), skills.mean(0)))
            print(json.dumps(row), flush=True)
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"_{args.tag}" if args.tag else ""
    machine = f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end, {time.strftime('%Y-%m-%d')}"
    (out / f"mocap6{tag}.md").write_text(f"# mocap6, AR(1), init={args.init}, min_duration={args.min_duration}\n\n"
                                         f"Machine: {machine}\n\n{table}\n")
    with open(out / f"mocap6{tag}.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in rows:
            fh.write(",".join(str(r[c]) for c in cols) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for chains, seed, t, h, k in curves:
        axes[0].plot(t, h, label=f"{chains} chain(s), seed {seed}")
        axes[1].plot(t, k)
    axes[0].axhline(0.20, color="k", ls="--", lw=1, label="published BP-AR-HMM (~0.2, hours)")
    axes[0].axhline(0.30, color="gray", ls=":", lw=1, label="best HDP-AR-HMM (0.30)")
    axes[0].set(xlabel="wall time (s, compile included)", ylabel="Hamming distance", ylim=(0, 0.8))
    axes[1].axhline(12, color="k", ls="--", lw=1)
    axes[1].set(xlabel="wall time (s)", ylabel="behaviours used (true: 12)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"mocap6{tag}.png", dpi=110)
    return 0


def heldout_folds(args) -> int:
    """``--heldout``: one ``ar`` run per seed and held-out sequence; a Markdown table and a CSV."""
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment()
    configure_jax()
    import numpy as np

    from npbrs import RunConfig, run
    from npbrs.analysis.heldout import evaluate_heldout
    from npbrs.io import load_mocap6, save_demonstrations

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    full = load_mocap6(args.data)
    names = full.attrs["sequence_names"].split(",")
    folds = list(range(len(names))) if args.folds is None else args.folds
    rows = []
    for chains in args.chains:
        for seed in args.seeds:
            for fold in folds:
                keep = [i for i in range(len(names)) if i != fold]
                train, held = full.isel(trajectory=keep), full.isel(trajectory=[fold])
                train.attrs["sequence_names"] = ",".join(names[i] for i in keep)
                held.attrs["sequence_names"] = names[fold]
                train_path, held_path = runs / f"train_without_{fold}.nc", runs / f"heldout_{fold}.nc"
                save_demonstrations(train, train_path)
                save_demonstrations(held, held_path)
                tail = f"_d{args.min_duration}" if args.min_duration > 1 else ""
                name = runs / f"heldout_c{chains}_s{seed}_f{fold}_{args.init}{tail}"
                if args.collect:
                    if (name / "heldout_row.json").exists():
                        rows.append(json.loads((name / "heldout_row.json").read_text()))
                    continue
                cfg = RunConfig(demos=str(train_path), emission="ar", chains=chains, sweeps=10**7, seed=seed,
                                time_limit=args.time_limit, init=args.init, holdout=str(held_path),
                                min_duration=args.min_duration)
                summary = run(cfg, name, overwrite=True, progress=False)
                out = summary.get("heldout", {})
                if "error" in out:
                    raise SystemExit(f"held-out evaluation of {held_path} failed: {out['error']}")
                own = evaluate_heldout(name, train_path, write=False)
                row = {"chains": chains, "seed": seed, "held_out": names[fold],
                       "held_out_steps": out["steps"], "sweeps": summary["sweeps"], "wall_s": summary["wall_s"],
                       "skills_chosen": summary["n_skills"], "hamming_chosen": summary["hamming"],
                       "hamming_m2o_chosen": summary["hamming_many_to_one"],
                       "insample_log_density": own["state_log_density_per_step"],
                       "insample_hamming": own["hamming"],
                       "heldout_log_density": out["state_log_density_per_step"],
                       "heldout_hamming": out["hamming"], "heldout_hamming_m2o": out["hamming_many_to_one"],
                       "heldout_cp_f1": out["change_point_f1"],
                       "heldout_skills_used": out["skills_used"],
                       "heldout_true_skills": int(np.unique(held["true_skill"].values[0, : out["steps"]]).size),
                       "draws": out["draws"], "load_average": round(os.getloadavg()[0], 2)}
                rows.append(row)
                (name / "heldout_row.json").write_text(json.dumps(row, indent=1))
                print(json.dumps(row), flush=True)
    if not rows:
        raise SystemExit(f"no finished held-out fold under {runs}")
    cols = [c for c in rows[0] if c != "load_average"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c, ""))
                                       for c in cols) + " |")  # rows collected from folds run before a column existed leave it blank
    table = "\n".join(lines)

    def mean(key):
        return float(np.mean([r[key] for r in rows]))

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"_{args.tag}" if args.tag else "_heldout"
    loads = [r["load_average"] for r in rows if "load_average" in r]
    machine = (f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}"
               + (f", load average {min(loads):.1f} to {max(loads):.1f} at the ends of the folds" if loads else ""))
    text = (f"# mocap6, AR(1), leave one sequence out, init={args.init}\n\nMachine: {machine}. Each row: train on "
            f"the other five sequences for {args.time_limit:g} s (compile included), score the held-out one "
            "(npbrs.analysis.heldout, at most 20 kept draws). Log densities are per step of the 12-dimensional "
            "states as the files hold them (zero-mean per sequence, not variance-normalised: held-out and "
            "in-sample comparable with each other, not with other data). Five of the 12 behaviours occur in one "
            "sequence only, so a held-out sequence may hold behaviours its training folds never saw. "
            "Hamming: after Hungarian matching (held-out: within the one sequence; in-sample: z inferred afresh "
            "for the five training sequences; chosen: the run's own chosen draw).\n\n"
            f"{table}\n\nMeans over {len(rows)} fold(s): held-out log density/step "
            f"{mean('heldout_log_density'):.3f} (in-sample {mean('insample_log_density'):.3f}), held-out Hamming "
            f"{mean('heldout_hamming'):.3f} (in-sample {mean('insample_hamming'):.3f}, chosen draw "
            f"{mean('hamming_chosen'):.3f}), held-out change-point F1 {mean('heldout_cp_f1'):.3f}.\n")
    print(text)
    (out / f"mocap6{tag}.md").write_text(text)
    with open(out / f"mocap6{tag}.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in rows:
            fh.write(",".join(str(r.get(c, "")) for c in cols) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
