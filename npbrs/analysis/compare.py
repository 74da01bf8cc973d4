"""Comparing runs of different variants (emissions, options, seeds) on the same demonstrations.

:func:`compare_runs` gives two answers.

1. The thesis's table (Tables 3.1 and 3.2): per run, the reward per trajectory earned by replaying the
   inferred skills under the true rewards, the skill switches per trajectory and the number of skills found
   (:mod:`npbrs.analysis.evaluate`), the Hamming distance to the true segmentation when it is known, the
   convergence verdict (on what is valid for the run's mode, :func:`npbrs.analysis.diagnostics.diagnose`), the
   largest co-assignment distance between chains, the worst chain's Hamming distance to the consensus
   segmentation, the mode of the parameter updates (map, sample, exact), the wall time and the emission; an ``Expert`` column holds the experts' own figures when the truth is known; the
   held-out figures of runs evaluated on held-out demonstrations (``npbrs evaluate``, summary's ``heldout``).
2. A predictive comparison: PSIS-LOO over *sequences* (``az.loo`` on each run's ``log_likelihood`` group
   after the burn-in, ``az.compare`` across runs), with its caveats written out in
   :attr:`LooComparison.caveats` and in the Markdown (:func:`to_markdown`).

Runs must segment the same demonstrations: the same ``demos`` file of ``config.json`` (the same path, or
files with identical content) and the same sequence lengths in ``observed_data``; anything else is refused.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from npbrs.analysis.diagnostics import Run, default_burn_in, diagnose, load_run
from npbrs.errors import ConfigError, InputError

__all__ = ["LOO_MIN_DRAWS", "LooComparison", "compare_runs", "to_markdown", "write_comparison"]

#: what an emission's likelihood is a density of (its class's ``observes``): runs compare predictively only
#: within one kind
_OBSERVES = {"actions": "actions given states", "states": "continuous states"}

#: PSIS fits a generalised Pareto tail to the largest fifth of the importance ratios, which needs 5 of them
LOO_MIN_DRAWS = 25

_ROWS = ("Reward per trajectory", "Reward ratio", "Skill switches per trajectory", "Skills found",
         "Hamming distance", "Convergence", "z co-assignment distance between chains (max)",
         "Hamming to consensus (worst chain)", "Parameter updates", "Wall time (s)", "Sweeps x chains", "Emission")
#: held-out figures of summary.json's ``heldout`` (npbrs.analysis.heldout), as rows: (key, row name)
_HELDOUT_ROWS = (("action_log_lik_per_step", "Held-out action log-lik per step"),
                 ("action_accuracy", "Held-out action accuracy"),
                 ("state_log_density_per_step", "Held-out log density per step (ar)"),
                 ("hamming", "Held-out Hamming distance"),
                 ("change_point_f1", "Held-out change-point F1"))


@dataclass(frozen=True)
class LooComparison:
    """PSIS-LOO over sequences of every run and their comparison.

    Attributes
    ----------
    per_run : pandas.DataFrame
        One row per run: elpd_loo, se, p_loo, sequences, draws, max_pareto_k, bad_k (sequences with
        k above the sample-size threshold good_k), unfit_k (sequences whose tail fit failed, k = nan), good_k.
    compared : pandas.DataFrame or None
        ``az.compare`` of the runs (rank, elpd_diff, dse, weight, ...); None when the runs' likelihoods
        are of different observations and cannot be compared, or a run has too few draws for PSIS
        (fewer than :data:`LOO_MIN_DRAWS`; its row in ``per_run`` is then empty).
    warnings : tuple of str
        The warnings ArviZ raised, by run.
    caveats : tuple of str
        What the numbers do and do not mean here.
    """

    per_run: pd.DataFrame
    compared: pd.DataFrame | None
    warnings: tuple
    caveats: tuple


def _demos_identity(run: Run) -> tuple[str, Path | None]:
    demos = str(run.config.get("demos") or "")
    path = Path(demos)
    return demos, (path.resolve() if demos and path.is_file() else None)


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check_same_demonstrations(runs: list[Run]) -> None:
    """InputError unless every run segmented the same demonstrations (module docstring)."""
    first_name, first_path = _demos_identity(runs[0])
    first_len = np.asarray(runs[0].draws.observed_data["length"].values)
    for run in runs[1:]:
        name, path = _demos_identity(run)
        same = name == first_name or (path is not None and first_path is not None
                                      and (path == first_path or _digest(path) == _digest(first_path)))
        if not same:
            raise InputError(f"{runs[0].path} and {run.path} segment different demonstrations ({first_name} vs "
                             f"{name}); compare only runs on the same demonstrations file")
        lengths = np.asarray(run.draws.observed_data["length"].values)
        if lengths.shape != first_len.shape or not np.array_equal(lengths, first_len):
            raise InputError(f"{runs[0].path} and {run.path} name the same demonstrations file {name} but saw "
                             f"different sequences ({first_len.size} vs {lengths.size} sequences, lengths "
                             f"{first_len.tolist()[:6]} vs {lengths.tolist()[:6]}...): the file changed between "
                             "the runs; rerun them on one version")


def _observes(run: Run) -> str:
    """What the run's likelihood is a density of (the emission's name when npbrs does not know it)."""
    from npbrs.inference.emissions import EMISSIONS

    kind = EMISSIONS.get(run.emission)
    return run.emission if kind is None else _OBSERVES[kind.observes]


def _names(runs: list[Run]) -> list[str]:
    names = [r.name for r in runs]
    if len(set(names)) == len(names):
        return names
    return [str(r.path) for r in runs]


def _table(runs: list[Run], names: list[str], diagnostics: list) -> pd.DataFrame:
    columns = {}
    with_truth = [r.summary for r in runs if "expert_reward_per_trajectory" in r.summary
                  or "true_skills" in r.summary]
    if with_truth:
        s = with_truth[0]
        columns["Expert" if "Expert" not in names else "Expert (truth)"] = [s.get("expert_reward_per_trajectory"), 1.0 if "expert_reward_per_trajectory" in s
                             else None, s.get("true_switches_per_trajectory"), s.get("true_skills"), 0.0,
                             None, None, None, None, None, None, "true segmentation"] + [None] * len(_HELDOUT_ROWS)
    for run, name, diag in zip(runs, names, diagnostics):
        s = run.summary
        # the verdict on what is valid for the run's mode (a map run's log joint is left out, see diagnose)
        verdict = ("chains disagree" if diag.verdict.startswith("chains disagree") else
                   {True: "chains agree", False: "few effective draws", None: "not judged"}[diag.ok])
        z = diag.z
        columns[name] = [s.get("inferred_reward_per_trajectory"), s.get("reward_ratio"),
                         s.get("switches_per_trajectory"), s.get("skills_found", s.get("n_skills")),
                         s.get("hamming"), verdict, None if z is None or z.chains < 2 else z.max_distance,
                         None if z is None else max(z.hamming), diag.mode, s.get("wall_s"),
                         f"{s.get('sweeps', run.num_draws)} x {run.num_chains}", run.emission]
        heldout = s.get("heldout") if isinstance(s.get("heldout"), dict) else {}
        columns[name] += [heldout.get(key) for key, _ in _HELDOUT_ROWS]
    table = pd.DataFrame(columns, index=list(_ROWS) + [row for _, row in _HELDOUT_ROWS], dtype=object)
    return table[table[names].notna().any(axis=1)]  # rows no run has (rewards of non-simulated data) are left out


def _loo(runs: list[Run], names: list[str], burn_in: int | None) -> LooComparison:
    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az

    rows, elpds, caught = [], {}, []
    for run, name in zip(runs, names):
        b = default_burn_in(run.num_draws) if burn_in is None else burn_in
        if not 0 <= b < run.num_draws:
            raise ConfigError(f"burn-in must be in [0, {run.num_draws}) for {run.path}, got {b}")
        tree = run.draws.isel(draw=slice(b, None))
        draws = run.num_chains * (run.num_draws - b)
        sequences = int(tree.log_likelihood.sizes["trajectory"])
        if draws < LOO_MIN_DRAWS:
            rows.append(dict(run=name, elpd_loo=None, se=None, p_loo=None, sequences=sequences, draws=draws,
                             max_pareto_k=None, bad_k=None, unfit_k=None, good_k=None))
            continue
        with warnings.catch_warnings(record=True) as got, np.errstate(all="ignore"):
            warnings.simplefilter("always")
            elpd = az.loo(tree, var_name="sequence", pointwise=True)
        for w in got:
            msg = str(w.message).split(". ")[0].strip().rstrip(".")
            if f"{name}: {msg}" not in caught:
                caught.append(f"{name}: {msg}")
        k = np.asarray(elpd.pareto_k.values if hasattr(elpd.pareto_k, "values") else elpd.pareto_k, dtype=float)
        good_k = float(elpd.good_k)
        elpds[name] = elpd
        finite = np.isfinite(k)
        rows.append(dict(run=name, elpd_loo=float(elpd.elpd), se=float(elpd.se), p_loo=float(elpd.p),
                         sequences=int(elpd.n_data_points), draws=int(elpd.n_samples),
                         max_pareto_k=float(k[finite].max()) if finite.any() else None,
                         bad_k=int(np.sum(k[finite] > good_k)), unfit_k=int(np.sum(~finite)), good_k=good_k))
    per_run = pd.DataFrame(rows).set_index("run")
    kinds = {(_observes(r), r.time_offset) for r in runs}
    compared = None
    if len(kinds) == 1 and len(elpds) == len(runs):
        with warnings.catch_warnings(record=True) as got, np.errstate(all="ignore"):
            warnings.simplefilter("always")
            compared = az.compare(elpds, round_to="none")
        caught += [f"compare: {str(w.message).split('. ')[0].strip().rstrip('.')}" for w in got]
    return LooComparison(per_run, compared, tuple(caught), tuple(_caveats(runs, per_run, kinds, burn_in)))


def _caveats(runs, per_run: pd.DataFrame, kinds, burn_in) -> list[str]:
    n = int(per_run["sequences"].iloc[0])
    out = [
        "The units are whole sequences (demonstrations): elpd_loo estimates how well a run predicts a held-out "
        "demonstration, not a held-out time step.",
        "The sequence log-likelihoods are log p(x_i | F_i, eta_i, theta) with the skill sequence z summed out "
        "(forward algorithm) given each sweep's sampled parameters, including the held-out sequence's own "
        "features F_i and transition weights eta_i, which were learned from it; so LOO here is optimistic, "
        "nearer a within-sample fit than a prediction for a new demonstration.",
        f"With only {n} sequences the estimate is noisy and its standard error unreliable; treat differences "
        "within a few dse (and any 'N < 100' flag) as no difference." if n < 100 else
        f"{n} sequences: enough units for the normal approximation of the differences.",
    ]
    short = per_run[per_run["elpd_loo"].isna()]
    if len(short):
        which = ", ".join(f"{name} ({int(r.draws)} draws)" for name, r in short.iterrows())
        out.append(f"Too few kept draws for PSIS-LOO in {which}: it needs at least {LOO_MIN_DRAWS} (chains x sweeps "
                   "after the burn-in); run longer or lower --burn-in. No comparison was made.")
    unfit = per_run[per_run["unfit_k"].fillna(0) > 0]
    if len(unfit):
        which = ", ".join(f"{name} ({int(r.unfit_k)} of {int(r.sequences)})" for name, r in unfit.iterrows())
        out.append(f"Pareto k could not be estimated for some sequences of {which}: the tail of the importance "
                   "ratios is too short or flat to fit, so nothing checks the importance sampling; run longer.")
    bad = per_run[per_run["bad_k"].fillna(0) > 0]
    if len(bad):
        which = ", ".join(f"{name} ({int(r.bad_k)} of {int(r.sequences)}, max k {r.max_pareto_k:.2f})"
                          for name, r in bad.iterrows())
        out.append(f"Pareto k above the threshold in {which}: importance sampling is unreliable for those "
                   "sequences (leaving one out moves the posterior far, as every sequence has its own features "
                   "and transition weights); only a refit without them (k-fold) gives a trustworthy elpd.")
    discarded = ("the first half of every chain discarded" if burn_in is None else
                 "no burn-in discarded" if burn_in == 0 else f"the first {burn_in} sweeps discarded")
    out.append(f"Only draws after the burn-in enter ({discarded}); short, autocorrelated chains make the "
               "estimates themselves Monte Carlo noisy.")
    if len(kinds) > 1:
        desc = "; ".join(f"{r.name}: {r.emission} ({_observes(r)}, from step "
                         f"{r.time_offset})" for r in runs)
        out.append(f"The runs' likelihoods are densities of different observations ({desc}), so their elpd are "
                   "not comparable and az.compare was not run.")
    return out


def compare_runs(run_dirs, burn_in: int | None = None) -> tuple[pd.DataFrame, LooComparison]:
    """The thesis-style table and the PSIS-LOO comparison of runs on the same demonstrations.

    Parameters
    ----------
    run_dirs : sequence of paths (or loaded Runs), at least two
    burn_in : int, optional
        Sweeps discarded per chain for the convergence verdicts and LOO (default: the first half).

    Returns
    -------
    table : pandas.DataFrame
        Rows: reward per trajectory, reward ratio, skill switches per trajectory, skills found, Hamming
        distance, convergence, wall time, sweeps x chains, emission; columns: ``Expert`` (when the truth is
        known) and one per run (named by its directory). Missing figures are None; a row no run has (the
        rewards, for demonstrations not simulated in a discrete domain) is left out.
    loo : LooComparison
    """
    runs = [r if isinstance(r, Run) else load_run(r) for r in run_dirs]
    if len(runs) < 2:
        raise ConfigError("compare needs at least two runs")
    _check_same_demonstrations(runs)
    names = _names(runs)
    diagnostics = [diagnose(r, burn_in=burn_in) for r in runs]
    return _table(runs, names, diagnostics), _loo(runs, names, burn_in)


def _cell(x) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "n/a"
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}" if abs(x) < 1 else f"{x:.4g}"
    return str(x).replace("|", "\\|")


def _markdown_table(df: pd.DataFrame, index_name: str = "") -> str:
    header = [index_name] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for idx, row in df.iterrows():
        lines.append("| " + " | ".join([_cell(idx)] + [_cell(v) for v in row.tolist()]) + " |")
    return "\n".join(lines)


def to_markdown(table: pd.DataFrame, loo: LooComparison, title: str = "Comparison of runs") -> str:
    """The comparison as Markdown: the thesis table, the LOO tables, ArviZ's warnings and the caveats."""
    parts = [f"# {title}", "", "Rewards and switches are averages per trajectory (the thesis's Tables 3.1, 3.2); "
             "the Expert column replays the true segmentation.", "", _markdown_table(table), "",
             "## Predictive comparison: PSIS-LOO over sequences", "", _markdown_table(loo.per_run, "run"), ""]
    if loo.compared is not None:
        cols = [c for c in ("rank", "elpd", "elpd_diff", "dse", "p", "weight", "diag_diff", "diag_elpd")
                if c in loo.compared.columns]
        parts += ["az.compare (stacking weights):", "", _markdown_table(loo.compared[cols], "run"), ""]
    if loo.warnings:
        parts += ["ArviZ warned:", ""] + [f"- {w}" for w in loo.warnings] + [""]
    parts += ["### Caveats", ""] + [f"- {c}" for c in loo.caveats] + [""]
    return "\n".join(parts)


def write_comparison(table: pd.DataFrame, loo: LooComparison, out) -> list[Path]:
    """Write ``out`` (Markdown), ``out`` with suffix .csv (the table) and .loo.csv (LOO per run); return them."""
    out = Path(out)
    paths = [out, out.with_suffix(".csv"), out.with_suffix(".loo.csv")]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(to_markdown(table, loo), encoding="utf-8")
        table.to_csv(paths[1], index_label="figure")
        loo.per_run.to_csv(paths[2])
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: could not write the comparison ({exc.strerror or exc})") from None
    return paths
