"""Judging whether a run's chains converged (the run directory is read by :mod:`npbrs.inference.rundir`).

Labels switch freely between chains (and within one), so convergence is judged only on label-invariant
quantities recorded every sweep in ``draws.nc``: the log joint density, the log likelihood with z summed
out, the number of active features and of used skills, the hyperparameters alpha, gamma, kappa, and the
Hamming distance to the true segmentation when it is known.

For each quantity, after discarding a burn-in (by default the first half of every chain, the convention of
Gelman et al. and of Stan's warm-up), :func:`diagnose` computes with ArviZ

- the rank-normalised split R-hat (Vehtari et al. 2021), which compares the chains with each other and
  with their own halves: near 1 when all of them sample the same distribution;
- the bulk and tail effective sample sizes (ESS), how many independent draws the autocorrelated chains are
  worth for the centre and for the 5% / 95% quantiles of the distribution;
- the Monte Carlo standard error (MCSE) of the posterior mean;

and says in words what they mean. A quantity is *well sampled* when both ESS are >= ``ess_min`` (default
100) and *agrees* when its R-hat is at most the larger of ``rhat_max`` (default 1.01, Vehtari et al.'s) and
:func:`npbrs.analysis.rhat_bound.rhat_noise`: what converged chains exceed with probability
``rhat_noise_level`` (0.005) at the quantity's effective draws. Vehtari et al.'s 1.01 presumes four chains
and an ESS above 400: two converged chains of 150 kept draws (106 effective) exceeded it for 56% of
quantities, so all eight quantities of a run would pass together in 0.2% of runs
(docs/results/rhat_calibration.md). A quantity that never moves is judged directly: constant at the same value
in every chain agrees (R-hat is undefined there), constant at different values per chain is the clearest
possible disagreement.

The segmentation z itself is judged from the thinned draws of ``z_draws.nc`` after the burn-in
(:func:`npbrs.inference.metrics.z_convergence`), with measures that need no label alignment between chains:

- the co-assignment matrix of every chain (how often each pair of steps shares a skill) and the distance
  between the chains' matrices, the mean absolute difference over pairs of steps (one minus the Rand index
  for single segmentations); z *agrees* across two chains when their distance exceeds the chains' own Monte
  Carlo noise (the mean distance between the first and second half of each one's draws) by at most
  ``coassign_max`` (default 0.02: 2% of the pairs);
- ``hamming_to_consensus`` per draw: the Hamming distance of every kept draw to the run's chosen (Dahl
  least-squares) segmentation, a scalar per draw judged like the quantities above (R-hat, ESS), except that
  chains whose mean distances to the consensus are all within ``hamming_tol`` (default 0.02) agree even
  when each is stuck at its own tiny value (a map run's z stops moving);
- the number of skills per chain.

Which quantities the verdict uses depends on how the run updated the skills' parameters (``Diagnostics.mode``,
from summary.json's ``emission_mode``): exact conditional draws (``ar``, ``subgoal``: "exact") or MALA draws
(``mode = "sample"`` of irl and rhirl: "sample") make the chain a posterior sampler, and every quantity
counts. MAP point fits (``mode = "map"``, the default of irl and rhirl, and the ``single`` emission) keep
sharpening after z has stopped moving, so the log joint and the log likelihood rise without converging (4,500
nats over 30 quadcopter sweeps after z was stable): their R-hat is reported and left out of the verdict, which
then rests on z (co-assignment, Hamming to the consensus, skills, features) and the hyperparameters.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.analysis.rhat_bound import RHAT_NOISE_LEVEL, rhat_noise
from npbrs.errors import ConfigError, InputError
from npbrs.inference.record import LABEL_INVARIANT, MOVES, THETA_DEPENDENT  # the record's names (re-exported)
from npbrs.inference.rundir import Run, load_run  # the run directory's reader (re-exported: users load runs here)

__all__ = [
    "LABEL_INVARIANT",
    "MOVES",
    "Run",
    "load_run",
    "QuantityDiagnostics",
    "MoveAcceptance",
    "Diagnostics",
    "diagnose",
    "default_burn_in",
    "ZConvergence",
    "THETA_DEPENDENT",
    "run_mode",
    "rhat_noise",
    "RHAT_NOISE_LEVEL",
]

#: fewer kept draws per chain than this leave R-hat and ESS undefined
MIN_DRAWS = 4


@dataclass(frozen=True)
class QuantityDiagnostics:
    """Convergence figures of one label-invariant quantity over the kept draws of all chains.

    ``rhat``, ``ess_bulk``, ``ess_tail``, ``mcse_mean`` are None where undefined (one chain for R-hat, a
    constant quantity, too few draws). ``rhat_bound`` is the R-hat above which the chains disagree: the larger
    of ``rhat_max`` and :func:`rhat_noise` at the sum of the chains' own bulk ESS (each chain alone). ``ok`` is
    True (agrees, well sampled), False (disagrees or too few effective draws) or None (cannot tell).
    ``status`` is one word for tables: agree, constant, disagree, low-ess, one-chain, too-few-draws or
    undefined; ``verdict`` says it in a sentence.
    """

    name: str
    mean: float
    sd: float
    rhat: float | None
    ess_bulk: float | None
    ess_tail: float | None
    mcse_mean: float | None
    ok: bool | None
    verdict: str
    status: str
    rhat_bound: float | None = None  # the R-hat above which the chains disagree (rhat_max or rhat_noise)

    @property
    def disagrees(self) -> bool:
        """The chains sample visibly different distributions of this quantity."""
        return self.status == "disagree"


@dataclass(frozen=True)
class MoveAcceptance:
    """Accepted / tried proposals of one move over the kept sweeps (``rate`` None when never tried)."""

    move: str
    tried: int
    accepted: int
    rate: float | None
    rate_per_chain: tuple


@dataclass(frozen=True)
class ZConvergence:
    """Convergence of the segmentation z across chains (module docstring), over the kept thinned draws.

    ``distance`` (C x C nested tuples) is the co-assignment distance between chains, ``within`` (C,) the
    distance between the halves of each chain's draws, ``hamming`` (C,) and ``n_skills`` (C,) per-chain means
    of the Hamming distance to the consensus segmentation and of the skills used. ``status`` is agree,
    disagree or one-chain; ``ok`` True, False or None.
    """

    chains: int
    draws: int
    distance: tuple
    max_distance: float
    within: tuple
    hamming: tuple
    n_skills: tuple
    coassign_max: float
    ok: bool | None
    status: str
    verdict: str


@dataclass(frozen=True)
class Diagnostics:
    """What :func:`diagnose` found: per quantity, per move, and an overall verdict in words.

    ``mode`` is how the run updated the skills' parameters (map, sample or exact; see the module docstring),
    ``verdict_uses`` the quantities (and ``z_co_assignment``) the overall verdict rests on, ``z`` the
    convergence of z (None without z draws, e.g. for a bare DataTree)."""

    chains: int
    draws: int
    burn_in: int
    quantities: tuple
    acceptance: tuple
    verdict: str
    ok: bool | None
    rhat_max: float
    ess_min: float
    saturated: int = 0
    notes: tuple = field(default_factory=tuple)
    mode: str = "exact"
    verdict_uses: tuple = ()
    z: ZConvergence | None = None
    rhat_noise_level: float | None = RHAT_NOISE_LEVEL

    @property
    def point_fit(self) -> bool:
        """The skills' parameters were MAP point fits: the log joint is no convergence measure."""
        return self.mode == "map"

    def table(self) -> list[dict]:
        """One row per quantity: name, mean, sd, rhat, rhat_bound, ess_bulk, ess_tail, mcse_mean, status and
        verdict."""
        return [dict(quantity=q.name, mean=q.mean, sd=q.sd, rhat=q.rhat, rhat_bound=q.rhat_bound,
                     ess_bulk=q.ess_bulk, ess_tail=q.ess_tail, mcse_mean=q.mcse_mean, status=q.status,
                     verdict=q.verdict)
                for q in self.quantities]


