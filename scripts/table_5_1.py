"""Thesis Table 5.1: the commands needed to make each drink with and without skills.

With skills: the fewest commands (a whole option run, or one primitive open/close of the hand) that make the
drink, found by breadth-first search over command sequences per subgoal
(:func:`npbrs.analysis.drink_commands.commands_to_make`), for the full task (``task="full"``: hold
each ingredient, pour it, put its container back where it stood with the hand open, as the thesis's
teleoperator made the drinks) and, in a column beside it, for the earlier count (``task="pour"``: the containers
left wherever the hand opens). Without skills: the primitive actions the full task's commands executed (every
primitive action is one command), and, beside it, the mean length of the teleoperated demonstrations of the
drink (the keyboard demonstrations, with their slips). With ``--skills``, the annotated skills' intents make
the same drinks in comparator columns (``--no-comparator`` skips them): what the domain and the search allow
with the demonstrator's own skills.

The skills are an exported library (``--skills DIR``, written by ``npbrs skills export RUN --out DIR``, e.g.
of an rhirl run on the drinks demonstrations), or with ``--annotated`` the annotated skills' intents (the
rewards the demonstrations were made with): the second shows what the domain and search allow, the first
what inference found. Writes ``OUT/table_5_1[_TAG].md`` and ``.csv``.
Below the table, a Calibration section gives the annotated skills' experts replayed in the drinks
demonstrations with two skills merged, one skill, and switches shifted 5 steps, greedy and Boltzmann
(:mod:`npbrs.analysis.calibration`): what a reward ratio on these demonstrations could tell apart.

With ``--run RUN`` (the drinks run the skills were exported from, ``npbrs run demos.nc --config
drinks_rhirl.toml``) a Held-out section follows: the drinks demonstrations are fixed (3 coffee with sugar, 3
hot chocolate, 2 mocha), so the held-out ones are the same drinks teleoperated again with seed 1000 (other
starts and other keyboard slips; ``--heldout-trajectories``, default 8), written to ``RUN/heldout.nc`` and
scored by the run (:func:`npbrs.analysis.heldout.evaluate_heldout`, which writes ``RUN/heldout.json``; the
run's own ``heldout`` when it was made with ``--holdout RUN/heldout.nc``). ``--insample`` adds the same
evaluation of the run's training demonstrations.

Smoke test: ``python scripts/table_5_1.py --annotated --drinks "sugar water" --out /tmp/t51``.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = ["THESIS", "main"]

#: the thesis's Table 5.1: drink -> (with skills, without skills)
THESIS = {"sugar water": (5, 101), "coffee with sugar": (10, 203), "cocoa with sugar": (11, 209),
          "mocha": (16, 336)}


def main(argv=None) -> int:
    from _common import add_heldout_arguments, calibrate, calibration_section
    from npbrs.analysis.drink_commands import commands_to_make
    from npbrs.analysis.skills import library_from_weights, load_library
    from npbrs.domains.drinks import DRINKS, DrinksDomain

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--skills", type=Path, help="an exported skill library (directory or skills.json)")
    source.add_argument("--annotated", action="store_true", help="the annotated skills' intents")
    parser.add_argument("--drinks", nargs="+", default=list(DRINKS), choices=list(DRINKS))
    parser.add_argument("--max-depth", type=int, default=4, help="most commands searched per subgoal")
    parser.add_argument("--no-comparator", action="store_true",
                        help="with --skills: no columns of the annotated intents making the same drinks")
    parser.add_argument("--tag", default=None)
    parser.add_argument("--no-calibration", action="store_true",
                        help="skip the calibration section (its replays of the 8 drinks demonstrations take "
                             "minutes: 52 labellings of 7 skills)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "results")
    parser.add_argument("--run", type=Path, default=None,
                        help="the drinks run the skills came from: a Held-out section with its held-out figures")
    add_heldout_arguments(parser, default=8, how="with --run: the drinks teleoperated again, other starts and "
                                                 "keyboard slips", scored="scored by the run: a Held-out section")
    args = parser.parse_args(argv)

    if args.annotated:
        domain = DrinksDomain()
        library = library_from_weights(domain, domain.true_weights, list(domain.skill_names))
        tag = args.tag or "annotated"
    else:
        library = load_library(args.skills)
        domain = library.domain
        tag = args.tag or "inferred"
    demos = domain.simulate(seed=0)
    lengths = {d: [int(n) for n, dd in zip(demos["length"].values, demos["drink"].values) if dd == d]
               for d in DRINKS}
    comparator = None
    if not args.annotated and not args.no_comparator:
        comparator = library_from_weights(domain, domain.true_weights, list(domain.skill_names))

    def count(lib, drink, task):
        result = commands_to_make(lib, drink, domain=domain, max_depth=args.max_depth, task=task)
        made = result["made"]
        return (result["with_skills"] if made else None, result["primitive_actions"] if made else None,
                " ".join(result["commands"]))

    rows = []
    for drink in args.drinks:
        start = time.perf_counter()
        with_full, without_full, commands = count(library, drink, "full")
        with_pour, _, commands_pour = count(library, drink, "pour")
        teleop = lengths.get(drink) or []
        row = {"drink": drink, "made": with_full is not None, "with_skills": with_full,
               "without_skills": without_full, "with_skills_pour_only": with_pour,
               "teleoperated_mean": round(sum(teleop) / len(teleop), 1) if teleop else None,
               "thesis_with": THESIS[drink][0], "thesis_without": THESIS[drink][1], "commands": commands,
               "commands_pour_only": commands_pour}
        if comparator is not None:
            row["annotated_with"], row["annotated_without"], row["annotated_commands"] = count(comparator, drink,
                                                                                                "full")
        row["seconds"] = round(time.perf_counter() - start, 1)
        rows.append(row)
        print(rows[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"table_5_1_{tag}"
    with open(f"{stem}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    names = ", ".join(f"{s['name']}" + (f" ({s['label']})" if s.get("label") else "") for s in library["skills"])

    def cell(value):
        return "not made" if value is None else str(value)

    lines = [f"# Table 5.1: commands to make each drink ({tag} skills)", "",
             f"Skills: {names}. Commands: whole option runs or one open/close of the hand; search depth "
             f"{args.max_depth} per subgoal. Full task: every ingredient held, poured and its container put back "
             "where it stood with the hand open (the thesis's task); pour only: the containers left wherever the "
             "hand opens (the earlier count).", "",
             "| drink | with skills | without skills (primitives of that path) | with skills, pour only "
             "| teleoperated demos (mean length) | thesis with | thesis without | "
             + ("annotated intents: with | annotated intents: without | " if comparator is not None else "")
             + "commands |", "|---|---|---|---|---|---|---|" + ("---|---|" if comparator is not None else "") + "---|"]
    for r in rows:
        extra = (f"{cell(r['annotated_with'])} | {cell(r['annotated_without'])} | " if comparator is not None
                 else "")
        lines.append(f"| {r['drink']} | {cell(r['with_skills'])} | {cell(r['without_skills'])} | "
                     f"{cell(r['with_skills_pour_only'])} | {r['teleoperated_mean'] or '-'} | "
                     f"{r['thesis_with']} | {r['thesis_without']} | {extra}{r['commands']} |")
    # the reward ratio's calibration on the drinks demonstrations (those the skills are inferred from)
    lines += ["", calibration_section([calibrate(demos, seed=0) if not args.no_calibration
                                       else "skipped (--no-calibration)"])]
    if args.run is not None:
        lines += ["", *heldout_section(args, domain)]
    Path(f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(lines[-1])
    print(f"wrote {stem}.md and {stem}.csv")
    return 0


def heldout_section(args, domain) -> list[str]:
    """The Held-out section: the run ``args.run`` scored on the drinks teleoperated again (seed 1000)."""
    import json

    from _common import (heldout_cells, heldout_names, heldout_note, heldout_record, heldout_seed, save_heldout,
                         table_lines)
    from npbrs.analysis.heldout import evaluate_heldout
    from npbrs.errors import NpbrsError
    from npbrs.inference.config import read_config

    if not args.heldout_trajectories:
        return ["## Held-out", "", "Not measured (--heldout-trajectories 0).", ""]
    path = (args.run / "heldout.nc").resolve()
    summary = json.loads((args.run / "summary.json").read_text())
    done = summary.get("heldout") if isinstance(summary.get("heldout"), dict) else {}
    if done.get("demos") != str(path) or "error" in done or not path.exists():  # not scored on this file yet
        save_heldout(args.run, domain.simulate(args.heldout_trajectories, seed=heldout_seed(0)))
        try:
            summary["heldout"] = evaluate_heldout(args.run, path)
        except NpbrsError as err:  # the table is still written, saying why
            summary["heldout"] = {"demos": str(path), "error": str(err)}
    record = heldout_record(summary, args.run, Path(read_config(args.run).demos) if args.insample else None)
    names = heldout_names([record])
    how = (f"{args.heldout_trajectories} drinks demonstrations (the run's drinks, teleoperated again: other starts "
           "and keyboard slips)")
    return ["## Held-out", "", f"Run {args.run} ({summary.get('emission')}, {summary.get('sweeps')} sweeps, "
            f"{summary.get('n_skills')} skills; in-sample Hamming {summary.get('hamming')}).", "",
            *(table_lines(names, [heldout_cells([record], names)]) if names else []), "",
            heldout_note([record], how)]


if __name__ == "__main__":
    sys.exit(main())
