"""Benchmark of whole runs: sweeps per second, wall time to the quality targets, cost and compile time of
every move, peak memory, for each domain with 1 and with C chains.

Domains (thesis chapter 3 sizes):

- ``highway``: 16 x 500 simulated highway demonstrations (switch probability 0.02), ``--emission irl``;
  targets Hamming <= 0.1 and reward ratio >= 0.97 (the replayed inferred skills' reward over the experts').
- ``quadcopter``: the same on the quadcopter gate domain (11,664 states; a sweep costs tens of seconds).
- ``mocap6``: the six CMU motion-capture sequences, ``--emission ar``; target Hamming <= 0.2.

Every (domain, chains) run is ``npbrs.inference.run.run`` in a fresh Python process (so compile time and
peak memory are its own; the persistent compilation cache is bypassed by a private empty cache folder,
``--warm-cache`` uses the normal one). The time to a Hamming target is the wall time (command start,
compilation included) of the first sweep whose draw (of any chain) is within it; the reward ratio is
measured on the run's chosen segmentation at the end. Move costs come from jitting each move of the sweep
alone on the run's starting state (least CPU time of ``--repeats`` calls after a compiling one, and the CPU
time of that compiling call less a call's: its compilation).

    python benchmarks/bench_sweeps.py [--domains highway mocap6] [--chains 1 2] [--time-limit 300]

writes ``benchmarks.md``, ``benchmarks.csv``, ``benchmarks_moves.csv`` and ``benchmarks.png`` to ``--out``
(default docs/results), with the machine, its load and the date.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
T_PROCESS = time.time()

TARGETS = {"highway": {"hamming": 0.1, "reward_ratio": 0.97}, "quadcopter": {"hamming": 0.1, "reward_ratio": 0.97},
           "mocap6": {"hamming": 0.2}}


def _setup(devices: int):
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices, keep_flags=False)  # XLA's defaults, whatever the caller's XLA_FLAGS
    configure_jax()
    import numpyro  # noqa: F401  (before arviz)


def _demos(domain: str, work: Path, args) -> Path:
    path = work / f"{domain}.nc"
    if path.exists():
        return path
    from npbrs.io import load_mocap6, save_demonstrations

    if domain == "mocap6":
        ds = load_mocap6(args.mocap6)
    else:
        from npbrs.domains.experts import simulate_switching

        ds = simulate_switching(domain, args.trajectories, args.length, 0.02, seed=0)
    save_demonstrations(ds, path)
    return path


def _config(domain, demos, chains, args):
    from npbrs.inference.run import RunConfig

    return RunConfig(demos=str(demos), emission="ar" if domain == "mocap6" else "irl", chains=chains,
                     sweeps=10**7, time_limit=args.time_limit, seed=args.seed, num_modes=20, chunk=args.chunk)


def worker_run(domain, chains, args) -> dict:
    """One run; its figures as a dict (printed as JSON by the worker process)."""
    import resource

    import numpy as np
    import xarray as xr

    from npbrs import run

    work = Path(args.work)
    demos = _demos(domain, work, args)
    out = work / f"{domain}_c{chains}"
    t0 = time.time()
    summary = run(_config(domain, demos, chains, args), out, overwrite=True, progress=False)
    wall = time.time() - t0
    tree = xr.open_datatree(out / "draws.nc", engine="h5netcdf")
    elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)[0]
    row = {"domain": domain, "chains": chains, "sweeps": summary["sweeps"], "wall_s": round(wall, 2)}
    comp = summary.get("compile", {})
    row["compile_s"] = comp.get("compile_s")
    row["backend_compile_s"] = comp.get("backend_compile_s")
    # steady rate: sweeps after the first jitted call over the time they took
    first = int(comp.get("first_call_s") is not None)
    n_first = min(args.chunk, summary["sweeps"]) if first else 0
    if summary["sweeps"] > n_first + 1:
        row["sweeps_per_s"] = round((summary["sweeps"] - n_first) / (elapsed[-1] - elapsed[n_first - 1]), 3)
        row["chain_sweeps_per_s"] = round(row["sweeps_per_s"] * chains, 3)
    if "hamming" in tree["posterior"]:
        ham = np.asarray(tree["posterior"]["hamming"].values).min(0)
        row["min_hamming"] = round(float(ham.min()), 4)
        target = TARGETS[domain]["hamming"]
        hit = np.flatnonzero(ham <= target)
        row["s_to_hamming_target"] = round(float(elapsed[hit[0]]), 1) if hit.size else None
        row["sweeps_to_hamming_target"] = int(hit[0] + 1) if hit.size else None
    row["hamming_chosen"] = summary.get("hamming")
    row["reward_ratio"] = summary.get("reward_ratio")
    row["n_skills"] = summary.get("n_skills")
    use = resource.getrusage(resource.RUSAGE_SELF)
    row["peak_rss_mb"] = round(use.ru_maxrss / 1024, 1)
    # CPU seconds of the whole process: on a loaded machine wall time overstates the cost, this does not
    row["cpu_s"] = round(use.ru_utime + use.ru_stime, 1)
    row["cpu_share"] = round(row["cpu_s"] / max(time.time() - T_PROCESS, 1e-9), 2)
    return row


def _best(fn, *a, repeats=3):
    """(least CPU seconds of a call, CPU seconds of compiling it): CPU time (process, all threads), which
    on a shared machine does not count the waits for a core."""
    import jax

    t0 = time.process_time()
    jax.block_until_ready(fn(*a))
    first = time.process_time() - t0
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(fn(*a))
        times.append(time.process_time() - t0)
    best = min(times)
    return best, max(first - best, 0.0)


def worker_moves(domain, args) -> list[dict]:
    """Cost (ms) and compile time (s) of every move of one chain's sweep on the run's starting state."""
    import jax

    from npbrs.inference import moves
    from npbrs.inference.run import prepare_data, sampler_config
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.io import load_demonstrations

    work = Path(args.work)
    demos = _demos(domain, work, args)
    cfg = _config(domain, demos, 1, args)
    em, _, _, data = prepare_data(cfg, load_demonstrations(demos))
    scfg = sampler_config(cfg)
    sampler = BPHMMSampler(em, scfg)
    F0, z0 = sampler.initial_segmentation(data)
    st = sampler.init(jax.random.key(0), data, F0, z0)
    key = jax.random.key(1)
    mask = data.mask
    ll = jax.jit(em.log_likelihood)(st.theta, data)
    jobs = {
        "log-likelihoods (N, T, K)": (jax.jit(em.log_likelihood), st.theta, data),
        "feature flips (all N x K)": (jax.jit(moves.flip_features), key, st, ll, mask),
        "birth/death (one per sequence)": (
            jax.jit(lambda k, s, d, l: moves.birth_death(k, s, d, l, em, scfg, 1.0)), key, st, data, ll),
        "FFBS of z": (jax.jit(moves.sample_z), key, st.F, st.eta, ll, mask),
        "theta update": (jax.jit(em.update), key, st.theta, data, st.z),
        "eta": (jax.jit(moves.sample_eta), key, st.F, st.z, mask, st.gamma, st.kappa),
        "omega, alpha": (jax.jit(lambda k, F, a: moves.sample_omega_alpha(k, F, a, scfg)), key, st.F, st.alpha),
        "gamma, kappa": (jax.jit(lambda k, F, z, m, g, kk: moves.sample_gamma_kappa(k, F, z, m, g, kk, scfg)),
                         key, st.F, st.z, mask, st.gamma, st.kappa),
    }
    if em.conjugate and scfg.split_merge:
        jobs["split-merge (one proposal)"] = (jax.jit(lambda k, s, d: moves.split_merge(k, s, d, em, 1.0)),
                                              key, st, data)
    jobs["whole sweep"] = (jax.jit(sampler.sweep), key, st, data)
    rows = []
    for name, (fn, *a) in jobs.items():
        best, comp = _best(fn, *a, repeats=args.repeats)
        rows.append({"domain": domain, "move": name, "ms": round(best * 1e3, 2), "compile_s": round(comp, 2)})
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if em.conjugate and scfg.split_merge:  # a sweep makes num_split_merge proposals
        for r in rows:
            if r["move"].startswith("split-merge"):
                r["move"] = f"split-merge (one proposal; {scfg.num_split_merge} per sweep)"
    return rows


def _spawn(args, extra, devices, cache) -> dict | list:
    from npbrs._jaxsetup import xla_flags

    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags(devices=devices)
    if cache is not None:
        env["NPBRS_CACHE_DIR"] = cache
    cmd = [sys.executable, __file__, "--work", args.work, "--time-limit", str(args.time_limit),
           "--trajectories", str(args.trajectories), "--length", str(args.length), "--mocap6", args.mocap6,
           "--seed", str(args.seed), "--chunk", str(args.chunk), "--repeats", str(args.repeats)] + extra
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(extra)} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax

    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, jax {jax.__version__}, "
            f"float64, CPU")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--domains", nargs="+", default=["highway", "mocap6"], choices=sorted(TARGETS))
    p.add_argument("--chains", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    p.add_argument("--time-limit", type=float, default=300.0)
    p.add_argument("--trajectories", type=int, default=16)
    p.add_argument("--length", type=int, default=500)
    p.add_argument("--mocap6", default=str(ROOT.parent / "shared" / "data" / "mocap6"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--warm-cache", action="store_true", help="use the normal persistent compilation cache")
    p.add_argument("--no-moves", action="store_true", help="skip the per-move costs")
    p.add_argument("--work", default=str(Path(tempfile.gettempdir()) / "npbrs-bench"))
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--tag", default="", help="suffix of the output files (benchmarks_runs_TAG.md, ...)")
    p.add_argument("--worker", nargs=2, metavar=("DOMAIN", "CHAINS"), help=argparse.SUPPRESS)
    p.add_argument("--moves-worker", metavar="DOMAIN", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    Path(args.work).mkdir(parents=True, exist_ok=True)
    if args.worker:
        _setup(int(args.worker[1]))
        print(json.dumps(worker_run(args.worker[0], int(args.worker[1]), args)))
        return 0
    if args.moves_worker:
        _setup(1)
        print(json.dumps(worker_moves(args.moves_worker, args)))
        return 0

    _setup(1)
    cache = None if args.warm_cache else tempfile.mkdtemp(prefix="npbrs-bench-cache-")
    load_before = os.getloadavg()
    rows, move_rows = [], []
    for domain in args.domains:
        for chains in args.chains:
            row = _spawn(args, ["--worker", domain, str(chains)], chains, cache)
            row["load_1min"] = round(os.getloadavg()[0], 2)
            print(json.dumps(row), flush=True)
            rows.append(row)
        if not args.no_moves:
            move_rows += _spawn(args, ["--moves-worker", domain], 1, cache)
            for r in move_rows[-20:]:
                if r["domain"] == domain:
                    print(f"  {domain:10s} {r['move']:45s} {r['ms']:10.2f} ms   compile {r['compile_s']:7.2f} s")
    write(rows, move_rows, args, load_before)
    return 0


def write(rows, move_rows, args, load_before):
    import csv

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load_after = os.getloadavg()
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    cols = ["domain", "chains", "sweeps", "wall_s", "compile_s", "backend_compile_s", "sweeps_per_s",
            "chain_sweeps_per_s", "s_to_hamming_target", "sweeps_to_hamming_target", "min_hamming",
            "hamming_chosen", "reward_ratio", "n_skills", "peak_rss_mb", "cpu_s", "cpu_share", "load_1min"]
    tag = f"_{args.tag}" if args.tag else ""
    with open(out / f"benchmarks{tag}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    if move_rows:
        with open(out / f"benchmarks_moves{tag}.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, ["domain", "move", "ms", "compile_s"])
            w.writeheader()
            w.writerows(move_rows)
    fmt = lambda v: "—" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))
    lines = [f"Machine: {machine()}. Load average (1, 5, 15 min) before: "
             f"{', '.join(f'{x:.2f}' for x in load_before)}; after: {', '.join(f'{x:.2f}' for x in load_after)}. "
             f"{when}. Time limit {args.time_limit:g} s per run (compilation included), "
             f"{'warm' if args.warm_cache else 'empty'} persistent compilation cache.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in rows]
    if move_rows:
        lines += ["", "Cost of each move of one chain's sweep (least CPU time of "
                  f"{args.repeats} jitted calls on the starting state) and the CPU time of compiling it alone:", "",
                  "| domain | move | CPU ms | compile CPU s |", "|---|---|---|---|"]
        lines += [f"| {r['domain']} | {r['move']} | {r['ms']:.2f} | {r['compile_s']:.2f} |" for r in move_rows]
    text = "\n".join(lines)
    (out / f"benchmarks_runs{tag}.md").write_text(text + "\n")
    print(text)
    _plot(rows, move_rows, out / f"benchmarks{tag}.png")


def _plot(rows, move_rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3 if move_rows else 2, figsize=(15 if move_rows else 10, 4))
    labels = [f"{r['domain']}\n{r['chains']} chain(s)" for r in rows]
    axes[0].bar(labels, [r.get("chain_sweeps_per_s") or 0 for r in rows])
    axes[0].set(ylabel="chain-sweeps per second (all chains)", title="throughput")
    axes[1].bar(labels, [r.get("s_to_hamming_target") or 0 for r in rows], color="C1")
    axes[1].axhline(60, color="k", ls="--", lw=1, label="target 60 s")
    axes[1].set(ylabel="wall s to the Hamming target (compile incl.)", title="time to quality")
    axes[1].legend()
    if move_rows:
        doms = sorted({r["domain"] for r in move_rows})
        names = [r["move"] for r in move_rows if r["domain"] == doms[0] and r["move"] != "whole sweep"]
        for j, d in enumerate(doms):
            vals = {r["move"]: r["ms"] for r in move_rows if r["domain"] == d}
            axes[2].barh([i + 0.4 * j for i in range(len(names))], [vals.get(n, 0) for n in names], height=0.4,
                         label=d)
        axes[2].set_yticks(range(len(names)), [n[:30] for n in names], fontsize=7)
        axes[2].set(xscale="log", xlabel="ms per call (one chain)", title="cost of each move")
        axes[2].legend(fontsize=7)
    for ax in axes[:2]:
        ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
