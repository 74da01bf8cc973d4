"""The robustness study (issue 17, item 4): how segmentation degrades with noisy and misspecified demonstrators.

    python scripts/robustness.py                                   # every domain, axis and point, 3 seeds
    python scripts/robustness.py --domains highway --axes epsilon --seeds 5 --reuse
    python scripts/robustness.py --report-only                     # tables and plots from the runs already made

Axes, one varied at a time with the others at their clean value (greedy experts, no random actions, no
distractor features, the planner's discount equal to the generator's 0.95):

- ``epsilon``: a uniformly random action with probability E per step (``npbrs simulate --epsilon``);
- ``temperature``: Boltzmann experts exp(Q / T) over the experts' own Q (``--temperature``); the scale of Q is
  the domain's (highway and quadcopter rewards of 500 and 10, the gridworld's of 1), so the temperatures are
  per domain (:data:`TEMPERATURES`), and the tables give the fraction of demonstrated actions that are
  suboptimal under the true skill's Q (the noise a temperature makes);
- ``distractors``: D reward features the true rewards do not use (``--distractors``);
- ``discount``: the run's planner discount (``npbrs run --discount``) against the generator's 0.95;
- ``combined`` (gridworld only): 8 distractors and 25% random actions at once, a goal point of the issue.

Domains: ``highway`` (the thesis's, 1080 states), ``gridworld`` (:mod:`npbrs.domains.gridworld`: 7 x 7,
4 corner goals, one-hot cell features; the irl emission with tau 5, as the irl segmentation test; runs read
its MDP file, distractor features appended) and ``quadcopter`` (lookahead 3 instead of the thesis's 4: 1944
states instead of 11,664, so that a run fits this study's budget). The irl emission (NPBRS) with its
defaults otherwise, 1 chain, a fixed number of sweeps.

Per point and seed r: training demonstrations of seed r, held-out demonstrations of seed 1000 + r (which no
training run uses; ``scripts/_common.py``) made by the same noisy demonstrator (distractors: the run's model
holds the training file's), the run scored on them at its end (``holdout``). Figures: the Hamming distance of
the chosen segmentation (summary.json ``hamming``), the skills found, held-out action accuracy, Hamming and
change-point F1. Writes ``robustness.md``, ``robustness.csv`` and ``robustness_hamming.png``,
``robustness_accuracy.png`` into ``--out``; runs go to ``--work`` (reused with ``--reuse`` when their
configuration is unchanged).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from npbrs._jaxsetup import prepare_environment

prepare_environment()

from _common import (RESULTS, heldout_record, heldout_seed, run_or_reuse, save_heldout, start_jax,  # noqa: E402
                     stat, table_lines)

__all__ = ["AXES", "DOMAINS", "TEMPERATURES", "main", "points"]

DOMAINS = ("highway", "gridworld", "quadcopter")
AXES = ("epsilon", "temperature", "distractors", "discount", "combined")
#: the generator's discount (npbrs.domains.experts.DEFAULT_DISCOUNT)
GENERATOR_DISCOUNT = 0.95
EPSILONS = (0.0, 0.1, 0.2, 0.3)
DISTRACTORS = (0, 4, 8, 16)
DISCOUNTS = (0.8, 0.9, 0.99)
#: per domain: from (near) greedy to clearly noisy (measured on 8 x 200 steps, seed 0, the fraction of
#: suboptimal actions: highway 0.004 / 0.05 / 0.24, gridworld 0.04 / 0.16 / 0.32, quadcopter 0.06 / 0.11 / 0.24)
TEMPERATURES = {"highway": (1.0, 3.0, 10.0), "gridworld": (0.3, 0.5, 1.0), "quadcopter": (1.0, 3.0, 10.0)}
#: the combined point (gridworld): 25% random actions and 8 distractor features
COMBINED = {"epsilon": 0.25, "distractors": 8}
#: the issue's goal: Hamming <= 0.15 at these points
GOAL = 0.15
#: per domain: irl emission options and domain parameters
EMISSION_OPTIONS = {"highway": {}, "gridworld": {"tau": 5.0}, "quadcopter": {}}
DOMAIN_PARAMS = {"highway": None, "gridworld": None, "quadcopter": {"lookahead": 3}}

# record figures: (summary key or heldout column, column name in the tables and CSV)
_METRICS = (("hamming", "Hamming"), ("n_skills", "Skills"), ("held-out action accuracy", "Held-out accuracy"),
            ("held-out Hamming", "Held-out Hamming"), ("held-out change-point F1", "Held-out CP F1"))


def _size(text: str) -> tuple[int, int]:
    try:
        n, t = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N x T as NxT, got {text!r}") from None
    if n < 1 or t < 2:
        raise argparse.ArgumentTypeError(f"expected N >= 1 trajectories of T >= 2 steps, got {text!r}")
    return n, t


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Robustness of NPBRS to noisy and misspecified demonstrators.")
    parser.add_argument("--domains", default=",".join(DOMAINS), help=f"comma-separated among {', '.join(DOMAINS)}")
    parser.add_argument("--axes", default=",".join(AXES), help=f"comma-separated among {', '.join(AXES)}")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per point (0..R-1; the issue asks for 5)")
    parser.add_argument("--highway-size", type=_size, default=(8, 200), help="N x T of the highway demonstrations")
    parser.add_argument("--gridworld-size", type=_size, default=(6, 120), help="N x T of the gridworld's")
    parser.add_argument("--quadcopter-size", type=_size, default=(8, 200), help="N x T of the quadcopter's")
    parser.add_argument("--switch-prob", type=float, default=0.02, help="skill switch chance per step "
                        "(gridworld: 0.03, as its test)")
    parser.add_argument("--heldout-trajectories", type=int, default=4, help="held-out demonstrations per run")
    parser.add_argument("--epsilons", type=_floats, default=EPSILONS)
    parser.add_argument("--distractors", type=lambda s: tuple(int(x) for x in _floats(s)), default=DISTRACTORS)
    parser.add_argument("--discounts", type=_floats, default=DISCOUNTS)
    parser.add_argument("--temperatures", type=_floats, default=None,
                        help="one list for every domain (default: per domain, TEMPERATURES)")
    parser.add_argument("--sweeps", type=int, default=100, help="sweeps per run")
    parser.add_argument("--chains", type=int, default=1, help="chains per run")
    parser.add_argument("--num-modes", type=int, default=20, help="truncation K of the beta process")
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of the doc, CSV and plots")
    parser.add_argument("--work", type=Path, default=Path("runs") / "robustness", help="directory of the runs")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs whose configuration is unchanged")
    parser.add_argument("--report-only", action="store_true",
                        help="make no run: the tables and plots of the finished runs in --work")
    parser.add_argument("--deadline", type=float, default=None,
                        help="seconds after which no new run starts (the report covers the runs made)")
    parser.add_argument("--variant", default=None,
                        help="the name of a variant of the emission: its runs go to LABEL@NAME, on the points "
                             "of --variant-labels only, with --variant-options merged onto the domain's options")
    parser.add_argument("--variant-options", type=json.loads, default={},
                        help='JSON {domain: {option: value}}, e.g. \'{"gridworld": {"tau_prior": [2, 0.4]}}\'')
    parser.add_argument("--min-duration", type=int, default=1,
                        help="the runs' min_duration (RunConfig.min_duration); above 1 only with --variant")
    parser.add_argument("--variant-labels", default="eps0.25_d8,eps0.2,eps0.3,clean",
                        help="comma-separated point labels the variant runs on")
    parser.add_argument("--notes", type=Path, default=None,
                        help="a Markdown file whose text the doc gives after its first paragraph (e.g. the "
                             "command lines of the passes whose runs it collects)")
    args = parser.parse_args(argv)
    args.variant_labels = [x.strip() for x in args.variant_labels.split(",") if x.strip()]
    if args.min_duration > 1 and not args.variant:
        parser.error("--min-duration above 1 changes the model: name the runs with --variant")
    args.domains = [d.strip() for d in args.domains.split(",") if d.strip()]
    args.axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    for name, given, known in (("--domains", args.domains, DOMAINS), ("--axes", args.axes, AXES)):
        bad = sorted(set(given) - set(known))
        if bad or not given:
            parser.error(f"{name}: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(known)}")
    return args


# --- the points -------------------------------------------------------------------------------------------
def _label(sim: dict, discount: float | None) -> str:
    parts = []
    if sim.get("epsilon"):
        parts.append(f"eps{sim['epsilon']:g}")
    if sim.get("temperature") is not None:
        parts.append(f"T{sim['temperature']:g}")
    if sim.get("distractors"):
        parts.append(f"d{sim['distractors']}")
    if discount is not None:
        parts.append(f"g{discount:g}")
    return "_".join(parts) or "clean"


def points(domain: str, args) -> list[tuple[str, object, str, dict, float | None]]:
    """(axis, value, label, simulate options, run discount) of every point of ``domain``; the clean point
    (label ``clean``) is the first value of the epsilon, temperature and distractors axes and the
    generator's-discount reference of the discount axis."""
    temps = args.temperatures if args.temperatures is not None else TEMPERATURES[domain]
    out = []
    if "combined" in args.axes and domain == "gridworld":
        out.append(("combined", "eps 0.25 + 8 distractors", _label(COMBINED, None), dict(COMBINED), None))
    for axis in ("epsilon", "temperature", "distractors", "discount"):
        if axis not in args.axes:
            continue
        if axis == "epsilon":
            values = [(e, {"epsilon": e} if e else {}, None) for e in args.epsilons]
        elif axis == "temperature":
            values = [("greedy", {}, None)] + [(t, {"temperature": t}, None) for t in temps]
        elif axis == "distractors":
            values = [(d, {"distractors": d} if d else {}, None) for d in args.distractors]
        else:
            values = [(GENERATOR_DISCOUNT, {}, None)] + [(g, {}, g) for g in args.discounts
                                                          if g != GENERATOR_DISCOUNT]
        out += [(axis, value, _label(sim, disc), sim, disc) for value, sim, disc in values]
    return out


