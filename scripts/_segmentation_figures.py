"""The segmentation figures of chapter 3 (Figures 3.4 and 3.7): the true skills and every method's chosen
segmentation of a few demonstrations (``scripts/figure_3_4.py`` describes them; ``figure_3_7.py`` draws the
quadcopter's)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from _common import (RESULTS, add_demonstration_arguments, add_run_arguments, plot_segmentations,
                     read_segmentation, start_jax)

__all__ = ["FIGURE_3_4", "FIGURE_3_7", "METHODS", "Figure", "main"]

#: emission name -> bar label
METHODS = {"irl": "NPBRS", "subgoal": "Subgoal", "ar": "LDS (AR)", "single": "Single-reward IRL"}


@dataclasses.dataclass(frozen=True)
class Figure:
    """One of the chapter's segmentation figures: file stem, domain and title."""

    name: str
    domain: str
    title: str


FIGURE_3_4 = Figure("figure_3_4", "highway", "Figure 3.4: highway segmentations")
FIGURE_3_7 = Figure("figure_3_7", "quadcopter", "Figure 3.7: quadcopter gate segmentations")


def parse_args(argv, figure: Figure) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=f"Draw thesis {figure.title}.")
    add_demonstration_arguments(parser, trajectories=16, length=500, trajectories_help="demonstrations to segment",
                                length_help="steps per demonstration")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the runs")
    add_run_arguments(parser, sweeps=200, chains=2)
    parser.add_argument("--methods", default="irl,subgoal,ar",
                        help=f"comma-separated emissions among {', '.join(METHODS)}")
    parser.add_argument("--show", type=int, default=3, help="trajectories drawn")
    parser.add_argument("--from-runs", type=Path, default=None,
                        help="read demos.nc and the methods' run directories from here instead of running")
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of the figure")
    parser.add_argument("--work", type=Path, default=None,
                        help=f"directory of new run directories (default runs/{figure.name})")
    args = parser.parse_args(argv)
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(args.methods) - set(METHODS))
    if unknown or not args.methods:
        parser.error(f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}")
    if args.work is None:
        args.work = Path("runs") / figure.name
    return args


def segmentations(args, figure: Figure):
    """The demonstrations and, per method, (z on the dataset's steps (N, T), {mode: true skill or None})."""
    from npbrs.io import load_demonstrations

    source = args.from_runs
    if source is None:
        from npbrs.domains.experts import simulate_switching
        from npbrs import RunConfig, run
        from npbrs.io import save_demonstrations

        source = args.work
        source.mkdir(parents=True, exist_ok=True)
        demos = simulate_switching(figure.domain, args.trajectories, args.length, args.switch_prob,
                                   seed=args.seed)
        save_demonstrations(demos, source / "demos.nc")
        for method in args.methods:
            cfg = RunConfig(demos=str(source / "demos.nc"), emission=method, chains=args.chains,
                            sweeps=args.sweeps, time_limit=args.time_limit, seed=args.seed,
                            num_modes=args.num_modes)
            run(cfg, source / method, overwrite=True, progress=False)
    demos = load_demonstrations(source / "demos.nc")
    return demos, {method: read_segmentation(source / method, demos) for method in args.methods}


def main(argv=None, figure: Figure = FIGURE_3_4) -> int:
    """Run (or read) the segmentations and draw the figure; returns the exit status."""
    args = parse_args(argv, figure)
    start_jax()

    demos, result = segmentations(args, figure)
    path = args.out / f"{figure.name}.png"
    plot_segmentations(demos, result, args.show, figure.title, path, labels=METHODS)
    print(f"wrote {path}")
    return 0
