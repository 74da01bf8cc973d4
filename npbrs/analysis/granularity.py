"""Choosing how finely the ``ar`` emission segments, by held-out predictive density instead of by eye.

How many behaviours a run finds depends on settings that no amount of sampling settles: the hyperpriors on
alpha (features per sequence) and kappa (stickiness), the AR order, the prior scale of the noise
(``emission_options = {scale = ...}``) and whether the channels are standardised (docs/results/
real_recordings.md). The labels a user would judge them by are what is missing, so :func:`run_grid` runs
one setting after another on the same training demonstrations and scores each on demonstrations it never
saw (:func:`npbrs.analysis.heldout.evaluate_heldout`: the posterior-predictive log density per step of the
held-out states); :func:`choose_by_heldout` picks the setting that predicts them best. The labels, when the
files have them, are reported beside the choice and never enter it.

Log densities are comparable only for data on one scale: a setting that standardises the channels (divides
channel d by s_d) scores densities of the standardised states, which differ from those of the states as
recorded by the Jacobian :math:`-\\sum_d \\log s_d` per step; pass it as that setting's offset so that every
row is a density of the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path

__all__ = ["choose_by_heldout", "run_grid"]

#: the held-out score a setting is chosen by (a row key of :func:`run_grid`)
CHOICE_KEY = "heldout_log_density"


def choose_by_heldout(rows, key: str = CHOICE_KEY) -> int:
    """The index of the row with the largest finite ``row[key]`` (the first on ties).

    Parameters
    ----------
    rows : sequence of dict
        A row without ``key``, or with a value that is None or not finite (a failed held-out evaluation), is
        never chosen.
    key : str

    Returns
    -------
    int

    Raises
    ------
    ValueError
        No row has a finite ``key``.
    """
    best, best_value = None, -math.inf
    for i, row in enumerate(rows):
        value = row.get(key)
        if value is None or isinstance(value, bool) or not math.isfinite(float(value)):
            continue
        if best is None or float(value) > best_value:
            best, best_value = i, float(value)
    if best is None:
        raise ValueError(f"no row has a finite {key!r} to choose by")
    return best


def run_grid(base, settings: Mapping[str, Mapping], out_dir, *, offsets: Mapping[str, float] | None = None,
             overwrite: bool = True, progress: bool = False) -> list[dict]:
    """Run every setting and score it on held-out demonstrations; the rows, the chosen one marked.

    Parameters
    ----------
    base : RunConfig
        The common options; ``holdout`` (the held-out demonstrations file) must be set here or in every setting.
    settings : mapping name -> mapping
        RunConfig fields each setting replaces (e.g. ``{"ar_order": 2}``, ``{"hyper": {"kappa_rate": 0.002}}``,
        ``{"demos": "std.nc", "holdout": "std_heldout.nc"}``).
    out_dir : path
        Setting ``name`` runs into ``out_dir/name``.
    offsets : mapping name -> float, optional
        Added to a setting's held-out log density per step (the Jacobian of a rescaling, module docstring).

    Returns
    -------
    list of dict
        One row per setting, in order: ``setting``, ``n_skills`` (the run's chosen segmentation), ``sweeps``,
        ``wall_s``, ``heldout_log_density`` (offset included), ``heldout_skills_used``; with labels in the
        files also ``hamming``, ``hamming_many_to_one``, ``true_skills`` (training, the chosen segmentation)
        and ``heldout_hamming``, ``heldout_hamming_many_to_one``; ``heldout_error`` where the held-out
        evaluation failed; ``chosen`` (True for the row :func:`choose_by_heldout` picks, False elsewhere).
    """
    from npbrs.analysis.stage import run

    offsets = dict(offsets or {})
    unknown = sorted(set(offsets) - set(settings))
    if unknown:
        raise ValueError(f"offsets for settings not in the grid: {unknown}")
    out_dir = Path(out_dir)
    rows = []
    for name, changes in settings.items():
        cfg = dataclasses.replace(base, **dict(changes))
        if not cfg.holdout:
            raise ValueError(f"setting {name!r}: no holdout file to choose by (set holdout in base or the setting)")
        summary = run(cfg, out_dir / name, overwrite=overwrite, progress=progress)
        held = summary.get("heldout", {})
        row = {"setting": name, "n_skills": summary["n_skills"], "sweeps": summary["sweeps"],
               "wall_s": summary["wall_s"]}
        for key in ("hamming", "hamming_many_to_one", "true_skills"):
            if key in summary:
                row[key] = summary[key]
        if "state_log_density_per_step" in held:
            row["heldout_log_density"] = held["state_log_density_per_step"] + float(offsets.get(name, 0.0))
        elif "action_log_lik_per_step" in held:
            row["heldout_log_density"] = held["action_log_lik_per_step"]
        else:
            row["heldout_error"] = held.get("error", "no held-out score")
        for key, new in (("hamming", "heldout_hamming"), ("hamming_many_to_one", "heldout_hamming_many_to_one"),
                         ("skills_used", "heldout_skills_used")):
            if key in held:
                row[new] = held[key]
        rows.append(row)
    chosen = choose_by_heldout(rows)
    for i, row in enumerate(rows):
        row["chosen"] = i == chosen
    return rows