def _domain(name: str):
    from npbrs.domains import get_domain
    from npbrs.domains.gridworld import GoalGridworldDomain

    return GoalGridworldDomain() if name == "gridworld" else get_domain(name, DOMAIN_PARAMS[name])


def _simulate(domain: str, n: int, t: int, switch: float, seed: int, sim: dict, mdp_path: Path | None):
    """The demonstrations of a point (and for the gridworld its MDP written to ``mdp_path``)."""
    from npbrs.domains.experts import simulate_switching

    if domain == "gridworld":
        from npbrs.domains.gridworld import simulate_with_mdp
        from npbrs.domains.tabular import save_mdp

        ds, mdp = simulate_with_mdp(n, t, switch, seed, **sim)
        if mdp_path is not None:
            save_mdp(mdp, mdp_path)
        return ds
    return simulate_switching(_domain(domain), n, t, switch, seed, **sim)


def suboptimal_fraction(domain: str, ds) -> float:
    """The fraction of demonstrated actions that are suboptimal under the true skill's Q (the experts' value
    iteration, ties within 1e-6 of the largest |Q| counted optimal)."""
    import numpy as np

    from npbrs.domains.experts import value_iteration

    dom = _domain(domain)
    _, q = value_iteration(dom.mdp, dom.true_rewards)
    optimal = q >= q.max(-1, keepdims=True) - 1e-6 * np.abs(q).max()
    mask = np.arange(ds.sizes["time"])[None, :] < ds["length"].values[:, None]
    k, s, a = ds["true_skill"].values, ds["state_index"].values, ds["action"].values
    return float(1.0 - optimal[k, s, a][mask].mean())


