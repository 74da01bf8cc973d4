"""Assemble docs/results/benchmarks.md from the tables the benchmarks wrote beside it
(benchmarks_runs.md, benchmarks_peers.md, benchmarks_scaling.md) and the notes in ``NOTES`` below.

    python benchmarks/write_docs.py [--results docs/results]
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

HEAD = """# Performance benchmarks

Commands (each writes its tables, CSVs and plots into `docs/results/`; `make bench` runs them all, the
peers' venvs included):

```
python benchmarks/bench_sweeps.py --domains highway mocap6 --chains 1 2 --time-limit 300
python benchmarks/peers.py --dynamax-python /tmp/venv-bench/bin/python --imitation-python /tmp/venv-imitation/bin/python
python benchmarks/scaling.py
python benchmarks/bench_planning.py          # soft value iteration and the irl update (see its docstring)
python benchmarks/write_docs.py              # this page
```

What the figures mean: wall times are from the command's start (compilation included); on a machine shared
with other work (the load averages are given with every table) they overstate the cost, so the CPU time of
each run (`cpu_s`) and its share of one core (`cpu_share`) are given beside them, and per-call costs (moves,
peers, scaling) are the least *CPU* time of repeated calls (process time over all threads), which does not
count the waits for a core. Compile times are XLA's (`backend_compile_s`, from JAX's monitoring events) and
the first jitted call less its sweeps at the later rate (`compile_s`), with an empty persistent compilation
cache (each run a fresh process with a private cache folder).
"""

PEER_SETUP = """## Setting the peers up (benchmark only; never npbrs dependencies)

```
python3.12 -m venv /tmp/venv-bench && /tmp/venv-bench/bin/pip install dynamax "jax==0.12.1" "jaxlib==0.12.1"
python3.11 -m venv /tmp/venv-imitation && /tmp/venv-imitation/bin/pip install torch==2.13.0 && \\
    /tmp/venv-imitation/bin/pip install imitation
```

(about 35 s and 95 s here). imitation needs torch; pin `torch==2.13.0`, whose CPU build the package index
here carries for Python 3.11 (an unpinned `torch` pulls a multi-GB CUDA build). `make bench-peers` builds
the same two venvs as `.venv-dynamax` and `.venv-imitation` and runs the comparison. The peers run in
their own interpreters; inputs and outputs cross as npz files, and `benchmarks/peers.py` stops before any
timing when the outputs disagree (filters and FFBS normalisers to 1e-8, FFBS draws against dynamax's smoother
within Monte Carlo error, soft-optimal Q and policies to 1e-8).
"""


def section(title, path, intro=""):
    if not path.exists():
        return f"## {title}\n\n(not measured: {path.name} is missing)\n"
    return f"## {title}\n\n{intro}{path.read_text()}\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", default=str(ROOT / "docs" / "results"))
    p.add_argument("--notes", default=None, help="a Markdown file of findings to append")
    args = p.parse_args(argv)
    res = Path(args.results)
    parts = [HEAD]
    parts.append(section("Whole runs: throughput, time to the targets, moves, memory", res / "benchmarks_runs.md",
                         "Targets: Hamming <= 0.1 and reward ratio >= 0.97 on the highway (16 x 500, irl), "
                         "Hamming <= 0.2 on mocap6 (ar). Plot: [benchmarks.png](benchmarks.png); "
                         "CSV: [benchmarks.csv](benchmarks.csv) (the move costs go to benchmarks_moves.csv in a complete run).\n\n"))
    parts.append(section("Side by side with dynamax and imitation", res / "benchmarks_peers.md",
                         "CSV: [benchmarks_peers.csv](benchmarks_peers.csv). `peer / npbrs` above 1 means npbrs is "
                         "faster.\n\n"))
    parts.append(section("Scaling", res / "benchmarks_scaling.md",
                         "Plot: [benchmarks_scaling.png](benchmarks_scaling.png); CSV: "
                         "[benchmarks_scaling.csv](benchmarks_scaling.csv).\n\n"))
    if args.notes:
        parts.append(Path(args.notes).read_text())
    parts.append(PEER_SETUP)
    (res / "benchmarks.md").write_text("\n".join(parts))
    print(f"wrote {res / 'benchmarks.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
