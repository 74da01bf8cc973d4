"""Thesis Figures 4.9 and 5.3: the true (or hand-labelled) skills of arm demonstrations beside the
segmentations that runs inferred.

One panel per demonstration, one bar per segmentation: the labels first, then each run's chosen
segmentation (``--run LABEL=RUN_DIR``, e.g. ``"True model=runs/arm/true"``). An inferred skill takes the
letter of the labelled skill holding more than half of its steps (the thesis's labelling), numbered
(C1, C2, ...) when several share it; grey when none does. The figure goes to ``OUT/figure_4_9.png`` (arm)
or ``OUT/figure_5_3.png`` (drinks, ``--figure 5.3``). Each run's Hamming distance, skills and reward ratio
are printed, with its held-out figures when it was made with ``--holdout`` (the drinks: ``npbrs simulate
drinks --seed 1000 --out heldout.nc``, the same 8 drinks teleoperated again, then ``npbrs run demos.nc --config
drinks_rhirl.toml --holdout heldout.nc``; ``scripts/table_5_1.py --run RUN`` scores a finished run).

Smoke test: ``python scripts/figure_4_9.py --demos demos.nc --out /tmp/f`` (labels only).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

from _common import RESULTS, arm_segmentation_figure  # noqa: E402

__all__ = ["main"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, required=True)
    parser.add_argument("--run", action="append", default=[], help="LABEL=RUN_DIR (repeatable)")
    parser.add_argument("--figure", choices=("4.9", "5.3"), default="4.9")
    parser.add_argument("--show", type=int, default=4)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    runs = [(label, Path(run_dir)) for label, _, run_dir in (spec.partition("=") for spec in args.run)]
    arm_segmentation_figure(args.demos, runs, args.out, figure=args.figure, show=args.show)
    return 0


if __name__ == "__main__":
    sys.exit(main())
