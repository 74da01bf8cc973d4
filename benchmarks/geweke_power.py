"""The power of the Geweke (getting-it-right) test: the real sampler and each mutant of
``tests/geweke_mutations.py`` (one term of one move broken), on the test's problem and at its size, for several
keys. Writes a markdown table (mutant, max |z| and the statistic that gave it per key, pass/fail against the
test's threshold) to ``--out`` and prints it.

    python benchmarks/geweke_power.py [--keys 0 1] [--forward 3000] [--chain 24000] [--only partner jacobian]
        [--dim 1] [--modes 4] [--alpha 2 2] [--out docs/results/geweke_power.md]

Every mutant compiles a chain of its own (a new sampler traced under the patch); the forward draws are one
program for all of them. Runs on the CPU in float64 with the test suite's XLA flags.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from npbrs._jaxsetup import configure_jax, prepare_environment

ROOT = Path(__file__).resolve().parents[1]
prepare_environment(devices=None, optimization_level=0)  # the test suite's optimisation level
sys.path.insert(0, str(ROOT / "tests"))

import numpyro  # noqa: E402,F401  (numpyro before arviz)

configure_jax(enable_x64=True)

import jax  # noqa: E402
import numpy as np  # noqa: E402

import geweke_mutations as gm  # noqa: E402
from npbrs.inference.geweke import STAT_NAMES, geweke_test  # noqa: E402

Z_MAX = 4.5  # tests/test_geweke.py


def _run(mutant, key, args):
    with gm.applied(mutant):
        sampler, data = gm.problem(args.dim, args.modes, tuple(args.alpha), optin=mutant.optin)
        res = geweke_test(sampler, data, jax.random.key(key), num_forward=args.forward, num_chain=args.chain,
                          hastings=mutant.hastings, chains=8)
    j = int(np.argmax(np.abs(res.z)))
    return res, float(np.abs(res.z[j])), res.names[j]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keys", type=int, nargs="+", default=[0, 1])
    p.add_argument("--forward", type=int, default=3000)
    p.add_argument("--chain", type=int, default=24000)
    p.add_argument("--dim", type=int, default=1)
    p.add_argument("--modes", type=int, default=4, help="K")
    p.add_argument("--alpha", type=float, nargs=2, default=[2.0, 2.0], help="shape and rate of alpha's prior")
    p.add_argument("--only", nargs="+", default=None, help="mutant names (the real sampler always runs)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "geweke_power.md")
    args = p.parse_args(argv)
    real = gm.Mutant("real", "the sampler as it is", None, None)
    mutants = [m for m in gm.MUTANTS if args.only is None or m.name in args.only]
    # the real sampler of each opt-in problem whose mutants run (the problems differ)
    reals = [real] + [gm.Mutant(f"real_{o}", f"the sampler as it is, problem '{o}'", None, None, optin=o)
                      for o in dict.fromkeys(m.optin for m in mutants) if o]
    t_all = time.perf_counter()
    rows = []
    for m in [*reals, *mutants]:
        cells, fails, t0 = [], 0, time.perf_counter()
        for k in args.keys:
            res, zmax, stat = _run(m, k, args)
            fails += zmax > Z_MAX
            cells.append(f"{zmax:.1f} ({stat})")
            moves = ", ".join(f"{mv} {getattr(res.info, mv + '_accepted')}/{getattr(res.info, mv + '_tried')}"
                              for mv in gm.MOVES)
            print(f"{m.name} key {k}: max |z| {zmax:.2f} ({stat}); accepted/tried: {moves}", flush=True)
        verdict = "fails" if fails == len(args.keys) else ("passes" if fails == 0 else f"fails {fails}/{len(args.keys)}")
        rows.append((m, cells, verdict, time.perf_counter() - t0))
    total = time.perf_counter() - t_all

    cmd = "python benchmarks/geweke_power.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Power of the Geweke test",
        "",
        f"The getting-it-right test of `tests/test_geweke.py` (N = 3 AR(1) sequences of 7, 7, 5 frames, D = {args.dim}, "
        f"K = {args.modes}, alpha ~ Ga({args.alpha[0]:g}, {args.alpha[1]:g}), every move on; {args.forward} forward draws against {args.chain} successive-conditional steps in "
        f"8 vectorised chains; {len(STAT_NAMES)} statistics: 7 label-invariant ones, their squares and 4 "
        f"products) on the real sampler and on mutants that break one term of one move "
        f"(`tests/geweke_mutations.py`). A run fails when some |z| > {Z_MAX}; the cell gives max |z| and its "
        "statistic, one column per key.",
        "",
        "| mutant | broken term | " + " | ".join(f"key {k}" for k in args.keys) + " | verdict | seconds |",
        "|---|---|" + "---|" * len(args.keys) + "---|---|",
    ]
    for m, cells, verdict, secs in rows:
        lines.append(f"| `{m.name}` | {m.what} | " + " | ".join(cells) + f" | {verdict} | {secs:.0f} |")
    lines += [
        "",
        f"Command: `{cmd.strip()}`; {total:.0f} s in all on {platform.processor() or platform.machine()} "
        f"({os.cpu_count()} cores, shared), compile included (each mutant compiles its own chain).",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
