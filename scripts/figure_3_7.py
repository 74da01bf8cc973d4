"""Thesis Figure 3.7: segmentations of quadcopter gate demonstrations by NPBRS, subgoal states and the LDS.

The figure of :mod:`figure_3_4` (same options) for the quadcopter domain (A = hoop, B = top, C = bottom);
writes ``OUT/figure_3_7.png``, new run directories under ``runs/figure_3_7`` (or ``--from-runs`` a run of
:mod:`table_3_2`, e.g. ``runs/table_3_2/r0``).

Smoke test: ``python scripts/figure_3_7.py --trajectories 2 --length 40 --sweeps 3 --out /tmp/f``.
"""

import sys

from figure_3_4 import FIGURE_3_7, main

if __name__ == "__main__":
    sys.exit(main(figure=FIGURE_3_7))
