"""Getting it right (Geweke 2004): a joint-distribution test of the whole sweep.

Forward draws of (latents, X) from the NumPyro model are compared with a successive-conditional chain that
alternates one sweep (latents | X) with a fresh draw X | latents. Both sample the same joint if and only if
the sweep leaves the posterior invariant, so label-invariant statistics must agree (z-scores with the
chain's autocorrelation accounted for by batch means). Sequences with no feature have zero density under
the model (their first state has no support), so forward draws are conditioned on every sequence owning
at least one feature by rejection.

Forward draws trace the model under ``handlers.seed`` inside one jitted function, the rejection a
``lax.while_loop``, mapped over keys. The chain is one jitted ``lax.scan`` per chunk of steps; the Hastings
scale is an argument of the compiled chain, so a deliberately biased run (``hastings`` != 1) reuses it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from numpyro import handlers

from npbrs.inference.record import SweepCounts, sweep_counts
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import BPHMMState
from npbrs.model.bp_hmm import bp_hmm_model

__all__ = ["GewekeResult", "STAT_NAMES", "forward_draw", "geweke_test", "joint_statistics"]

_MAX_TRIES = 1000
_FORWARD_CHUNK = 512  # forward draws per compiled call


class GewekeResult(NamedTuple):
    """names: statistic names; forward, chain: (M, S) draws; z: (S,) z-scores of the mean differences;
    info: the chain's acceptance counts (:class:`npbrs.inference.record.SweepCounts`, the counts of the
    per-sweep record) summed over all its sweeps (every chain), so that a test can check that each move was
    tried and accepted."""

    names: tuple
    forward: np.ndarray
    chain: np.ndarray
    z: np.ndarray
    info: SweepCounts


def _forward_one(sampler: BPHMMSampler, key, data):
    """(state, data, ok): a model draw conditioned on every sequence owning a feature, by rejection (ok is
    False when all of _MAX_TRIES draws failed). eta and omega are stored as the sampler stores them: at least
    the smallest normal float (small-shape Gamma and Beta draws underflow to 0, outside the support)."""
    cfg = sampler.config
    args = (sampler.emission, data, cfg.num_modes, cfg.hyper, sampler._template, cfg.min_duration)
    k_model, k_data = jax.random.split(key)

    def values(k):
        tr = handlers.trace(handlers.seed(bp_hmm_model, k)).get_trace(*args)
        return {name: site["value"] for name, site in tr.items() if site["type"] == "sample"}

    def valid(v):
        return jnp.all(v["F"].sum(1) > 0)

    def cond(carry):
        tries, v = carry
        return (tries < _MAX_TRIES) & ~valid(v)

    def body(carry):
        tries, _ = carry
        return tries + 1, values(jax.random.fold_in(k_model, tries))

    # start from a placeholder without features, so that the model is traced (and compiled) once
    empty = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(values, k_model))
    _, v = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), empty))
    unravel = jax.vmap(ravel_pytree(jax.tree.map(lambda x: x[0], sampler._template))[1])
    theta = unravel(v["theta"])
    tiny = jnp.finfo(v["eta"].dtype).tiny
    state = BPHMMState(
        F=v["F"].astype(bool), z=v["z"].astype(jnp.int32), eta=jnp.maximum(v["eta"], tiny), theta=theta,
        log_omega=jnp.log(jnp.maximum(v["omega"], tiny)), alpha=v["alpha"], gamma=v["gamma"], kappa=v["kappa"],
    )
    new_data = sampler.emission.simulate(k_data, theta, state.z, data)
    return state, new_data, valid(v)


def _forward_many(sampler: BPHMMSampler, keys, data):
    """Forward draws for every key with their joint statistics: (states, datas, stats (M, S), ok (M,))."""

    def one(k):
        st, d, ok = _forward_one(sampler, k, data)
        return st, d, joint_statistics(sampler, st, d), ok

    # lax.map, not vmap: a batched rejection loop runs until its slowest draw is done, and compiles slower
    return jax.lax.map(one, keys)


_forward_jit = jax.jit(_forward_one, static_argnums=0)
_forward_many_jit = jax.jit(_forward_many, static_argnums=0)


def _check(ok):
    if not bool(np.all(np.asarray(ok))):
        raise RuntimeError(f"no forward draw with a feature for every sequence in {_MAX_TRIES} tries")


def forward_draw(sampler: BPHMMSampler, key, data):
    """One draw of the state and the data from the model (conditioned on every sequence owning a feature)."""
    state, new_data, ok = _forward_jit(sampler, key, data)
    _check(ok)
    return state, new_data


_FIRST = ("active_features", "total_F", "switches", "alpha", "gamma", "kappa", "log_joint")
# products of pairs the model couples: alpha sets the number of features, kappa the switches, the log joint
# moves with the feature count; with the squares they test second moments, which a move that draws from a
# distribution of the right mean and the wrong spread (or the wrong dependence) can only fail
_PAIRS = ((0, 3), (2, 5), (4, 5), (0, 6))


def joint_statistics(sampler: BPHMMSampler, state: BPHMMState, data):
    """Label-invariant statistics (:data:`STAT_NAMES`): active features, total of F, switches, alpha, gamma,
    kappa and the log joint, then their squares and the products of four coupled pairs. (S,) with S = 18."""
    m = data.mask
    switches = jnp.sum((state.z[:, 1:] != state.z[:, :-1]) & m[:, 1:] & m[:, :-1])
    first = jnp.stack([
        sampler.active_features(state).astype(float), state.F.sum().astype(float), switches.astype(float),
        state.alpha, state.gamma, state.kappa, sampler.log_joint(state, data),
    ])
    pairs = jnp.stack([first[a] * first[b] for a, b in _PAIRS])
    return jnp.concatenate([first, first**2, pairs])


STAT_NAMES = _FIRST + tuple(f"{n}^2" for n in _FIRST) + tuple(f"{_FIRST[a]}*{_FIRST[b]}" for a, b in _PAIRS)


def _run_chain(sampler: BPHMMSampler, carry, keys, hastings):
    """Successive-conditional steps, one per key: a sweep, then X | latents. Returns (carry, (stats (L, S),
    the sweeps' acceptance counts summed over the L steps))."""

    def step(c, kk):
        st, d, tot = c
        k_s, k_x = jax.random.split(kk)
        st, info = sampler.sweep(k_s, st, d, hastings)
        d = sampler.emission.simulate(k_x, st.theta, st.z, d)
        tot = jax.tree.map(lambda a, b: a + b.astype(a.dtype), tot, sweep_counts(info))
        return (st, d, tot), joint_statistics(sampler, st, d)

    st, d = carry
    zero = SweepCounts(*(jnp.zeros((), jnp.int32) for _ in SweepCounts._fields))
    (st, d, tot), stats = jax.lax.scan(step, (st, d, zero), keys)
    return (st, d), (stats, tot)


def _total(infos):
    """The sum of a list of (possibly per-chain) SweepCounts, as Python ints."""
    return SweepCounts(*(int(sum(np.sum(np.asarray(x)) for x in xs)) for xs in zip(*infos)))


_run_chain_jit = jax.jit(_run_chain, static_argnums=0)


def _geweke_chains(sampler, data, key, num_forward, num_chain, thin, hastings, chunk, chains):
    k_fwd, k_chain = jax.random.split(key)
    hastings = jnp.asarray(hastings, jnp.result_type(float))
    fwd, starts = [], []
    # ``chains`` extra forward draws, the last ones, start the chains
    total = num_forward + chains
    for start in range(0, total, _FORWARD_CHUNK):
        keys = jax.random.split(jax.random.fold_in(k_fwd, start), _FORWARD_CHUNK)
        states, datas, stats, ok = _forward_many_jit(sampler, keys, data)
        _check(ok)
        fwd.append(np.asarray(stats))
        starts.append((states, datas))
    flat = jax.tree.map(lambda *xs: jnp.concatenate(xs), *starts)
    carry = jax.tree.map(lambda x: x[num_forward:total], flat)
    fwd = np.concatenate(fwd)[:num_forward]
    steps = num_chain // chains
    per_call = max(1, min(steps, chunk // chains))
    keys = jax.random.split(k_chain, chains * -(-steps // per_call) * per_call).reshape(chains, -1)
    chain, infos = [], []
    for start in range(0, steps, per_call):
        carry, (s, tot) = _run_chains_jit(sampler, carry, keys[:, start : start + per_call], hastings)
        chain.append(np.asarray(s))
        infos.append(tot)
    chain = np.concatenate(chain, axis=1)[:, :steps:thin]  # (chains, L, S)
    se_f = fwd.std(0, ddof=1) / np.sqrt(len(fwd))
    se_c = np.array([np.sqrt(sum(_batch_means_se(chain[c, :, j]) ** 2 for c in range(chains))) / chains
                     for j in range(chain.shape[2])])
    z = (fwd.mean(0) - chain.mean((0, 1))) / np.sqrt(se_f**2 + se_c**2)
    return GewekeResult(STAT_NAMES, fwd, chain.reshape(-1, chain.shape[2]), z, _total(infos))


def _run_chains(sampler, carry, keys, hastings):
    return jax.vmap(lambda c, k: _run_chain(sampler, c, k, hastings))(carry, keys)


_run_chains_jit = jax.jit(_run_chains, static_argnums=0)


def _batch_means_se(x, batches=50):
    n = (len(x) // batches) * batches
    b = x[:n].reshape(batches, -1).mean(1)
    return b.std(ddof=1) / np.sqrt(batches)


def geweke_test(
    sampler: BPHMMSampler, data, key, num_forward=2000, num_chain=20000, thin=1, hastings=1.0, chunk=2000,
    chains=1,
) -> GewekeResult:
    """Run both simulators and return the z-scores of the differences of the statistics' means.

    Parameters
    ----------
    num_forward, num_chain : forward draws and successive-conditional steps (all chains together)
    thin : keep every ``thin``-th chain step
    hastings : Hastings scale of the sweep (1 is the exact sampler; other values must fail the test)
    chunk : chain steps per compiled call (every call has this shape: one compilation)
    chains : independent successive-conditional chains, vectorised, each started at its own forward draw
        (stationary from its first step) and running ``num_chain // chains`` steps; their standard errors
        (batch means per chain) combine as independent. On a small problem a step of 8 chains costs about
        four steps of one, so the same number of steps takes less than half the time.
    """
    if chains > 1:
        return _geweke_chains(sampler, data, key, num_forward, num_chain, thin, hastings, chunk, int(chains))
    k_fwd, k_chain = jax.random.split(key)
    hastings = jnp.asarray(hastings, jnp.result_type(float))
    fwd = []
    # one extra forward draw, the last, starts the chain (stationary from its first step)
    for start in range(0, num_forward + 1, _FORWARD_CHUNK):
        keys = jax.random.split(jax.random.fold_in(k_fwd, start), _FORWARD_CHUNK)
        states, datas, stats, ok = _forward_many_jit(sampler, keys, data)
        _check(ok)
        fwd.append(np.asarray(stats))
    last = num_forward - start
    carry = jax.tree.map(lambda x: x[last], (states, datas))
    fwd = np.concatenate(fwd)[:num_forward]

    keys = jax.random.split(k_chain, -(-num_chain // chunk) * chunk)
    chain, infos = [], []
    for start in range(0, num_chain, chunk):
        carry, (s, tot) = _run_chain_jit(sampler, carry, keys[start : start + chunk], hastings)
        chain.append(np.asarray(s))
        infos.append(tot)
    chain = np.concatenate(chain)[:num_chain:thin]
    se_f = fwd.std(0, ddof=1) / np.sqrt(len(fwd))
    se_c = np.array([_batch_means_se(chain[:, j]) for j in range(chain.shape[1])])
    z = (fwd.mean(0) - chain.mean(0)) / np.sqrt(se_f**2 + se_c**2)
    return GewekeResult(STAT_NAMES, fwd, chain, z, _total(infos))
