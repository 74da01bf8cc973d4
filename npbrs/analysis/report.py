"""The report of a run: one self-contained HTML page (``npbrs report RUN``).

:func:`write_report` writes ``RUN/report/report.html`` (or ``out``) and, beside it in ``RUN/report/``, every
figure as a PNG. The page embeds the same figures as base64 PNG and its style inline, so it needs no other
file and loads nothing from the network: it can be mailed or archived on its own. It holds

- the run's headline figures (``summary.json``) and configuration;
- the convergence diagnostics of the label-invariant quantities after the burn-in, with a verdict per
  quantity and overall (:func:`npbrs.analysis.diagnostics.diagnose`), and the moves' acceptance rates;
- traces, rank plots, the chosen segmentation against the truth (when known), the posterior co-assignment
  of time steps, the skills' parameters and the acceptance rates (:mod:`npbrs.analysis.plots`).

:func:`summary_table` is the terminal version of the diagnostics (a rich Table) that the command prints.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from npbrs.analysis import plots
from npbrs.analysis.diagnostics import Diagnostics, Run, diagnose, load_run
from npbrs.errors import InputError, NpbrsError

__all__ = ["run_figures", "write_report", "summary_table", "mode_sentence"]

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1150px;
       color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ddd; padding-bottom: 0.2em; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.verdict { padding: 0.6em 1em; border-radius: 4px; font-weight: 600; margin: 0.8em 0; }
.ok { background: #e3f4e1; color: #1d5a1a; } .bad { background: #fbe3e1; color: #7a1c14; }
.unsure { background: #fdf3d8; color: #6b4e00; }
.note { color: #7a4f00; } figure { margin: 1.2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; } code { background: #f4f4f4; padding: 0 0.2em; }
"""

_CAPTIONS = {
    "trace": "Traces of the label-invariant quantities, one line per chain; the shaded sweeps are the burn-in. "
             "Chains that agree overlap after the burn-in.",
    "rank": "Rank plots: the kept draws of all chains ranked together, a histogram of each chain's ranks. "
            "Uniform bars (the dashed line) in every chain mean the chains sample the same distribution.",
    "segmentation": "The chosen segmentation (least-squares co-assignment draw). Above each inferred row, the "
                    "true skills; inferred skills matched to a true skill by the Hungarian alignment share its "
                    "colour, unmatched ones holding a true skill for more than half of their steps take a "
                    "lighter tint (primed names), the rest are grey.",
    "co_assignment": "Posterior probability that two time steps belong to the same skill, over the kept thinned "
                     "draws of all chains; white lines separate trajectories.",
    "skills": "Parameters of the skills the chosen segmentation uses.",
    "acceptance": "Acceptance rate of every move over the kept sweeps (bars: pooled; dots: per chain).",
}


def _kept_z_draws(run: Run, burn_in: int) -> np.ndarray:
    """The thinned z draws after the burn-in, pooled over chains: (S, N, T)."""
    z = np.asarray(run.z_draws["z"].values)
    thin = int(run.z_draws.attrs.get("z_thin", 1))
    keep = [j for j in range(z.shape[1]) if (j + 1) * thin > burn_in] or [z.shape[1] - 1]
    return z[:, keep].reshape((-1,) + z.shape[2:]).astype(np.int64)


def _skill_names(ds) -> list[str] | None:
    names = ds.attrs.get("skill_names") if ds is not None else None
    return [s.strip() for s in str(names).split(",")] if names else None


def _feature_names(ds, summary=None) -> list[str] | None:
    """The names of the reward features: the simulated domain's, or those of the model a run learned from
    demonstrations without a domain (``summary.json``'s ``demonstrations_model``)."""
    learned = (summary or {}).get("demonstrations_model", {}).get("features", {}).get("names")
    if learned:
        return list(learned)
    if ds is None or "domain" not in ds.attrs:
        return None
    from npbrs.domains import domain_from_dataset

    try:
        return list(domain_from_dataset(ds).feature_names)
    except (NpbrsError, AttributeError):
        return None