def default_burn_in(num_draws: int) -> int:
    """The default burn-in: the first half of every chain's sweeps."""
    return num_draws // 2


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _diagnose_quantity(name: str, values: xr.DataArray, rhat_max: float, ess_min: float,
                       noise_level: float | None = RHAT_NOISE_LEVEL) -> QuantityDiagnostics:
    """Diagnostics of one (chain, draw) quantity."""
    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az

    arr = np.asarray(values.values, dtype=np.float64)
    chains, draws = arr.shape
    mean, sd = float(np.mean(arr)), float(np.std(arr))
    if not np.all(np.isfinite(arr)):
        return QuantityDiagnostics(name, mean, sd, None, None, None, None, False,
                                   f"{name} has non-finite values: the sampler diverged", "disagree")
    if draws < MIN_DRAWS:
        return QuantityDiagnostics(name, mean, sd, None, None, None, None, None,
                                   f"too few draws after burn-in ({draws} per chain): run longer", "too-few-draws")
    per_chain_constant = np.all(arr == arr[:, :1], axis=1)
    if per_chain_constant.all():
        if np.all(arr == arr[0, 0]):
            return QuantityDiagnostics(name, mean, 0.0, None, None, None, 0.0, True,
                                       f"constant at {_fmt(arr[0, 0])} in every chain", "constant")
        stuck = ", ".join(_fmt(v) for v in arr[:, 0])
        return QuantityDiagnostics(name, mean, sd, None, None, None, None, False,
                                   f"chains disagree on {name} (each chain stuck at its own value: {stuck}): "
                                   "run longer or more chains", "disagree")
    values = values.astype(np.float64)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # degenerate chains give nan, judged below
        rhat = _finite_or_none(az.rhat(values)) if chains > 1 else None
        ess_bulk = _finite_or_none(az.ess(values, method="bulk"))
        ess_tail = _finite_or_none(az.ess(values, method="tail"))
        mcse = _finite_or_none(az.mcse(values, method="mean"))
    if chains > 1 and rhat is None:
        return QuantityDiagnostics(name, mean, sd, None, ess_bulk, ess_tail, mcse, None,
                                   f"R-hat of {name} is not computable (a chain barely moves): run longer",
                                   "undefined")
    bound = rhat_max
    if chains > 1 and noise_level is not None:
        # the chains' own effective draws, each chain alone: the pooled ESS shrinks when the chains' means
        # differ, which would loosen the bound exactly where the chains disagree
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            own = [_finite_or_none(az.ess(values[c:c + 1], method="bulk")) for c in range(chains)]
        # a chain constant on its own has no ESS of its own: then the pooled one
        effective = sum(own) if all(e is not None for e in own) else ess_bulk
        if effective is not None:
            bound = max(rhat_max, rhat_noise(effective, chains, noise_level))
    if rhat is not None and rhat > bound:
        return QuantityDiagnostics(name, mean, sd, rhat, ess_bulk, ess_tail, mcse, False,
                                   f"chains disagree on {name} (R-hat {rhat:.3f}, above {bound:.3f}): run longer "
                                   "or more chains", "disagree", bound)
    within = "" if rhat is None or rhat <= rhat_max else (
        f" (R-hat {rhat:.3f}: within the {bound:.3f} that converged chains of these effective draws reach "
        "by chance)")
    low = [f"{kind} ESS " + ("n/a" if ess is None else f"{ess:.0f}")
           for kind, ess in (("bulk", ess_bulk), ("tail", ess_tail)) if ess is None or ess < ess_min]
    if chains == 1:
        verdict = "only one chain: R-hat not available"
        if low:
            verdict += f"; few effective draws ({', '.join(low)}): run longer"
        return QuantityDiagnostics(name, mean, sd, None, ess_bulk, ess_tail, mcse, None, verdict, "one-chain")
    if low:
        return QuantityDiagnostics(name, mean, sd, rhat, ess_bulk, ess_tail, mcse, False,
                                   f"chains agree on {name}{within}, but few effective draws ({', '.join(low)}): "
                                   "run longer", "low-ess", bound)
    return QuantityDiagnostics(name, mean, sd, rhat, ess_bulk, ess_tail, mcse, True, "chains agree" + within,
                               "agree", bound)


