"""Thesis Figure 4.4: accuracy of the learned transition model on the quadcopter gate domain.

The experiment of :mod:`figure_4_2` (same options, same measures; the newest hoop h_n, drawn afresh, left
out as in the thesis); writes ``OUT/figure_4_4.png``, ``.csv`` and ``.md``.

Smoke test: ``python scripts/figure_4_4.py --repeats 1 --trajectories 2 --length 30 --samples 20,50 --out /tmp/f``.
"""

import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

from _model_accuracy import FIGURE_4_4, main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(figure=FIGURE_4_4))
