"""Benchmark: soft value iteration and the reward emissions' updates on CPU.

For each MDP it prints the time of a full soft value-iteration solve (K rewards from V = 0, the irl
emission's default number of sweeps), of a warm-started solve (a few sweeps from the values of a nearby
reward, as the next sampler sweep starts), of one irl update (every mode's MAP fit, or its MALA steps,
given assignments of N x T steps) and of one proposal for a new mode. The MDPs: a random one with S states,
A actions and B successors per pair (a stand-in for a large factored domain), and the highway domain
(thesis 3.4.2; S = 1080, A = 3, up to 125 successors, about 10 of them likely).

    python benchmarks/bench_planning.py [--states 10000] [--skills 20] [--float32]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np


def best_time(fn, *args, repeats=5):
    """Shortest wall time of ``repeats`` calls after one warm-up (compile) call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def bench(name, mdp, args, rng):
    import xarray as xr

    from npbrs.model.emissions.maxent_irl import MaxEntIRL
    from npbrs.model.planning import soft_value_iteration, transitions

    S, A, _ = mdp.next_state.shape
    K, N, T = args.skills, args.trajectories, args.length
    dtype = jnp.float32 if args.float32 else jnp.float64
    layout = jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                          transitions(mdp.next_state, mdp.prob))
    emission = MaxEntIRL(mdp, discount=0.95)
    num_iters = emission.num_iters
    rewards = jnp.asarray(rng.normal(size=(K, S)), dtype)
    nearby = rewards + 0.01 * jnp.asarray(rng.normal(size=(K, S)), dtype)
    full = jax.jit(lambda r: soft_value_iteration(r, None, None, 0.95, 1.0, num_iters, layout=layout))
    warm = jax.jit(lambda r, v: soft_value_iteration(r, None, None, 0.95, 1.0, args.warm_sweeps, v,
                                                     layout=layout))
    v = full(rewards)[1]
    t_full, t_warm = best_time(full, rewards), best_time(warm, nearby, v)
    err = float(jnp.abs(warm(nearby, v)[1] - full(nearby)[1]).max())
    print(f"\n{name}: S={S} A={A} B={mdp.next_state.shape[2]} F={mdp.features.shape[1]}, K={K} rewards, "
          f"discount 0.95")
    print(f"  soft VI full solve ({num_iters} sweeps from 0):       {t_full * 1e3:8.1f} ms "
          f"({t_full / num_iters * 1e3:.2f} ms/sweep)")
    print(f"  soft VI warm solve ({args.warm_sweeps} sweeps from nearby values): {t_warm * 1e3:8.1f} ms "
          f"(max |V - V_full| {err:.1e})")

    ds = xr.Dataset({"state_index": (("trajectory", "time"), rng.integers(0, S, (N, T))),
                     "action": (("trajectory", "time"), rng.integers(0, A, (N, T))),
                     "length": ("trajectory", np.full(N, T))})
    z = jnp.asarray(np.repeat(rng.integers(0, K, (N, T // 50 + 1)), 50, axis=1)[:, :T])
    for mode in ("map", "sample"):
        emission = MaxEntIRL(mdp, discount=0.95, mode=mode)
        data = emission.prepare(ds)
        theta = emission.sample_prior(jax.random.key(0), K)
        t_update = best_time(jax.jit(emission.update), jax.random.key(1), theta, data, z, repeats=3)
        detail = (f"{emission.fit_steps} Adam steps x {emission.fit_sweeps} sweeps + 1 solve" if mode == "map"
                  else f"{emission.mala_steps} MALA steps of {num_iters}-sweep solves + 1 solve")
        print(f"  irl update, mode={mode:6s} ({N} x {T} steps; {detail}): {t_update * 1e3:8.1f} ms")
    window = jnp.zeros((N, T)).at[0, : min(T, 60)].set(1.0)
    t_prop = best_time(jax.jit(emission.propose), jax.random.key(2), data, window)
    print(f"  irl propose (60-step window; {emission.propose_steps} Adam steps + 1 solve):   "
          f"{t_prop * 1e3:8.1f} ms")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10_000)
    parser.add_argument("--actions", type=int, default=4)
    parser.add_argument("--branches", type=int, default=6)
    parser.add_argument("--features", type=int, default=8)
    parser.add_argument("--skills", type=int, default=20)
    parser.add_argument("--trajectories", type=int, default=16)
    parser.add_argument("--length", type=int, default=500)
    parser.add_argument("--warm-sweeps", type=int, default=20)
    parser.add_argument("--float32", action="store_true", help="single precision (default: float64)")
    args = parser.parse_args()

    from npbrs._jaxsetup import configure_jax

    configure_jax(enable_x64=not args.float32)
    from npbrs.domains import get_domain
    from npbrs.domains.tabular import TabularMDP

    rng = np.random.default_rng(0)
    S, A, B = args.states, args.actions, args.branches
    random_mdp = TabularMDP(rng.integers(0, S, (S, A, B)).astype(np.int32), rng.dirichlet(np.ones(B), (S, A)),
                            rng.normal(size=(S, args.features)))
    print(f"device {jax.devices()[0].platform}, {'float32' if args.float32 else 'float64'}")
    bench("random MDP", random_mdp, args, rng)
    bench("highway domain", get_domain("highway").mdp, args, rng)


if __name__ == "__main__":
    main()