def _acceptance(stats: xr.Dataset) -> tuple:
    out = []
    for move in MOVES:
        acc, tried = f"{move}_accepted", f"{move}_tried"
        if acc not in stats or tried not in stats:
            continue
        a = np.asarray(stats[acc].values, dtype=np.int64)
        t = np.asarray(stats[tried].values, dtype=np.int64)
        per_chain = tuple(float(ai / ti) if ti else None for ai, ti in zip(a.sum(1), t.sum(1)))
        total_t, total_a = int(t.sum()), int(a.sum())
        out.append(MoveAcceptance(move, total_t, total_a, total_a / total_t if total_t else None, per_chain))
    return tuple(out)


def run_mode(run) -> str:
    """How the run updated the skills' parameters: "map" (point fits), "sample" (MALA draws) or "exact"
    (draws from the conditional): summary.json's ``emission_mode``, else read from the configuration."""
    summary = run.summary if isinstance(run, Run) else {}
    if summary.get("emission_mode") in ("map", "sample", "exact"):
        return summary["emission_mode"]
    from npbrs.inference.emissions import EMISSIONS

    config = run.config if isinstance(run, Run) else {}
    kind = EMISSIONS.get(config.get("emission", ""))
    update = "exact" if kind is None else kind.update_mode
    if update == "option":  # the emission's ``mode`` option chooses between MAP fits and MALA draws
        return str((config.get("emission_options") or {}).get("mode", "map"))
    return update


