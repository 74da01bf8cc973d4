"""Thesis Table 3.2: NPBRS against subgoal states, single-reward IRL and the LDS (AR) model on the quadcopter.

The experiment of :mod:`table_3_1` (same options, same measures) on the quadcopter gate domain (thesis
3.4.3: 16 trajectories of 500 steps, switch probability 0.02); writes ``OUT/table_3_2.md`` and
``OUT/table_3_2.csv``, run directories under ``runs/table_3_2``.

Smoke test: ``python scripts/table_3_2.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
"""

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _compare_methods import QUADCOPTER, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(experiment=QUADCOPTER))
