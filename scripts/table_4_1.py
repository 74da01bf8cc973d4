"""Thesis Table 4.1 and Figure 4.3: NPBRS with the true transition model against a model learned from the
demonstrations, on the highway.

For each run r = 0..R-1 the script simulates N x T highway demonstrations that switch skill with
probability p per step (seed r; thesis: 16 x 500, p = 0.02) and runs NPBRS (``--emission irl``) on them
twice through the Python API (:func:`npbrs.inference.run.run`): with the domain's true model
(``dynamics="true"``) and with the model learned from those same demonstrations (``dynamics="learned"``,
:func:`npbrs.model.dynamics.learned_mdp`). From each run's ``summary.json`` it reads the reward per
trajectory of the inferred skills replayed along the inferred segmentation in the true domain and rewarded
by the true skills, the switches per trajectory and the skills found (the thesis's rows), and the Hamming
distance and wall time.

It prints a Markdown table of the means (± sd over runs) beside the thesis's figures (:data:`THESIS`) and
writes it to ``OUT/table_4_1.md``, every run's figures to ``OUT/table_4_1.csv`` (both rewritten after every
run, so an interrupted experiment leaves the runs it finished), and Figure 4.3 (the true segmentation and
both inferred ones of the first ``--show`` trajectories of run 0) to ``OUT/figure_4_3.png``. Run
directories go to ``--work`` (default ``runs/table_4_1``); ``--reuse`` keeps a finished run whose
configuration is unchanged.

``--domain highway_continuous`` runs it on the highway whose demonstrations come from continuous distances
(:mod:`npbrs.domains.highway_continuous`), writing ``OUT/table_4_1_highway_continuous.*``.

Smoke test: ``python scripts/table_4_1.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
:mod:`table_4_2` runs the same experiment on the quadcopter (``main(..., experiment=QUADCOPTER)``).
"""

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

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

sys.path.insert(0, str(Path(__file__).resolve().parent))

from table_3_1 import _reference, _stat, parse_options  # noqa: E402

__all__ = ["HIGHWAY", "QUADCOPTER", "ROWS", "THESIS", "Experiment", "main", "run_experiment"]

REPO = Path(__file__).resolve().parent.parent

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
    parser.add_argument("--trajectories", type=int, default=16, help="demonstrations per run; thesis: 16")
    parser.add_argument("--length", type=int, default=500, help="steps per demonstration; thesis: 500")
    parser.add_argument("--switch-prob", type=float, default=0.02, help="skill switch chance per step")
    parser.add_argument("--sweeps", type=int, default=100, help="sweeps per chain")
    parser.add_argument("--chains", type=int, default=1, help="chains per run")
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per run, compile included")
    parser.add_argument("--num-modes", type=int, default=20, help="truncation K of the beta process")
    parser.add_argument("--option", action="append", default=[], metavar="irl:KEY=VALUE",
                        help="an option of the irl emission (VALUE as JSON), e.g. irl:tau=2; repeatable")
    parser.add_argument("--domain", default=experiment.domain,
                        help=f"domain (default {experiment.domain}; e.g. highway_continuous)")
    parser.add_argument("--show", type=int, default=3, help="trajectories drawn in the figure")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results",
                        help="directory of the table (.md), the per-run figures (.csv) and the figure (.png)")
    parser.add_argument("--work", type=Path, default=None,
                        help=f"directory of the run directories (default runs/{experiment.name})")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs whose configuration is unchanged")
    args = parser.parse_args(argv)
    args.options = parse_options(parser, args.option)["irl"]
    if args.work is None:
        args.work = Path("runs") / (experiment.name if args.domain == experiment.domain
                                    else f"{experiment.name}_{args.domain}")
    return args


def run_dynamics(demos_path: Path, dynamics: str, args, seed: int, out: Path) -> dict:
    """One NPBRS run with the true or the learned model (or its finished run, with ``--reuse``)."""
    from npbrs import RunConfig, run

    cfg = RunConfig(demos=str(demos_path), emission="irl", dynamics=dynamics, chains=args.chains,
                    sweeps=args.sweeps, time_limit=args.time_limit, seed=seed, num_modes=args.num_modes,
                    emission_options=args.options)
    if args.reuse and (out / "summary.json").exists() and (out / "config.json").exists():
        if json.loads((out / "config.json").read_text()) == dataclasses.asdict(cfg):
            return json.loads((out / "summary.json").read_text())
    return run(cfg, out, overwrite=True, progress=False)


