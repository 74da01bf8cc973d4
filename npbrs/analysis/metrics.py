"""Segmentation metrics on sampler results: see :mod:`npbrs.inference.metrics`, which owns them.

The driver needs some of them while it runs (the per-sweep Hamming distance, Dahl's least-squares choice of
the segmentation, the chains' co-assignment distances), and the inference layer imports nothing above it, so
they live there; this module keeps their analysis-layer names importable.
"""

from npbrs.inference.metrics import (  # noqa: F401
    __all__,
    align_labels,
    change_point_scores,
    change_points,
    co_assignment,
    co_assignment_distance,
    count_skills,
    count_switches,
    hamming_distance,
    hamming_many_to_one,
    least_squares_segmentation,
    majority_labels,
    z_convergence,
)