def run_figures(run: Run, diagnostics: Diagnostics, demos=None) -> dict:
    """The report's figures of a run, by name (trace, rank, segmentation, co_assignment, skills, acceptance).

    ``demos`` (the run's demonstrations Dataset, default loaded from its config) gives the truth and the
    names of skills and features when it has them.
    """
    demos = run.demonstrations() if demos is None else demos
    posterior = run.draws.posterior.to_dataset()
    burn_in = diagnostics.burn_in
    z = np.asarray(run.segmentation["z"].values).astype(np.int64)
    mask = np.asarray(run.segmentation["mask"].values, dtype=bool)
    truth = run.truth(demos) if demos is not None else None
    skill_names = _skill_names(demos)
    figures = {
        "trace": plots.plot_trace(posterior, burn_in),
        "rank": plots.plot_rank(posterior, burn_in),
        "segmentation": plots.plot_segmentation(z, mask, truth, skill_names,
                                                title=f"{run.name}: chosen segmentation ({run.emission})",
                                                time_offset=run.time_offset),
        "co_assignment": plots.plot_co_assignment(_kept_z_draws(run, burn_in), mask),
    }
    _, _, _, est_names = plots.segmentation_colors(z, mask, truth, skill_names)
    try:
        figures["skills"] = plots.plot_skill_parameters(run.segmentation, sorted(est_names),
                                                        _feature_names(demos, run.summary), est_names)
    except ValueError:
        pass  # an emission without displayable parameters
    if diagnostics.acceptance:
        figures["acceptance"] = plots.plot_acceptance(diagnostics.acceptance)
    return figures


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if not np.isfinite(x):
            return str(x)
        return f"{x:.{digits}g}" if abs(x) < 1e5 else f"{x:.6g}"
    if isinstance(x, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in x.items())
    if isinstance(x, (list, tuple)):
        return ", ".join(_fmt(v) for v in x)
    return str(x)


def _table(header, rows, numeric=()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = "".join(f'<td class="num">{html.escape(_fmt(v))}</td>' if i in numeric
                        else f"<td>{html.escape(_fmt(v))}</td>" for i, v in enumerate(row))
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _verdict_class(ok) -> str:
    return "ok" if ok is True else "bad" if ok is False else "unsure"


def _html(run: Run, diag: Diagnostics, images: dict) -> str:
    s = run.summary
    parts = [f"<h1>npbrs report: {html.escape(run.name)}</h1>",
             f"<p>Run directory <code>{html.escape(str(run.path))}</code>; emission <b>{html.escape(run.emission)}"
             f"</b>; demonstrations <code>{html.escape(str(run.config.get('demos', '?')))}</code>; "
             f"{diag.chains} chain(s) of {diag.draws} sweeps.</p>"]
    for note in run.notes + diag.notes + ((s["warning"],) if "warning" in s else ()):
        parts.append(f'<p class="note">Note: {html.escape(note)}</p>')
    parts.append("<h2>Summary</h2>")
    if s:
        rows = [(k, v) for k, v in s.items() if k not in ("acceptance", "heldout")]
        parts.append(_table(("figure", "value"), rows, numeric=(1,)))
    else:
        parts.append("<p>No summary.json.</p>")
    parts += _heldout_html(s.get("heldout"))
    parts.append("<h2>Convergence</h2>")
    parts.append(f'<div class="verdict {_verdict_class(diag.ok)}">{html.escape(diag.verdict)}</div>')
    parts.append(f"<p>The first {diag.burn_in} of {diag.draws} sweeps of every chain are discarded as burn-in "
                 f"(default: the first half); the figures below use the remaining {diag.draws - diag.burn_in} "
                 f"per chain. A quantity's chains agree when the rank-normalised split R-hat is at most "
                 f"{diag.rhat_max:g}" + ("" if diag.rhat_noise_level is None else
                 f", or at most what converged chains of its effective draws reach by chance (probability "
                 f"{diag.rhat_noise_level:g}; column 'R-hat bound')")
                 + f"; it is well sampled when its bulk and tail effective sample sizes are at least "
                 f"{diag.ess_min:g}. Only label-invariant quantities are diagnosed, because skill labels "
                 f"switch between chains.</p>")
    parts.append(f"<p>{html.escape(mode_sentence(diag))}</p>")
    parts.append(_table(("quantity", "mean", "sd", "R-hat", "R-hat bound", "bulk ESS", "tail ESS", "MCSE of mean",
                         "verdict"),
                        [(q.name, q.mean, q.sd, q.rhat, q.rhat_bound, q.ess_bulk, q.ess_tail, q.mcse_mean,
                          q.verdict if q.name in diag.verdict_uses else f"not in the verdict ({q.verdict})")
                         for q in diag.quantities], numeric=(1, 2, 3, 4, 5, 6, 7)))
    parts += _z_html(diag)
    if diag.acceptance:
        parts.append("<h3>Acceptance rates (kept sweeps)</h3>")
        parts.append(_table(("move", "tried", "accepted", "rate", "rate per chain"),
                            [(a.move, a.tried, a.accepted, "not tried" if a.rate is None else f"{a.rate:.2%}",
                              ", ".join("n/a" if r is None else f"{r:.2%}" for r in a.rate_per_chain))
                             for a in diag.acceptance], numeric=(1, 2, 3)))
    parts.append("<h2>Figures</h2>")
    for name, png in images.items():
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(f'<figure id="{name}"><img alt="{name}" src="data:image/png;base64,{b64}">'
                     f"<figcaption>{html.escape(_CAPTIONS.get(name, name))}</figcaption></figure>")
    parts.append("<h2>Configuration</h2>")
    parts.append(f"<pre>{html.escape(json.dumps(run.config, indent=2))}</pre>")
    body = "\n".join(parts)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>npbrs report: {html.escape(run.name)}</title><style>{_CSS}</style></head>"
            f"<body>\n{body}\n</body></html>\n")


