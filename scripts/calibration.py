"""The reward ratio's calibration rows on their own: what the true experts score when replayed with known damage.

For each run r = 0..R-1 the script simulates the demonstrations a table would segment (``npbrs simulate``'s
simulator of the domain, seed r; default: the highway's 16 x 500, switch probability 0.02, as Tables 3.1 and
4.1) and computes their calibration rows (:func:`npbrs.analysis.calibration.calibration`, seed r): the true
experts replayed along the true segmentation, with each pair of skills merged, with one skill for everything
and with every switch shifted 5 steps earlier and later, greedy and Boltzmann at the fitted emission's
temperature. No sampler runs: replay only. Prints the section (mean ± sd over runs) and writes it to
``OUT/calibration.md`` (the highway) or ``OUT/calibration_DOMAIN.md``, with the command that made it.

Smoke test: ``python scripts/calibration.py --runs 1 --trajectories 2 --length 30 --out /tmp/t``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import shlex
import sys
import time
from pathlib import Path

from _common import RESULTS, add_demonstration_arguments, calibrate, calibration_section

__all__ = ["main"]


def main(argv=None) -> int:
    from npbrs.domains import get_domain

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domain", default="highway", help="a registered domain (default highway)")
    parser.add_argument("--runs", type=int, default=10, help="demonstration sets (seeds 0..R-1); tables: 10")
    add_demonstration_arguments(parser, trajectories=16, length=500)
    parser.add_argument("--tau", type=float, default=None,
                        help="the fitted emission's inverse temperature (default: the emission's default)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of the Markdown file")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])

    domain = get_domain(args.domain)
    start = time.perf_counter()
    items = [calibrate(domain.simulate_demonstrations(args.trajectories, args.length, args.switch_prob, seed=r),
                       tau=args.tau, seed=r) for r in range(args.runs)]
    seconds = time.perf_counter() - start
    argv_text = " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    lines = [f"# Calibration of the reward ratio: {args.domain}", "",
             f"{args.runs} run(s) of {args.trajectories} trajectories x {args.length} steps, switch probability "
             f"{args.switch_prob} (seeds 0..{args.runs - 1}); {seconds:.1f} s of replay on {os.cpu_count()} "
             f"CPU core(s) (load average {os.getloadavg()[0]:.1f} at the end), "
             f"{datetime.datetime.now().isoformat(timespec='minutes')}.", "",
             f"Command: `python scripts/calibration.py {argv_text}`", "",
             calibration_section(items).replace("## Calibration", "## Calibration rows", 1)]
    text = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / ("calibration.md" if args.domain == "highway" else f"calibration_{args.domain}.md")
    path.write_text(text)
    print(text)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
