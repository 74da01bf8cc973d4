"""Getting it right: the full sweep (flips, birth/death, split-merge, hyperparameters) leaves the model's joint
invariant on a tiny problem, and the same harness catches a sweep without its Hastings corrections."""

import jax
import numpy as np
import pytest
import xarray as xr

from npbrs.inference.geweke import geweke_test
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.bp_hmm import HyperPrior
from npbrs.model.emissions.ar_gaussian import ARGaussian

Z_MAX = 4.5


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    ds = xr.Dataset(
        {"state": (("trajectory", "time", "state_dim"), rng.normal(size=(3, 7, 1))), "length": ("trajectory", [7, 7, 5])}
    )
    em = ARGaussian(dim=1, order=1, S0=np.eye(1), nu=4.0, col_precision=1.0)
    cfg = SamplerConfig(
        num_modes=4, hyper=HyperPrior(2.0, 2.0, 2.0, 2.0, 4.0, 1.0), window=(2, 4), num_split_merge=1,
        hyper_steps=5, hyper_step_size=0.5, init_alpha=1.0, init_gamma=1.0, init_kappa=4.0,
    )
    sampler = BPHMMSampler(em, cfg)
    assert cfg.flips and cfg.birth_death and cfg.split_merge and cfg.sample_hypers and em.conjugate
    return sampler, em.prepare(ds)


def test_full_sweep_gets_it_right(setup):
    sampler, data = setup
    res = geweke_test(sampler, data, jax.random.key(0), num_forward=3000, num_chain=24000, chains=8)
    print(dict(zip(res.names, np.round(res.z, 2))))
    assert len(res.z) == 7 and np.all(np.isfinite(res.z))
    assert np.all(np.abs(res.z) < Z_MAX), dict(zip(res.names, res.z))
    # every move actually ran: the chain visits several feature counts
    assert len(np.unique(res.chain[:, 1])) >= 5


def test_sweep_without_hastings_corrections_fails(setup):
    """Negative control: with the log proposal ratios of births, deaths, splits and merges dropped
    (hastings=0) the chain samples the wrong joint, and the harness sees it."""
    sampler, data = setup
    res = geweke_test(sampler, data, jax.random.key(1), num_forward=1000, num_chain=6000, hastings=0.0, chains=8)
    print(dict(zip(res.names, np.round(res.z, 2))))
    assert np.max(np.abs(res.z)) > Z_MAX, dict(zip(res.names, res.z))