_MODES = {
    "map": "map: every skill's parameters are MAP point fits, which keep sharpening after z has stopped moving, "
           "so the log joint and the log likelihood rise without converging and their R-hat is no convergence "
           "measure",
    "sample": "sample: the skills' parameters are drawn by MALA, so the chains are posterior samplers and every "
              "quantity, the log joint included, is a convergence measure",
    "exact": "exact: the skills' parameters are drawn from their conditionals, so the chains are posterior "
             "samplers and every quantity, the log joint included, is a convergence measure",
}


def mode_sentence(diag: Diagnostics) -> str:
    """Which mode the run's parameter updates ran in and which quantities the verdict uses, in a sentence."""
    uses = ", ".join(diag.verdict_uses) or "nothing"
    return f"Parameter updates in mode {_MODES.get(diag.mode, diag.mode)}. The verdict uses: {uses}."


def _z_html(diag: Diagnostics) -> list[str]:
    """The table of z's convergence per chain (co-assignment distances, Hamming to the consensus, skills)."""
    z = diag.z
    if z is None:
        return []
    parts = ["<h3>Convergence of the segmentation z</h3>",
             f'<div class="verdict {_verdict_class(z.ok)}">{html.escape(z.verdict)}</div>',
             f"<p>Over {z.draws} kept thinned draws per chain. Co-assignment distance: the mean absolute "
             f"difference, over pairs of time steps, of how often two chains put the pair in one skill (0: the "
             f"same pairs together equally often); within the chain, the same between its first and second half "
             f"(its Monte Carlo noise); two chains agree when their distance exceeds their mean noise by at most "
             f"{z.coassign_max:g}. Hamming to the consensus: of each draw "
             f"to the chosen segmentation (least-squares co-assignment draw), mean over the draws. None of these "
             f"needs the chains' labels to match.</p>"]
    rows = []
    for c in range(z.chains):
        others = [d for j, d in enumerate(z.distance[c]) if j != c]
        rows.append((c, z.n_skills[c], z.hamming[c], max(others) if others else None, z.within[c]))
    parts.append(_table(("chain", "skills (mean)", "Hamming to consensus", "co-assignment distance to the "
                         "farthest other chain", "co-assignment distance within the chain"), rows,
                        numeric=(1, 2, 3, 4)))
    return parts


