"""A census of the test suite's time: per test, wall and CPU seconds and what XLA compiled.

As a pytest plugin it writes one JSON line per test (per xdist worker) to ``$SUITE_CENSUS_OUT`` (default
``suite_census``): the test's id, wall and CPU seconds (the process's and its waited-for subprocesses'), the
backend compilations JAX reported (count and seconds, from its monitoring events; a program fetched from the
persistent cache counts as one, with its loading time, and is also counted in ``fetched``) and the programs that
took more than 0.3 s by name. Compilations of programs under 0.3 s are mostly npbrs functions a test called outside
``jit``, which JAX runs op by op (one small program per operation and shape)::

    SUITE_CENSUS_OUT=/tmp/census PYTHONPATH=benchmarks python -m pytest -q -n 2 --dist loadgroup \\
        --no-loadscope-reorder -p suite_census tests

As a script it summarises such a folder, or two side by side (per file: test seconds, compilations, compile
seconds; totals per worker)::

    python benchmarks/suite_census.py /tmp/census [/tmp/census_before]

docs/results/test_suite.md (session 11) has what it found.
"""

from __future__ import annotations

import collections
import json
import os
import resource
import sys
import time
from pathlib import Path

import pytest

SMALL = 0.3  # seconds: programs below this are counted, not named

_events: list[tuple[str, float]] = []
_fetches: list[float] = []  # persistent-cache hits (JAX reports their load as a backend compilation too)
_registered = False


def _listen():
    global _registered
    if _registered:
        return
    import jax

    def on_duration(name, seconds, fun_name="?", **_):
        if name == "/jax/core/compile/backend_compile_duration":
            _events.append((fun_name, float(seconds)))
        elif name == "/jax/compilation_cache/cache_retrieval_time_sec":
            _fetches.append(float(seconds))

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    _registered = True


def _cpu() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _listen()
    first, first_fetch, cpu0, wall0 = len(_events), len(_fetches), _cpu(), time.perf_counter()
    yield
    events, fetches = _events[first:], _fetches[first_fetch:]
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    record = {"test": item.nodeid, "worker": worker, "wall": time.perf_counter() - wall0, "cpu": _cpu() - cpu0,
              "compiles": len(events), "compile_s": sum(s for _, s in events),
              "fetched": len(fetches), "fetch_s": sum(fetches),
              "programs": sorted(([f, round(s, 2)] for f, s in events if s > SMALL), key=lambda p: -p[1])}
    out = Path(os.environ.get("SUITE_CENSUS_OUT", "suite_census"))
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{worker}.jsonl", "a") as fh:
        fh.write(json.dumps(record) + "\n")


def load(folder) -> list[dict]:
    return [json.loads(line) for path in sorted(Path(folder).glob("*.jsonl")) for line in path.open()]


def by_file(records) -> dict:
    files = collections.defaultdict(lambda: {"tests": 0, "wall": 0.0, "compiles": 0, "compile_s": 0.0, "small_s": 0.0})
    for r in records:
        f = files[r["test"].split("::")[0]]
        f["tests"] += 1
        f["wall"] += r["wall"]
        f["compiles"] += r["compiles"]
        f["compile_s"] += r["compile_s"]
        f["small_s"] += r["compile_s"] - sum(s for _, s in r["programs"])
    return files


def main(argv) -> int:
    if not argv or len(argv) > 2:
        print(__doc__)
        return 2
    runs = [load(a) for a in argv]
    for name, records in zip(argv, runs):
        workers = sorted({r["worker"] for r in records})
        per = ", ".join(f"{w} {sum(r['wall'] for r in records if r['worker'] == w):.0f} s" for w in workers)
        small = sum(r["compile_s"] - sum(s for _, s in r["programs"]) for r in records)
        fetched = sum(r.get("fetched", 0) for r in records)
        fetch_s = sum(r.get("fetch_s", 0.0) for r in records)
        print(f"{name}: {len(records)} tests; test seconds {per}; {sum(r['compiles'] for r in records)} "
              f"compilations in {sum(r['compile_s'] for r in records):.0f} s, {small:.0f} s of them under {SMALL} s each; "
              f"{fetched} of them fetched from the persistent cache ({fetch_s:.0f} s)")
    files = [by_file(r) for r in runs]
    names = sorted(set().union(*files), key=lambda f: -files[0].get(f, {"wall": 0})["wall"])
    cols = " | ".join(f"wall s, compilations, compile s ({Path(a).name})" for a in argv)
    print(f"\n| file | {cols} |\n|---|" + "---|" * len(argv))
    for f in names:
        cells = []
        for fl in files:
            x = fl.get(f)
            cells.append("-" if x is None else f"{x['wall']:.1f}, {x['compiles']}, {x['compile_s']:.1f}")
        print(f"| {f} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
