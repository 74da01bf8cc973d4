"""Benchmark: the rhirl emission on boat demonstrations (thesis 4.4.1: 8 trajectories of 500 steps).

Prints the time of building the lookahead trees of every observed state (once per data set, true model),
of the log-likelihood and its gradient (jax.grad) for one skill over all demonstration steps, of the
log-likelihood of every step under all K modes (what the sampler's filters read), of one update (every
mode's MAP fit given assignments), and of one whole sweep of the sampler (one chain).

    python benchmarks/bench_rhirl.py [--trajectories 8] [--length 500] [--horizon 3] [--modes 20]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench_planning import best_time  # noqa: E402  (benchmarks/ is on sys.path when run as a script)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--length", type=int, default=500)
    parser.add_argument("--horizon", type=int, default=3)
    parser.add_argument("--modes", type=int, default=20)
    args = parser.parse_args(argv)

    from npbrs._jaxsetup import configure_jax

    configure_jax()
    from npbrs.domains import get_domain
    from npbrs.domains.continuous import simulate_switching
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.inference.state import SamplerConfig
    from npbrs.model.emissions.receding_horizon_irl import RecedingHorizonIRL

    boat = get_domain("boat")
    ds = simulate_switching(boat, args.trajectories, args.length, 0.008, seed=0)
    em = RecedingHorizonIRL(boat, horizon=args.horizon)
    start = time.perf_counter()
    data = em.prepare(ds)
    tree_s = time.perf_counter() - start
    nodes = sum(f.shape[0] for f in data.features)
    steps = args.trajectories * args.length
    print(f"boat, {args.trajectories} x {args.length} steps, horizon {args.horizon} ({nodes} nodes per step), "
          f"K = {args.modes}; load average {os.getloadavg()[0]:.1f}")
    print(f"  lookahead trees of all {steps} steps (true model, once per data set): {tree_s * 1e3:.0f} ms")

    flat = em._flat(data)
    mode = jnp.zeros(steps, jnp.int32)
    weight = flat[3].astype(jnp.float64)
    w1 = jnp.asarray(boat.true_weights[1:2])
    one = jax.jit(lambda w: em._log_post_and_grad(w, flat, mode, weight))
    print(f"  one skill, all steps: log-likelihood and gradient: {best_time(one, w1) * 1e3:.1f} ms")
    theta = em.sample_prior(jax.random.key(0), args.modes)
    ll = jax.jit(em.log_likelihood)
    print(f"  all K modes, all steps: log-likelihood (N, T, K): {best_time(ll, theta, data) * 1e3:.1f} ms")
    z = jnp.asarray(ds["true_skill"].values)
    update = jax.jit(em.update)
    print(f"  update (MAP fit of every mode, {em.fit_steps} Adam steps): "
          f"{best_time(update, jax.random.key(1), theta, data, z) * 1e3:.1f} ms")
    sampler = BPHMMSampler(em, SamplerConfig(num_modes=args.modes, init="unique"))
    state = sampler.init(jax.random.key(2), data)
    sweep = jax.jit(sampler.sweep)
    print(f"  one sweep of the sampler (one chain): {best_time(sweep, jax.random.key(3), state, data) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
