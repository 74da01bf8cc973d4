"""Thesis Figure 3.7: segmentations of quadcopter gate demonstrations by NPBRS, subgoal states and the LDS.

The figure of :mod:`figure_3_4` (same options) for the quadcopter domain (A = hoop, B = top, C = bottom);
writes ``OUT/figure_3_7.png``, new run directories under ``runs/figure_3_7`` (or ``--from-runs`` a run of
:mod:`table_3_2`, e.g. ``runs/table_3_2/r0``).

Smoke test: ``python scripts/figure_3_7.py --trajectories 2 --length 40 --sweeps 3 --out /tmp/f``.
"""

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _segmentation_figures import FIGURE_3_7, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(figure=FIGURE_3_7))
