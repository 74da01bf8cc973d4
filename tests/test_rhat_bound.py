"""The R-hat bound of converged chains (npbrs.analysis.rhat_bound) and the verdict that uses it: converged
chains of few effective draws are no longer called unconverged, chains in different modes still are."""

import numpy as np
import pytest
import xarray as xr
from ar1_chains import ar1_chains

from npbrs.analysis.diagnostics import _diagnose_quantity, diagnose
from npbrs.analysis.rhat_bound import rhat_noise


def _ar1(rng, chains, n, rho, delta=0.0):
    return xr.DataArray(ar1_chains(rng, chains, n, rho, delta), dims=("chain", "draw"))


def test_rhat_noise_shrinks_with_effective_draws_and_level():
    # chi2(3) 0.995 quantile 12.84: sqrt(1 + (12.84 / 3 - 1) * 4 / 300)
    assert rhat_noise(300, 2) == pytest.approx(np.sqrt(1 + (12.838156 / 3 - 1) * 4 / 300), rel=1e-6)
    values = [rhat_noise(e, 2) for e in (50, 100, 400, 1e4, 1e8)]
    assert all(a > b for a, b in zip(values, values[1:])) and values[-1] == pytest.approx(1.0, abs=1e-6)
    assert rhat_noise(300, 2, level=0.05) < rhat_noise(300, 2) < rhat_noise(300, 2, level=0.001)
    assert rhat_noise(600, 4) < rhat_noise(300, 2)  # twice the chains of the same length: a tighter bound


def test_converged_chains_rarely_disagree_where_the_fixed_threshold_mostly_does():
    rng = np.random.default_rng(11)
    fixed = noise = 0
    reps = 120
    for _ in range(reps):  # 2 chains, 150 kept draws, autocorrelation 0.5: about 106 effective draws
        values = _ar1(rng, 2, 150, 0.5)
        fixed += _diagnose_quantity("q", values, 1.01, 0.0, None).status == "disagree"
        noise += _diagnose_quantity("q", values, 1.01, 0.0).status == "disagree"
    assert fixed >= 0.35 * reps  # measured 56% (docs/results/rhat_calibration.md)
    assert noise <= 0.05 * reps  # measured 1%


@pytest.mark.parametrize("n, delta, share", [(300, 1.0, 0.9), (600, 0.5, 0.85)])
def test_a_chain_in_another_mode_still_disagrees(n, delta, share):
    # the bound reads each chain's own ESS: the pooled ESS falls to ~10 when one chain sits delta sd off, and
    # a bound from it (R-hat up to 1.5) passed every such pair of chains
    rng = np.random.default_rng(5)
    reps = 40
    hits = sum(_diagnose_quantity("q", _ar1(rng, 2, n, 0.5, delta), 1.01, 0.0).status == "disagree"
               for _ in range(reps))
    assert hits >= share * reps


def test_the_verdict_reports_the_bound():
    import arviz as az

    rng = np.random.default_rng(0)
    shifted = rng.normal(size=(2, 400)) + np.array([[0.0], [3.0]])
    bad = diagnose(az.from_dict({"posterior": {"log_joint": shifted}}))
    q = bad.quantities[0]
    assert q.status == "disagree" and q.rhat > q.rhat_bound >= 1.01
    assert bad.verdict.startswith(f"chains disagree on log_joint (R-hat {q.rhat:.3f} > {q.rhat_bound:.3f})")
    fixed = diagnose(az.from_dict({"posterior": {"log_joint": shifted}}), rhat_noise_level=None)
    assert fixed.quantities[0].rhat_bound == 1.01 and fixed.rhat_noise_level is None
    row = bad.table()[0]
    assert row["rhat_bound"] == q.rhat_bound
