"""The netCDF probe's cost against the size of the calling process: a fork of the caller
(``npbrs.io.probe.fork_probe``) against the reader process (``server_probe``), interleaved in one process.

The process is grown by ``--objects`` small Python objects (a test worker or a notebook after a few runs holds
millions); each probe reads one small demonstrations file::

    python benchmarks/probe.py --objects 0 1000000 3000000

Prints, per size, the resident memory and the median wall time of ``--calls`` probes each way
(docs/results/test_suite.md, session 14).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def measure(objects: int, calls: int) -> dict:
    from npbrs.io import make_demonstrations, probe, save_demonstrations

    ballast = [{"a": [i]} for i in range(objects)]
    path = Path(tempfile.mkdtemp()) / "ok.nc"
    rng = np.random.default_rng(0)
    save_demonstrations(make_demonstrations(state=[rng.normal(size=(20, 2))]), path)
    t = time.perf_counter()
    assert probe.server_probe(path, 60.0)
    start = time.perf_counter() - t
    times = {"fork": [], "reader": []}
    for _ in range(calls):
        for name, how in (("fork", probe.fork_probe), ("reader", probe.server_probe)):
            t = time.perf_counter()
            assert how(path, 60.0)
            times[name].append(time.perf_counter() - t)
    resident = probe.resident_bytes()
    del ballast
    return {"objects": objects, "resident_mb": round(resident / 2**20),
            "reader_start_s": round(start, 3),
            **{f"{k}_ms": round(1e3 * float(np.median(v)), 1) for k, v in times.items()}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, nargs="+", default=[0, 1_000_000, 3_000_000])
    parser.add_argument("--calls", type=int, default=15)
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # a child: measure one size
    args = parser.parse_args(argv)
    if args.one is not None:
        print(measure(args.one, args.calls))
        return
    for n in args.objects:  # each size in a fresh process, so the sizes do not inherit each other's memory
        subprocess.run([sys.executable, __file__, "--one", str(n), "--calls", str(args.calls)], check=True)


if __name__ == "__main__":
    main()
