"""Thesis Table 4.2 and Figure 4.5: NPBRS with the true and the learned transition model on the quadcopter.

The experiment of :mod:`table_4_1` (same options, same measures) on the quadcopter gate domain (thesis
4.3.1: 16 trajectories of 500 steps, switch probability 0.02); writes ``OUT/table_4_2.md``,
``OUT/table_4_2.csv`` and ``OUT/figure_4_5.png``, run directories under ``runs/table_4_2``.

Smoke test: ``python scripts/table_4_2.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
"""

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _true_and_learned import QUADCOPTER, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(experiment=QUADCOPTER))