def _heldout_html(result) -> list[str]:
    """The held-out section (npbrs.analysis.heldout), when the run was evaluated on held-out demonstrations."""
    if not isinstance(result, dict):
        return []
    parts = ["<h2>Held-out demonstrations</h2>"]
    if "error" in result:
        return parts + [f'<p class="note">The held-out evaluation of <code>{html.escape(str(result.get("demos")))}'
                        f'</code> failed: {html.escape(str(result["error"]))}</p>']
    kind = ("action log-likelihood per step and the accuracy of the most probable action given the past"
            if "action_accuracy" in result else "log predictive density of the observations per step (the ar "
            "emission observes states, not actions)")
    parts.append(f"<p>z of <code>{html.escape(str(result['demos']))}</code> inferred under the run's skills by "
                 f"forward-backward, averaged over {result['draws']} of {result['kept_draws']} kept draws; the "
                 f"{kind}. Segmentation figures need the file's true skills (Hamming after Hungarian alignment, "
                 "change points within the tolerance, means over the draws).</p>")
    parts.append(_table(("figure", "value"), [(k, v) for k, v in result.items() if k != "demos"], numeric=(1,)))
    return parts


def write_report(run_dir, out=None, burn_in: int | None = None) -> Path:
    """Write the HTML report of the run in ``run_dir`` and its PNG figures; return the HTML's path.

    Parameters
    ----------
    run_dir : path or Run
        The run directory (or the run, loaded with :func:`~npbrs.analysis.diagnostics.load_run`).
    out : path, optional
        The HTML file (default ``run_dir/report/report.html``); the PNGs always go to ``run_dir/report/``.
    burn_in : int, optional
        Sweeps discarded per chain (default: the first half).

    Returns
    -------
    Path
    """
    run = run_dir if isinstance(run_dir, Run) else load_run(run_dir)
    diag = diagnose(run, burn_in=burn_in)
    figures = run_figures(run, diag)
    fig_dir = run.path / "report"
    out = Path(out) if out is not None else fig_dir / "report.html"
    try:
        fig_dir.mkdir(parents=True, exist_ok=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        images = {}
        for name, fig in figures.items():
            images[name] = _png(fig)
            (fig_dir / f"{name}.png").write_bytes(images[name])
        out.write_text(_html(run, diag, images), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: could not write the report ({exc.strerror or exc})") from None
    return out


def summary_table(run: Run, diagnostics: Diagnostics):
    """The diagnostics as a rich Table (title: the run and the overall verdict)."""
    from rich.table import Table

    style = {True: "green", False: "red", None: "yellow"}
    s = run.summary
    headline = ", ".join(f"{label} {_fmt(s[key])}" for key, label in (
        ("n_skills", "skills"), ("switches_per_trajectory", "switches/trajectory"), ("hamming", "Hamming"),
        ("reward_ratio", "reward ratio"), ("wall_s", "wall s")) if s.get(key) is not None)
    table = Table(title=f"{run.name} ({run.emission}, {diagnostics.chains} chain(s), {diagnostics.draws} sweeps, "
                        f"burn-in {diagnostics.burn_in})" + (f"\n{headline}" if headline else ""),
                  caption=f"[{style[diagnostics.ok]}]{diagnostics.verdict}[/]\n{mode_sentence(diagnostics)}"
                          + (f"\n{diagnostics.z.verdict}; Hamming to consensus per chain "
                             f"{_fmt(list(diagnostics.z.hamming), 3)}; skills per chain "
                             f"{_fmt(list(diagnostics.z.n_skills), 3)}" if diagnostics.z is not None else ""))
    for col in ("quantity", "mean", "R-hat", "bulk ESS", "tail ESS", "MCSE"):
        table.add_column(col, justify="left" if col == "quantity" else "right")
    table.add_column("status")
    for q in diagnostics.quantities:
        table.add_row(q.name, _fmt(q.mean), _fmt(q.rhat, 3), _fmt(q.ess_bulk, 3), _fmt(q.ess_tail, 3),
                      _fmt(q.mcse_mean, 3), f"[{style[q.ok]}]{q.status}[/]" if q.name in diagnostics.verdict_uses
                      else f"[dim]{q.status} (not judged)[/]")
    return table
