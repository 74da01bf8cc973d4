"""Thesis Table 4.1 and Figure 4.3: NPBRS with the true transition model against a model learned from the
demonstrations, on the highway.

For each run r = 0..R-1 the script simulates N x T highway demonstrations that switch skill with
probability p per step (seed r; thesis: 16 x 500, p = 0.02) and runs NPBRS (``--emission irl``) on them
twice through the Python API (:func:`npbrs.inference.run.run`): with the domain's true model
(``dynamics="true"``) and with the model learned from those same demonstrations (``dynamics="learned"``,
:func:`npbrs.model.dynamics.learned_mdp`). From each run's ``summary.json`` it reads the reward per
trajectory of the inferred skills replayed along the inferred segmentation in the true domain and rewarded
by the true skills, the switches per trajectory and the skills found (the thesis's rows), and the Hamming
distance and wall time.

It prints a Markdown table of the means (± sd over runs) beside the thesis's figures (:data:`THESIS`) and
writes it to ``OUT/table_4_1.md``, every run's figures to ``OUT/table_4_1.csv`` (both rewritten after every
run, so an interrupted experiment leaves the runs it finished), and Figure 4.3 (the true segmentation and
both inferred ones of the first ``--show`` trajectories of run 0) to ``OUT/figure_4_3.png``. Run
directories go to ``--work`` (default ``runs/table_4_1``); ``--reuse`` keeps a finished run whose
configuration is unchanged.
Below the table, a Calibration section gives the true experts replayed in the same demonstrations with two
skills merged, one skill, and switches shifted 5 steps, greedy and Boltzmann
(:mod:`npbrs.analysis.calibration`): what the reward ratio can tell apart.

``--domain highway_continuous`` runs it on the highway whose demonstrations come from continuous distances
(:mod:`npbrs.domains.highway_continuous`), writing ``OUT/table_4_1_highway_continuous.*``.

Smoke test: ``python scripts/table_4_1.py --runs 1 --trajectories 2 --length 40 --sweeps 3 --out /tmp/t``.
:mod:`table_4_2` runs the same experiment on the quadcopter (``main(..., experiment=QUADCOPTER)``).
"""

import sys

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

from _true_and_learned import HIGHWAY, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(experiment=HIGHWAY))
