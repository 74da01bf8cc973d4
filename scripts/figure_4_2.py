"""Thesis Figures 4.2 and 4.4: accuracy of the learned transition model against the number of samples,
learned from each single-skill policy and from the mixed (switching) policy.

For each repeat r = 0..R-1 (seed r) the script simulates, in the same exogenous randomness, N x T
demonstrations of every true skill's expert acting alone and of the mixed policy that switches skill with
probability p per step (thesis: 16 x 500 each, p = 0.02). For every policy and sample size n it learns a
model (:class:`npbrs.model.dynamics.ForestDynamics` on the chapter 4 state variables,
:mod:`npbrs.domains.variables`) from n transitions drawn at random from that policy's demonstrations, and
scores it against the domain's true model over every state and action
(:func:`npbrs.model.dynamics.model_accuracy`): (a) the proportion of successor states correctly predicted
and (b) of state variables, with the variables the environment draws afresh left out (the quadcopter's
newest hoop). Both measures of the module (``overlap``, the default plotted, and ``agreement``) are
written.

Outputs: ``OUT/figure_4_2.png`` (two panels, mean ± sd over repeats), ``OUT/figure_4_2.csv`` (every repeat)
and ``OUT/figure_4_2.md`` (the means at every n, with the thesis's plateaus). :mod:`figure_4_4` does the
quadcopter (``main(..., figure=FIGURE_4_4)``).

``--domain highway_continuous`` runs it on the highway whose demonstrations come from continuous distances
(:mod:`npbrs.domains.highway_continuous`), writing ``OUT/figure_4_2_highway_continuous.*``.

Smoke test: ``python scripts/figure_4_2.py --repeats 1 --trajectories 2 --length 30 --samples 20,50 --out /tmp/f``.
"""

import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

from _model_accuracy import FIGURE_4_2, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(figure=FIGURE_4_2))
