"""The R-hat that converged chains reach by chance, given their effective draws.

A fixed R-hat threshold means different things at different numbers of effective draws: Vehtari et al.'s
1.01 presumes four chains and an ESS above 400, and with fewer draws converged chains exceed it often
(docs/results/rhat_calibration.md; Vats and Knudson 2021 argue for a threshold set by the effective draws).
:func:`rhat_noise` is the R-hat that chains sampling one distribution exceed with a given probability at a
given ESS; :func:`npbrs.analysis.diagnostics.diagnose` lets a quantity's chains agree up to the larger of it and
the fixed threshold, at the sum of the chains' own ESS (each chain alone: the pooled ESS shrinks when the
chains' means differ, which would loosen the bound exactly where they disagree).
"""

from __future__ import annotations

import math

__all__ = ["RHAT_NOISE_LEVEL", "rhat_noise"]

#: the default probability with which converged chains exceed :func:`rhat_noise` by chance
RHAT_NOISE_LEVEL = 0.005


def rhat_noise(ess: float, chains: int, level: float = RHAT_NOISE_LEVEL) -> float:
    """The R-hat that ``chains`` chains sampling one distribution exceed with probability ``level`` by chance,
    at ``ess`` effective draws in all.

    Split R-hat compares the 2C half-chains. With ess / 2C effective draws in each half, the variance between
    the halves' means over the variance within them is about chi2(2C - 1) / (2C - 1), so R-hat^2 - 1 is about
    (that ratio - 1) 2C / ess; the bound is its ``1 - level`` quantile. ArviZ's R-hat is the larger of the
    rank-normalised and the folded statistics, so the bound is approximate: simulated converged AR(1) chains
    with at least 100 effective draws exceeded it for 0-2% of quantities with 2 chains and 0-7% with 4 (the
    fixed 1.01: 0-56% and 0-93%; docs/results/rhat_calibration.md).

    Parameters
    ----------
    ess : float
        Effective draws of all chains together (> 0).
    chains : int
        Chains (>= 2).
    level : float in (0, 1)

    Returns
    -------
    float (>= 1)
    """
    from scipy.stats import chi2

    halves = 2 * int(chains)
    ratio = float(chi2.ppf(1.0 - level, halves - 1)) / (halves - 1)
    return math.sqrt(1.0 + max(ratio - 1.0, 0.0) * halves / max(float(ess), 1e-12))
