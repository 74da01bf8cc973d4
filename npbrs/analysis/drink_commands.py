"""The commands a person needs to make a drink with a library of skills (thesis Table 5.1).

:func:`commands_to_make` runs a breadth-first search over command sequences, one command being either a whole
option run to termination (:class:`npbrs.analysis.skills.SkillOption`) or one primitive gripper action (open,
close), for the fewest commands that reach each subgoal of the recipe in turn. The subgoals of a task
(:data:`TASKS`):

- ``"full"`` (the default; the thesis's task, as its teleoperator made the drinks): for each ingredient, hold
  its container, pour it, and put the container back where it stood (released with the hand open within
  ``grasp_radius`` of its grasp point), so every drink ends with the containers in their places;
- ``"pour"``: hold and pour each ingredient, the containers left wherever the hand opens (npbrs's count
  before the full task; kept to compare with).

A drink counts as made only when, after the last command, every subgoal holds at once (an ingredient poured
stays poured; a container picked up again by a later command is no longer in its place). Without skills
every primitive action is a command, so the primitive actions the options executed are the "without
skills" count of the same path.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from npbrs.errors import ConfigError

if TYPE_CHECKING:
    from npbrs.analysis.skills import SkillLibrary

__all__ = ["TASKS", "commands_to_make"]

#: what making a drink asks for (module docstring)
TASKS = ("full", "pour")


def _subgoals(recipe, task: str):
    goals = []
    for ingredient in recipe:
        goals.append(("hold", ingredient))
        goals.append(("pour", ingredient))
        if task == "full":
            goals.append(("return", ingredient))
    return goals


def _reached(goal, tracker) -> bool:
    kind, ingredient = goal
    if kind == "hold":
        return tracker.held == ingredient
    if kind == "pour":
        return ingredient in tracker.poured
    return tracker.held is None and tracker.in_place(ingredient)


def commands_to_make(library: SkillLibrary | None, drink: str, *, domain=None, max_depth: int = 4,
                     primitives: tuple[int, ...] = (14, 15), start=None, task: str = "full") -> dict:
    """The fewest commands that make ``drink`` with a library's options and primitive gripper actions.

    Parameters
    ----------
    library : SkillLibrary or None
        None: primitive gripper actions only (then nothing can be reached beyond the start).
    drink : str
        A recipe of :data:`npbrs.domains.drinks.DRINKS`.
    domain : DrinksDomain, optional
        Default: the library's.
    max_depth : int
        The most commands searched per subgoal.
    primitives : action indices
        The primitive actions available as single commands.
    start : int array (8,), optional
        The starting lattice point (default: home with the hand open).
    task : str
        One of :data:`TASKS` (module docstring): ``"full"`` puts every container back.

    Returns
    -------
    dict
        ``made`` (bool), ``commands`` (the sequence of command names), ``with_skills`` (their number),
        ``primitive_actions`` (the primitive actions they executed: the command count without skills of the
        same path), ``subgoal_commands`` (commands per subgoal).
    """
    from npbrs.domains.drinks import DRINKS, DrinkTracker

    if drink not in DRINKS:
        raise ConfigError(f"unknown drink {drink!r}; drinks: {', '.join(DRINKS)}")
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
    domain = library.domain if domain is None else domain
    options = [] if library is None else [library.option(k) for k in range(len(library["skills"]))]
    commands = [(opt.name, opt) for opt in options] + [(domain.action_names[a], a) for a in primitives]
    current = np.zeros(domain.state_dim, dtype=np.int64) if start is None else np.asarray(start)
    tracker = DrinkTracker(domain)
    sequence, executed, per_goal = [], 0, []
    goals = _subgoals(DRINKS[drink], task)
    for goal in goals:
        if _reached(goal, tracker):
            per_goal.append(0)
            continue
        found = _search(domain, commands, current, tracker, goal, max_depth)
        if found is None:
            return {"drink": drink, "made": False, "commands": sequence, "with_skills": len(sequence),
                    "primitive_actions": executed, "subgoal_commands": per_goal, "failed_at": list(goal)}
        names, current, tracker, steps = found
        sequence += names
        executed += steps
        per_goal.append(len(names))
    undone = [list(goal) for goal in goals if not _reached(goal, tracker) and goal[0] != "hold"]
    result = {"drink": drink, "made": not undone, "task": task, "commands": sequence, "with_skills": len(sequence),
              "primitive_actions": executed, "subgoal_commands": per_goal}
    if undone:
        result["undone"] = undone  # a later command undid an earlier subgoal (a container moved again)
    return result


def _apply(domain, command, lattice, tracker):
    """Run one command: (new lattice point, new tracker, primitive actions executed)."""
    if isinstance(command, (int, np.integer)):  # a primitive action
        path = np.stack([lattice, domain.successors_lattice(lattice, command)])
    else:  # a SkillOption, run to termination
        path = command.run(lattice).lattice
    tracker = tracker.copy()
    tracker.run(path)
    return path[-1], tracker, len(path) - 1


def _search(domain, commands, lattice, tracker, goal, max_depth):
    """Breadth-first search for the shortest command sequence reaching ``goal``."""
    frontier = deque([(lattice, tracker, [], 0)])
    seen = {(lattice.tobytes(), tracker.key())}
    while frontier:
        state, track, names, steps = frontier.popleft()
        if len(names) >= max_depth:
            continue
        for name, command in commands:
            nxt, new_track, executed = _apply(domain, command, state, track)
            if executed == 0:
                continue
            if _reached(goal, new_track):
                return names + [name], nxt, new_track, steps + executed
            key = (nxt.tobytes(), new_track.key())
            if key not in seen:
                seen.add(key)
                frontier.append((nxt, new_track, names + [name], steps + executed))
    return None
