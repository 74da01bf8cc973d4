"""What the thesis scripts share: their command-line arguments, JAX's start, the figures of a table, runs
reused when unchanged, a table's calibration section (:mod:`npbrs.analysis.calibration`), its held-out
columns (:mod:`npbrs.analysis.heldout`: demonstrations simulated with seed :data:`HELDOUT_SEED` + r, which no
training run uses, scored by each run's ``holdout``), and the segmentation bars of Figures 3.4, 3.7, 4.3,
4.5, 4.7, 4.9 and 5.3.

A helper, not a script: the scripts import it (``python scripts/NAME.py`` puts ``scripts/`` on the path);
no script imports another script. A script sets the environment JAX reads before anything imports JAX
(:func:`npbrs._jaxsetup.prepare_environment`, one XLA host device per core so that chains run in parallel),
then, once its arguments are parsed, calls :func:`start_jax`.

The segmentation bars: one panel per trajectory, one bar per segmentation (the true skills, then each
method's chosen segmentation), coloured by skill. True skills are A, B, C, ...; an inferred skill takes
the letter of the true skill that holds more than half of its steps (the thesis's labelling,
:func:`npbrs.analysis.metrics.majority_labels`), numbered (B1, B2, ...) in shades of the letter's colour
when several share it; a skill without a majority is grey.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import textwrap
from pathlib import Path

import numpy as np

__all__ = ["HELDOUT_SEED", "REPO", "RESULTS", "add_demonstration_arguments", "add_heldout_arguments",
           "add_run_arguments", "arm_segmentation_figure", "calibrate", "calibration_section", "heldout_cells",
           "heldout_names", "heldout_note", "heldout_record", "heldout_seed", "mode_names", "parse_options",
           "plot_segmentations", "read_calibration", "read_segmentation", "run_calibration", "run_or_reuse",
           "save_heldout", "skill_colour", "start_jax", "stat", "thesis_reference", "value_runs",
           "write_calibration"]

REPO = Path(__file__).resolve().parent.parent
#: where the scripts write their tables and figures by default
RESULTS = REPO / "docs" / "results"
# colours of the true skills A, B, C, ...
_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def start_jax() -> None:
    """float64 and the persistent compilation cache, as the command line runs; numpyro before arviz (which
    the run driver imports)."""
    from npbrs._jaxsetup import configure_jax

    configure_jax()
    import numpyro  # noqa: F401


# --- arguments ---------------------------------------------------------------------------------------------
def add_demonstration_arguments(parser: argparse.ArgumentParser, trajectories: int, length: int,
                                switch_prob: float = 0.02, trajectories_help: str | None = None,
                                length_help: str | None = None) -> None:
    """``--trajectories``, ``--length`` and ``--switch-prob`` of simulated demonstrations (help: the thesis's
    sizes, unless given)."""
    parser.add_argument("--trajectories", type=int, default=trajectories,
                        help=trajectories_help or f"demonstrations per run; thesis: {trajectories}")
    parser.add_argument("--length", type=int, default=length,
                        help=length_help or f"steps per demonstration; thesis: {length}")
    parser.add_argument("--switch-prob", type=float, default=switch_prob, help="skill switch chance per step")


def add_run_arguments(parser: argparse.ArgumentParser, sweeps: int, chains: int, num_modes: int | None = 20,
                      time_limit: float | None = None) -> None:
    """``--sweeps``, ``--chains``, ``--time-limit`` and (unless ``num_modes`` is None) ``--num-modes`` of a
    run (:class:`npbrs.inference.run.RunConfig`)."""
    parser.add_argument("--sweeps", type=int, default=sweeps, help="sweeps per chain")
    parser.add_argument("--chains", type=int, default=chains, help="chains per run")
    parser.add_argument("--time-limit", type=float, default=time_limit, help="seconds per run, compile included")
    if num_modes is not None:
        parser.add_argument("--num-modes", type=int, default=num_modes, help="truncation K of the beta process")


def parse_options(parser: argparse.ArgumentParser, items, methods) -> dict[str, dict]:
    """``EMISSION:KEY=VALUE`` strings -> {emission: {key: value}} (VALUE read as JSON, else a string), for
    every emission of ``methods``."""
    options: dict[str, dict] = {m: {} for m in methods}
    for item in items:
        method, _, assignment = item.partition(":")
        key, eq, raw = assignment.partition("=")
        if method not in methods or not eq or not key:
            parser.error(f"--option {item!r}: expected EMISSION:KEY=VALUE with EMISSION in {', '.join(methods)}")
        try:
            options[method][key] = json.loads(raw)
        except json.JSONDecodeError:
            options[method][key] = raw
    return options


# --- runs and their figures --------------------------------------------------------------------------------
def run_or_reuse(cfg, out: Path, reuse: bool) -> dict:
    """The summary of run ``cfg`` into ``out``: with ``reuse``, that of the finished run already there when its
    configuration is ``cfg``'s; else a new run (:func:`npbrs.inference.run.run`)."""
    from npbrs import run

    if reuse and (out / "summary.json").exists() and (out / "config.json").exists():
        if json.loads((out / "config.json").read_text()) == dataclasses.asdict(cfg):
            return json.loads((out / "summary.json").read_text())
    return run(cfg, out, overwrite=True, progress=False)


