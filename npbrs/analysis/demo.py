"""``npbrs demo``: a small highway problem simulated, segmented and reported end to end.

:func:`run_demo` simulates switching highway demonstrations (:func:`npbrs.domains.experts.simulate_switching`),
runs the chains of the irl emission on them (:func:`npbrs.inference.run.run`) and writes the run's report
(:func:`npbrs.analysis.report.write_report`); :data:`DEMO` holds the problem's size and the run's settings.
"""

from __future__ import annotations

from pathlib import Path

from npbrs.analysis.report import write_report
from npbrs.errors import ConfigError, InputError
from npbrs.inference import rundir

__all__ = ["DEMO", "run_demo"]


#: the problem and the run of ``npbrs demo``: 300 sweeps give the convergence diagnostics enough draws (R-hat
#: at most 1.01 and 100 effective draws of every quantity the verdict reads, from the second half of 2 chains);
#: on a busy machine the run stops at ``time_limit`` seconds, compile included, with fewer
DEMO = dict(domain="highway", trajectories=6, length=150, switch_prob=0.02, seed=0, emission="irl", chains=2,
            sweeps=300, time_limit=120.0)


def run_demo(out="npbrs-demo", progress: bool = True, **overrides) -> Path:
    """Simulate the demo's highway problem, run its chains, write the report; return the report's path.

    Writes ``out/demos.nc`` (the demonstrations), ``out/run/`` (the run directory) and ``out/report.html``
    (its figures in ``out/run/report/``). ``overrides`` replace entries of :data:`DEMO`; the run stops
    cleanly at ``time_limit`` seconds (compile included) if its sweeps take longer.
    """
    from npbrs.domains import get_domain
    from npbrs.domains.experts import simulate_switching
    from npbrs.analysis.stage import RunConfig, run
    from npbrs.io import save_demonstrations

    unknown = sorted(set(overrides) - set(DEMO))
    if unknown:
        raise ConfigError(f"unknown demo option(s) {', '.join(unknown)}; known: {', '.join(DEMO)}")
    opts = {**DEMO, **overrides}
    out = Path(out)
    demos, run_dir = out / "demos.nc", out / "run"
    if rundir.config_path(run_dir).is_file():
        previous = rundir.read_config_json(run_dir).get("demos")
        if previous is None or Path(previous).resolve() != demos.resolve():
            raise ConfigError(f"{run_dir} holds a run that is not the demo's; choose another --out")
    elif run_dir.exists() and any(run_dir.iterdir()):
        raise ConfigError(f"{run_dir} exists and is not a demo run; choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the demo directory ({exc.strerror})") from None
    ds = simulate_switching(get_domain(opts["domain"]), opts["trajectories"], opts["length"], opts["switch_prob"],
                            opts["seed"])
    save_demonstrations(ds, demos)
    cfg = RunConfig(demos=str(demos), emission=opts["emission"], chains=opts["chains"], sweeps=opts["sweeps"],
                    time_limit=opts["time_limit"], seed=opts["seed"])
    run(cfg, run_dir, overwrite=True, progress=progress)
    return write_report(run_dir, out / "report.html")
