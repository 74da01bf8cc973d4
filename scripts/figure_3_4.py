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

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _segmentation_figures import FIGURE_3_4, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(figure=FIGURE_3_4))
