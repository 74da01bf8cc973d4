"""A NumPyro ``MCMCKernel`` adapter over the functional sweep, so ``numpyro.infer.MCMC`` runs the sampler.

    >>> kernel = BPHMMKernel(BPHMMSampler(emission, SamplerConfig(num_modes=20)), data)
    >>> mcmc = numpyro.infer.MCMC(kernel, num_warmup=0, num_samples=500, num_chains=2,
    ...                           chain_method="vectorized")   # or "parallel", "sequential"
    >>> mcmc.run(jax.random.key(0))
    >>> mcmc.get_samples(group_by_chain=True)["log_joint"]     # (2, 500)

The collected field is a dict of label-invariant quantities per sweep (log joint, log likelihood, active
features, used modes, alpha, gamma, kappa) plus the sweep's acceptance counts, the scalar part of the
per-sweep record (:func:`npbrs.inference.record.kernel_stats`); the chain's full state is
``mcmc.last_state.chain``. With ``chain_method="vectorized"`` NumPyro hands ``init`` a batch of keys, and
the adapter then vmaps ``init`` and ``sample``. The key lives in the state only here, as NumPyro requires.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
from numpyro.infer.mcmc import MCMCKernel

from npbrs.inference.record import kernel_stats, sweep_record
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import BPHMMState
from npbrs.model.bp_hmm import bp_hmm_model

__all__ = ["BPHMMKernel", "KernelState"]


class KernelState(NamedTuple):
    """chain: the sampler state; stats: the collected quantities of the last sweep; rng_key: NumPyro's key."""

    chain: BPHMMState
    stats: dict
    rng_key: Any


class BPHMMKernel(MCMCKernel):
    """NumPyro kernel running :meth:`BPHMMSampler.sweep` once per iteration.

    Parameters
    ----------
    sampler : BPHMMSampler
    data : the emission's prepared data (e.g. ``emission.prepare(dataset)``)
    hastings : scale of the proposal ratios (1: exact)
    """

    sample_field = "stats"

    def __init__(self, sampler: BPHMMSampler, data, hastings: float = 1.0):
        self.sampler = sampler
        self.data = data
        self.hastings = hastings
        self._batched = False
        # the starting segmentation is computed once, outside any trace (it may be data-driven numpy code)
        self._start = sampler.initial_segmentation(data)

    @property
    def model(self):
        """The NumPyro model whose joint density the kernel targets (read by ``az.from_numpyro``)."""
        cfg = self.sampler.config
        return partial(bp_hmm_model, self.sampler.emission, self.data, cfg.num_modes, cfg.hyper,
                       self.sampler._template)

    def _stats(self, chain, info):
        return kernel_stats(sweep_record(self.sampler, chain, info, self.data))

    def _init_one(self, rng_key):
        k_init, k_next = jax.random.split(rng_key)
        chain = self.sampler.init(k_init, self.data, *self._start)
        _, info = jax.eval_shape(lambda c, k: self.sampler.sweep(k, c, self.data), chain, k_next)
        zeros = jax.tree.map(lambda x: jax.numpy.zeros(x.shape, x.dtype), info)
        return KernelState(chain, self._stats(chain, zeros), k_next)

    def _sample_one(self, state: KernelState):
        k_sweep, k_next = jax.random.split(state.rng_key)
        chain, info = self.sampler.sweep(k_sweep, state.chain, self.data, self.hastings)
        return KernelState(chain, self._stats(chain, info), k_next)

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        # jitted: op by op, the initialisation (the emission's update given z, eta, omega) compiled hundreds of
        # small programs, most of a short MCMC's time
        if rng_key.ndim > (0 if jax.dtypes.issubdtype(rng_key.dtype, jax.dtypes.prng_key) else 1):
            self._batched = True
            return jax.jit(jax.vmap(self._init_one))(rng_key)
        return jax.jit(self._init_one)(rng_key)

    def sample(self, state, model_args, model_kwargs):
        if self._batched:
            return jax.vmap(self._sample_one)(state)
        return self._sample_one(state)

    def get_diagnostics_str(self, state):
        return ""