def stat(values, digits: int) -> str:
    """'mean' or 'mean ± sd' of the non-missing values; '—' when there are none."""
    from npbrs.analysis.calibration import mean_sd

    return mean_sd(values, digits)


def table_lines(header, rows) -> list[str]:
    """The lines of a markdown table: ``header`` (column names) and ``rows`` (lists of cell strings)."""
    return ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|",
            *("| " + " | ".join(row) + " |" for row in rows)]


def thesis_reference(thesis: dict, row: str) -> list[str]:
    """The thesis's reward, ratio to the expert's reward, switches and skills of a table row ('—' x 4 when
    the thesis has no such row)."""
    ref = thesis.get(row)
    if ref is None:
        return ["—"] * 4
    ratio = ref["reward"] / thesis["Expert"]["reward"]
    return [f"{ref['reward']:g}", f"{ratio:.3f}", f"{ref['switches']:g}", f"{ref['skills']:g}"]


# --- calibration rows ----------------------------------------------------------------------------------------
def calibrate(demos, *, tau: float | None = None, seed: int = 0):
    """The calibration rows of the demonstrations a table segments (:func:`npbrs.analysis.calibration.
    calibration`, ``tau`` the fitted emission's, None for its default), or the one-line reason they cannot be
    computed (a str)."""
    from npbrs.analysis.calibration import calibration
    from npbrs.errors import ConfigError, InputError

    try:
        return calibration(demos, tau=tau, seed=seed)
    except (ConfigError, InputError) as err:
        return str(err)


def write_calibration(path: Path, item) -> None:
    """Keep a run's calibration (or the reason there is none) as JSON, for tables collected from records."""
    from npbrs.analysis.calibration import Calibration

    body = item._asdict() if isinstance(item, Calibration) else {"reason": str(item)}
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # a process doing the run's other model writes it too
    tmp.write_text(json.dumps(body, indent=2))
    os.replace(tmp, path)


def read_calibration(path: Path):
    """A calibration :func:`write_calibration` kept: the Calibration, or the reason (a str)."""
    from npbrs.analysis.calibration import Calibration

    body = json.loads(path.read_text())
    return body["reason"] if "reason" in body else Calibration(**body)


