"""The evaluation stage of a run, and the run composed with it (``npbrs.run``, ``npbrs run``).

The driver (:mod:`npbrs.inference.run`) writes a run directory whose summary says what the draws say on
their own. :func:`evaluate_run` then reads the finished run and adds to ``summary.json``

- with true skills in the demonstrations: ``hamming`` (of the chosen segmentation, after the one-to-one
  Hungarian alignment), ``hamming_many_to_one`` (every inferred skill read as the true skill holding most of
  its steps, so splitting a true skill costs nothing: read it beside ``n_skills``), ``true_skills`` and
  ``true_switches_per_trajectory``;
- for demonstrations simulated in a domain npbrs knows: the replay figures of
  :func:`npbrs.analysis.evaluate.evaluate_segmentation` (``reward_ratio``, ``skill_labels``, ...);
- with ``holdout`` in the configuration: the held-out scores (:mod:`npbrs.analysis.heldout`), also in
  ``heldout.json``.

The draws are on disk before evaluation starts, and a failing evaluation is a warning in the summary
(``evaluation_error``, or ``heldout.error``), never a lost run. :func:`run` and :func:`resume` are the
driver's followed by this stage: what the command line and the Python API call.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from npbrs.errors import InputError, NpbrsError
from npbrs.inference import rundir
from npbrs.inference.config import RunConfig, read_config
from npbrs.inference.metrics import count_skills, count_switches, hamming_distance, hamming_many_to_one

__all__ = ["RunConfig", "evaluate_run", "resume", "run"]

#: summary keys the driver writes after its figures, which stay after the evaluation's
_TAIL = ("warning", "failed_chains", "healthy_chains")


def run(cfg: RunConfig, out, overwrite: bool = False, progress: bool = True) -> dict:
    """Run the chains of ``cfg`` into directory ``out`` (:func:`npbrs.inference.run.run_chains`), evaluate the
    run (:func:`evaluate_run`) and return its summary.

    The chains run in ``cfg.precision`` (float64 by default, as on the command line), whatever the calling
    process's JAX setting, which is restored afterwards."""
    from npbrs.inference.run import run_chains

    done = run_chains(cfg, out, overwrite=overwrite, progress=progress)
    return evaluate_run(out, cfg=cfg, emission=done.emission, demonstrations=done.demonstrations)


def resume(out, progress: bool = True, sweeps: int | None = None, drop_failed_chains: bool | None = None) -> dict:
    """Continue the run in ``out`` from its checkpoint with its saved configuration, then evaluate it
    (``sweeps`` and ``drop_failed_chains`` replace the saved values when given: a finished exact run that
    failed for a non-finite chain writes its healthy chains' outputs, without sampling again, with
    ``drop_failed_chains``)."""
    from npbrs.inference.run import resume_config, run_chains

    cfg = resume_config(out, sweeps, drop_failed_chains)
    done = run_chains(cfg, out, progress=progress, resume=True)
    return evaluate_run(out, cfg=cfg, emission=done.emission, demonstrations=done.demonstrations)


def evaluate_run(run_dir, *, cfg: RunConfig | None = None, emission=None, demonstrations=None) -> dict:
    """Add the evaluation's figures (module docstring) to the summary of the finished run in ``run_dir``.

    Parameters
    ----------
    run_dir : path
        A run directory the driver finished (``summary.json`` and ``segmentation.nc`` written).
    cfg : RunConfig, optional
        The run's configuration (default: its ``config.json``).
    emission, demonstrations : optional
        The run's emission and the demonstrations as it reads them, as the driver built them (default:
        built again from the configuration, as the driver does).

    Returns
    -------
    dict
        The summary, as written to ``summary.json``.
    """
    import jax

    run_dir = Path(run_dir)
    cfg = read_config(run_dir) if cfg is None else cfg
    summary = rundir.read_summary(run_dir)
    if summary is None:
        raise InputError(f"{run_dir}: not a finished run directory (missing summary.json); "
                         "run `npbrs run ... --out` into it, or `npbrs run --resume` an interrupted run")
    with jax.enable_x64(cfg.precision == "float64"):  # the precision the chains ran in
        if emission is None:
            emission, demonstrations = _rebuild(cfg)
        summary = _evaluate_segmentation(run_dir, summary, cfg, demonstrations, emission)
        rundir.write_summary(run_dir, summary)
        if cfg.holdout:
            summary = _evaluate_holdout(run_dir, cfg, emission, summary)
    return summary


