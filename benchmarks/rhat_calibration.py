"""How often the convergence verdict calls converged chains unconverged, and how often it catches chains that
sample different distributions: R-hat against the fixed 1.01 alone and against the larger of 1.01 and
:func:`npbrs.analysis.diagnostics.rhat_noise` (the default).

Chains are AR(1) series (autocorrelation ``rho``, so the effective draws are fewer than the draws), C of them,
n kept draws each, judged by the diagnostics' own per-quantity code. Converged: every chain has mean 0. Not
converged: one chain's mean is shifted by ``delta`` standard deviations (a chain in another mode). A run's
verdict reads about eight quantities, so the table also gives the chance that eight independent converged
quantities all pass.

    python benchmarks/rhat_calibration.py [--reps 400] [--out docs/results/rhat_calibration.md]
        [--runs RUN_DIR:LABEL:SWEEPS,SWEEPS ...]

``--runs`` adds the verdicts of run directories, by both rules, on their first SWEEPS sweeps (burn-in: the first
half of those).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from ar1_chains import ar1_chains  # noqa: E402  (tests/ar1_chains.py)


def rates(rng, chains, n, rho, delta, reps, ess_min):
    """(share judged 'disagree' by the fixed 1.01, by the default bound; share red (disagree or low ESS) by the
    default; median bulk ESS; median bound)."""
    from npbrs.analysis.diagnostics import _diagnose_quantity

    fixed, noise, red, ess, bound = [], [], [], [], []
    for _ in range(reps):
        values = xr.DataArray(ar1_chains(rng, chains, n, rho, delta), dims=("chain", "draw"))
        a = _diagnose_quantity("q", values, 1.01, ess_min, None)
        b = _diagnose_quantity("q", values, 1.01, ess_min)
        fixed.append(a.status == "disagree")
        noise.append(b.status == "disagree")
        red.append(b.ok is False)
        ess.append(b.ess_bulk or 0.0)
        bound.append(b.rhat_bound or np.nan)
    return np.mean(fixed), np.mean(noise), np.mean(red), float(np.median(ess)), float(np.nanmedian(bound))


def run_verdicts(spec: str) -> list[str]:
    """Table rows: the verdict of a run directory on its first n sweeps, by the fixed 1.01 and by the default."""
    import dataclasses

    from npbrs.analysis.diagnostics import diagnose, load_run

    path, label, lengths = spec.split(":")
    run = load_run(path)
    thin = int(run.z_draws.attrs.get("z_thin", 1))
    rows = []
    for n in (int(x) for x in lengths.split(",")):
        groups = {k: v.to_dataset() for k, v in run.draws.children.items()}
        groups = {k: (d.isel(draw=slice(0, n)) if "draw" in d.dims else d) for k, d in groups.items()}
        tree = xr.DataTree.from_dict({f"/{k}": d for k, d in groups.items()})
        tree.attrs = run.draws.attrs
        first = dataclasses.replace(run, draws=tree, z_draws=run.z_draws.isel(zdraw=slice(0, n // thin)))
        cells = []
        for d in (diagnose(first, rhat_noise_level=None), diagnose(first)):
            words = d.verdict.replace(": run longer or more chains", "").replace(": run longer", "")
            cells.append(("green" if d.ok else "red") + ": " + words)
        rows.append(f"| {label} | {n} | {cells[0]} | {cells[1]} |")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "rhat_calibration.md")
    p.add_argument("--runs", nargs="*", default=[], metavar="RUN_DIR:LABEL:SWEEPS")
    p.add_argument("--runs-note", default="", help="how the runs of --runs were made (a paragraph of the table)")
    args = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    rng = np.random.default_rng(args.seed)
    t0 = time.time()
    null_rows, power_rows = [], []
    for chains in (2, 4):
        for n in (100, 150, 300, 600):
            for rho in (0.0, 0.5, 0.8):
                f, g, r, ess, bound = rates(rng, chains, n, rho, 0.0, args.reps, 100.0)
                null_rows.append((chains, n, rho, ess, bound, f, g, (1 - f) ** 8, (1 - g) ** 8, r))
                print(null_rows[-1], flush=True)
    for chains in (2, 4):
        for n, rho in ((150, 0.5), (300, 0.5), (600, 0.5)):
            for delta in (0.1, 0.25, 0.5, 1.0):
                f, g, r, ess, bound = rates(rng, chains, n, rho, delta, args.reps, 100.0)
                power_rows.append((chains, n, rho, delta, ess, bound, f, g, r))
                print(power_rows[-1], flush=True)
    lines = [
        "# R-hat thresholds: false alarms on converged chains, detection of chains in different modes",
        "",
        f"`python benchmarks/rhat_calibration.py --reps {args.reps} --seed {args.seed}` "
        f"({platform.processor() or platform.machine()}, {time.time() - t0:.0f} s, {time.strftime('%Y-%m-%d')}).",
        "Chains are AR(1) series with autocorrelation rho, judged by `npbrs.analysis.diagnostics` per quantity "
        "(rank-normalised split R-hat of ArviZ, the larger of its rank and folded forms). *fixed*: a quantity "
        "disagrees when R-hat > 1.01; *default*: when R-hat > max(1.01, `rhat_noise(bulk ESS, chains)`) at "
        "level 0.005. Red: the quantity fails the verdict (disagrees, or bulk or tail ESS below 100).",
        "",
        "## Converged chains (every chain the same distribution)",
        "",
        "| chains | kept draws per chain | rho | median bulk ESS | median bound | disagree, fixed 1.01 | "
        "disagree, default | all 8 of 8 pass, fixed | all 8 of 8 pass, default | red, default |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, n, rho, ess, bound, f, g, f8, g8, r in null_rows:
        lines.append(f"| {c} | {n} | {rho} | {ess:.0f} | {bound:.4f} | {f:.1%} | {g:.1%} | {f8:.0%} | {g8:.0%} "
                     f"| {r:.0%} |")
    lines += [
        "",
        "All 8 of 8: the chance that eight independent quantities all pass their R-hat, (1 - rate)^8; a run's "
        "verdict reads about eight (n_skills, n_features, alpha, gamma, kappa, hamming, hamming_to_consensus, "
        "and the log joint and log likelihood in exact runs). *Red, default* counts low ESS too: with 100 draws "
        "of rho 0.8 a quantity is honestly red for too few effective draws.",
        "",
        "## One chain shifted by delta standard deviations (chains in different modes)",
        "",
        "| chains | kept draws per chain | rho | delta | median bulk ESS | median bound | disagree, fixed 1.01 | "
        "disagree, default | red, default |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c, n, rho, d, ess, bound, f, g, r in power_rows:
        lines.append(f"| {c} | {n} | {rho} | {d} | {ess:.0f} | {bound:.4f} | {f:.0%} | {g:.0%} | {r:.0%} |")
    lines += [
        "",
        "Read the two tables together. The fixed 1.01 flags small shifts more often, but at the same lengths it "
        "also flags a large share of converged quantities, so a red verdict from it says little. The default "
        "bound gives up power against shifts of a quarter of a standard deviation at a few hundred draws; it "
        "catches a chain a whole standard deviation off in nearly every case, and more of the smaller shifts as "
        "the chains grow. The median bound is computed from each chain's own ESS, which a shifted chain does "
        "not shrink (the pooled bulk ESS falls to about 10 there).",
    ]
    if args.runs:
        lines += ["", "## Runs", "", args.runs_note, "", "| run | first sweeps | fixed 1.01 | default |",
                  "|---|---|---|---|"]
        for spec in args.runs:
            lines += run_verdicts(spec)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