def run_calibration(run_dir: Path, seed: int, *, tau: float | None = None, refresh: bool = False):
    """The calibration of the demonstrations ``run_dir/demos.nc`` a run segments, kept in
    ``run_dir/calibration.json``: computed (seed ``seed``) when ``refresh`` or not kept yet, else read."""
    from npbrs.io import load_demonstrations

    path = run_dir / "calibration.json"
    if refresh or not path.exists():
        if not (run_dir / "demos.nc").exists():
            return f"{run_dir / 'demos.nc'} does not exist, so its calibration rows cannot be computed"
        write_calibration(path, calibrate(load_demonstrations(run_dir / "demos.nc"), tau=tau, seed=seed))
    return read_calibration(path)


def calibration_section(items) -> str:
    """The "Calibration" section of a table from its runs' calibrations (Calibration objects, or reasons
    (str) where a run's demonstrations cannot be replayed): the rows (mean ± sd over runs), then a line per
    reason."""
    from npbrs.analysis.calibration import markdown_section

    items = list(items)
    done = [item for item in items if not isinstance(item, str)]
    reasons = list(dict.fromkeys(item for item in items if isinstance(item, str)))
    if not done:
        return "\n".join(["## Calibration", "", *(f"Calibration rows not computed: {r}" for r in reasons
                                                   or ["no run's demonstrations were found"]), ""])
    section = markdown_section(done)
    return section + "".join(f"\nCalibration rows not computed for some runs: {r}\n" for r in reasons)


# --- held-out columns ----------------------------------------------------------------------------------------
#: run r's held-out demonstrations are simulated with seed HELDOUT_SEED + r; the training runs use seeds 0..R-1
HELDOUT_SEED = 1000

# figures of the held-out result kept in a table's CSV beside its HELDOUT_COLUMNS: (result key, column name)
_HELDOUT_EXTRA = (("change_point_precision", "held-out change-point precision"),
                  ("change_point_recall", "held-out change-point recall"),
                  ("uniform_action_log_lik_per_step", "held-out uniform log-lik/step"),
                  ("skills_used", "held-out skills used"),
                  ("switches_per_trajectory", "held-out switches/traj"),
                  ("true_switches_per_trajectory", "held-out true switches/traj"))


def _count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text}")
    return value


def add_heldout_arguments(parser: argparse.ArgumentParser, *, default: int = 0,
                          how: str = "simulated like the training demonstrations", scored: str | None = None) -> None:
    """``--heldout-trajectories N`` (held-out demonstrations per run, ``how``, seed :data:`HELDOUT_SEED` + r;
    0: none) and ``--insample`` (the same evaluation on the training demonstrations, for comparison);
    ``scored`` says how they are scored (default: by every run at its end, as its ``holdout``)."""
    scored = scored or ("scored by every run at its end (the run's holdout, npbrs.analysis.heldout): held-out "
                        "columns in the table")
    parser.add_argument("--heldout-trajectories", type=_count, default=default,
                        help=f"held-out demonstrations per run ({how}, seed {HELDOUT_SEED} + r, which no training "
                             f"run uses), {scored}; 0: none (default {default})")
    parser.add_argument("--insample", action="store_true",
                        help="with --heldout-trajectories, also score every run by the same evaluation on its "
                             "own training demonstrations (z inferred afresh under the run's skills): in-sample "
                             "columns beside the held-out ones")


def heldout_seed(run: int) -> int:
    """The seed of run ``run``'s held-out demonstrations."""
    return HELDOUT_SEED + int(run)


def save_heldout(run_dir: Path, demos) -> Path:
    """Write a run's held-out demonstrations to ``run_dir/heldout.nc`` (atomically: a process doing the run's
    other model may write the same file) and return the path."""
    from npbrs.io import save_demonstrations

    path = Path(run_dir) / "heldout.nc"
    tmp = path.with_name(f"heldout.{os.getpid()}.nc")
    save_demonstrations(demos, tmp)
    os.replace(tmp, path)
    return path


