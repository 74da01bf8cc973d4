"""Getting it right (Geweke 2004): a joint-distribution test of the whole sweep.

Forward draws of (latents, X) from the NumPyro model are compared with a successive-conditional chain that
alternates one sweep (latents | X) with a fresh draw X | latents. Both sample the same joint if and only if
the sweep leaves the posterior invariant, so label-invariant statistics must agree (z-scores with the
chain's autocorrelation accounted for by batch means). Sequences with no feature have zero density under
the model (their first state has no support), so forward draws are conditioned on every sequence owning
at least one feature by rejection.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro import handlers

from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import BPHMMState
from npbrs.model.bp_hmm import bp_hmm_model

__all__ = ["GewekeResult", "forward_draw", "geweke_test", "joint_statistics"]


class GewekeResult(NamedTuple):
    """names: statistic names; forward, chain: (M, S) draws; z: (S,) z-scores of the mean differences."""

    names: tuple
    forward: np.ndarray
    chain: np.ndarray
    z: np.ndarray


def forward_draw(sampler: BPHMMSampler, key, data):
    """One draw of the state and the data from the model (conditioned on every sequence owning a feature)."""
    cfg = sampler.config
    model = handlers.seed(bp_hmm_model, key)
    args = (sampler.emission, data, cfg.num_modes, cfg.hyper, sampler._template)
    for attempt in range(1000):
        tr = handlers.trace(handlers.seed(bp_hmm_model, jax.random.fold_in(key, attempt))).get_trace(*args)
        if bool(np.all(np.asarray(tr["F"]["value"]).sum(1) > 0)):
            break
    else:
        raise RuntimeError("no forward draw with a feature for every sequence in 1000 tries")
    del model
    v = {name: site["value"] for name, site in tr.items() if site["type"] == "sample"}
    base_unflatten = jax.vmap(jax.flatten_util.ravel_pytree(jax.tree.map(lambda x: x[0], sampler._template))[1])
    theta = base_unflatten(v["theta"])
    state = BPHMMState(
        F=jnp.asarray(v["F"]).astype(bool), z=jnp.asarray(v["z"], jnp.int32), eta=v["eta"], theta=theta,
        log_omega=jnp.log(v["omega"]), alpha=v["alpha"], gamma=v["gamma"], kappa=v["kappa"],
    )
    new_data = sampler.emission.simulate(jax.random.fold_in(key, 10_000), theta, state.z, data)
    return state, new_data


def joint_statistics(sampler: BPHMMSampler, state: BPHMMState, data):
    """Label-invariant statistics: active features, total of F, switches, alpha, gamma, kappa, log joint."""
    m = data.mask
    switches = jnp.sum((state.z[:, 1:] != state.z[:, :-1]) & m[:, 1:] & m[:, :-1])
    return jnp.stack([
        sampler.active_features(state).astype(float), state.F.sum().astype(float), switches.astype(float),
        state.alpha, state.gamma, state.kappa, sampler.log_joint(state, data),
    ])


STAT_NAMES = ("active_features", "total_F", "switches", "alpha", "gamma", "kappa", "log_joint")


def _batch_means_se(x, batches=50):
    n = (len(x) // batches) * batches
    b = x[:n].reshape(batches, -1).mean(1)
    return b.std(ddof=1) / np.sqrt(batches)


def geweke_test(sampler: BPHMMSampler, data, key, num_forward=2000, num_chain=20000, thin=1) -> GewekeResult:
    """Run both simulators and return the z-scores of the differences of the statistics' means."""
    k_fwd, k_chain, k_start = jax.random.split(key, 3)
    stats_fn = jax.jit(lambda st, d: joint_statistics(sampler, st, d))
    fwd = []
    for i in range(num_forward):
        st, d = forward_draw(sampler, jax.random.fold_in(k_fwd, i), data)
        fwd.append(np.asarray(stats_fn(st, d)))
    fwd = np.stack(fwd)

    state, d0 = forward_draw(sampler, k_start, data)

    def step(carry, kk):
        st, d = carry
        k_s, k_x = jax.random.split(kk)
        st, _ = sampler.sweep(k_s, st, d)
        d = sampler.emission.simulate(k_x, st.theta, st.z, d)
        return (st, d), joint_statistics(sampler, st, d)

    run = jax.jit(lambda c, ks: jax.lax.scan(step, c, ks))
    chain = []
    carry = (state, d0)
    keys = jax.random.split(k_chain, num_chain)
    chunk = 2000
    for start in range(0, num_chain, chunk):
        carry, s = run(carry, keys[start : start + chunk])
        chain.append(np.asarray(s))
    chain = np.concatenate(chain)[::thin]
    se_f = fwd.std(0, ddof=1) / np.sqrt(len(fwd))
    se_c = np.array([_batch_means_se(chain[:, j]) for j in range(chain.shape[1])])
    z = (fwd.mean(0) - chain.mean(0)) / np.sqrt(se_f**2 + se_c**2)
    return GewekeResult(STAT_NAMES, fwd, chain, z)
