"""Soak test of the run driver: many sweeps on a mid-size problem, resident memory sampled over time.

The script simulates N switching vector-AR(1) sequences of T steps in D dimensions with a few true skills
(numpy, seeded), writes them as demonstrations and runs ``npbrs run`` on them through the Python API
(:func:`npbrs.inference.run.run`, ``--emission ar``) for ``--sweeps`` sweeps, in this process. A thread reads
the process's resident set size (``VmRSS`` in ``/proc/self/status``) every ``--sample-every`` seconds; the
run's own per-sweep clock (``sample_stats/elapsed_s`` in ``draws.nc``) maps each sample to the sweeps done by
then. A run keeps, by design, a record per sweep (label-invariant quantities, acceptance counts,
per-sequence log-likelihoods) and thinned z draws every ``--z-thin`` sweeps, so some growth is expected:
the script reports that retained volume beside the measured growth, and the growth of RSS over the second
half of the run per 1,000 sweeps (a leak shows there as a slope well above the retained data's).

Writes ``OUT/soak.csv`` (t_s, sweeps, rss_mb), ``OUT/soak.png`` (RSS against sweeps) and ``OUT/soak.md``
(the figures). Smoke test: ``python scripts/soak.py --sweeps 20 --trajectories 2 --length 30 --out /tmp/s``.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import sys
import threading
import time
from pathlib import Path

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

import numpy as np  # noqa: E402

__all__ = ["main", "rss_mb", "simulate_ar", "summarise"]

REPO = Path(__file__).resolve().parent.parent


def rss_mb() -> float:
    """Resident set size of this process in MiB (Linux ``/proc/self/status``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def simulate_ar(n: int, t: int, d: int, skills: int, switch_prob: float, seed: int):
    """N sequences of T steps of a switching stable AR(1) in D dimensions; returns (state, true_skill)."""
    rng = np.random.default_rng(seed)
    mats = []
    for _ in range(skills):
        q, _ = np.linalg.qr(rng.normal(size=(d, d)))
        mats.append(q * rng.uniform(0.5, 0.95, size=d))
    state = np.zeros((n, t, d))
    truth = np.zeros((n, t), np.int64)
    for i in range(n):
        k = rng.integers(skills)
        for s in range(t):
            if s and rng.random() < switch_prob:
                k = rng.integers(skills)
            truth[i, s] = k
            prev = state[i, s - 1] if s else np.zeros(d)
            state[i, s] = mats[k] @ prev + 0.3 * rng.normal(size=d)
    return state, truth


def summarise(samples: list[tuple[float, float]], elapsed: np.ndarray, offset: float = 0.0):
    """Map (t, rss) samples to sweeps done with the run's per-sweep clock; figures of the growth.

    ``elapsed[s]`` is the time since the run started at which sweep s + 1 ended, and the run started
    ``offset`` seconds after the samples' clock. Returns the rows (t_s, sweeps, rss_mb) and a dict: the
    peak; the RSS once 10% of the sweeps were done (compilation and the first allocations over) and at the
    last sample before the final outputs were written; their difference; and the least-squares slope of
    RSS over the second half of the sweeps, in MiB per 1,000 sweeps.
    """
    rows = [(t, int(np.searchsorted(elapsed + offset, t, side="right")), r) for t, r in samples]
    total = len(elapsed)
    figures = {"peak_rss_mb": max(r for _, r in samples), "sweeps": total}
    early = [r for r in rows if r[1] >= max(total // 10, 1)]
    sampling = [r for r in rows if r[1] < total]
    if early and sampling and sampling[-1][1] >= early[0][1]:
        figures["rss_at_10pct_sweeps_mb"] = early[0][2]
        figures["rss_at_last_sweeps_mb"] = sampling[-1][2]
        figures["growth_10pct_to_last_mb"] = sampling[-1][2] - early[0][2]
    second = [r for r in sampling if r[1] >= total // 2]
    if len(second) >= 2 and second[-1][1] > second[0][1]:
        x = np.array([r[1] for r in second], float)
        y = np.array([r[2] for r in second], float)
        figures["slope_second_half_mb_per_1000_sweeps"] = float(np.polyfit(x, y, 1)[0] * 1000.0)
    return rows, figures


def parse_args(argv):
    parser = argparse.ArgumentParser(description="Soak test: memory of a long run of the sampler.")
    parser.add_argument("--sweeps", type=int, default=10_000)
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--dim", type=int, default=2)
    parser.add_argument("--skills", type=int, default=4, help="true skills of the simulated data")
    parser.add_argument("--switch-prob", type=float, default=0.02)
    parser.add_argument("--num-modes", type=int, default=10)
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--z-thin", type=int, default=50)
    parser.add_argument("--checkpoint-every", type=float, default=60.0)
    parser.add_argument("--sample-every", type=float, default=1.0, help="seconds between RSS samples")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "soak", help="folder of the demonstrations and the run")
    return parser.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401  (before arviz)
    import xarray as xr

    from npbrs import RunConfig, run
    from npbrs.io import make_demonstrations, save_demonstrations

    args.out.mkdir(parents=True, exist_ok=True)
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    state, truth = simulate_ar(args.trajectories, args.length, args.dim, args.skills, args.switch_prob, args.seed)
    demos = work / "demos.nc"
    save_demonstrations(make_demonstrations(state=list(state), true_skill=list(truth)), demos)
    cfg = RunConfig(demos=str(demos), emission="ar", chains=args.chains, sweeps=args.sweeps, seed=args.seed,
                    num_modes=args.num_modes, chunk=args.chunk, z_thin=args.z_thin,
                    checkpoint_every=args.checkpoint_every)

    samples: list[tuple[float, float]] = []
    stop = threading.Event()
    t0 = time.time()

    def sample():
        while not stop.is_set():
            samples.append((time.time() - t0, rss_mb()))
            stop.wait(args.sample_every)

    thread = threading.Thread(target=sample, daemon=True)
    rss_start = rss_mb()
    thread.start()
    run_start = time.time() - t0
    try:
        summary = run(cfg, work / "run", overwrite=True, progress=False)
    finally:
        stop.set()
        thread.join()
    samples.append((time.time() - t0, rss_mb()))
    tree = xr.open_datatree(work / "run" / "draws.nc", engine="h5netcdf")
    elapsed = np.asarray(tree["sample_stats"]["elapsed_s"].values)[0]
    post = {k: np.asarray(v.values) for k, v in tree["posterior"].data_vars.items()}
    stats_bytes = sum(np.asarray(v.values).nbytes for v in tree["sample_stats"].data_vars.values())
    loglik_bytes = sum(np.asarray(v.values).nbytes for v in tree["log_likelihood"].data_vars.values())
    retained_mb = (sum(v.nbytes for v in post.values()) + stats_bytes + loglik_bytes) / 2**20
    zd = xr.open_dataset(work / "run" / "z_draws.nc", engine="h5netcdf")
    retained_mb += sum(np.asarray(v.values).nbytes for v in zd.data_vars.values()) / 2**20
    tree.close()
    zd.close()
    rows, figures = summarise(samples, elapsed, offset=run_start)
    figures.update(rss_before_run_mb=rss_start, retained_draws_mb=retained_mb,
                   retained_draws_mb_per_1000_sweeps=retained_mb * 1000.0 / max(args.sweeps, 1),
                   wall_s=summary["wall_s"],
                   all_log_joints_finite=bool(np.isfinite(post["log_joint"]).all()),
                   hamming=summary.get("hamming"), n_skills=summary["n_skills"])

    with open(args.out / "soak.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "sweeps", "rss_mb"])
        writer.writerows((f"{t:.2f}", s, f"{r:.1f}") for t, s, r in rows)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot([r[1] for r in rows], [r[2] for r in rows], lw=1)
    ax.set_xlabel("sweeps done")
    ax.set_ylabel("resident memory (MiB)")
    ax.set_title(f"{args.sweeps} sweeps, {args.chains} chains, N={args.trajectories}, T={args.length}, "
                 f"D={args.dim}, K={args.num_modes}")
    fig.tight_layout()
    fig.savefig(args.out / "soak.png", dpi=120)
    plt.close(fig)

    load = os.getloadavg()
    lines = [
        "# Soak: resident memory over a long run",
        "",
        f"`python scripts/soak.py {' '.join(argv if argv is not None else sys.argv[1:])}` on "
        f"{datetime.date.today()}, load average at the end {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} "
        f"(1/5/15 min, 2 cores).",
        "",
        f"Problem: {args.trajectories} sequences x {args.length} steps, D = {args.dim}, {args.skills} true skills, "
        f"K = {args.num_modes}, {args.chains} chains, chunk {args.chunk}, z kept every {args.z_thin} sweeps, "
        f"checkpoint every {args.checkpoint_every:g} s.",
        "",
        "| figure | value |",
        "|---|---|",
    ]
    for key, value in figures.items():
        lines.append(f"| {key} | {value:.4g} |" if isinstance(value, float) else f"| {key} | {value} |")
    lines += ["", f"Samples: [soak.csv](soak.csv); plot: [soak.png](soak.png).", ""]
    (args.out / "soak.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return figures


if __name__ == "__main__":
    main()
