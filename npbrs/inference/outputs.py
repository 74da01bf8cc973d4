"""The outputs of a finished run: the chosen segmentation and the summary, written to the run directory.

The chosen segmentation is the thinned draw (pooled over chains, second half of the run) with least squared
distance between its co-assignment matrix and the posterior mean co-assignment (Dahl's least-squares
clustering), i.e. the draw closest to all the others in expected pairwise disagreement. The summary holds
what the draws say on their own; figures that need the truth or a simulator (Hamming distance, reward of
the replayed skills, held-out scores) are added by the evaluation stage (npbrs.analysis.stage).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from npbrs.inference import rundir
from npbrs.inference.checkpoint import Sampled
from npbrs.inference.record import MOVES, SCALAR_FIELDS
from npbrs.inference.metrics import count_skills, count_switches, least_squares_segmentation, z_convergence
from npbrs.inference.stationarity import moving_traces

__all__ = ["MOVES", "RunResults", "failed_chains_note", "still_moving_note", "write_outputs"]



class RunResults(NamedTuple):
    """Everything a finished run hands to its outputs.

    sampled : the chains' draws (npbrs.inference.checkpoint.Sampled), healthy chains only
    theta_names : the names of the emission's described parameters, in the order of ``sampled.theta_draws``
    mask : (trajectory, time) the emission's scored steps at the data's own length
    lengths : (trajectory,) the demonstrations' lengths (``observed_data``)
    stopped_by_time : the time limit ended the run before ``cfg.sweeps``
    compile_info : what compilation cost (summary's ``compile``), or None
    notes : warnings to report in the summary
    failures : [{"chain", "sweep"}] of chains that went non-finite and are left out
    healthy : indices of the chains in ``sampled`` among the run's chains
    """

    sampled: Sampled
    theta_names: list
    mask: np.ndarray
    lengths: np.ndarray
    stopped_by_time: bool
    compile_info: dict | None
    notes: tuple
    failures: list
    healthy: np.ndarray


def failed_chains_note(failures: list) -> str:
    """The summary's warning about the chains left out of the outputs."""
    return ("chain(s) went non-finite and were frozen, their draws left out of the outputs: "
            + ", ".join(f"chain {f['chain']} at sweep {f['sweep']}" for f in failures))


def still_moving_note(stationarity: dict) -> str:
    """The summary's warning about label-invariant traces still moving at the end (npbrs.inference.stationarity)."""
    return (f"the run ended while {', '.join(stationarity['moving'])} were still moving (the means of the first and "
            f"second half of the kept draws differ by more than {stationarity['threshold']:g} Monte Carlo standard "
            "errors): its draws are not yet from the stationary distribution; continue it (npbrs run --resume RUN "
            "--sweeps N) or run longer")


def write_outputs(out: Path, cfg, emission, results: RunResults) -> dict:
    """Write draws.nc, z_draws.nc and segmentation.nc, then summary.json; returns the summary."""
    s, mask = results.sampled, results.mask
    records, z_draws, names = s.records, s.z_draws, results.theta_names
    posterior = {k: records[k] for k in SCALAR_FIELDS}
    posterior["log_likelihood"] = records["seq_log_lik"].sum(-1)
    if "hamming" in records:
        posterior["hamming"] = records["hamming"]
    stats = {k[5:]: records[k] for k in records if k.startswith("info_")}
    stats["elapsed_s"] = records["elapsed_s"]
    rundir.write_draws(out, rundir.to_datatree(posterior, stats, records["seq_log_lik"], results.lengths,
                                               cfg.emission))
    rundir.write_z_draws(out, rundir.z_draws_dataset(z_draws, mask, names, s.theta_draws, cfg.z_thin,
                                                     emission.time_offset))

    # the chosen segmentation: least-squares (Dahl) draw among the second half of the thinned draws
    M = z_draws.shape[1]
    second = z_draws[:, M // 2 :]
    pool = second.reshape((-1,) + mask.shape)
    rng = np.random.default_rng(cfg.seed)
    best = least_squares_segmentation(list(pool), mask, max_steps=1500, rng=rng) if len(pool) > 1 else 0
    chain_best, draw_best = divmod(int(best), second.shape[1])
    z_best = pool[best]
    summary = _summary(cfg, emission, results, z_best, chain_best, M // 2 + draw_best)
    zc = z_convergence(second, mask, z_best, rng=np.random.default_rng(cfg.seed))
    summary["z_convergence"] = {  # over the second half of the thinned draws, against the chosen segmentation
        "draws_per_chain": zc["draws"],
        "co_assignment_distance_max": float(zc["distance"].max()),
        "co_assignment_distance": [[round(float(x), 6) for x in row] for row in zc["distance"]],
        "hamming_to_consensus_per_chain": [round(float(x), 6) for x in zc["hamming"].mean(1)],
        "n_skills_per_chain": [round(float(x), 3) for x in zc["n_skills"].mean(1)],
    }
    stationarity = moving_traces(posterior, summary["emission_mode"])
    if stationarity is not None:
        summary["stationarity"] = stationarity
    if results.compile_info is not None:
        summary["compile"] = results.compile_info
    if getattr(emission, "demonstrations_model", None) is not None:
        summary["demonstrations_model"] = emission.demonstrations_model
    if getattr(emission, "policy", None) == "planner":  # the depth the skills planned at (a model may choose it)
        summary["planner"] = {"horizon": int(emission.horizon), "discount": float(emission.discount)}
    theta_best = [arr[chain_best, min(M // 2 + draw_best, arr.shape[1] - 1)] for arr in s.theta_draws]
    rundir.write_segmentation(out, rundir.segmentation_dataset(z_best, mask, chain_best, int(M // 2 + draw_best),
                                                               emission.time_offset, names, theta_best))
    warnings_ = list(results.notes)
    if summary["saturated_births"]:
        warnings_.append(f"the truncation saturated: {summary['saturated_births']} births found all "
                         f"{cfg.num_modes} feature slots in use; rerun with a larger --num-modes")
    if stationarity is not None and stationarity["moving"]:
        warnings_.append(still_moving_note(stationarity))
    if results.failures:
        summary["failed_chains"] = results.failures
        summary["healthy_chains"] = [int(c) for c in results.healthy]
        summary["chosen_draw"]["chain"] = int(results.healthy[chain_best])
        warnings_.append(failed_chains_note(results.failures))
    if warnings_:
        summary["warning"] = "; ".join(warnings_)
    rundir.write_summary(out, summary)
    return summary


def _summary(cfg, emission, results: RunResults, z_best, chain_best: int, zdraw_best: int) -> dict:
    """The headline figures of the draws and of the chosen segmentation ``z_best``."""
    records, mask = results.sampled.records, results.mask
    stats = {k[5:]: records[k] for k in records if k.startswith("info_")}
    final_lj = records["log_joint"][:, -1]
    return {
        "sweeps": int(results.sampled.sweeps),
        "wall_s": float(round(results.sampled.wall, 3)),
        "chains": int(cfg.chains),
        "emission": cfg.emission,
        # how the skills' parameters were updated: MAP point fits (map), MALA draws (sample) or conditional
        # draws (exact); the diagnostics leave the log joint out of a map run's verdict (npbrs.analysis.diagnostics)
        "emission_mode": ("exact" if not hasattr(emission, "mode") else
                          "sample" if getattr(emission, "exact_update", False) else "map"),
        "init_spread": cfg.init_spread,
        # the floats the chains ran in: float64 from the command line (npbrs._jaxsetup); the Python API runs in
        # the precision the caller set (JAX's default is float32)
        "precision": str(jnp.result_type(float)),
        "stopped_by_time_limit": bool(results.stopped_by_time),
        "log_joint": float(np.mean(final_lj)),
        "log_joint_per_chain": [float(x) for x in final_lj],
        "best_log_joint": float(np.max(records["log_joint"])),
        "n_skills": int(count_skills(z_best, mask)),
        "n_features": int(records["n_features"][chain_best, -1]),
        "switches_per_trajectory": float(np.mean(count_switches(z_best, mask))),
        "chosen_draw": {"chain": chain_best, "zdraw": int(zdraw_best)},
        "saturated_births": int(records["info_saturated"].sum()),
        "acceptance": {
            mv: float(stats[f"{mv}_accepted"].sum() / max(stats[f"{mv}_tried"].sum(), 1)) for mv in MOVES
        },
    }
