"""Where the reward emissions' chains start: the unique start against the fitted one (npbrs.inference.init_fitted).

    python benchmarks/irl_start.py                      # 8 gridworld seeds and the highway, 60 s per run
    python benchmarks/irl_start.py --seeds 100 101 --highway-seeds --time-limit 30 --out /tmp/irl_start.md
    python benchmarks/irl_start.py --seeds $(seq 100 115) --highway-seeds --sweeps 200 --out irl_start_200sweeps.md

The gridworld: 7 x 7 (49 states, ``npbrs.domains.tabular.gridworld``) with 4 reward skills, the goal rewards
of tests/test_irl_segmentation.py at the four corners (tests/goal_gridworld.py), demonstrations of data seeds
the test never uses (100 onwards), the irl emission with the test's options (discount 0.9, tau 5). The
highway: ``npbrs simulate highway --trajectories 16 --length 500 --seed S``, the irl emission's defaults.
One chain, ``--time-limit`` seconds per run and no sweep limit (or ``--sweeps`` and no time limit). Every start
is run once first so that compilation is out of the timings (the runs of one process share their programs,
npbrs.inference.programs); the seconds of that warm-up are reported apart. For every run: sweeps, the
Hamming distance after the first sweep, of the chosen segmentation (summary.json) and of the last sweep, the
skills, and the first sweep and second at which a sweep's Hamming distance was <= 0.05. Writes the tables
(Markdown) with the load average and the command.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

TARGET = 0.05
#: the irl emission's options (those of tests/test_irl_segmentation.py)
OPTIONS = dict(discount=0.9, tau=5.0)


def _highway(work: Path, seed: int) -> tuple[str, None]:
    """``npbrs simulate highway --trajectories 16 --length 500 --seed SEED`` (switch probability 0.02)."""
    from npbrs.domains import get_domain
    from npbrs.io import save_demonstrations

    demos = work / f"highway_{seed}.nc"
    if not demos.exists():
        save_demonstrations(get_domain("highway").simulate_demonstrations(16, 500, 0.02, seed), demos)
    return str(demos), None


def _problem(work: Path, seed: int, trajectories: int, length: int) -> tuple[str, str]:
    import numpy as np

    from goal_gridworld import corners, demonstrations
    from npbrs.domains.tabular import gridworld, save_mdp
    from npbrs.io import save_demonstrations

    mdp_path, demos = work / "gridworld7.nc", work / f"demos_{seed}_{trajectories}x{length}.nc"
    if not mdp_path.exists():
        save_mdp(gridworld(7), mdp_path)
    if not demos.exists():
        save_demonstrations(demonstrations(np.random.default_rng(seed), 7, corners(7), N=trajectories, T=length),
                            demos)
    return str(demos), str(mdp_path)


def _one(work: Path, demos: str, mdp: str, init: str, time_limit: float | None, seed: int, chains: int,
         sweeps: int | None = None, options: dict | None = None) -> dict:
    import numpy as np
    import xarray as xr

    from npbrs.analysis.stage import run
    from npbrs.inference.config import RunConfig

    out = work / f"run_{Path(demos).stem}_{init}_{seed}"
    cfg = RunConfig(demos=demos, mdp=mdp, emission="irl", chains=chains, sweeps=sweeps, time_limit=time_limit,
                    seed=seed, init=init, emission_options=dict(OPTIONS if options is None else options))
    summary = run(cfg, out, overwrite=True, progress=False)
    tree = xr.open_datatree(out / "draws.nc", engine="h5netcdf")
    hamming = np.asarray(tree["posterior"]["hamming"].values)  # (chain, sweep)
    elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)
    hit = [np.flatnonzero(h <= TARGET) for h in hamming]
    first = min((int(i[0]) for i in hit if i.size), default=None)
    chain = next((c for c, i in enumerate(hit) if i.size and int(i[0]) == first), 0)
    return {"sweeps": summary["sweeps"], "wall_s": summary["wall_s"], "hamming": summary["hamming"],
            "last_hamming": float(hamming[:, -1].mean()), "first_hamming": float(hamming[:, 0].mean()),
            "n_skills": summary["n_skills"],
            "first_sweep": None if first is None else first + 1,
            "first_s": None if first is None else float(elapsed[chain, first])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[100, 101, 102, 103, 104, 105, 106, 107],
                    help="data seeds of the gridworld")
    ap.add_argument("--trajectories", type=int, default=6)
    ap.add_argument("--length", type=int, default=120)
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per run")
    ap.add_argument("--sweeps", type=int, default=None,
                    help="sweeps per run instead of the time limit (200: the default of a run given neither)")
    ap.add_argument("--highway-seeds", type=int, nargs="*", default=[0],
                    help="data seeds of the highway comparison (none: skip it)")
    ap.add_argument("--chains", type=int, default=1)
    ap.add_argument("--inits", nargs="+", default=["unique", "fitted"])
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an irl emission option over the defaults (both problems), e.g. propose_learning_rate=0.3")
    ap.add_argument("--work", type=Path, default=None,
                    help="folder of the demonstrations and runs (default: a temporary one)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "irl_start.md")
    args = ap.parse_args(argv)

    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices=args.chains)
    import numpyro  # noqa: F401  (numpyro before arviz)

    configure_jax(enable_x64=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="irl_start_"))
    work.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    sections = []
    extra = {k: float(v) for k, v in (o.split("=", 1) for o in args.option)}
    problems = [("gridworld", args.seeds, lambda seed: _problem(work, seed, args.trajectories, args.length),
                 {**OPTIONS, **extra}),
                ("highway", args.highway_seeds, lambda seed: _highway(work, seed), extra)]
    for name, seeds, make, options in problems:
        if not seeds:
            continue
        warm = {}
        for init in args.inits:  # compile every start's programs once, outside the timings
            demos, mdp = make(seeds[0])
            t0 = time.time()
            _one(work, demos, mdp, init, 1e-3, 0, args.chains, options=options)
            warm[init] = time.time() - t0
            print(f"{name} warm-up {init}: {warm[init]:.0f} s", flush=True)
        rows = []
        for seed in seeds:
            demos, mdp = make(seed)
            for init in args.inits:
                r = _one(work, demos, mdp, init, None if args.sweeps else args.time_limit, seed, args.chains,
                         sweeps=args.sweeps, options=options)
                rows.append((seed, init, r))
                print(name, seed, init, r, flush=True)
        sections.append((name, rows, warm))
    load_after = os.getloadavg()
    args.out.write_text(_markdown(args, sections, load_before, load_after))
    print(f"wrote {args.out}")
    return 0


def _fmt(x, spec="{:.3f}"):
    return "never" if x is None else spec.format(x)


def _markdown(args, sections, load_before, load_after) -> str:
    import numpy as np

    seeds = " ".join(map(str, args.seeds))
    highway = " ".join(map(str, args.highway_seeds))
    budget = f"--sweeps {args.sweeps}" if args.sweeps else f"--time-limit {args.time_limit:g}"
    lines = [
        "# Where the reward emissions' chains start: unique against fitted"
        + (f" ({args.sweeps} sweeps)" if args.sweeps else ""),
        "",
        f"    python benchmarks/irl_start.py --seeds {seeds} --trajectories {args.trajectories} --length "
        f"{args.length} {budget} --highway-seeds {highway} --chains {args.chains}"
        + (f" --out {args.out.name}" if args.out.name != "irl_start.md" else ""),
        "",
        f"Every run: {args.chains} chain(s), "
        + (f"{args.sweeps} sweeps" if args.sweeps else
           f"{args.time_limit:g} s (`--time-limit`, no `--sweeps`: the run uses its time)")
        + ", the start's own work included, after a warm-up run of every start that compiled its programs "
        "(the runs of one process share them; the warm-up seconds, compilation on this machine, are given per "
        f"problem). Load average {load_before[0]:.1f} before and {load_after[0]:.1f} after (1 minute), on "
        f"{os.cpu_count()} cores. Hamming (chosen): the chosen segmentation of summary.json (Dahl's draw of the "
        f"second half); the first sweep at or below {TARGET} is of any chain's per-sweep Hamming distance.",
    ]
    for name, rows, warm in sections:
        if name == "gridworld":
            lines += ["", "## The goal gridworld (irl)", "",
                      f"A 7 x 7 gridworld (49 states), 4 goal skills at the corners, {args.trajectories} x "
                      f"{args.length} steps per data seed (tests/goal_gridworld.py, seeds the test never uses), the "
                      "irl emission with the test's options (discount 0.9, tau 5)."]
        else:
            lines += ["", "## The highway (irl)", "",
                      "`npbrs simulate highway --trajectories 16 --length 500 --seed S` (3 skills, switch "
                      "probability 0.02), `--emission irl` with its default options."]
        lines += ["", f"Warm-up seconds: {', '.join(f'{k} {v:.0f}' for k, v in warm.items())}.", "",
                  f"| data seed | init | sweeps | Hamming after sweep 1 | Hamming (chosen) | Hamming (last sweep) | "
                  f"skills | first sweep <= {TARGET} | at s |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for seed, init, r in rows:
            lines.append(f"| {seed} | {init} | {r['sweeps']} | {r['first_hamming']:.3f} | {r['hamming']:.3f} | "
                         f"{r['last_hamming']:.3f} | {r['n_skills']} | {_fmt(r['first_sweep'], '{}')} | "
                         f"{_fmt(r['first_s'], '{:.1f}')} |")
        if len({seed for seed, _, _ in rows}) > 1:
            lines += ["", f"| init | median Hamming (chosen) | worst | runs at or below {TARGET} | median seconds "
                      f"to {TARGET} | median skills |", "|---|---|---|---|---|---|"]
            for init in args.inits:
                got = [r for _, i, r in rows if i == init]
                h = [r["hamming"] for r in got]
                at = float(np.median([np.inf if r["first_s"] is None else r["first_s"] for r in got]))
                lines.append(f"| {init} | {np.median(h):.3f} | {max(h):.3f} | {sum(x <= TARGET for x in h)} of "
                             f"{len(h)} | {_fmt(at if np.isfinite(at) else None, '{:.1f}')} | "
                             f"{np.median([r['n_skills'] for r in got]):g} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
