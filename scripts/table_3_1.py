"""Thesis Table 3.1: NPBRS against subgoal states, single-reward IRL and the LDS (AR) model on the highway.

For each run r = 0..R-1 the script simulates N x T highway demonstrations that switch skill with
probability p per step (seed r; thesis: 16 x 500, p = 0.02), runs every method on them through the Python
API (:func:`npbrs.inference.run.run`; NPBRS is ``--emission irl``, the others ``subgoal``, ``single`` and
``ar``, which reads the demonstrations' continuous view), and reads each run's ``summary.json``: the reward
per trajectory of the inferred skills replayed along the inferred segmentation and rewarded by the true
skills (the thesis's measure, :mod:`npbrs.analysis.evaluate`), switches per trajectory, skills found, the
Hamming distance to the true segmentation and the run's wall time (compilation included).

It prints a Markdown table of the means (and standard deviations) over runs beside the thesis's figures
(:data:`THESIS`), writes it to ``OUT/table_3_1.md`` and every run's figures to ``OUT/table_3_1.csv``. The
domains here are reimplementations, so the absolute rewards differ from the thesis's; the ratio to the
expert's reward is the comparable figure. Run directories go to ``--work`` (default ``runs/table_3_1``);
``--reuse`` keeps a finished run whose configuration is unchanged.
Below the table, a Calibration section gives the true experts replayed in the same demonstrations with two
skills merged, one skill, and switches shifted 5 steps, greedy and Boltzmann
(:mod:`npbrs.analysis.calibration`): what the reward ratio can tell apart.

Smoke test: ``python scripts/table_3_1.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
:mod:`table_3_2` runs the same experiment on the quadcopter (``main(..., experiment=QUADCOPTER)``).
"""

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _compare_methods import HIGHWAY, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(experiment=HIGHWAY))
