"""Thesis Figures 4.9 and 5.3: the true (or hand-labelled) skills of arm demonstrations beside the
segmentations that runs inferred.

One panel per demonstration, one bar per segmentation: the labels first, then each run's chosen
segmentation (``--run LABEL=RUN_DIR``, e.g. ``"True model=runs/arm/true"``). An inferred skill takes the
letter of the labelled skill holding more than half of its steps (the thesis's labelling), numbered
(C1, C2, ...) when several share it; grey when none does. The figure goes to ``OUT/figure_4_9.png`` (arm)
or ``OUT/figure_5_3.png`` (drinks, ``--figure 5.3``).

Smoke test: ``python scripts/figure_4_9.py --demos demos.nc --out /tmp/f`` (labels only).
"""

from __future__ import annotations

import argparse
import json
import textwrap
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

__all__ = ["main", "plot_arm_segmentations"]


def plot_arm_segmentations(demos, rows, show: int, title: str, path: Path) -> None:
    """rows: [(label, z (N, T), {mode: (name, skill or None, rank)})]."""
    import matplotlib.pyplot as plt

    from figure_3_4 import _colour, _runs

    lengths = demos["length"].values
    show = min(show, len(lengths))
    fig, axes = plt.subplots(show, 1, figsize=(12, 0.5 * len(rows) * show + 1.3), squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        for j, (label, z, names) in enumerate(rows):
            y = len(rows) - 1 - j
            for start, width, mode in _runs(z[i, : lengths[i]]):
                name, skill, rank = names.get(mode, ("?", None, 0))
                ax.broken_barh([(start, width)], (y - 0.4, 0.8), facecolors=_colour(skill, rank))
                if width >= 0.025 * lengths[i]:
                    ax.text(start + width / 2, y, name, ha="center", va="center", fontsize=6, color="white")
        ax.set_yticks(range(len(rows)), [label for label, _, _ in reversed(rows)], fontsize=8)
        ax.set_xlim(0, lengths[i])
        drink = f" ({demos['drink'].values[i]})" if "drink" in demos else ""
        ax.set_title(f"demo {i}{drink}", fontsize=7, loc="left")
        ax.tick_params(axis="x", labelsize=7)
    axes[-1, 0].set_xlabel("time step")
    fig.suptitle(textwrap.fill(title, 160), fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    import xarray as xr

    from figure_3_4 import mode_names

    from npbrs.analysis.metrics import majority_labels
    from npbrs.io import load_demonstrations

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, required=True)
    parser.add_argument("--run", action="append", default=[], help="LABEL=RUN_DIR (repeatable)")
    parser.add_argument("--figure", choices=("4.9", "5.3"), default="4.9")
    parser.add_argument("--show", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "results")
    args = parser.parse_args(argv)
    demos = load_demonstrations(args.demos)
    truth = demos["true_skill"].values
    skills = demos.attrs["skill_names"].split(",")
    meaning = dict(p.split("=") for p in demos.attrs["skill_meaning"].split(",")) \
        if "skill_meaning" in demos.attrs else {}
    rows = [("Hand-labelled" if args.figure == "5.3" else "Truth", truth,
             {k: (skills[k], k, 0) for k in range(len(skills))})]
    for spec in args.run:
        label, _, run_dir = spec.partition("=")
        with xr.open_dataset(Path(run_dir) / "segmentation.nc", engine="h5netcdf") as opened:
            seg = opened.load()
        z, mask = seg["z"].values, seg["mask"].values.astype(bool)
        labels = majority_labels(z, truth[:, : z.shape[1]], mask)
        names = {m: (name.replace(chr(ord("A") + s), skills[s]) if s is not None else name, s, r)
                 for m, (name, s, r) in mode_names(labels, np.where(mask, z, -1)).items()}
        rows.append((label, np.where(mask, z, -1), names))
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
        print(label, {k: summary.get(k) for k in ("hamming", "n_skills", "reward_ratio")})
    legend = ", ".join(f"{k} = {v}" for k, v in meaning.items()) or ", ".join(skills)
    name = "figure_4_9" if args.figure == "4.9" else "figure_5_3"
    plot_arm_segmentations(demos, rows, args.show, f"Figure {args.figure}: {legend}; grey: no labelled skill "
                           "holds > 50% of the skill's steps", args.out / f"{name}.png")
    print(f"wrote {args.out / name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