def _kept_z(run: Run, burn_in: int) -> np.ndarray:
    """The thinned z draws after the burn-in, per chain: (C, S, N, T) (the last draw when none is later)."""
    z = np.asarray(run.z_draws["z"].values)
    thin = int(run.z_draws.attrs.get("z_thin", 1))
    keep = [j for j in range(z.shape[1]) if (j + 1) * thin > burn_in] or [z.shape[1] - 1]
    return z[:, keep].astype(np.int64)


def _z_convergence(run: Run, burn_in: int, rhat_max: float, ess_min: float, coassign_max: float,
                   hamming_tol: float, noise_level: float | None = RHAT_NOISE_LEVEL):
    """(ZConvergence, QuantityDiagnostics of hamming_to_consensus) of a run with z draws."""
    from npbrs.inference.metrics import z_convergence

    z = _kept_z(run, burn_in)
    mask = np.asarray(run.z_draws["mask"].values, dtype=bool)
    consensus = np.asarray(run.segmentation["z"].values).astype(np.int64)
    if consensus.shape != mask.shape:  # a segmentation of another shape: judge against the last pooled draw
        consensus = z[0, -1]
    zc = z_convergence(z, mask, consensus)
    C = z.shape[0]
    D = zc["distance"]
    max_d = float(D.max()) if C > 1 else 0.0
    ham = zc["hamming"].mean(1)
    # the excess of each pair's distance over the chains' own Monte Carlo noise (their halves' distance)
    within = np.nan_to_num(zc["within"], nan=0.0)
    excess = D - (within[:, None] + within[None, :]) / 2
    np.fill_diagonal(excess, 0.0)
    if C == 1:
        ok, status, verdict = None, "one-chain", "only one chain: no distance between chains"
    elif excess.max() > coassign_max:
        a, b = np.unravel_index(np.argmax(excess), excess.shape)
        ok, status = False, "disagree"
        verdict = (f"chains disagree on z: chains {a} and {b} put {D[a, b]:.1%} of the pairs of steps together "
                   f"differently ({excess[a, b]:.1%} more than their own halves differ; at most "
                   f"{coassign_max:.0%} agrees): run longer or more chains")
    else:
        ok, status = True, "agree"
        verdict = f"chains agree on z (co-assignment distance at most {max_d:.3f})"
    summary = ZConvergence(C, int(zc["draws"]), tuple(tuple(float(x) for x in row) for row in D), max_d,
                           tuple(float(x) for x in zc["within"]), tuple(float(x) for x in ham),
                           tuple(float(x) for x in zc["n_skills"].mean(1)), coassign_max, ok, status, verdict)
    values = xr.DataArray(zc["hamming"], dims=("chain", "draw"))
    # z is thinned, so its ESS is shown and not required (n_skills, every sweep, carries z's ESS)
    q = _diagnose_quantity("hamming_to_consensus", values, rhat_max, 0.0, noise_level)
    if q.status == "disagree" and np.all(np.isfinite(ham)) and ham.max() <= hamming_tol:
        q = dataclasses.replace(q, ok=True, status="agree",
                                verdict=f"every chain within {hamming_tol:.0%} of the consensus segmentation "
                                        f"on average (R-hat " + ("n/a" if q.rhat is None else f"{q.rhat:.2f}")
                                        + " measures differences too small to matter)")
    return summary, q