def heldout_record(summary: dict, run_dir: Path | None = None, train: Path | None = None) -> dict:
    """A run's held-out figures as table columns (:func:`npbrs.analysis.heldout.heldout_columns` of its
    summary, the extra figures a CSV keeps, or ``held-out error`` when the evaluation failed); with
    ``run_dir`` and ``train`` (its training demonstrations), the same evaluation of those as ``in-sample ...``
    columns (nothing written in the run directory)."""
    from npbrs.analysis.heldout import evaluate_heldout, heldout_columns

    result = summary.get("heldout")
    if not isinstance(result, dict):
        return {}
    if "error" in result:
        return {"held-out error": result["error"]}
    record = {**heldout_columns(result), **{name: result[key] for key, name in _HELDOUT_EXTRA if key in result}}
    if run_dir is not None and train is not None:
        from npbrs.errors import NpbrsError

        try:
            own = evaluate_heldout(run_dir, train, write=False)
        except NpbrsError as err:
            record["held-out error"] = f"in-sample evaluation of {train}: {err}"
        else:
            record.update({name.replace("held-out", "in-sample", 1): value
                           for name, value in heldout_columns(own).items()})
    return record


def heldout_names(records, *, table: bool = True) -> list[str]:
    """The held-out (then in-sample) column names some record has: those of the table (``table``), else every
    one a CSV keeps."""
    from npbrs.analysis.heldout import HELDOUT_COLUMNS

    names = [name for _, name in HELDOUT_COLUMNS]
    if not table:
        names += [name for _, name in _HELDOUT_EXTRA] + ["held-out error"]
    names += [name.replace("held-out", "in-sample", 1) for _, name in HELDOUT_COLUMNS]
    records = list(records)
    return [name for name in names if any(name in rec for rec in records)]


def heldout_cells(records, names, digits: int = 3) -> list[str]:
    """One table cell (mean ± sd over the records) per held-out column name."""
    return [stat([rec.get(name) for rec in records], digits) for name in names]


def heldout_note(records, how: str) -> str:
    """The paragraph under a table that says what its held-out columns are and how the held-out demonstrations
    were made (``how``); only the failures when it has no held-out column, empty when there were none."""
    from npbrs.analysis.heldout import DEFAULT_MAX_DRAWS, DEFAULT_TOLERANCE

    records = list(records)
    names = heldout_names(records)
    errors = sorted({rec["held-out error"] for rec in records if "held-out error" in rec})
    failures = "".join(f"\nHeld-out evaluation failed for some runs: {e}" for e in errors)
    if not names:
        return failures.lstrip("\n") + ("\n" if failures else "")
    uniform = sorted({round(rec["held-out uniform log-lik/step"], 3) for rec in records
                      if rec.get("held-out uniform log-lik/step") is not None})
    meaning = {
        "held-out action log-lik/step": "action log-lik/step is the posterior predictive log-likelihood of each "
                                        "demonstrated action given its state and the steps before it, per step"
                                        + (f" (a uniform policy scores {', '.join(f'{u:.3f}' for u in uniform)})"
                                           if uniform else ""),
        "held-out action accuracy": "action accuracy the fraction of steps whose most probable predicted action "
                                    "(from the steps before) is the demonstrated one",
        "held-out log density/step": "log density/step (ar) the log predictive density of the held-out states "
                                     "per step",
        "held-out Hamming": "Hamming that of the held-out segmentation (each step's most probable skill) against "
                            "the held-out labels after Hungarian matching",
        "held-out change-point F1": f"change-point F1 that of its switches within {DEFAULT_TOLERANCE} steps of "
                                    "the true ones (precision and recall in the CSV)",
    }
    text = (f"Held-out columns (npbrs.analysis.heldout): every run scored at its end on demonstrations it never "
            f"saw, {how}, seed {HELDOUT_SEED} + r. Under each of the run's kept draws (the second half of its "
            f"thinned draws, at most {DEFAULT_MAX_DRAWS}: their skills and sticky transitions; the held-out "
            "labels never enter) forward-backward infers the held-out skills; "
            + "; ".join(meaning[n] for n in names if n in meaning)
            + ". Mean ± sd over runs.")
    if any(name.startswith("in-sample") for name in names):
        text += (" In-sample columns: the same evaluation of the run's own training demonstrations (z inferred "
                 "afresh, as for the held-out file).")
    return text + failures + "\n"