def run_point(domain: str, point, seed: int, args) -> dict:
    """Simulate, run (or reuse) and score one point and seed: its record."""
    from npbrs.inference.run import RunConfig
    from npbrs.io import save_demonstrations

    axis, value, label, sim, discount = point
    options = dict(EMISSION_OPTIONS[domain])
    if args.variant:
        label = f"{label}@{args.variant}"
        options.update(args.variant_options.get(domain, {}))
    n, t = getattr(args, f"{domain}_size")
    switch = 0.03 if domain == "gridworld" else args.switch_prob
    run_dir = args.work / domain / label / f"s{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    mdp_path = run_dir / "mdp.nc" if domain == "gridworld" else None
    data_dir = args.work / domain / "data" / f"{_label(sim, None)}_s{seed}"  # shared by the discount points
    data_dir.mkdir(parents=True, exist_ok=True)
    demos_path = data_dir / "demos.nc"
    if domain == "gridworld":
        mdp_path = data_dir / "mdp.nc"
    ds = _simulate(domain, n, t, switch, seed, sim, mdp_path)
    save_demonstrations(ds, demos_path)
    held_sim = {k: v for k, v in sim.items() if k != "distractors"}  # the run's model holds the training's
    holdout = save_heldout(data_dir, _simulate(domain, args.heldout_trajectories, t, switch, heldout_seed(seed),
                                               held_sim, None)) if args.heldout_trajectories else None
    cfg = RunConfig(demos=str(demos_path), mdp=None if mdp_path is None else str(mdp_path), emission="irl",
                    chains=args.chains, sweeps=args.sweeps, seed=seed, num_modes=args.num_modes,
                    emission_options=options, discount=discount, min_duration=args.min_duration,
                    holdout=None if holdout is None else str(holdout))
    t0 = time.time()
    summary = run_or_reuse(cfg, run_dir, args.reuse)
    record = {"domain": domain, "label": label, "seed": seed, "suboptimal": suboptimal_fraction(domain, ds),
              "hamming": summary.get("hamming"),
              "n_skills": summary.get("n_skills", summary.get("skills_found")),
              "wall_s": summary.get("wall_s"), "sweeps": summary.get("sweeps"),
              **heldout_record(summary)}
    (run_dir / "record.json").write_text(json.dumps(record, indent=2))
    print(f"[robustness] {domain} {label} seed {seed}: Hamming {record['hamming']:.3f}, skills "
          f"{record['n_skills']}, held-out accuracy {record.get('held-out action accuracy', float('nan')):.3f}, "
          f"{time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    return record


_RANK = {"combined": 0, "epsilon": 2, "distractors": 3, "temperature": 4, "discount": 5}


def schedule(args) -> list[tuple[str, tuple]]:
    """(domain, point) in the order they are run, every seed of a point in turn: the goal points first
    (highway epsilon 0.2, the combined gridworld point), the clean points, then the axes (epsilon,
    distractors, temperature, discount) with the domains interleaved, the quadcopter (the costliest) last."""
    tasks = []
    for domain in args.domains:
        for point in points(domain, args):
            axis, value, label = point[:3]
            rank = 0 if label in ("eps0.2", "eps0.25_d8") and domain != "quadcopter" else \
                1 if label == "clean" else _RANK[axis]
            tasks.append(((domain == "quadcopter", rank, args.domains.index(domain)), domain, point))
    return [(domain, point) for _, domain, point in sorted(tasks, key=lambda t: t[0])]


def collect(args) -> dict[tuple[str, str], list[dict]]:
    """{(domain, label): [records of its seeds]} of the finished runs in ``--work``."""
    found: dict[tuple[str, str], list[dict]] = {}
    for path in sorted(args.work.glob("*/*/s*/record.json")):
        if path.parent.parent.parent.name not in args.domains:
            continue
        rec = json.loads(path.read_text())
        if rec["seed"] < args.seeds:
            found.setdefault((rec["domain"], rec["label"]), []).append(rec)
    return found


# --- the report -------------------------------------------------------------------------------------------
def _value_text(axis: str, value) -> str:
    if axis == "discount":
        return f"{value:g}" + (" (= generator)" if value == GENERATOR_DISCOUNT else "")
    return value if isinstance(value, str) else f"{value:g}"


def axis_table(axis: str, args, found) -> list[str]:
    header = ["Domain", axis.capitalize() if axis != "discount" else "Planner discount", "Seeds",
              "Suboptimal actions", *(name for _, name in _METRICS)]
    rows = []
    for domain in args.domains:
        for p_axis, value, label, _, _ in points(domain, args):
            if p_axis != axis:
                continue
            recs = found.get((domain, label), [])
            rows.append([domain, _value_text(axis, value), str(len(recs)), stat([r["suboptimal"] for r in recs], 3),
                         *(stat([r.get(key) for r in recs], 1 if key == "n_skills" else 3) for key, _ in _METRICS)])
    return table_lines(header, sorted(rows, key=lambda r: args.domains.index(r[0])))


def _mean(recs, key):
    import numpy as np

    vals = [r.get(key) for r in recs if r.get(key) is not None]
    return (float(np.mean(vals)), float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0) if vals else (None, None)


def plot(args, found, key: str, ylabel: str, path: Path) -> None:
    """One panel per axis, one line per domain: mean ± sd over seeds of ``key``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_shown = [a for a in ("epsilon", "temperature", "distractors", "discount") if a in args.axes]
    if not axes_shown:  # --axes combined: no panel to draw
        return
    fig, axs = plt.subplots(1, len(axes_shown), figsize=(4 * len(axes_shown), 3.4), squeeze=False)
    for ax, axis in zip(axs[0], axes_shown):
        for domain in args.domains:
            xs, ys, es = [], [], []
            for p_axis, value, label, _, _ in points(domain, args):
                recs = found.get((domain, label), [])
                if p_axis != axis or not recs:
                    continue
                m, s = _mean(recs, key)
                if m is None:
                    continue
                # temperature: against the suboptimal-action fraction it makes (the temperatures are per domain)
                xs.append(_mean(recs, "suboptimal")[0] if axis == "temperature" else value)
                ys.append(m)
                es.append(s)
            if xs:
                order = sorted(range(len(xs)), key=lambda i: xs[i])
                ax.errorbar([xs[i] for i in order], [ys[i] for i in order], yerr=[es[i] for i in order],
                            marker="o", capsize=3, label=domain)
        if key == "hamming":
            ax.axhline(GOAL, color="0.5", ls="--", lw=1)
        if axis == "discount":
            ax.axvline(GENERATOR_DISCOUNT, color="0.7", ls=":", lw=1)
        ax.set_xlabel({"epsilon": "epsilon (random-action probability)",
                       "temperature": "suboptimal actions (Boltzmann experts)",
                       "distractors": "distractor features", "discount": "planner discount (generator 0.95)"}[axis])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axs[0][0].legend(fontsize=8)
    fig.suptitle(f"{ylabel}: mean ± sd over seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def goal_lines(args, found) -> list[str]:
    lines = []
    for domain, label, what in (("highway", "eps0.2", "highway, epsilon 0.2"),
                                ("gridworld", _label(COMBINED, None), "gridworld, 25% random actions + 8 distractors"),
                                ("gridworld", "d8", "gridworld, 8 distractors"),
                                ("highway", "d8", "highway, 8 distractors"),
                                ("quadcopter", "eps0.2", "quadcopter, epsilon 0.2"),
                                ("quadcopter", "d8", "quadcopter, 8 distractors")):
        recs = found.get((domain, label), [])
        if not recs:
            lines.append(f"- {what}: not measured")
            continue
        m, _ = _mean(recs, "hamming")
        worst = max(r["hamming"] for r in recs)
        verdict = "met" if m <= GOAL else "NOT met"
        lines.append(f"- {what}: Hamming {stat([r['hamming'] for r in recs], 3)} over {len(recs)} seed(s), worst "
                     f"{worst:.3f}: goal (mean <= {GOAL}) {verdict}")
    return lines


def write_csv(found, path: Path) -> None:
    recs = [r for group in found.values() for r in group]
    names = list(dict.fromkeys(k for r in recs for k in r))
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        writer.writerows(recs)


def report(args, found, command: str) -> str:
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    try:
        uptime = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        uptime = f"load average {load}"
    sizes = ", ".join(f"{d} {'x'.join(map(str, getattr(args, f'{d}_size')))}" for d in args.domains)
    lines = [
        "# Robustness: noisy and misspecified demonstrators (issue 17, item 4)",
        "",
        f"`{command}` (scripts/robustness.py; its docstring describes the study). Written "
        f"{datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='minutes')} on {os.cpu_count()} CPU "
        f"core(s); `uptime` at the end: `{uptime}`.",
        "",
        f"Demonstrations (trajectories x steps): {sizes}; switch probability {args.switch_prob} (gridworld 0.03). "
        f"The irl emission (NPBRS), {args.chains} chain(s) x {args.sweeps} sweeps, K = {args.num_modes}, "
        f"options {json.dumps({d: EMISSION_OPTIONS[d] for d in args.domains})}; quadcopter with lookahead 3 "
        f"(1944 states, not the thesis's 11,664). Up to {args.seeds} seed(s) per point (the column Seeds says how "
        f"many finished); mean ± sd over seeds. Held-out: {args.heldout_trajectories} trajectories of the same "
        "length, seed 1000 + r, from the same noisy demonstrator (so the accuracy a perfect model reaches falls "
        "with the noise). Suboptimal actions: the fraction of demonstrated actions whose true-skill Q is below "
        "the best (ties counted optimal).",
        "",
        *([args.notes.read_text().rstrip(), ""] if args.notes is not None else []),
        "## The issue's goals (Hamming <= 0.15)",
        "",
        *goal_lines(args, found),
        "",
    ]
    for axis in ("epsilon", "temperature", "distractors", "discount", "combined"):
        if axis not in args.axes or (axis == "combined" and "gridworld" not in args.domains):
            continue
        title = {"epsilon": "Random actions (epsilon)", "temperature": "Boltzmann experts (temperature)",
                 "distractors": "Distractor features", "discount": "Planner discount mismatch",
                 "combined": "Combined: gridworld, 25% random actions and 8 distractors"}[axis]
        lines += [f"## {title}", "", *axis_table(axis, args, found), ""]
    variants = sorted({(d, lab) for d, lab in found if "@" in lab})
    if variants:
        header = ["Domain", "Point", "Variant", "Seeds", *(name for _, name in _METRICS)]
        rows = []
        for domain, lab in variants:
            base, name = lab.split("@", 1)
            for shown, key in ((("default", base)), (name, lab)):
                recs = found.get((domain, key), [])
                rows.append([domain, base, shown, str(len(recs)),
                             *(stat([r.get(k) for r in recs], 1 if k == "n_skills" else 3) for k, _ in _METRICS)])
        lines += ["## Variants of the emission", "", "Options of each variant: see its command line below "
                  "(its runs' config.json in the work directory).", "", *table_lines(header, rows), ""]
    if set(args.axes) - {"combined"}:  # the plots have a panel per axis but the combined one
        lines += ["## Plots", "", "![Hamming](robustness_hamming.png)", "",
                  "![Held-out accuracy](robustness_accuracy.png)", "", "Temperature panels plot against the "
                  "suboptimal-action fraction the temperature makes (the temperatures are per domain). Dashed "
                  "line: the goal 0.15.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    command = "python scripts/robustness.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None
                                                                                   else sys.argv[1:]))
    if not args.report_only:
        start_jax()
        t0 = time.time()
        stop = False
        done = set()  # the clean point is on several axes: run once
        for domain, point in schedule(args):
            if (domain, point[2]) in done or (args.variant and point[2] not in args.variant_labels):
                continue
            done.add((domain, point[2]))
            for seed in range(args.seeds):
                if args.deadline is not None and time.time() - t0 > args.deadline:
                    stop = True
                    break
                run_point(domain, point, seed, args)
            if stop:
                print("[robustness] deadline reached: no further runs", file=sys.stderr)
                break
    found = collect(args)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(found, args.out / "robustness.csv")
    plot(args, found, "hamming", "Hamming", args.out / "robustness_hamming.png")
    plot(args, found, "held-out action accuracy", "Held-out action accuracy", args.out / "robustness_accuracy.png")
    text = report(args, found, command)
    (args.out / "robustness.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
