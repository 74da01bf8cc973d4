"""Scaling of one sweep: cost against the number of sequences N, their length T, the truncation K (the
number of skills the filters carry) and the MDP's states S, with the measured exponents beside the expected.

One chain's jitted sweep (every move on: flips, birth/death, FFBS, split-merge, updates) of the AR(1)
emission on synthetic switching data, timed as the least CPU time (process time, all threads; on a shared
machine it does not count the waits for a core) of ``--repeats`` calls on the starting state, for
N, T and K each varied around a centre point; and the irl emission's update (the part of a reward sweep
that depends on S) on random MDPs of S states. Exponents are least-squares slopes in log-log.

Expected (from the algorithms): linear in N and in T (every move is a scan over steps, vmapped over
sequences); K^3 for the flips (K forward filters per sweep, each O(T K^2)), K^2 for FFBS, so between 2 and 3
overall; linear in S for the irl update (sparse backups of S x A x B entries per value-iteration sweep).

    python benchmarks/scaling.py [--repeats 3]

writes ``benchmarks_scaling.csv`` and ``benchmarks_scaling.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

EXPECTED = {"N": (1.0, "1"), "T": (1.0, "1"), "K": (2.5, "2 to 3"), "S": (1.0, "1")}


def _ar_data(N, T, seed=0):
    import xarray as xr

    rng = np.random.default_rng(seed)
    A = [np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[-0.5, 0.0], [0.2, 0.3]]), np.array([[0.0, 1.0], [-1.0, 0.0]])]
    x = np.zeros((N, T + 1, 2))
    for i in range(N):
        k = rng.integers(3)
        for t in range(1, T + 1):
            if rng.random() < 0.02:
                k = rng.integers(3)
            x[i, t] = 0.95 * A[k] @ x[i, t - 1] + 0.3 * rng.normal(size=2)
    return xr.Dataset({"state": (("trajectory", "time", "state_dim"), x),
                       "length": ("trajectory", np.full(N, T + 1))})


def sweep_cost(N, T, K, repeats):
    import jax

    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.inference.state import SamplerConfig
    from npbrs.model.emissions.ar_gaussian import ARGaussian

    ds = _ar_data(N, T)
    em = ARGaussian.from_dataset(ds, order=1)
    data = em.prepare(ds)
    sampler = BPHMMSampler(em, SamplerConfig(num_modes=K))
    F0, z0 = sampler.initial_segmentation(data)
    st = sampler.init(jax.random.key(0), data, F0, z0)
    fn = jax.jit(sampler.sweep)
    t0 = time.process_time()
    st, _ = jax.block_until_ready(fn(jax.random.key(1), st, data))
    first = time.process_time() - t0
    times = []
    for r in range(repeats):
        t0 = time.process_time()
        st, _ = jax.block_until_ready(fn(jax.random.key(2 + r), st, data))
        times.append(time.process_time() - t0)
    return min(times), first - min(times)


def irl_update_cost(S, repeats, N=16, T=500, K=20):
    import jax
    import xarray as xr

    from npbrs.domains.tabular import TabularMDP
    from npbrs.model.emissions.maxent_irl import MaxEntIRL

    rng = np.random.default_rng(S)
    A, B = 4, 6
    mdp = TabularMDP(rng.integers(0, S, (S, A, B)).astype(np.int32), rng.dirichlet(np.ones(B), (S, A)),
                     rng.normal(size=(S, 8)))
    ds = xr.Dataset({"state_index": (("trajectory", "time"), rng.integers(0, S, (N, T))),
                     "action": (("trajectory", "time"), rng.integers(0, A, (N, T))),
                     "length": ("trajectory", np.full(N, T))})
    em = MaxEntIRL(mdp, discount=0.95)
    data = em.prepare(ds)
    theta = em.sample_prior(jax.random.key(0), K)
    z = jax.numpy.asarray(np.repeat(rng.integers(0, K, (N, T // 50 + 1)), 50, axis=1)[:, :T])
    fn = jax.jit(em.update)
    t0 = time.process_time()
    jax.block_until_ready(fn(jax.random.key(1), theta, data, z))
    first = time.process_time() - t0
    times = []
    for r in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(fn(jax.random.key(2 + r), theta, data, z))
        times.append(time.process_time() - t0)
    return min(times), first - min(times)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--centre", nargs=3, type=int, default=[8, 128, 10], metavar=("N", "T", "K"))
    p.add_argument("--N", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--T", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--K", type=int, nargs="+", default=[5, 10, 20])
    p.add_argument("--S", type=int, nargs="+", default=[1000, 3000, 10000])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = p.parse_args(argv)

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    sys.path.insert(0, str(ROOT))
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    load_before = os.getloadavg()
    rows = []
    N0, T0, K0 = args.centre
    cache = {}
    for axis, values in (("N", args.N), ("T", args.T), ("K", args.K)):
        for v in values:
            shape = {"N": N0, "T": T0, "K": K0, axis: v}
            key = (shape["N"], shape["T"], shape["K"])
            if key not in cache:
                cache[key] = sweep_cost(*key, args.repeats)
            cost, comp = cache[key]
            rows.append({"axis": axis, "value": v, **shape, "what": "AR(1) sweep, one chain", "ms": cost * 1e3,
                         "compile_s": comp, "load_1min": os.getloadavg()[0]})
            print(json.dumps(rows[-1]), flush=True)
    for S in args.S:
        cost, comp = irl_update_cost(S, args.repeats)
        rows.append({"axis": "S", "value": S, "N": 16, "T": 500, "K": 20, "what": "irl update (20 modes)",
                     "ms": cost * 1e3, "compile_s": comp, "load_1min": os.getloadavg()[0]})
        print(json.dumps(rows[-1]), flush=True)
    write(rows, args, load_before)
    return 0


def exponents(rows):
    out = {}
    for axis in ("N", "T", "K", "S"):
        pts = [(r["value"], r["ms"]) for r in rows if r["axis"] == axis]
        if len(pts) >= 2:
            x, y = np.log([a for a, _ in pts]), np.log([b for _, b in pts])
            out[axis] = float(np.polyfit(x, y, 1)[0])
    return out


def write(rows, args, load_before):
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "benchmarks_scaling.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    slopes = exponents(rows)
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    for ax, axis in zip(axes, ("N", "T", "K", "S")):
        pts = [(r["value"], r["ms"]) for r in rows if r["axis"] == axis]
        if not pts:
            continue
        x, y = np.array(pts).T
        ax.loglog(x, y, "o-", label=f"measured: slope {slopes.get(axis, float('nan')):.2f}")
        e, text = EXPECTED[axis]
        ax.loglog(x, y[0] * (x / x[0]) ** e, "k--", lw=1, label=f"expected: {text}")
        ax.set(xlabel=axis, ylabel="CPU ms", title=rows[[r["axis"] for r in rows].index(axis)]["what"])
        ax.legend(fontsize=7)
    fig.suptitle(f"cost against size (load average {load_before[0]:.1f} to {os.getloadavg()[0]:.1f} on "
                 f"{os.cpu_count()} cores)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "benchmarks_scaling.png", dpi=110)
    lines = ["| axis | values | CPU ms | measured exponent | expected |", "|---|---|---|---|---|"]
    for axis in ("N", "T", "K", "S"):
        pts = [r for r in rows if r["axis"] == axis]
        if pts:
            lines.append(f"| {axis} ({pts[0]['what']}) | {', '.join(str(r['value']) for r in pts)} | "
                         f"{', '.join(f'{r['ms']:.1f}' for r in pts)} | {slopes.get(axis, float('nan')):.2f} | "
                         f"{EXPECTED[axis][1]} |")
    text = "\n".join(lines)
    (out / "benchmarks_scaling.md").write_text(
        f"Load average before {', '.join(f'{x:.2f}' for x in load_before)}, after "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n\n"
        + text + "\n")
    print(text)


if __name__ == "__main__":
    sys.exit(main())