def markdown_table(records: list[dict], args, experiment: Experiment) -> str:
    """The table: measured means (± sd over runs) beside the thesis's figures, with the settings."""
    thesis = THESIS[experiment.thesis]
    by_row = {d: [rec for rec in records if rec["dynamics"] == d] for d in ROWS}
    first = by_row["true"] or by_row["learned"]
    header = ["", "Reward / traj", "Reward ratio", "Switches / traj", "Skills", "Hamming", "Wall s / run",
              "Thesis reward", "Thesis ratio", "Thesis switches", "Thesis skills"]
    rows = [["Expert", _stat([rec["expert_reward_per_trajectory"] for rec in first], 1), "1.000",
             _stat([rec["true_switches_per_trajectory"] for rec in first], 2),
             _stat([rec["true_skills"] for rec in first], 1), "0", "—", *_reference(thesis, "Expert")]]
    for dynamics, recs in by_row.items():
        row = ROWS[dynamics]
        rows.append([row, _stat([rec["inferred_reward_per_trajectory"] for rec in recs], 1),
                     _stat([rec["reward_ratio"] for rec in recs], 3),
                     _stat([rec["switches_per_trajectory"] for rec in recs], 2),
                     _stat([rec["skills_found"] for rec in recs], 1), _stat([rec["hamming"] for rec in recs], 3),
                     _stat([rec["wall_s"] for rec in recs], 0),
                     *_reference(thesis, row)])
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
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---"] * len(header)) + "|",
        *("| " + " | ".join(row) + " |" for row in rows),
        "",
        f"Learned-model reward / true-model reward, per run: "
        + (", ".join(f"{x:.3f}" for x in ratios) + f" (mean {sum(ratios) / len(ratios):.3f})" if ratios else "—")
        + f"; thesis {thesis_ratio:.3f} (target: within 5%, >= 0.950).",
        "",
    ]
    return "\n".join(lines)


def write_outputs(records: list[dict], args, experiment: Experiment) -> str:
    """Write the table and the per-run CSV; returns the table."""
    args.out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(records, args, experiment)
    (args.out / f"{experiment.name}.md").write_text(table)
    with open(args.out / f"{experiment.name}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["run", "dynamics", *_FIGURES])
        writer.writeheader()
        writer.writerows(records)
    return table


def run_experiment(args, experiment: Experiment) -> list[dict]:
    """Simulate and run both models for every run, rewriting the outputs after each run; the records."""
    from npbrs.domains.experts import simulate_switching
    from npbrs.io import save_demonstrations

    records = []
    for r in range(args.first_run, args.first_run + args.runs):
        run_dir = args.work / f"r{r}"
        run_dir.mkdir(parents=True, exist_ok=True)
        demos_path = run_dir / "demos.nc"
        demos = simulate_switching(args.domain, args.trajectories, args.length, args.switch_prob, seed=r)
        save_demonstrations(demos, demos_path)
        for dynamics in ROWS:
            t0 = time.time()
            summary = run_dynamics(demos_path, dynamics, args, seed=r, out=run_dir / dynamics)
            record = {"run": r, "dynamics": dynamics, **{k: summary.get(k) for k in _FIGURES}}
            records.append(record)
            print(f"[{experiment.name}] run {r} {ROWS[dynamics]}: reward/traj "
                  f"{record['inferred_reward_per_trajectory']:.1f} (expert "
                  f"{record['expert_reward_per_trajectory']:.1f}), skills {record['skills_found']}, "
                  f"switches {record['switches_per_trajectory']:.2f}, Hamming {record['hamming']:.3f}, "
                  f"{time.time() - t0:.0f} s, load {os.getloadavg()[0]:.2f}", file=sys.stderr, flush=True)
        write_outputs(records, args, experiment)
    return records


def draw_figure(args, experiment: Experiment) -> Path:
    """Figure 4.3 / 4.5: the true segmentation and both inferred ones of the first run."""
    import xarray as xr

    from figure_3_4 import plot_segmentations
    from npbrs.analysis.evaluate import dataset_segmentation
    from npbrs.io import load_demonstrations

    source = args.work / f"r{args.first_run}"
    demos = load_demonstrations(source / "demos.nc")
    names = demos.attrs["skill_names"].split(",")
    result = {}
    for dynamics in ROWS:
        with xr.open_dataset(source / dynamics / "segmentation.nc", engine="h5netcdf") as seg:
            z = dataset_segmentation(seg["z"].values, int(seg.attrs["time_offset"]), demos.sizes["time"])
        labels = json.loads((source / dynamics / "summary.json").read_text())["skill_labels"]
        result[dynamics] = (z, {int(k): None if v is None else names.index(v) for k, v in labels.items()})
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
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401  (numpyro before arviz, which the run driver imports)

    records = run_experiment(args, experiment)
    table = write_outputs(records, args, experiment)
    print(table)
    print(f"wrote {draw_figure(args, experiment)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
