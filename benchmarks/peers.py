"""Side by side with the peers, in one run: npbrs's forward filter and FFBS against dynamax's, and npbrs's
soft value iteration (the maximum-entropy IRL solve) against imitation's ``mce_partition_fh``.

The peers are never npbrs dependencies: each runs in its own interpreter (``--dynamax-python``,
``--imitation-python``; see docs/results/benchmarks.md for setting their virtual environments up), and the
inputs and outputs cross as npz files. Before any timing, the outputs are checked to agree: the marginal
log-likelihoods and filtered probabilities to 1e-8, the FFBS log normalisers to 1e-8 and the marginals of
many FFBS draws against dynamax's smoother within Monte Carlo error; the soft-optimal Q and policies of
imitation's finite-horizon backup (horizon H) against npbrs's soft value iteration run for H - 1 sweeps
from V = 0 (the same recursion), to 1e-8. A disagreement stops the benchmark.

Inputs: HMMs with K states and dense random transition rows (the npbrs sampler's case: every state of a
sequence's features reachable), random log-likelihoods for N sequences of T steps, float64; the highway
domain's MDP (1,080 states, 3 actions) and a random MDP of ``--states`` states, with R random state rewards.
npbrs's times are of its jitted functions vmapped over sequences (HMM) or vectorised over rewards (VI).
Times are the median (``--statistic min``: least) CPU time (process time, all threads) of ``--repeats``
calls, on both sides, both at XLA's backend optimisation level of the command line (2) unless ``XLA_FLAGS``
names another, and with the same intra-op thread pool: the dynamax peer starts its backend with npbrs's
``start_cpu_backend`` (one thread per host device where there are fewer devices than CPUs; before, the npbrs side
alone had it, and the peer's CPU time counted a second thread's hand-offs).

    python benchmarks/peers.py [--dynamax-python /tmp/venv-bench/bin/python]
                               [--imitation-python /tmp/venv-imitation/bin/python] [--no-vi] [--statistic min]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent / "peers"
NARROWED = None  # the CPUs npbrs's XLA backend was started on (npbrs._jaxsetup.start_cpu_backend; None: all)


def best(fn, *args, repeats, statistic="median"):
    """Median (or least) CPU time (process, all threads) of ``repeats`` calls after a compiling one: on a
    shared machine wall time counts the waits for a core, CPU time does not (the peers are timed the same
    way). The least time is biased low on a loaded machine: the kernel's process clock can miss the time of
    a thread still running on another core when it is read (a call of 1.8 ms CPU, 2.8 ms wall, read as
    0.7 ms), and one such call makes the minimum; the median is not moved by it."""
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(fn(*args))
        times.append(time.process_time() - t0)
    return float(np.median(times)) if statistic == "median" else min(times)


def _peer(python, script, inputs: dict, work: Path, tag: str) -> dict:
    inp, out = work / f"{tag}_in.npz", work / f"{tag}_out.npz"
    np.savez(inp, **inputs)
    res = subprocess.run([python, str(HERE / script), str(inp), str(out)], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{script} failed in {python}:\n{res.stderr[-3000:]}")
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


def hmm_case(N, T, K, args, work) -> dict:
    import jax
    import jax.numpy as jnp

    from npbrs.model.messages import ffbs, forward_filter

    rng = np.random.default_rng(N * 1000 + T + K)
    init = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), K) * 0.5 + 0.5 * np.eye(K)  # sticky rows
    ll = rng.normal(size=(N, T, K)) * 3.0
    peer = _peer(args.dynamax_python, "peer_dynamax.py",
                 dict(init=init, trans=trans, log_lik=ll, repeats=args.repeats, draws=args.draws,
                      statistic=args.statistic), work,
                 f"hmm_{N}_{T}_{K}")
    i, tr, l = jnp.asarray(init), jnp.asarray(trans), jnp.asarray(ll)
    mask = jnp.ones((N, T), bool)
    filt = jax.jit(jax.vmap(lambda x, m: forward_filter(i, tr, x, m)))
    samp = jax.jit(jax.vmap(lambda k, x, m: ffbs(k, i, tr, x, m)))
    keys = jax.random.split(jax.random.key(0), N)
    marg, filtered = filt(l, mask)
    _, log_norm = samp(keys, l, mask)
    many = jax.jit(jax.vmap(lambda k: ffbs(k, i, tr, l[0], mask[0])[0]))
    freq0 = np.asarray(jax.nn.one_hot(many(jax.random.split(jax.random.key(1), args.draws)), K).mean(0))
    checks = {
        "marginal": float(np.max(np.abs(np.asarray(marg) - peer["marginal"]))),
        "filtered": float(np.max(np.abs(np.asarray(filtered) - peer["filtered"]))),
        "ffbs_log_norm": float(np.max(np.abs(np.asarray(log_norm) - peer["ffbs_log_norm"]))),
    }
    # marginals of FFBS draws: both samplers within 5 standard errors of the exact smoother
    se = np.sqrt(peer["smoothed0"] * (1 - peer["smoothed0"]) / args.draws) + 1e-12
    z_ours = float(np.max(np.abs(freq0 - peer["smoothed0"]) / np.maximum(se, 1.0 / args.draws)))
    z_peer = float(np.max(np.abs(peer["freq0"] - peer["smoothed0"]) / np.maximum(se, 1.0 / args.draws)))
    if int(peer["narrowed"]) != (NARROWED or 0):
        raise SystemExit(f"the peer's XLA thread pool was started narrowed to {int(peer['narrowed'])} CPU(s), npbrs's "
                         f"to {NARROWED or 0} (0: not narrowed): their CPU times would count different pools")
    bad = [k for k, v in checks.items() if not v < 1e-8]
    limit = 5.0 + np.sqrt(2 * np.log(T * K))  # the largest of T*K z-scores
    if bad or z_ours > limit or z_peer > limit:
        raise SystemExit(f"npbrs and dynamax disagree on N={N}, T={T}, K={K}: {checks}, draw z {z_ours:.1f} "
                         f"(dynamax's own {z_peer:.1f}, limit {limit:.1f})")
    ours_f = best(filt, l, mask, repeats=args.repeats, statistic=args.statistic)
    ours_s = best(samp, keys, l, mask, repeats=args.repeats, statistic=args.statistic)
    return {"case": f"HMM N={N} T={T} K={K}", "peer": f"dynamax {peer['version']}",
            "npbrs_filter_ms": ours_f * 1e3, "peer_filter_ms": float(peer["filter_s"]) * 1e3,
            "npbrs_ffbs_ms": ours_s * 1e3, "peer_ffbs_ms": float(peer["ffbs_s"]) * 1e3,
            "max_abs_diff": max(checks.values()), "ffbs_draws_max_z": max(z_ours, z_peer)}


def vi_case(name, mdp, args, work) -> dict:
    import jax
    import jax.numpy as jnp

    from npbrs.model.planning import boltzmann_log_policy, soft_value_iteration, transitions

    S, A, B = mdp.next_state.shape
    rng = np.random.default_rng(S)
    R = args.rewards
    rewards = rng.normal(size=(R, S))
    dense = np.zeros((S, A, S))
    idx_s, idx_a, idx_b = np.indices((S, A, B))
    np.add.at(dense, (idx_s, idx_a, mdp.next_state), mdp.prob)
    H = args.horizon
    peer = _peer(args.imitation_python, "peer_imitation.py",
                 dict(trans=dense, rewards=rewards, discount=args.discount, horizon=H, repeats=args.repeats,
                      statistic=args.statistic),
                 work, f"vi_{name}")
    layout = transitions(mdp.next_state, mdp.prob)
    one = jax.jit(lambda r: soft_value_iteration(r, None, None, args.discount, 1.0, H - 1, layout=layout))
    q, _ = one(jnp.asarray(rewards))
    pi = np.exp(np.asarray(boltzmann_log_policy(q, 1.0)))
    checks = {"Q": float(np.max(np.abs(np.asarray(q) - peer["q0"]))),
              "policy": float(np.max(np.abs(pi - peer["pi0"])))}
    if not max(checks.values()) < 1e-8:
        raise SystemExit(f"npbrs and imitation disagree on {name}: {checks}")
    ours_1 = best(one, jnp.asarray(rewards[:1]), repeats=args.repeats, statistic=args.statistic)
    ours_r = best(one, jnp.asarray(rewards), repeats=args.repeats, statistic=args.statistic)
    return {"case": f"soft VI, {name} (S={S}, A={A}), horizon {H}", "peer": f"imitation {peer['version']}",
            "npbrs_one_reward_ms": ours_1 * 1e3, "peer_one_reward_ms": float(peer["solve_s"]) * 1e3,
            f"npbrs_{R}_rewards_ms": ours_r * 1e3, "max_abs_diff": max(checks.values())}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dynamax-python", default="/tmp/venv-bench/bin/python")
    p.add_argument("--imitation-python", default="/tmp/venv-imitation/bin/python")
    p.add_argument("--hmm", nargs="+", default=["16x500x20", "256x500x20"], help="N x T x K cases")
    p.add_argument("--states", type=int, default=5000, help="states of the random MDP")
    p.add_argument("--rewards", type=int, default=20)
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--discount", type=float, default=0.95)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--draws", type=int, default=2000)
    p.add_argument("--statistic", choices=("median", "min"), default="median",
                   help="of the CPU times of --repeats calls (both sides); min is biased low on a loaded machine")
    p.add_argument("--no-vi", action="store_true", help="run the HMM cases only (no imitation peer needed)")
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    args = p.parse_args(argv)

    sys.path.insert(0, str(ROOT))
    from npbrs._jaxsetup import configure_jax, prepare_environment

    # CPU, and XLA's optimisation level of npbrs's own processes (2) unless XLA_FLAGS names one: the peers'
    # interpreters inherit the environment, so both sides compile under the same settings
    prepare_environment(devices=None)
    from npbrs._jaxsetup import start_cpu_backend

    global NARROWED
    # one intra-op thread per host device, as npbrs's own processes start it; the dynamax peer starts its
    # backend the same way (peers/peer_dynamax.py), and hmm_case checks that it did
    NARROWED = start_cpu_backend()
    configure_jax()
    from npbrs.domains import get_domain
    from npbrs.domains.tabular import TabularMDP

    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory(prefix="npbrs-peers-") as work:
        work = Path(work)
        for case in args.hmm:
            N, T, K = (int(x) for x in case.split("x"))
            rows.append(hmm_case(N, T, K, args, work))
            print(json.dumps(rows[-1]), flush=True)
        rng = np.random.default_rng(0)
        S = args.states
        random_mdp = TabularMDP(rng.integers(0, S, (S, 4, 6)).astype(np.int32), rng.dirichlet(np.ones(6), (S, 4)),
                                rng.normal(size=(S, 8)))
        for name, mdp in () if args.no_vi else (("highway", get_domain("highway").mdp), ("random MDP", random_mdp)):
            rows.append(vi_case(name, mdp, args, work))
            print(json.dumps(rows[-1]), flush=True)
    write(rows, args, load_before)
    return 0


def write(rows, args, load_before):
    import csv

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_sweeps import machine

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cols = sorted({k for r in rows for k in r}, key=lambda c: (c not in ("case", "peer"), c))
    with open(out / "benchmarks_peers.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(rows)
    lines = [f"Machine: {machine()}. Load average before: {', '.join(f'{x:.2f}' for x in load_before)}; after: "
             f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}. {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
             f"{'Median' if args.statistic == 'median' else 'Least'} CPU time of {args.repeats} calls after a "
             "compiling one. XLA's intra-op thread pool, on both sides: "
             f"{'one thread per host device' if NARROWED else 'as XLA sizes it'} (npbrs._jaxsetup.start_cpu_backend).",
             "",
             "| case | peer | npbrs ms | peer ms | peer / npbrs | max abs difference |", "|---|---|---|---|---|---|"]
    for r in rows:
        if "npbrs_filter_ms" in r:
            for what in ("filter", "ffbs"):
                a, b = r[f"npbrs_{what}_ms"], r[f"peer_{what}_ms"]
                lines.append(f"| {r['case']}: {'forward filter' if what == 'filter' else 'FFBS'} | {r['peer']} | "
                             f"{a:.2f} | {b:.2f} | {b / a:.2f} | {r['max_abs_diff']:.1e} |")
        else:
            a, b = r["npbrs_one_reward_ms"], r["peer_one_reward_ms"]
            many = [k for k in r if k.startswith("npbrs_") and k.endswith("_rewards_ms")][0]
            lines.append(f"| {r['case']}, one reward | {r['peer']} | {a:.2f} | {b:.2f} | {b / a:.2f} | "
                         f"{r['max_abs_diff']:.1e} |")
            lines.append(f"| {r['case']}, {many.split('_')[1]} rewards at once | — | {r[many]:.2f} | — | — | |")
    text = "\n".join(lines)
    (out / "benchmarks_peers.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    sys.exit(main())