def _rebuild(cfg: RunConfig):
    """(emission, demonstrations it reads), built from the configuration as the driver builds them."""
    from npbrs.inference import guards
    from npbrs.inference.emissions import demonstrations, prepare_data

    ds, _ = demonstrations(cfg)
    with guards.naming(cfg.demos):
        emission, ds, _, _ = prepare_data(cfg, ds)
    return emission, ds


def _evaluate_segmentation(run_dir: Path, summary: dict, cfg: RunConfig, ds, emission) -> dict:
    """The summary with the chosen segmentation's figures against the truth and of the replay."""
    seg = rundir.read_segmentation(run_dir)
    z_best = np.asarray(seg["z"].values)
    mask = np.asarray(seg["mask"].values, dtype=bool)
    figures, replaced, warnings_ = {}, {}, []
    if "true_skill" in ds:
        off = emission.time_offset
        truth = np.asarray(ds["true_skill"].values)[:, off : off + mask.shape[1]].astype(np.int64)
        figures["hamming"] = float(hamming_distance(z_best, truth, mask))
        figures["hamming_many_to_one"] = float(hamming_many_to_one(z_best, truth, mask))
        figures["true_skills"] = int(count_skills(truth, mask))
        figures["true_switches_per_trajectory"] = float(np.mean(count_switches(truth, mask)))
    try:
        for key, value in _extend_summary(cfg, ds, emission, seg, z_best, mask).items():
            (replaced if key in summary else figures)[key] = value
    except Exception as exc:  # noqa: BLE001 - the draws are written: a failed evaluation must not lose the run
        what = str(exc) if isinstance(exc, NpbrsError) else f"{type(exc).__name__}: {exc}"
        figures["evaluation_error"] = what
        warnings_.append(f"the evaluation of the segmentation failed, the draws and segmentation are written: {what}")
    head = {k: replaced.get(k, v) for k, v in summary.items() if k not in _TAIL}
    tail = {k: summary[k] for k in _TAIL if k in summary}
    out = {**head, **figures, **tail}
    for note in warnings_:
        _warn(out, note)
    return out


def _extend_summary(cfg: RunConfig, ds, emission, seg, z_best, mask) -> dict:
    """Figures of simulated domains (reward of the replayed inferred skills, see npbrs.analysis.evaluate)."""
    from npbrs.domains.demonstrations import has_simulated_domain

    if not has_simulated_domain(ds) or ("state_index" not in ds and emission.policy != "planner"):
        return {}
    from npbrs.analysis.evaluate import evaluate_segmentation

    from npbrs.inference.programs import restore

    names = sorted(v[len("theta_"):] for v in seg.data_vars if v.startswith("theta_"))
    theta = restore(emission, {name: np.asarray(seg[f"theta_{name}"].values) for name in names})
    return evaluate_segmentation(ds, emission, z_best, theta, mask)


def _warn(summary: dict, note: str) -> None:
    """Add ``note`` to the summary's warning, before the driver's note on failed chains (which stays last)."""
    from npbrs.inference.outputs import failed_chains_note

    parts = [summary["warning"]] if "warning" in summary else []
    last = failed_chains_note(summary["failed_chains"]) if "failed_chains" in summary else None
    if last is not None and parts and parts[0].endswith(last):
        before = parts[0][: -len(last)].removesuffix("; ")
        parts = ([before] if before else []) + [note, last]
    else:
        parts.append(note)
    summary["warning"] = "; ".join(parts)


def _evaluate_holdout(out: Path, cfg: RunConfig, emission, summary: dict) -> dict:
    """Score ``cfg.holdout`` with the finished run (npbrs.analysis.heldout), after every output of the run is
    written: a failure is recorded (``heldout.error``) and warned about, and the run stays complete."""
    from npbrs.analysis.heldout import evaluate_heldout

    try:
        summary["heldout"] = evaluate_heldout(out, cfg.holdout, emission=emission)
        return summary
    except NpbrsError as exc:
        message = str(exc)
    except Exception as exc:  # noqa: BLE001 - the run is complete; the evaluation beside it must not undo that
        message = f"{type(exc).__name__}: {exc}"
    summary["heldout"] = {"demos": cfg.holdout, "error": message}
    note = f"held-out evaluation of {cfg.holdout} failed: {message}"
    summary["warning"] = f"{summary['warning']}; {note}" if "warning" in summary else note
    try:
        rundir.write_heldout(out, summary["heldout"])
        rundir.write_summary(out, summary)
    except NpbrsError:
        pass  # the warning still reaches the caller
    return summary
