"""numpyro.infer.MCMC runs the sampler through the MCMCKernel adapter, vectorized and parallel."""

import jax
import numpy as np
import numpyro
import pytest
import scipy.stats
import xarray as xr
from numpyro.infer import MCMC

from npbrs.inference.kernel import BPHMMKernel
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.ar_gaussian import ARGaussian


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    state = np.cumsum(rng.normal(size=(3, 40, 2)), axis=1)
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), state),
                     "length": ("trajectory", np.array([40, 35, 30]))})
    em = ARGaussian.from_dataset(ds)
    # the adapter, not the moves, is under test here (they are in test_model_consistency and test_geweke):
    # without birth/death and split-merge the sweep compiles in a third of the time, and with alpha, gamma and
    # kappa held at their starting values (the collected values must still be the chain's) in half again
    cfg = SamplerConfig(num_modes=5, birth_death=False, split_merge=False, sample_hypers=False)
    return BPHMMSampler(em, cfg), em.prepare(ds)


@pytest.mark.parametrize("method", ["vectorized", "parallel"])
def test_mcmc_runs_the_kernel(problem, method):
    """Two chains under numpyro.infer.MCMC; the adapter's model is the NumPyro model the sampler evaluates."""
    sampler, data = problem
    kernel = BPHMMKernel(sampler, data)
    mcmc = MCMC(kernel, num_warmup=0, num_samples=6, num_chains=2, chain_method=method, progress_bar=False)
    mcmc.run(jax.random.key(1))
    samples = mcmc.get_samples(group_by_chain=True)
    assert samples["log_joint"].shape == (2, 6)
    assert np.all(np.isfinite(samples["log_joint"]))
    assert samples["flip_tried"].shape == (2, 6)
    assert np.all(np.asarray(samples["n_features"]) >= 1)
    # the two chains are different chains
    assert not np.allclose(samples["log_joint"][0], samples["log_joint"][1])
    last = jax.tree.map(lambda x: x[0], mcmc.last_state)
    # the adapter's model (what az.from_numpyro reads) is the sampler's model on the kernel's data
    lp = jax.jit(lambda p: numpyro.infer.util.log_density(kernel.model, (), {}, p)[0])(
        sampler.model_params(last.chain))
    np.testing.assert_allclose(lp, jax.jit(sampler.model_log_density)(last.chain, data), rtol=1e-10)
    # the collected log joint is the model's density of the last state less the prior terms of the auxiliary
    # variables (eta of transitions between features a sequence does not own, theta of unused modes),
    # recomputed here with scipy from the state itself
    chain = jax.tree.map(np.asarray, last.chain)
    F = chain.F.astype(bool)
    K = F.shape[1]
    owned = F[:, :, None] & F[:, None, :]
    conc = np.broadcast_to(chain.gamma + chain.kappa * np.eye(K), chain.eta.shape)
    aux_eta = scipy.stats.gamma.logpdf(chain.eta, conc)[~owned].sum()
    aux_theta = np.asarray(jax.jit(sampler.emission.log_prior)(last.chain.theta))[~F.any(0)].sum()
    np.testing.assert_allclose(last.stats["log_joint"], float(lp) - aux_eta - aux_theta, rtol=1e-10)
    # and the other collected quantities are the last state's
    assert int(last.stats["n_features"]) == int(F.any(0).sum()) == int(samples["n_features"][0, -1])
    for name in ("alpha", "gamma", "kappa"):
        assert float(last.stats[name]) == float(getattr(chain, name)) == float(samples[name][0, -1])
