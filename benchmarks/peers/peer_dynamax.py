"""Peer side of benchmarks/peers.py, run in its own interpreter with dynamax installed (not npbrs).

Reads IN.npz (init (K,), trans (K, K), log_lik (N, T, K), repeats, draws, statistic), writes OUT.npz: dynamax's
marginal log-likelihoods, filtered probabilities, FFBS log normalisers, smoothed marginals of sequence 0 and
the median (or least) CPU time of a jitted, vmapped hmm_filter and hmm_posterior_sample over all N sequences.

    python peer_dynamax.py IN.npz OUT.npz
"""

import importlib.util
import sys
import time
from pathlib import Path

import jax


def _threads_as_npbrs():
    """Start JAX's CPU backend as npbrs starts its own (``npbrs._jaxsetup.start_cpu_backend``: one intra-op thread
    per host device where the process has fewer devices than CPUs), so that both sides' CPU times count the same
    thread pool. The module is loaded from its file: npbrs is not installed here, and the module needs only the
    standard library and jax. Returns what it returned (None: the pool was left as XLA sizes it)."""
    path = Path(__file__).resolve().parents[2] / "npbrs" / "_jaxsetup.py"
    spec = importlib.util.spec_from_file_location("npbrs_jaxsetup", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.start_cpu_backend()


NARROWED = _threads_as_npbrs()
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from dynamax.hidden_markov_model import hmm_filter, hmm_posterior_sample, hmm_smoother  # noqa: E402


def best(fn, *args, repeats, median=False):
    """Median (or least) CPU time (process, all threads) of ``repeats`` calls after a compiling one: on a
    shared machine wall time counts the waits for a core, CPU time does not."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(fn(*args))
        times.append(time.process_time() - t0)
    return float(np.median(times)) if median else min(times)


def main(inp, out):
    d = np.load(inp)
    init, trans, ll = (jnp.asarray(d[k]) for k in ("init", "trans", "log_lik"))
    repeats, draws = int(d["repeats"]), int(d["draws"])
    median = str(d["statistic"]) == "median" if "statistic" in d.files else False
    filt = jax.jit(jax.vmap(lambda l: hmm_filter(init, trans, l)))
    samp = jax.jit(jax.vmap(lambda k, l: hmm_posterior_sample(k, init, trans, l)))
    keys = jax.random.split(jax.random.key(0), ll.shape[0])
    post = filt(ll)
    log_norm, _ = samp(keys, ll)
    smoothed0 = hmm_smoother(init, trans, ll[0]).smoothed_probs
    many = jax.jit(jax.vmap(lambda k: hmm_posterior_sample(k, init, trans, ll[0])[1]))
    freq0 = jax.nn.one_hot(many(jax.random.split(jax.random.key(1), draws)), init.shape[0]).mean(0)
    np.savez(out, marginal=np.asarray(post.marginal_loglik), filtered=np.asarray(post.filtered_probs),
             ffbs_log_norm=np.asarray(log_norm), smoothed0=np.asarray(smoothed0), freq0=np.asarray(freq0),
             filter_s=best(filt, ll, repeats=repeats, median=median),
             ffbs_s=best(samp, keys, ll, repeats=repeats, median=median),
             version=np.asarray(__import__("dynamax").__version__), narrowed=np.asarray(NARROWED or 0))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
