"""What the thesis scripts share: their command-line arguments, JAX's start, the figures of a table, runs
reused when unchanged, a table's calibration section (:mod:`npbrs.analysis.calibration`), and the
segmentation bars of Figures 3.4, 3.7, 4.3, 4.5, 4.7, 4.9 and 5.3.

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

__all__ = ["REPO", "RESULTS", "add_demonstration_arguments", "add_run_arguments", "arm_segmentation_figure",
           "calibrate", "calibration_section", "mode_names", "parse_options", "plot_segmentations",
           "read_calibration", "read_segmentation", "run_calibration", "run_or_reuse", "skill_colour",
           "start_jax", "stat", "thesis_reference", "value_runs", "write_calibration"]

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
    prints each run's Hamming distance, skills and reward ratio, and returns the figure's path."""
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
        print(label, {k: summary.get(k) for k in ("hamming", "n_skills", "reward_ratio")})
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
