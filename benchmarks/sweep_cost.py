"""Cost of a sweep once compiled, side by side for several sources (checkouts of other commits), interleaved.

Each (case, source, repeat) is a fresh Python process with the source first on ``PYTHONPATH``, one XLA host
device and the command line's optimisation level (from 2026-12-25 on, one XLA intra-op thread too, where the
source has ``npbrs._jaxsetup.start_cpu_backend``: earlier figures had one thread per core). It builds the run's
sampler for the case's data, starts one chain from the run's start, jits a block of ``--block`` sweeps
(``lax.scan``), runs ``--warmup`` blocks (so the chain leaves its start: the fitted start's many modes make the
first sweeps dearer than the later ones), then times ``--blocks`` blocks. Reported per run: the least and the
median CPU seconds a sweep (process time, all threads) and the least wall seconds a sweep. The sources alternate
within every repeat, so a machine whose speed drifts affects them alike; compare only rows of one invocation.

    python benchmarks/sweep_cost.py --source before=/path/to/old/checkout --source after=. \
        [--cases demo highway] [--repeats 2]

Cases: ``demo`` (the demonstrations of ``npbrs demo``: 6 x 150 highway steps, irl), ``highway`` (16 x 500
simulated highway steps, irl), ``quadcopter`` (16 x 500, irl: Table 3.2's size), ``mocap6`` (the six
motion-capture sequences, ar).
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

ROOT = Path(__file__).resolve().parents[1]
MOCAP6 = ROOT.parent / "shared" / "data" / "mocap6"
CASES = {"demo": ("highway", 6, 150, "irl"), "highway": ("highway", 16, 500, "irl"),
         "quadcopter": ("quadcopter", 16, 500, "irl"), "mocap6": (None, 0, 0, "ar")}


def worker(args) -> None:
    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment(devices=1)
    configure_jax(cache_dir=args.cache)
    import jax

    from npbrs.inference.config import RunConfig, sampler_config
    from npbrs.inference.emissions import prepare_data
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.io import load_demonstrations

    emission = CASES[args.worker][3]
    cfg = RunConfig(demos=args.demos, emission=emission, chains=1)
    em, _, _, data = prepare_data(cfg, load_demonstrations(args.demos))
    sampler = BPHMMSampler(em, sampler_config(cfg))
    F0, z0 = sampler.initial_segmentation(data)
    state = sampler.init(jax.random.key(0), data, F0, z0)
    n = args.block

    @jax.jit
    def block(key, s):
        return jax.lax.scan(lambda s, k: (sampler.sweep(k, s, data)[0], None), s, jax.random.split(key, n))[0]

    key = jax.random.key(1)
    for i in range(args.warmup):
        state = jax.block_until_ready(block(jax.random.fold_in(key, i), state))
    cpu, wall = [], []
    for i in range(args.blocks):
        t0, w0 = time.process_time(), time.perf_counter()
        state = jax.block_until_ready(block(jax.random.fold_in(key, 1000 + i), state))
        cpu.append((time.process_time() - t0) / n)
        wall.append((time.perf_counter() - w0) / n)
    cpu.sort()
    print(json.dumps({"cpu_ms_min": 1e3 * cpu[0], "cpu_ms_median": 1e3 * cpu[len(cpu) // 2],
                      "wall_ms_min": 1e3 * min(wall)}))


def _demos(case: str, work: Path) -> Path:
    domain, n, length, _ = CASES[case]
    path = work / f"{case}.nc"
    if path.exists():
        return path
    if domain is None:
        from npbrs.io import load_mocap6, save_demonstrations

        save_demonstrations(load_mocap6(MOCAP6), path)
    else:
        subprocess.run([sys.executable, "-m", "npbrs", "simulate", domain, "--trajectories", str(n), "--length",
                        str(length), "--seed", "0", "--out", str(path)], check=True, stdout=subprocess.DEVNULL,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", action="append", default=None, help="NAME=CHECKOUT (repeatable; default HEAD=.)")
    p.add_argument("--cases", nargs="+", default=["demo", "highway"], choices=sorted(CASES))
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--block", type=int, default=10, help="sweeps per jitted block")
    p.add_argument("--warmup", type=int, default=3, help="blocks before the timing")
    p.add_argument("--blocks", type=int, default=6, help="timed blocks")
    p.add_argument("--work", default=str(Path(tempfile.gettempdir()) / "npbrs-sweep-cost"))
    p.add_argument("--worker", choices=sorted(CASES), help=argparse.SUPPRESS)
    p.add_argument("--demos", help=argparse.SUPPRESS)
    p.add_argument("--cache", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    sources = [s.split("=", 1) for s in (args.source or [f"HEAD={ROOT}"])]
    rows = []
    for case in args.cases:
        demos = _demos(case, work)
        for rep in range(args.repeats):
            for name, src in sources:
                src = Path(src).resolve()
                cmd = [sys.executable, __file__, "--worker", case, "--demos", str(demos), "--block", str(args.block),
                       "--warmup", str(args.warmup), "--blocks", str(args.blocks),
                       "--cache", str(work / f"cache-{name}")]
                out = subprocess.run(cmd, env=dict(os.environ, PYTHONPATH=str(src)), capture_output=True, text=True,
                                     cwd=str(src))
                if out.returncode != 0:
                    raise RuntimeError(f"{case} / {name} failed:\n{out.stderr[-3000:]}")
                row = {"case": case, "source": name, "repeat": rep, **json.loads(out.stdout.strip().splitlines()[-1]),
                       "load": round(os.getloadavg()[0], 2)}
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    print("| case | source | repeat | CPU ms a sweep (least) | (median) | wall ms (least) | load |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['source']} | {r['repeat']} | {r['cpu_ms_min']:.0f} | {r['cpu_ms_median']:.0f} | "
              f"{r['wall_ms_min']:.0f} | {r['load']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
