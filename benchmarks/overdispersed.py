"""Same versus overdispersed chain starts, and map versus sample updates: what the diagnostics say.

``starts``: for mocap6 (ar) and a highway problem (irl), runs with ``init_spread = "same"`` and
``"overdispersed"`` (same seed, chains, time limit) and prints, per run, the overall verdict, the R-hat of the
label-invariant quantities, the co-assignment distance between chains and the Hamming distance of every
chain to the consensus. ``modes``: the highway irl emission with ``mode = "map"`` and ``"sample"``: the wall
time (compile included) and sweeps at which a chain's z first comes within ``--target`` Hamming of the true
skills, and the diagnostics. Rows go to a JSON file (``--json``) for docs/results/overdispersed.md.

    python benchmarks/overdispersed.py starts --chains 2 --time-limit 150
    python benchmarks/overdispersed.py modes --chains 2 --time-limit 200 --target 0.05
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _demos(which: str, runs: Path, args) -> Path:
    from npbrs.io import load_mocap6, save_demonstrations

    path = runs / f"{which}.nc"
    if which == "mocap6":
        save_demonstrations(load_mocap6(args.data), path)
    else:
        from npbrs.domains import get_domain
        from npbrs.domains.experts import simulate_switching

        save_demonstrations(simulate_switching(get_domain("highway"), args.trajectories, args.length, 0.02, 0), path)
    return path


def _row(name, out, extra):
    import numpy as np
    import xarray as xr

    from npbrs.analysis.diagnostics import diagnose

    summary = json.loads((out / "summary.json").read_text())
    d = diagnose(out)
    row = dict(run=name, **extra, sweeps=summary["sweeps"], wall_s=summary["wall_s"],
               hamming_chosen=summary.get("hamming"), mode=d.mode, ok=d.ok, verdict=d.verdict,
               rhat={q.name: None if q.rhat is None else round(q.rhat, 3) for q in d.quantities},
               status={q.name: q.status for q in d.quantities},
               z_max_distance=None if d.z is None else round(d.z.max_distance, 4),
               z_within=None if d.z is None else [round(x, 4) for x in d.z.within],
               hamming_to_consensus=None if d.z is None else [round(x, 4) for x in d.z.hamming],
               skills_per_chain=None if d.z is None else [round(x, 2) for x in d.z.n_skills])
    tree = xr.open_datatree(out / "draws.nc", engine="h5netcdf")
    if "hamming" in tree["posterior"]:
        ham = np.asarray(tree["posterior"]["hamming"].values)
        row["final_hamming_per_chain"] = [round(float(x), 4) for x in ham[:, -1]]
        row["_ham"] = ham
        row["_elapsed"] = np.asarray(tree["sample_stats"]["elapsed_s"].values)
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["starts", "modes"])
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "mocap6"))
    p.add_argument("--problems", nargs="+", default=["mocap6", "highway"])
    p.add_argument("--chains", type=int, default=2)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--time-limit", type=float, default=150.0)
    p.add_argument("--sweeps", type=int, default=10**6)
    p.add_argument("--trajectories", type=int, default=16)
    p.add_argument("--length", type=int, default=500)
    p.add_argument("--target", type=float, default=0.05)
    p.add_argument("--runs", default="/tmp/npbrs-overdispersed")
    p.add_argument("--json", default="")
    args = p.parse_args(argv)

    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment()
    configure_jax()
    import numpy as np

    from npbrs import RunConfig, run

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    rows = []
    if args.what == "starts":
        for problem in args.problems:
            demos = _demos(problem, runs, args)
            for spread in ("same", "overdispersed"):
                out = runs / f"{problem}_{spread}"
                cfg = RunConfig(demos=str(demos), emission="ar" if problem == "mocap6" else "irl", chains=args.chains,
                                sweeps=args.sweeps, seed=args.seed, time_limit=args.time_limit, init_spread=spread)
                run(cfg, out, overwrite=True, progress=False)
                rows.append(_row(f"{problem}_{spread}", out, dict(problem=problem, init_spread=spread)))
                print(json.dumps({k: v for k, v in rows[-1].items() if not k.startswith("_")}), flush=True)
    else:
        demos = _demos("highway", runs, args)
        for mode in ("map", "sample"):
            out = runs / f"highway_{mode}"
            cfg = RunConfig(demos=str(demos), emission="irl", chains=args.chains, sweeps=args.sweeps, seed=args.seed,
                            time_limit=args.time_limit, emission_options={"mode": mode})
            run(cfg, out, overwrite=True, progress=False)
            row = _row(f"highway_{mode}", out, dict(problem="highway", emission_mode=mode))
            ham, elapsed = row["_ham"], row["_elapsed"]
            hit = [np.flatnonzero(h <= args.target) for h in ham]
            row["target"] = args.target
            row["s_to_target_per_chain"] = [round(float(e[h[0]]), 1) if h.size else None for e, h in zip(elapsed, hit)]
            row["sweeps_to_target_per_chain"] = [int(h[0] + 1) if h.size else None for h in hit]
            row["sweeps_per_s"] = round(ham.shape[1] / float(elapsed[0, -1] - elapsed[0, 0] + 1e-9), 2)
            row["min_hamming_per_chain"] = [round(float(h.min()), 4) for h in ham]
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if not k.startswith("_")}), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows],
                                              indent=1))


if __name__ == "__main__":
    sys.exit(main())
