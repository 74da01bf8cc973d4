"""Thesis Figure 3.4: segmentations of highway demonstrations by NPBRS, subgoal states and the LDS (AR) model.

For a few trajectories, one bar per segmentation (the true skills, then every method's chosen
segmentation), coloured by skill. True skills are A, B, C (A = collide, B = right, C = left on the highway;
A = hoop, B = top, C = bottom on the quadcopter). An inferred skill takes the letter of the true skill that
holds more than half of its steps (the thesis's labelling, :func:`npbrs.analysis.metrics.majority_labels`),
numbered (B1, B2, ...) in shades of the letter's colour when several share it; a skill without a majority
is grey. The figure goes to ``OUT/figure_3_4.png``.

The segmentations come from new runs (simulated with ``--seed``, run directories under ``--work``) or,
with ``--from-runs DIR``, from the run directories of one run of :mod:`table_3_1` (``DIR`` holding
``demos.nc`` and one directory per emission, e.g. ``runs/table_3_1/r0``).

Smoke test: ``python scripts/figure_3_4.py --trajectories 2 --length 40 --sweeps 3 --out /tmp/f``.
:mod:`figure_3_7` draws the quadcopter's figure (``main(..., figure=FIGURE_3_7)``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}").strip()

import numpy as np  # noqa: E402

__all__ = ["FIGURE_3_4", "FIGURE_3_7", "Figure", "main", "mode_names", "plot_segmentations"]

REPO = Path(__file__).resolve().parent.parent

#: emission name -> bar label
METHODS = {"irl": "NPBRS", "subgoal": "Subgoal", "ar": "LDS (AR)", "single": "Single-reward IRL"}
# colours of the true skills A, B, C, ...
_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")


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
    parser.add_argument("--trajectories", type=int, default=16, help="demonstrations to segment")
    parser.add_argument("--length", type=int, default=500, help="steps per demonstration")
    parser.add_argument("--switch-prob", type=float, default=0.02, help="skill switch chance per step")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrations and the runs")
    parser.add_argument("--sweeps", type=int, default=200, help="sweeps per chain")
    parser.add_argument("--chains", type=int, default=2, help="chains per run")
    parser.add_argument("--time-limit", type=float, default=None, help="seconds per run, compile included")
    parser.add_argument("--num-modes", type=int, default=20, help="truncation K of the beta process")
    parser.add_argument("--methods", default="irl,subgoal,ar",
                        help=f"comma-separated emissions among {', '.join(METHODS)}")
    parser.add_argument("--show", type=int, default=3, help="trajectories drawn")
    parser.add_argument("--from-runs", type=Path, default=None,
                        help="read demos.nc and the methods' run directories from here instead of running")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results", help="directory of the figure")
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
    import xarray as xr

    from npbrs.analysis.evaluate import dataset_segmentation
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
    names = demos.attrs["skill_names"].split(",")
    result = {}
    for method in args.methods:
        with xr.open_dataset(source / method / "segmentation.nc", engine="h5netcdf") as seg:
            z = dataset_segmentation(seg["z"].values, int(seg.attrs["time_offset"]), demos.sizes["time"])
        labels = json.loads((source / method / "summary.json").read_text())["skill_labels"]
        result[method] = (z, {int(k): None if v is None else names.index(v) for k, v in labels.items()})
    return demos, result


def mode_names(labels: dict[int, int | None], z: np.ndarray) -> dict[int, tuple[str, int | None, int]]:
    """Display names of inferred modes: {mode: (name, true skill or None, rank among modes sharing it)}.

    A mode labelled with true skill k is the letter of k, numbered from 1 by decreasing number of steps
    when several modes share the letter (B1, B2, ...); unlabelled modes are ``?1``, ``?2``, ...
    """
    sizes = {mode: int((z == mode).sum()) for mode in labels}
    names = {}
    for skill in {label for label in labels.values()}:
        modes = sorted((m for m, label in labels.items() if label == skill), key=lambda m: -sizes[m])
        letter = "?" if skill is None else chr(ord("A") + skill)
        for rank, mode in enumerate(modes):
            suffix = "" if len(modes) == 1 and skill is not None else str(rank + 1)
            names[mode] = (letter + suffix, skill, rank)
    return names


def _colour(skill: int | None, rank: int):
    """The colour of a true skill, lighter for later-ranked modes sharing it; greys for unlabelled modes."""
    from matplotlib.colors import to_rgb

    base = np.array(to_rgb("0.5" if skill is None else _COLOURS[skill % len(_COLOURS)]))
    mix = min(0.15 * rank, 0.6)
    return tuple(base * (1 - mix) + mix)


def _runs(z: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, length, value) of the runs of equal values of a 1-d sequence."""
    edges = np.flatnonzero(np.diff(z)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [z.size]])
    return [(int(s), int(e - s), int(z[s])) for s, e in zip(starts, ends)]


def plot_segmentations(demos, result: dict, show: int, title: str, path: Path,
                       labels: dict[str, str] | None = None) -> None:
    """Draw the segmentation bars of the first ``show`` trajectories and save the figure to ``path``; a bar
    is labelled by ``labels[key]`` for each key of ``result`` (default :data:`METHODS`)."""
    import matplotlib.pyplot as plt

    truth = demos["true_skill"].values
    lengths = demos["length"].values
    skills = demos.attrs["skill_names"].split(",")
    rows = [("Truth", truth, {k: (chr(ord("A") + k), k, 0) for k in range(len(skills))})]
    bar_labels = METHODS if labels is None else labels
    rows += [(bar_labels[m], z, mode_names(modes, z)) for m, (z, modes) in result.items()]
    show = min(show, truth.shape[0])
    fig, axes = plt.subplots(show, 1, figsize=(11, 0.55 * len(rows) * show + 1.2), squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        for j, (label, z, names) in enumerate(rows):
            y = len(rows) - 1 - j
            for start, width, mode in _runs(z[i, : lengths[i]]):
                name, skill, rank = names.get(mode, ("?", None, 0))
                ax.broken_barh([(start, width)], (y - 0.4, 0.8), facecolors=_colour(skill, rank))
                if width >= 0.04 * lengths[i]:
                    ax.text(start + width / 2, y, name, ha="center", va="center", fontsize=7, color="white")
        ax.set_yticks(range(len(rows)), [label for label, _, _ in reversed(rows)], fontsize=8)
        ax.set_xlim(0, lengths[i])
        ax.set_ylabel(f"traj. {i}", fontsize=8)
        ax.tick_params(axis="x", labelsize=7)
    axes[-1, 0].set_xlabel("time step")
    legend = ", ".join(f"{chr(ord('A') + k)} = {name}" for k, name in enumerate(skills))
    fig.suptitle(f"{title} ({legend}; grey: no true skill holds > 50% of the skill's steps)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None, figure: Figure = FIGURE_3_4) -> int:
    """Run (or read) the segmentations and draw the figure; returns the exit status."""
    args = parse_args(argv, figure)
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401  (numpyro before arviz, which the run driver imports)

    demos, result = segmentations(args, figure)
    path = args.out / f"{figure.name}.png"
    plot_segmentations(demos, result, args.show, figure.title, path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