def diagnose(run, burn_in: int | None = None, rhat_max: float = 1.01, ess_min: float = 100.0,
             coassign_max: float = 0.02, hamming_tol: float = 0.02,
             rhat_noise_level: float | None = RHAT_NOISE_LEVEL) -> Diagnostics:
    """Convergence diagnostics of a run's label-invariant quantities and of z across its chains (module
    docstring).

    Parameters
    ----------
    run : Run, xarray.DataTree, or a run directory path
        The run (or its ``draws.nc`` DataTree).
    burn_in : int, optional
        Sweeps discarded at the start of every chain; default :func:`default_burn_in` (the first half).
    rhat_max : float
        R-hat up to which chains always count as agreeing.
    rhat_noise_level : float, optional
        A quantity's chains also agree up to :func:`rhat_noise` at this level and the sum of the chains' own
        bulk ESS (None: at most ``rhat_max``, the fixed threshold alone).
    ess_min : float
        Smallest bulk and tail ESS at which a quantity counts as well sampled.
    coassign_max : float
        Largest co-assignment distance between two chains at which they agree on z.
    hamming_tol : float
        Chains whose mean Hamming distances to the consensus are all at most this agree on it whatever its
        R-hat.

    Returns
    -------
    Diagnostics
    """
    if isinstance(run, (str, Path)):
        run = load_run(run)
    draws_tree = run.draws if isinstance(run, Run) else run
    if not isinstance(draws_tree, xr.DataTree) or "posterior" not in draws_tree.children:
        raise InputError("diagnose needs a run (load_run) or a DataTree with a posterior group")
    posterior = draws_tree.posterior.to_dataset()
    chains, draws = int(posterior.sizes["chain"]), int(posterior.sizes["draw"])
    if burn_in is None:
        burn_in = default_burn_in(draws)
    if not 0 <= burn_in < draws:
        raise ConfigError(f"burn-in must be in [0, {draws}) sweeps for a run of {draws} sweeps, got {burn_in}")
    kept = posterior.isel(draw=slice(burn_in, None))
    quantities = tuple(_diagnose_quantity(name, kept[name], rhat_max, ess_min, rhat_noise_level)
                       for name in LABEL_INVARIANT if name in kept)
    acceptance, saturated = (), 0
    if "sample_stats" in draws_tree.children:
        stats = draws_tree.sample_stats.to_dataset().isel(draw=slice(burn_in, None))
        acceptance = _acceptance(stats)
        if "saturated" in stats:
            saturated = int(np.asarray(stats["saturated"].values).sum())
    zconv = None
    if isinstance(run, Run) and "z" in run.z_draws and run.z_draws.sizes.get("zdraw", 0) > 0:
        zconv, q = _z_convergence(run, burn_in, rhat_max, ess_min, coassign_max, hamming_tol, rhat_noise_level)
        quantities = quantities + (q,)
    mode = run_mode(run)
    judged = tuple(q for q in quantities if not (mode == "map" and q.name in THETA_DEPENDENT))
    verdict, ok = _overall(judged, chains, zconv)
    uses = tuple(q.name for q in judged) + (("z_co_assignment",) if zconv is not None else ())
    notes = []
    if saturated:
        notes.append(f"{saturated} births after the burn-in found every feature slot in use: the truncation "
                     "saturated; rerun with a larger --num-modes")
    return Diagnostics(chains, draws, int(burn_in), quantities, acceptance, verdict, ok, rhat_max, ess_min,
                       saturated, tuple(notes), mode, uses, zconv, rhat_noise_level)


def _overall(quantities, chains: int, z: ZConvergence | None = None) -> tuple[str, bool | None]:
    """The overall verdict in words and whether the run can be trusted (None: cannot tell), from the judged
    quantities and the chains' co-assignment distance."""
    bad = [q for q in quantities if q.disagrees]
    parts = [f"{q.name} (R-hat {q.rhat:.3f}" + ("" if q.rhat_bound is None else f" > {q.rhat_bound:.3f}") + ")"
             if q.rhat is not None else
             f"{q.name} (non-finite values)" if "non-finite" in q.verdict else
             f"{q.name} (stuck at a different value in each chain)" for q in bad]
    if z is not None and z.status == "disagree":
        parts.append(f"z (co-assignment distance {z.max_distance:.3f} between chains)")
    if parts:
        return f"chains disagree on {', '.join(parts)}: run longer or more chains", False
    if any(q.status == "too-few-draws" for q in quantities):
        return next(q.verdict for q in quantities if q.status == "too-few-draws"), None
    low = [q.name for q in quantities if q.status == "low-ess" or (q.status == "one-chain" and "few" in q.verdict)]
    if chains == 1:
        verdict = "only one chain: R-hat not available; run 2 or more chains (--chains) to check convergence"
        if low:
            verdict += f"; few effective draws of {', '.join(low)}: run longer"
        return verdict, None
    if low:
        return f"chains agree, but few effective draws of {', '.join(low)}: run longer", False
    if any(q.ok is None for q in quantities):
        return "chains agree where it can be judged; " + "; ".join(q.verdict for q in quantities if q.ok is None), None
    return "chains agree", True
