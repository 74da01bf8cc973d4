"""The experiment of Figures 4.2 and 4.4: accuracy of the learned transition model against the number of
samples, per single-skill policy and for the mixed policy (``scripts/figure_4_2.py`` describes it;
``figure_4_4.py`` runs it on the quadcopter)."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import os
import sys
import time
from pathlib import Path

import numpy as np
from _common import RESULTS

__all__ = ["FIGURE_4_2", "FIGURE_4_4", "Figure", "main", "measure_accuracy", "policy_demonstrations"]


@dataclasses.dataclass(frozen=True)
class Figure:
    """One of the chapter's accuracy figures: file stem, domain, title and the thesis's plateaus."""

    name: str
    domain: str
    title: str
    thesis: str


FIGURE_4_2 = Figure("figure_4_2", "highway", "Figure 4.2: model accuracy, highway",
                    "mixed policy best, most at few samples; state accuracy plateaus near 0.8, variable "
                    "accuracy near 0.96")
FIGURE_4_4 = Figure("figure_4_4", "quadcopter", "Figure 4.4: model accuracy, quadcopter gate",
                    "mixed policy best at every sample size (up to 8000); state accuracy about 0.47, variable "
                    "accuracy about 0.88, not converged")


def parse_args(argv, figure: Figure) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=f"Reproduce thesis {figure.title}.")
    parser.add_argument("--repeats", type=int, default=3, help="independent repeats (seeds 0..R-1)")
    parser.add_argument("--trajectories", type=int, default=16, help="demonstrations per policy; thesis: 16")
    parser.add_argument("--length", type=int, default=500, help="steps per demonstration; thesis: 500")
    parser.add_argument("--switch-prob", type=float, default=0.02, help="the mixed policy's switch chance")
    parser.add_argument("--samples", default="25,50,100,200,500,1000,2000,4000,8000",
                        help="comma-separated sample sizes n (clipped to the transitions available)")
    parser.add_argument("--trees", type=int, default=10, help="trees per variable")
    parser.add_argument("--min-samples-leaf", type=int, default=1,
                        help="the forests' smallest leaf (scikit-learn's min_samples_leaf; default 1: grown out)")
    parser.add_argument("--position", default="row_col", choices=("row_col", "cell"),
                        help="the quadcopter's position as row and column (what npbrs learns, default) or as "
                             "the thesis's single cell index p")
    parser.add_argument("--domain", default=figure.domain,
                        help=f"domain (default {figure.domain}; e.g. highway_continuous, whose demonstrations "
                             "come from continuous distances)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of the outputs")
    args = parser.parse_args(argv)
    args.samples = sorted({int(x) for x in args.samples.split(",") if x.strip()})
    if not args.samples or min(args.samples) < 1:
        parser.error("--samples: give positive sample sizes")
    return args


def policy_demonstrations(domain, policies, num_trajectories: int, length: int, switch_prob: float,
                          seed: int) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Transitions (s, a, s') of every single-skill expert and of the mixed policy, all in one set of
    exogenous paths and initial positions: {policy name: three int arrays (N * (T - 1),)}."""
    rng_exo, rng_position, rng_skill = np.random.default_rng(seed).spawn(3)
    exogenous = domain.sample_exogenous(rng_exo, num_trajectories, length + 1)
    position = domain.sample_initial_position(rng_position, num_trajectories)
    skills = {name: np.full((num_trajectories, length), k) for k, name in enumerate(domain.skill_names)}
    # the mixed policy: z_0 uniform, then on a switch (probability switch_prob) another skill, uniformly
    switch = rng_skill.random((num_trajectories, length)) < switch_prob
    shift = rng_skill.integers(1, domain.num_skills, size=(num_trajectories, length)) * switch
    shift[:, 0] = rng_skill.integers(domain.num_skills, size=num_trajectories)
    skills["mixed"] = np.cumsum(shift, axis=1) % domain.num_skills
    out = {}
    for name, z in skills.items():
        path = domain.rollout(exogenous, position, policies, z)
        out[name] = (path.state_index[:, :-1].ravel(), path.action[:, :-1].ravel(), path.state_index[:, 1:].ravel())
    return out


def measure_accuracy(args, figure: Figure) -> list[dict]:
    """Every repeat's accuracy per policy and sample size: one record each."""
    from npbrs.domains import get_domain
    from npbrs.domains.experts import expert_policies
    from npbrs.domains.variables import state_variables
    from npbrs.model.dynamics import ForestDynamics, marginals, model_accuracy

    domain = get_domain(args.domain)
    variables = state_variables(domain, args.position)
    policies = expert_policies(domain)
    records = []
    for r in range(args.repeats):
        data = policy_demonstrations(domain, policies, args.trajectories, args.length, args.switch_prob, seed=r)
        for i, (name, (s, a, s_next)) in enumerate(data.items()):
            order = np.random.default_rng([r, i]).permutation(s.size)
            for n in args.samples:
                pick = order[: min(n, s.size)]
                t0 = time.time()
                model = ForestDynamics(n_estimators=args.trees, seed=r,
                                       min_samples_leaf=args.min_samples_leaf).fit(
                    variables.values[s[pick]], a[pick], variables.values[s_next[pick]], discrete=True,
                    num_actions=domain.num_actions)
                predicted = marginals(model, variables)
                record = {"repeat": r, "policy": name, "samples": int(pick.size)}
                for measure in ("overlap", "agreement"):
                    acc = model_accuracy(domain.mdp, predicted, variables, measure=measure)
                    record[f"state_{measure}"] = acc.state
                    record[f"variable_{measure}"] = acc.variable
                    for v, value in zip(variables.names, acc.per_variable):
                        if np.isfinite(value):
                            record[f"{v}_{measure}"] = value
                records.append(record)
                print(f"[{figure.name}] repeat {r} {name} n={pick.size}: state {record['state_overlap']:.3f}, "
                      f"variables {record['variable_overlap']:.3f} ({time.time() - t0:.1f} s)",
                      file=sys.stderr, flush=True)
    return records


