"""Users' own demonstrations: the noisy 2-D point mass (tests/pointmass.py), rhirl with everything learned
from the file against the ar emission on the same file.

The point mass stands for data from a world npbrs did not write: the file has ``state``, ``action``,
``length`` and ``true_skill`` and no ``domain`` attribute, so ``--emission rhirl --dynamics learned``
learns the dynamics (forests), the standardisation and the reward features (radial basis functions at
k-means centres) from the demonstrations alone (npbrs.domains.demonstrations). Each arm is the command line
itself (``npbrs run FILE --emission E [--dynamics learned] --chains C --time-limit S``, compile included, a
fresh process with the persistent compilation cache as the user has it). The Hamming distance of every
sweep's z to the true skills and the wall time it was reached come from the run's draws; the chosen
segmentation's figures from its summary. Writes docs/results/pointmass.{md,csv,png} and the segmentation
figures pointmass_segmentation_{rhirl,ar}.png.

    python benchmarks/pointmass.py --trajectories 16 --length 200 --time-limit 300 --chains 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

ARMS = {"rhirl": ["--emission", "rhirl", "--dynamics", "learned"], "ar": ["--emission", "ar"]}
TARGET = 0.15


def _run_arm(name, demos, runs, args):
    out = runs / name
    cmd = [sys.executable, "-m", "npbrs.cli", "run", str(demos), *ARMS[name], "--chains", str(args.chains),
           "--sweeps", str(10**6), "--time-limit", str(args.time_limit), "--seed", str(args.seed), "--out",
           str(out), "--overwrite", "--quiet"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    t0 = time.time()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    return out, wall, " ".join(["npbrs", "run", demos.name, *ARMS[name], "--chains", str(args.chains),
                                "--time-limit", str(args.time_limit), "--seed", str(args.seed)])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trajectories", type=int, default=16)
    p.add_argument("--length", type=int, default=200)
    p.add_argument("--switch-prob", type=float, default=0.02)
    p.add_argument("--chains", type=int, default=2)
    p.add_argument("--time-limit", type=float, default=300.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--runs", default="/tmp/npbrs-pointmass-runs")
    args = p.parse_args(argv)

    os.environ.setdefault("MPLBACKEND", "Agg")
    import numpy as np
    import xarray as xr

    from npbrs.analysis.plots import plot_segmentation
    from npbrs.io import save_demonstrations
    from pointmass import simulate

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    demos = runs / "pointmass.nc"
    ds = simulate(args.trajectories, args.length, switch_prob=args.switch_prob, seed=args.seed)
    save_demonstrations(ds, demos)
    rows, curves = [], []
    for name in args.arms:
        out, wall, command = _run_arm(name, demos, runs, args)
        summary = json.loads((out / "summary.json").read_text())
        tree = xr.open_datatree(out / "draws.nc", engine="h5netcdf")
        ham = np.asarray(tree["posterior"]["hamming"].values)  # (chain, sweep)
        elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)[0]
        below = np.flatnonzero((ham <= TARGET).any(axis=0))
        row = {"arm": name, "command": command, "sweeps": summary["sweeps"], "wall_s": round(summary["wall_s"], 1),
               "process_s": round(wall, 1), "first_call_s": summary.get("compile", {}).get("first_call_s"),
               "hamming": round(summary["hamming"], 4), "skills": summary["n_skills"],
               "true_skills": summary["true_skills"],
               f"first_s_at_or_below_{TARGET}": round(float(elapsed[below[0]]), 1) if below.size else None,
               "min_hamming": round(float(ham.min()), 4)}
        rows.append(row)
        curves.append((name, elapsed, ham.mean(0)))
        seg = xr.open_dataset(out / "segmentation.nc", engine="h5netcdf")
        truth = ds["true_skill"].values[:, int(seg.attrs.get("time_offset", 0)):][:, : seg["z"].shape[1]]
        fig = plot_segmentation(np.asarray(seg["z"].values), np.asarray(seg["mask"].values, bool), truth,
                                skill_names=["goal A", "goal B", "goal C"], max_trajectories=8,
                                title=f"point mass, {name}: Hamming {summary['hamming']:.3f}, "
                                      f"{summary['n_skills']} skills (true 3)")
        Path(args.out).mkdir(parents=True, exist_ok=True)
        fig.savefig(Path(args.out) / f"pointmass_segmentation_{name}.png", dpi=110)
        print(json.dumps(row), flush=True)

    cols = [c for c in rows[0] if c != "command"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join("-" if r[c] is None else str(r[c]) for c in cols) + " |" for r in rows]
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    machine = (f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end (the machine is shared), "
               f"{time.strftime('%Y-%m-%d %H:%M')}")
    commands = "\n".join(f"    {r['command']}" for r in rows)
    (out / "pointmass.md").write_text(
        f"# Users' own demonstrations: the noisy point mass\n\n"
        f"{args.trajectories} trajectories x {args.length} steps of tests/pointmass.py (3 goal-reaching skills, "
        f"random actions 10% of the time, Gaussian motion noise, switch probability {args.switch_prob}, seed "
        f"{args.seed}; no domain attribute). Written by `python benchmarks/pointmass.py --trajectories "
        f"{args.trajectories} --length {args.length} --time-limit {args.time_limit:g} --chains {args.chains}`, "
        f"which runs\n\n{commands}\n\n"
        f"`wall_s` is the run's own clock (compile included), `first_call_s` the first jitted call (compilation "
        f"and one sweep; small when the persistent compilation cache already holds the program), `hamming` and "
        f"`skills` those of the chosen "
        f"segmentation, `first_s_at_or_below_{TARGET}` the wall time of the first sweep in which some chain's z "
        f"had Hamming <= {TARGET}.\n\nMachine: {machine}\n\n{table}\n\n"
        f"![rhirl](pointmass_segmentation_rhirl.png)\n\n![ar](pointmass_segmentation_ar.png)\n\n"
        f"![Hamming against wall time](pointmass.png)\n")
    with open(out / "pointmass.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in rows:
            fh.write(",".join("" if r[c] is None else str(r[c]) for c in cols) + "\n")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for name, t, h in curves:
        ax.plot(t, h, label=name)
    ax.axhline(TARGET, color="k", ls="--", lw=1, label=f"target {TARGET}")
    ax.set(xlabel="wall time (s, compile included)", ylabel="Hamming distance (mean over chains)", ylim=(0, 1))
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pointmass.png", dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
