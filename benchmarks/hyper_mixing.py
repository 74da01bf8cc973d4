"""Mixing of alpha, gamma and kappa on the demo's problem: R-hat and bulk ESS of the kept draws per seed.

Simulates ``npbrs demo``'s demonstrations (:data:`npbrs.analysis.demo.DEMO`), runs the demo's chains on them
through the Python API for each ``--seeds`` (the demo's run with that seed) and prints, per seed, R-hat and
bulk ESS (ArviZ) of alpha, gamma and kappa over the second half of the sweeps, and every chain's skills and
Hamming distance at the end, as the Markdown rows of docs/results/hyper_mixing.md. To compare two versions of
the sampler, run it from each checkout (``PYTHONPATH=CHECKOUT``) with its own ``--work``.

    python benchmarks/hyper_mixing.py --seeds 0 1 2 3 --work /tmp/npbrs-hyper-mixing
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core: the chains run in parallel (before jax is imported)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--sweeps", type=int, default=None, help="sweeps per chain (default: the demo's)")
    p.add_argument("--tag", default="", help="a label for the rows (e.g. the commit)")
    p.add_argument("--work", type=Path, default=Path("/tmp/npbrs-hyper-mixing"))
    args = p.parse_args(argv)

    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az
    import numpy as np

    from npbrs.analysis.demo import DEMO
    from npbrs.analysis.stage import RunConfig, run
    from npbrs.domains import get_domain
    from npbrs.domains.experts import simulate_switching
    from npbrs.inference.rundir import load_run
    from npbrs.io import save_demonstrations

    args.work.mkdir(parents=True, exist_ok=True)
    demos = args.work / "demos.nc"
    save_demonstrations(simulate_switching(get_domain(DEMO["domain"]), DEMO["trajectories"], DEMO["length"],
                                           DEMO["switch_prob"], DEMO["seed"]), demos)
    sweeps = args.sweeps or DEMO["sweeps"]
    print("| seed | kernel | alpha R-hat / ESS | gamma R-hat / ESS | kappa R-hat / ESS | skills at the end | "
          "Hamming at the end |")
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        out = args.work / f"seed{seed}"
        cfg = RunConfig(demos=str(demos), emission=DEMO["emission"], chains=DEMO["chains"], sweeps=sweeps,
                        seed=seed)
        run(cfg, out, overwrite=True, progress=False)
        post = load_run(out).draws.posterior
        cells = []
        for name in ("alpha", "gamma", "kappa"):
            kept = np.asarray(post[name])[:, sweeps // 2:]
            cells.append(f"{float(az.rhat(kept)):.2f} / {float(az.ess(kept)):.1f}")
        skills = ", ".join(str(int(s)) for s in np.asarray(post["n_skills"])[:, -1])
        hamming = ", ".join(f"{h:.3f}" for h in np.asarray(post["hamming"])[:, -1])
        print(f"| {seed} | {args.tag} | " + " | ".join(cells) + f" | {skills} | {hamming} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
