"""mocap6 benchmark (AR(1) emission): Hamming distance and number of behaviours against wall time.

Each run is ``npbrs run`` through the Python API with a time limit (compile time included); the Hamming
distance of every sweep's z to the human labels (Hungarian alignment, pooled, unmatched states counted as
errors) and the wall time at which it was reached come from the run's draws. Prints a Markdown table and
writes it, a CSV and a plot into docs/results/.

    python benchmarks/mocap6.py --seeds 1 2 3 --time-limit 600 --chains 1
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
    args = p.parse_args(argv)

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
            name = runs / f"c{chains}_s{seed}_{args.init}"
            cfg = RunConfig(demos=str(demos), emission="ar", chains=chains, sweeps=10**7, seed=seed,
                            time_limit=args.time_limit, init=args.init)
            summary = run(cfg, name, overwrite=True, progress=False)
            tree = xr.open_datatree(name / "draws.nc", engine="h5netcdf")
            ham = np.asarray(tree["posterior"]["hamming"].values)
            skills = np.asarray(tree["posterior"]["n_skills"].values)
            elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)
            row = {"chains": chains, "seed": seed, "sweeps": summary["sweeps"], "wall_s": summary["wall_s"],
                   "hamming_chosen": summary["hamming"], "skills_chosen": summary["n_skills"],
                   "sweeps_per_s": summary["sweeps"] / summary["wall_s"]}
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
    (out / f"mocap6{tag}.md").write_text(f"# mocap6, AR(1), init={args.init}\n\nMachine: {machine}\n\n{table}\n")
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


if __name__ == "__main__":
    sys.exit(main())