def _means(records, policy: str, key: str):
    sizes = sorted({rec["samples"] for rec in records if rec["policy"] == policy})
    values = [[rec[key] for rec in records if rec["policy"] == policy and rec["samples"] == n] for n in sizes]
    return np.array(sizes), np.array([np.mean(v) for v in values]), np.array([np.std(v) for v in values])


def plot(records, figure: Figure, path: Path, measure: str = "overlap") -> None:
    """Two panels, state and variable accuracy against samples, one line (mean ± sd) per policy."""
    import matplotlib.pyplot as plt

    policies = list(dict.fromkeys(rec["policy"] for rec in records))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, what, caption in zip(axes, ("state", "variable"),
                                 ("(a) successor states correctly predicted", "(b) state variables correctly "
                                                                              "predicted")):
        for policy in policies:
            n, mean, sd = _means(records, policy, f"{what}_{measure}")
            ax.plot(n, mean, marker="o", ms=3, label=policy, lw=2.2 if policy == "mixed" else 1.2)
            ax.fill_between(n, mean - sd, mean + sd, alpha=0.15)
        ax.set_xscale("log")
        ax.set_xlabel("samples (transitions)")
        ax.set_ylabel(f"accuracy ({measure})")
        ax.set_title(caption, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(figure.title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def state_variables_names(args) -> tuple[str, ...]:
    """The names of the state variables the models learn."""
    from npbrs.domains import get_domain
    from npbrs.domains.variables import state_variables

    return state_variables(get_domain(args.domain), args.position).names


def markdown(records, args, figure: Figure) -> str:
    """The mean accuracies per policy and sample size, both measures."""
    policies = list(dict.fromkeys(rec["policy"] for rec in records))
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    lines = [f"# {figure.title}", "",
             f"{args.repeats} repeat(s); per policy {args.trajectories} trajectories x {args.length} steps "
             f"(mixed: switch probability {args.switch_prob}); {args.trees} trees per variable on 55% of the "
             f"samples; state variables {', '.join(state_variables_names(args))}. Accuracy over every state and action of the true model, the variables drawn afresh "
             "excluded; overlap = sum min(P_learned, P_true), agreement = sum P_learned P_true "
             "(npbrs.model.dynamics). Mean over repeats.",
             f"Measured {datetime.datetime.now().isoformat(timespec='minutes')}; load average (1, 5, 15 min) "
             f"at the end: {load}. Thesis: {figure.thesis}.", ""]
    for measure in ("overlap", "agreement"):
        for what in ("state", "variable"):
            sizes = sorted({rec["samples"] for rec in records})
            lines += [f"## {what} accuracy ({measure})", "",
                      "| policy | " + " | ".join(f"n={n}" for n in sizes) + " |",
                      "|---|" + "---|" * len(sizes)]
            for policy in policies:
                n, mean, _ = _means(records, policy, f"{what}_{measure}")
                lookup = dict(zip(n, mean))
                lines.append(f"| {policy} | " + " | ".join(f"{lookup[x]:.3f}" if x in lookup else "—"
                                                           for x in sizes) + " |")
            lines.append("")
    return "\n".join(lines)


def main(argv=None, figure: Figure = FIGURE_4_2) -> int:
    """Measure, plot and tabulate; returns the exit status."""
    args = parse_args(argv, figure)
    records = measure_accuracy(args, figure)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.domain != figure.domain:
        figure = dataclasses.replace(figure, name=f"{figure.name}_{args.domain}",
                                     title=f"{figure.title} ({args.domain})")
    if args.min_samples_leaf != 1:
        figure = dataclasses.replace(figure, name=f"{figure.name}_leaf{args.min_samples_leaf}",
                                     title=f"{figure.title} (min_samples_leaf {args.min_samples_leaf})")
    if args.position != "row_col" and figure.domain == "quadcopter":
        figure = dataclasses.replace(figure, name=f"{figure.name}_{args.position}",
                                     title=f"{figure.title} (position as {args.position})")
    plot(records, figure, args.out / f"{figure.name}.png")
    keys = list(dict.fromkeys(k for rec in records for k in rec))
    with open(args.out / f"{figure.name}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(records)
    table = markdown(records, args, figure)
    (args.out / f"{figure.name}.md").write_text(table)
    print(table)
    print(f"wrote {args.out / (figure.name + '.png')}")
    return 0