# --- segmentation bars -------------------------------------------------------------------------------------
def read_segmentation(run_dir: Path, demos) -> tuple[np.ndarray, dict[int, int | None]]:
    """A run's chosen segmentation on the dataset's steps (N, T) and {mode: true skill index or None} (its
    ``summary.json``'s labels)."""
    import xarray as xr

    from npbrs.analysis.evaluate import dataset_segmentation

    names = demos.attrs["skill_names"].split(",")
    with xr.open_dataset(run_dir / "segmentation.nc", engine="h5netcdf") as seg:
        z = dataset_segmentation(seg["z"].values, int(seg.attrs["time_offset"]), demos.sizes["time"])
    labels = json.loads((run_dir / "summary.json").read_text())["skill_labels"]
    return z, {int(k): None if v is None else names.index(v) for k, v in labels.items()}


def mode_names(labels: dict[int, int | None], z: np.ndarray) -> dict[int, tuple[str, int | None, int]]:
    """Display names of inferred modes: {mode: (name, true skill or None, rank among modes sharing it)}.

    A mode labelled with true skill k is the letter of k, numbered from 1 by decreasing number of steps
    when several modes share the letter (B1, B2, ...); unlabelled modes are ``?1``, ``?2``, ...
    """
    sizes = {mode: int((z == mode).sum()) for mode in labels}
    names = {}
    for skill in {label for label in labels.values()}:
        modes = sorted((m for m, label in labels.items() if label == skill), key=lambda m: -sizes[m])
        letter = "?" if skill is None else chr(ord("A") + skill)
        for rank, mode in enumerate(modes):
            suffix = "" if len(modes) == 1 and skill is not None else str(rank + 1)
            names[mode] = (letter + suffix, skill, rank)
    return names


def skill_colour(skill: int | None, rank: int):
    """The colour of a true skill, lighter for later-ranked modes sharing it; greys for unlabelled modes."""
    from matplotlib.colors import to_rgb

    base = np.array(to_rgb("0.5" if skill is None else _COLOURS[skill % len(_COLOURS)]))
    mix = min(0.15 * rank, 0.6)
    return tuple(base * (1 - mix) + mix)


def value_runs(z: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, length, value) of the runs of equal values of a 1-d sequence."""
    edges = np.flatnonzero(np.diff(z)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [z.size]])
    return [(int(s), int(e - s), int(z[s])) for s, e in zip(starts, ends)]


def _draw_bars(ax, rows, length: int, min_label: float, fontsize: int) -> None:
    """One trajectory's bars: rows [(label, z (T,), {mode: (name, skill, rank)})], the first on top."""
    for j, (_, z, names) in enumerate(rows):
        y = len(rows) - 1 - j
        for start, width, mode in value_runs(z[:length]):
            name, skill, rank = names.get(mode, ("?", None, 0))
            ax.broken_barh([(start, width)], (y - 0.4, 0.8), facecolors=skill_colour(skill, rank))
            if width >= min_label * length:
                ax.text(start + width / 2, y, name, ha="center", va="center", fontsize=fontsize, color="white")
    ax.set_yticks(range(len(rows)), [label for label, _, _ in reversed(rows)], fontsize=8)
    ax.set_xlim(0, length)
    ax.tick_params(axis="x", labelsize=7)


