"""mocap6: which segmentations does the posterior prefer? Chains from three starts, scored without theta's noise.

The log joint a run reports includes the sampled AR parameters theta and eta; on mocap6 it moves by hundreds
of nats from one sweep to the next within one mode, so it cannot say whether one segmentation is more probable
than another. The AR emission is conjugate, so theta, eta and omega can be integrated out exactly: the
collapsed log joint log p(X, z, F | alpha, gamma, kappa) (:func:`npbrs.inference.moves.marginals.
collapsed_log_joint`, the target of split-merge) scores a segmentation (z, F) alone. This benchmark runs one
chain of the default kernel from each start, records the collapsed log joint and the Hamming distance to the
human labels every ``--every`` sweeps, and at the end scores every chain's last (z, F) under every chain's last
hyperparameters (so that a difference in alpha, gamma, kappa cannot explain the order).

Starts: ``agglomerative`` (the default), ``labels`` (the human labels: z the labels, F the behaviours each
sequence shows; a start no user has, here to see where the labels' mode lies) and ``unique`` (one feature per
sequence).

    python benchmarks/mocap6_modes.py --starts agglomerative labels unique --sweeps 2500

Each start runs in a process of its own, ``--parallel`` at a time. Writes docs/results/mocap6_modes.{md,csv,png}.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STARTS = ("agglomerative", "labels", "unique")


def worker(args) -> None:
    """One chain from ``args.worker``'s start; prints one JSON line per record and a final line."""
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices=1)
    configure_jax()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from npbrs.inference.config import RunConfig, sampler_config
    from npbrs.inference.emissions import prepare_data
    from npbrs.inference.metrics import hamming_distance
    from npbrs.inference.moves.marginals import collapsed_log_joint
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.io import load_mocap6

    ds = load_mocap6(args.data)
    cfg = RunConfig(demos=args.data, emission="ar", chains=1, seed=args.seed, **_options(args.option))
    em, _, _, data = prepare_data(cfg, ds)
    sampler = BPHMMSampler(em, sampler_config(cfg))
    K = sampler.config.num_modes
    mask = np.asarray(data.mask)
    labels = np.asarray(ds["true_skill"].values)[:, em.time_offset:].astype(np.int64)
    truth = np.zeros(mask.shape, np.int64)
    truth[:, :labels.shape[1]] = np.maximum(labels[:, :mask.shape[1]], 0)
    start = args.worker
    if start == "labels":
        z0 = np.where(mask, truth, 0)
        F0 = np.zeros((mask.shape[0], K), bool)
        for i in range(mask.shape[0]):
            F0[i, np.unique(truth[i][mask[i]])] = True
    elif start == "unique":
        z0 = np.tile(np.arange(mask.shape[0])[:, None], (1, mask.shape[1]))
        F0 = np.eye(mask.shape[0], K, dtype=bool)
    else:
        F0, z0 = sampler.initial_segmentation(data)
    state = sampler.init(jax.random.key(args.seed), data, jnp.asarray(F0), jnp.asarray(z0, jnp.int32))
    collapsed = jax.jit(lambda F, z, a, g, k: collapsed_log_joint(F, z, data, em, a, g, k))

    @jax.jit
    def block(key, st):
        def body(s, k):
            return sampler.sweep(k, s, data)[0], None
        return jax.lax.scan(body, st, jax.random.split(key, args.every))[0]

    def record(sweep, st, t0):
        z = np.asarray(st.z)
        row = {"start": start, "sweep": sweep, "wall_s": round(time.time() - t0, 2),
               "hamming": hamming_distance(z, truth, mask), "behaviours": int(len(np.unique(z[mask]))),
               "collapsed": float(collapsed(st.F, st.z, st.alpha, st.gamma, st.kappa)),
               "log_joint": float(sampler.log_joint(st, data))}
        print(json.dumps(row), flush=True)

    key = jax.random.key(1000 + args.seed)
    t0 = time.time()
    record(0, state, t0)
    for b in range(args.sweeps // args.every):
        key, k = jax.random.split(key)
        state = block(k, state)
        record((b + 1) * args.every, state, t0)
    final = {"final": start, "F": np.asarray(state.F).tolist(), "z": np.asarray(state.z).tolist(),
             "hyper": [float(state.alpha), float(state.gamma), float(state.kappa)]}
    print(json.dumps(final), flush=True)


def _options(pairs) -> dict:
    """``--option key=value`` pairs as RunConfig fields (values read as JSON where they parse, else strings)."""
    out = {}
    for pair in pairs or []:
        key, _, value = pair.partition("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def cross_scores(args, finals) -> dict:
    """Every chain's last (z, F) under every chain's last (alpha, gamma, kappa): {(of, at): collapsed}."""
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices=1)
    configure_jax()
    import jax
    import jax.numpy as jnp

    from npbrs.inference.config import RunConfig
    from npbrs.inference.emissions import prepare_data
    from npbrs.inference.moves.marginals import collapsed_log_joint
    from npbrs.io import load_mocap6

    ds = load_mocap6(args.data)
    em, _, _, data = prepare_data(RunConfig(demos=args.data, emission="ar", chains=1), ds)
    score = jax.jit(lambda F, z, a, g, k: collapsed_log_joint(F, z, data, em, a, g, k))
    out = {}
    for of, seg in finals.items():
        for at, hyp in finals.items():
            out[(of, at)] = float(score(jnp.asarray(seg["F"], bool), jnp.asarray(seg["z"], jnp.int32),
                                        *map(jnp.asarray, hyp["hyper"])))
    return out


def write(args, rows, finals, cross) -> None:
    import numpy as np

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    starts = [s for s in args.starts if any(r["start"] == s for r in rows)]
    half = args.sweeps // 2
    lines = ["| start | sweeps | wall s | Hamming at the start | at sweep 100 | at the end | mean over the second half "
             "| behaviours at the end | collapsed log joint at the start | mean over the second half | at the end |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in starts:
        rs = [r for r in rows if r["start"] == s]
        late = [r for r in rs if r["sweep"] > half]
        at100 = min(rs, key=lambda r: abs(r["sweep"] - 100))
        lines.append(f"| {s} | {rs[-1]['sweep']} | {rs[-1]['wall_s']:.0f} | {rs[0]['hamming']:.3f} | "
                     f"{at100['hamming']:.3f} | {rs[-1]['hamming']:.3f} | "
                     f"{np.mean([r['hamming'] for r in late]):.3f} | "
                     f"{rs[-1]['behaviours']} | {rs[0]['collapsed']:.1f} | "
                     f"{np.mean([r['collapsed'] for r in late]):.1f} | {rs[-1]['collapsed']:.1f} |")
    table = "\n".join(lines)
    cross_lines = ["| last (z, F) of \\ hyperparameters of | " + " | ".join(starts) + " |",
                   "|---|" + "---|" * len(starts)]
    for of in starts:
        cross_lines.append(f"| {of} | " + " | ".join(f"{cross[(of, at)]:.1f}" for at in starts) + " |")
    hyp = "; ".join(f"{s}: alpha {finals[s]['hyper'][0]:.2f}, gamma {finals[s]['hyper'][1]:.2f}, "
                    f"kappa {finals[s]['hyper'][2]:.1f}" for s in starts)
    machine = (f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end, "
               f"{time.strftime('%Y-%m-%d %H:%M')}")
    text = (f"# mocap6: the collapsed log joint of the segmentations each start leads to\n\n"
            f"`python benchmarks/mocap6_modes.py --starts {' '.join(args.starts)} --sweeps {args.sweeps} "
            f"--every {args.every} --seed {args.seed}{''.join(' --option ' + o for o in args.option)}` ({machine}). "
            f"One chain of the default kernel (K = 20, "
            f"AR(1)) per start; collapsed log joint: log p(X, z, F | alpha, gamma, kappa) with theta, eta and "
            f"omega integrated out, at the chain's own hyperparameters.\n\n{table}\n\n"
            f"Every chain's last (z, F) scored under every chain's last hyperparameters ({hyp}):\n\n"
            + "\n".join(cross_lines) + "\n")
    tag = f"_{args.tag}" if args.tag else ""
    (out / f"mocap6_modes{tag}.md").write_text(text)
    with open(out / f"mocap6_modes{tag}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for s in starts:
        rs = [r for r in rows if r["start"] == s]
        axes[0].plot([r["sweep"] for r in rs], [r["hamming"] for r in rs], label=s)
        axes[1].plot([r["sweep"] for r in rs[1:]], [r["collapsed"] for r in rs[1:]], label=s)
    axes[0].axhline(0.12, color="k", ls="--", lw=1, label="issue 18's target (0.12)")
    axes[0].set(xlabel="sweep", ylabel="Hamming distance to the human labels", ylim=(0, 0.6))
    axes[1].set(xlabel="sweep", ylabel="collapsed log joint (nats)")
    lo = min(r["collapsed"] for r in rows if r["sweep"] > half)
    axes[1].set_ylim(lo - 300, max(r["collapsed"] for r in rows) + 50)
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"mocap6_modes{tag}.png", dpi=110)
    print(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "mocap6"))
    p.add_argument("--starts", nargs="+", default=list(STARTS), choices=STARTS)
    p.add_argument("--sweeps", type=int, default=2500)
    p.add_argument("--every", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a RunConfig field for every chain (repeatable), e.g. num_split_merge=8")
    p.add_argument("--parallel", type=int, default=2, help="chains run at once, one process each")
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--tag", default="")
    p.add_argument("--worker", choices=STARTS, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    common = ["--data", args.data, "--sweeps", str(args.sweeps), "--every", str(args.every), "--seed", str(args.seed)]
    common += [f"--option={o}" for o in args.option]
    rows, finals, pending, running = [], {}, list(args.starts), []
    while pending or running:
        while pending and len(running) < args.parallel:
            s = pending.pop(0)
            running.append(subprocess.Popen([sys.executable, __file__, "--worker", s] + common,
                                            stdout=subprocess.PIPE, text=True))
        proc = running.pop(0)
        out, _ = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"a worker failed ({proc.args[3]}), exit {proc.returncode}")
        for line in out.splitlines():
            if line.startswith("{"):
                r = json.loads(line)
                if "final" in r:
                    finals[r["final"]] = r
                else:
                    rows.append(r)
    write(args, rows, finals, cross_scores(args, finals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
