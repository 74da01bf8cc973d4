"""Thesis Table 4.4 and Figure 4.9: NPBRS (rhirl emission) on the robot arm, true and learned model.

For each run r: ``npbrs simulate arm --trajectories N --seed r`` (the chapter 4 task: pick up A and B in turn,
bring each to C and back, the planner experts switching at goal locations), then ``npbrs run`` with the
rhirl emission given the true model and the model learned from the same demonstrations (forests on the
lattice, :mod:`npbrs.domains.arm_learned`). Reported per trajectory, averaged over runs: the reward of the
inferred skills replayed from each demonstration's start following the inferred segmentation, scored by the
true skills' rewards (:func:`npbrs.analysis.evaluate.evaluate_segmentation`), beside the experts'; skill
switches; skills found; Hamming distance. Writes ``OUT/table_4_4.md``/``.csv`` and ``OUT/figure_4_9.png``.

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

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()
sys.path.insert(0, str(Path(__file__).resolve().parent))

__all__ = ["THESIS", "main"]

#: the thesis's Table 4.4: (expert, true model, learned model)
THESIS = {"reward": (82616, 62314, 22112), "switches": (9, 9.12, 8.6), "skills": (5, 15.4, 10.8)}


def main(argv=None) -> int:
    import numpyro  # noqa: F401  (before arviz)

    from npbrs._jaxsetup import configure_jax

    configure_jax()
    from npbrs.domains.arm import ArmDomain
    from npbrs.inference.run import RunConfig, run
    from npbrs.io import save_demonstrations

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--sweeps", type=int, default=100)
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per run")
    parser.add_argument("--dynamics", nargs="+", default=["true", "learned"], choices=["true", "learned"])
    parser.add_argument("--horizon", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=10, help="sweeps per jitted call")
    parser.add_argument("--work", type=Path, default=Path("runs/table_4_4"))
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "results")
    args = parser.parse_args(argv)

    arm = ArmDomain()
    rows = []
    for r in range(args.runs):
        work = args.work / f"r{r}"
        work.mkdir(parents=True, exist_ok=True)
        demos = work / "demos.nc"
        save_demonstrations(arm.simulate(args.trajectories, seed=r), demos)
        for dynamics in args.dynamics:
            cfg = RunConfig(demos=str(demos.resolve()), emission="rhirl", dynamics=dynamics, chains=args.chains,
                            sweeps=args.sweeps, time_limit=args.time_limit, seed=r, chunk=args.chunk,
                            emission_options={"horizon": args.horizon, "discount": arm.params.discount})
            start = time.perf_counter()
            summary = run(cfg, work / dynamics, overwrite=True, progress=False)
            row = {"run": r, "dynamics": dynamics, "sweeps": summary["sweeps"],
                   "seconds": round(time.perf_counter() - start, 1),
                   "expert_reward": summary.get("expert_reward_per_trajectory"),
                   "reward": summary.get("inferred_reward_per_trajectory"),
                   "reward_ratio": summary.get("reward_ratio"),
                   "switches": summary.get("switches_per_trajectory"),
                   "expert_switches": summary.get("true_switches_per_trajectory"),
                   "skills": summary.get("skills_found", summary.get("n_skills")),
                   "hamming": summary.get("hamming")}
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "table_4_4.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    def mean(key, dynamics):
        values = [row[key] for row in rows if row["dynamics"] == dynamics and row[key] is not None]
        return sum(values) / len(values) if values else float("nan")

    first = args.dynamics[0]
    lines = ["# Table 4.4: NPBRS (rhirl) on the robot arm", "",
             f"{args.runs} runs x {args.trajectories} demonstrations, {args.sweeps} sweeps of "
             f"{args.chains} chain(s), lookahead depth {args.horizon}; per trajectory, mean over runs.", "",
             "| | Expert | " + " | ".join(f"{d} model" for d in args.dynamics) + " | thesis expert | thesis true "
             "| thesis learned |", "|---|---|" + "---|" * len(args.dynamics) + "---|---|---|"]
    lines.append(f"| Reward | {mean('expert_reward', first):.2f} | "
                 + " | ".join(f"{mean('reward', d):.2f} (ratio {mean('reward_ratio', d):.3f})" for d in args.dynamics)
                 + " | 82616 | 62314 (0.754) | 22112 (0.268) |")
    lines.append(f"| Skill switches | {mean('expert_switches', first):.2f} | "
                 + " | ".join(f"{mean('switches', d):.2f}" for d in args.dynamics) + " | 9 | 9.12 | 8.6 |")
    lines.append("| Skills | 5 | " + " | ".join(f"{mean('skills', d):.1f}" for d in args.dynamics)
                 + " | 5 | 15.4 | 10.8 |")
    lines.append("| Hamming | 0 | " + " | ".join(f"{mean('hamming', d):.3f}" for d in args.dynamics) + " | | | |")
    lines.append("")
    lines.append("Sweeps and seconds per run: " + ", ".join(f"r{row['run']} {row['dynamics']}: {row['sweeps']} "
                                                           f"sweeps, {row['seconds']} s" for row in rows))
    (args.out / "table_4_4.md").write_text("\n".join(lines) + "\n")
    import figure_4_9

    figure_4_9.main(["--demos", str(args.work / "r0" / "demos.nc"), "--show", "3", "--out", str(args.out),
                     *[f"--run={d.capitalize()} model={args.work / 'r0' / d}" for d in args.dynamics]])
    print(f"wrote {args.out / 'table_4_4.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