def plot_segmentations(demos, result: dict, show: int, title: str, path: Path, labels: dict[str, str]) -> None:
    """Draw the segmentation bars of the first ``show`` trajectories and save the figure to ``path``.

    ``result``: {key: (z (N, T), {mode: true skill index or None})}; the bar of ``key`` is labelled
    ``labels[key]``, below the true skills (``demos``' ``true_skill``, named by its ``skill_names``).
    """
    import matplotlib.pyplot as plt

    truth = demos["true_skill"].values
    lengths = demos["length"].values
    skills = demos.attrs["skill_names"].split(",")
    rows = [("Truth", truth, {k: (chr(ord("A") + k), k, 0) for k in range(len(skills))})]
    rows += [(labels[m], z, mode_names(modes, z)) for m, (z, modes) in result.items()]
    show = min(show, truth.shape[0])
    fig, axes = plt.subplots(show, 1, figsize=(11, 0.55 * len(rows) * show + 1.2), squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        _draw_bars(ax, [(label, z[i], names) for label, z, names in rows], lengths[i], 0.04, 7)
        ax.set_ylabel(f"traj. {i}", fontsize=8)
    axes[-1, 0].set_xlabel("time step")
    legend = ", ".join(f"{chr(ord('A') + k)} = {name}" for k, name in enumerate(skills))
    fig.suptitle(f"{title} ({legend}; grey: no true skill holds > 50% of the skill's steps)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def arm_segmentation_figure(demos_path: Path, runs, out: Path, figure: str = "4.9", show: int = 4) -> Path:
    """Figure 4.9 (arm) or 5.3 (drinks): the labelled skills of arm demonstrations beside the runs' chosen
    segmentations, ``runs`` [(label, run directory)]; writes ``out/figure_4_9.png`` (or ``figure_5_3.png``),
    prints each run's Hamming distance, skills and reward ratio (and held-out figures, for a run made with
    ``--holdout``), and returns the figure's path."""
    import matplotlib.pyplot as plt
    import xarray as xr

    from npbrs.analysis.metrics import majority_labels
    from npbrs.io import load_demonstrations

    demos = load_demonstrations(demos_path)
    truth = demos["true_skill"].values
    skills = demos.attrs["skill_names"].split(",")
    meaning = dict(p.split("=") for p in demos.attrs["skill_meaning"].split(",")) \
        if "skill_meaning" in demos.attrs else {}
    rows = [("Hand-labelled" if figure == "5.3" else "Truth", truth,
             {k: (skills[k], k, 0) for k in range(len(skills))})]
    for label, run_dir in runs:
        with xr.open_dataset(Path(run_dir) / "segmentation.nc", engine="h5netcdf") as opened:
            seg = opened.load()
        z, mask = seg["z"].values, seg["mask"].values.astype(bool)
        labels = majority_labels(z, truth[:, : z.shape[1]], mask)
        names = {m: (name.replace(chr(ord("A") + s), skills[s]) if s is not None else name, s, r)
                 for m, (name, s, r) in mode_names(labels, np.where(mask, z, -1)).items()}
        rows.append((label, np.where(mask, z, -1), names))
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
        print(label, {k: summary.get(k) for k in ("hamming", "n_skills", "reward_ratio")}, heldout_record(summary))
    legend = ", ".join(f"{k} = {v}" for k, v in meaning.items()) or ", ".join(skills)
    title = f"Figure {figure}: {legend}; grey: no labelled skill holds > 50% of the skill's steps"
    path = out / f"{'figure_4_9' if figure == '4.9' else 'figure_5_3'}.png"

    lengths = demos["length"].values
    show = min(show, len(lengths))
    fig, axes = plt.subplots(show, 1, figsize=(12, 0.5 * len(rows) * show + 1.3), squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        _draw_bars(ax, [(label, z[i], names) for label, z, names in rows], lengths[i], 0.025, 6)
        drink = f" ({demos['drink'].values[i]})" if "drink" in demos else ""
        ax.set_title(f"demo {i}{drink}", fontsize=7, loc="left")
    axes[-1, 0].set_xlabel("time step")
    fig.suptitle(textwrap.fill(title, 160), fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")
    return path
