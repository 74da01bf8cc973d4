"""Figures of a run: traces and ranks of the label-invariant quantities, the segmentation against the truth,
the posterior co-assignment of time steps, the skills' parameters and the moves' acceptance rates.

Every function takes arrays or xarray objects (no run directory) and returns a new
:class:`matplotlib.figure.Figure`, built without pyplot, so nothing accumulates in global state and any
backend works (the command line sets ``MPLBACKEND=Agg``). :func:`npbrs.analysis.report.write_report`
assembles them for a run.

Colours of the segmentation follow the thesis's Figure 3.4: every true skill has a colour; an inferred
skill matched to a true one by the one-to-one Hungarian alignment of :func:`~npbrs.analysis.metrics.align_labels`
takes its colour; an unmatched inferred skill that still holds a true skill for more than half of its
steps (:func:`~npbrs.analysis.metrics.majority_labels`) takes a lighter tint of that colour and a primed
name (the thesis's B, B1, B2); the others are grey.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from npbrs.analysis.metrics import align_labels, co_assignment, majority_labels

__all__ = [
    "plot_trace",
    "plot_rank",
    "segmentation_colors",
    "plot_segmentation",
    "plot_co_assignment",
    "plot_skill_parameters",
    "plot_acceptance",
]

_GREYS = ("#8c8c8c", "#b0b0b0", "#6e6e6e", "#c8c8c8", "#5a5a5a", "#a0a0a0")


def _palette(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N)[:3] for i in range(n)]


def _quantities(posterior: xr.Dataset, quantities) -> list[str]:
    from npbrs.analysis.diagnostics import LABEL_INVARIANT

    names = [q for q in (quantities or LABEL_INVARIANT) if q in posterior]
    if not names:
        raise ValueError(f"none of {list(quantities or LABEL_INVARIANT)} is in the posterior")
    return names


def plot_trace(posterior: xr.Dataset, burn_in: int = 0, quantities: Sequence[str] | None = None) -> Figure:
    """Trace (value per sweep, one line per chain, burn-in shaded) and per-chain histograms of the kept draws.

    Parameters
    ----------
    posterior : xarray.Dataset
        Variables (chain, draw), e.g. ``draws.posterior`` of a run.
    burn_in : int
        Sweeps shaded as burn-in and left out of the histograms.
    quantities : sequence of str, optional
        Variables to show (default: the label-invariant ones present).
    """
    names = _quantities(posterior, quantities)
    fig = Figure(figsize=(11, 1.9 * len(names)), layout="constrained")
    axes = fig.subplots(len(names), 2, squeeze=False, width_ratios=(3, 1))
    colors = _palette(posterior.sizes["chain"])
    for row, name in enumerate(names):
        values = np.asarray(posterior[name].values, dtype=np.float64)
        ax_t, ax_h = axes[row]
        if burn_in:
            ax_t.axvspan(-0.5, burn_in - 0.5, color="0.9", zorder=0, label="burn-in" if row == 0 else None)
        kept = values[:, burn_in:]
        lo, hi = np.nanmin(kept), np.nanmax(kept)
        bins = np.linspace(lo, hi, 21) if hi > lo else np.array([lo - 0.5, hi + 0.5])
        for c, chain in enumerate(values):
            ax_t.plot(np.arange(chain.size), chain, lw=0.9, color=colors[c], label=f"chain {c}" if row == 0 else None)
            ax_h.hist(chain[burn_in:], bins=bins, histtype="step", color=colors[c], lw=1.2)
        ax_t.set_ylabel(name)
        ax_h.set_yticks([])
        ax_h.set_xlabel(name if row == len(names) - 1 else "")
    axes[-1, 0].set_xlabel("sweep")
    axes[0, 0].legend(loc="upper right", fontsize="small", ncols=min(4, posterior.sizes["chain"] + 1))
    axes[0, 0].set_title("traces of the label-invariant quantities")
    axes[0, 1].set_title("kept draws")
    return fig


def plot_rank(posterior: xr.Dataset, burn_in: int = 0, quantities: Sequence[str] | None = None,
              bins: int | None = None) -> Figure:
    """Rank plots: the kept draws of all chains ranked together, a histogram of each chain's ranks.

    When the chains sample the same distribution every chain's ranks are uniform (the dashed line); a chain
    whose bars pile up at one end sits higher or lower than the others (Vehtari et al. 2021).

    Parameters
    ----------
    posterior : xarray.Dataset
        Variables (chain, draw).
    burn_in : int
        Sweeps left out.
    quantities : sequence of str, optional
        Variables to show (default: the label-invariant ones present).
    bins : int, optional
        Rank bins (default: about 20, fewer for short runs).
    """
    from scipy.stats import rankdata

    names = _quantities(posterior, quantities)
    chains = posterior.sizes["chain"]
    draws = posterior.sizes["draw"] - burn_in
    if draws < 1:
        raise ValueError(f"burn-in {burn_in} leaves no draws of {posterior.sizes['draw']}")
    bins = bins or int(np.clip(draws // 4, 2, 20))
    ncols = min(4, len(names))
    nrows = -(-len(names) // ncols)
    fig = Figure(figsize=(3.2 * ncols, (0.55 * chains + 1.2) * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    colors = _palette(chains)
    edges = np.linspace(0, chains * draws, bins + 1)
    expected = 1.0 / bins  # a chain's share of its draws in each bin when its ranks are uniform
    for ax, name in zip(axes.flat, names):
        values = np.asarray(posterior[name].values, dtype=np.float64)[:, burn_in:]
        ranks = rankdata(values.ravel(), method="average").reshape(values.shape)
        rel = np.stack([np.histogram(ranks[c], bins=edges)[0] / draws / expected for c in range(chains)])
        scale = 0.85 / max(float(rel.max()), 1.0)  # every chain's bars stay in their own lane
        for c in range(chains):
            ax.bar(edges[:-1], rel[c] * scale, width=np.diff(edges), bottom=c, align="edge",
                   color=colors[c], edgecolor="white", lw=0.3)
            ax.axhline(c + scale, color="0.3", ls="--", lw=0.6)
        ax.set_yticks(np.arange(chains) + 0.4, [f"chain {c}" for c in range(chains)], fontsize="small")
        ax.set_xticks([])
        ax.set_title(name, fontsize="medium")
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle("rank plots (kept draws; uniform = dashed)")
    return fig


def _lighten(rgb, amount: float = 0.5):
    return tuple(1 - (1 - np.asarray(rgb)) * (1 - amount))


def segmentation_colors(z: np.ndarray, mask: np.ndarray, truth: np.ndarray | None = None,
                        skill_names: Sequence[str] | None = None) -> tuple[dict, dict, dict, dict]:
    """Colours and names of the true and inferred skills (module docstring).

    Returns
    -------
    true_colors, true_names : dict label -> RGB, dict label -> str (empty without truth)
    est_colors, est_names : dict label -> RGB, dict label -> str, for every label z uses in the mask
    """
    z, mask = np.asarray(z), np.asarray(mask, dtype=bool)
    used = [int(k) for k in np.unique(z[mask])]
    if truth is None:
        # without truth: the most used skills get the first colours
        order = sorted(used, key=lambda k: -int(np.sum(z[mask] == k)))
        pal = _palette(len(order))
        return {}, {}, {k: pal[i] for i, k in enumerate(order)}, {k: f"skill {k}" for k in order}
    truth = np.asarray(truth)
    true_labels = [int(k) for k in np.unique(truth[mask])]
    pal = _palette(len(true_labels))
    true_colors = {k: pal[i] for i, k in enumerate(true_labels)}

    def tname(k):
        if skill_names is not None and 0 <= k < len(skill_names):
            return str(skill_names[k])
        return chr(ord("A") + k) if 0 <= k < 26 else f"true {k}"

    true_names = {k: tname(k) for k in true_labels}
    matched = align_labels(z, truth, mask)
    majority = majority_labels(z, truth, mask)
    est_colors, est_names, primes, greys = {}, {}, {}, 0
    for k in used:
        if k in matched and np.any((z == k) & (truth == matched[k]) & mask):
            est_colors[k], est_names[k] = true_colors[matched[k]], f"{k}: {true_names[matched[k]]}"
        elif majority.get(k) is not None:
            t = majority[k]
            primes[t] = primes.get(t, 0) + 1
            est_colors[k] = _lighten(true_colors[t], min(0.35 + 0.15 * (primes[t] - 1), 0.8))
            est_names[k] = f"{k}: {true_names[t]}" + "\u2032" * primes[t]
        else:
            est_colors[k] = to_rgb(_GREYS[greys % len(_GREYS)])
            est_names[k] = f"{k}: unlabelled"
            greys += 1
    return true_colors, true_names, est_colors, est_names


def plot_segmentation(z: np.ndarray, mask: np.ndarray, truth: np.ndarray | None = None,
                      skill_names: Sequence[str] | None = None, max_trajectories: int = 16,
                      title: str = "segmentation", time_offset: int = 0) -> Figure:
    """Coloured bars per trajectory, the true skills above the inferred ones (the thesis's Figure 3.4).

    Parameters
    ----------
    z : int array (N, T)
        The inferred segmentation.
    mask : bool array (N, T)
        The scored steps (unscored steps are left white).
    truth : int array (N, T), optional
        The true skills; without it only the inferred row is drawn.
    skill_names : sequence of str, optional
        Names of the true skills (by label).
    max_trajectories : int
        At most this many trajectories are drawn (the first ones).
    title : str
    time_offset : int
        Dataset step of column 0 (the emission's ``time_offset``), so the time axis counts dataset steps.
    """
    z, mask = np.asarray(z), np.asarray(mask, dtype=bool)
    true_colors, true_names, est_colors, est_names = segmentation_colors(z, mask, truth, skill_names)
    n = min(z.shape[0], max_trajectories)
    rows = 1 if truth is None else 2
    fig = Figure(figsize=(11, 0.35 * rows * n + 1.6), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    for i, ax in enumerate(axes):
        img = np.ones((rows, z.shape[1], 3))
        for r, (labels, colors) in enumerate(([(truth, true_colors)] if truth is not None else []) + [(z, est_colors)]):
            for t in np.flatnonzero(mask[i]):
                img[r, t] = colors.get(int(labels[i, t]), (0.0, 0.0, 0.0))
        ax.imshow(img, aspect="auto", interpolation="nearest",
                  extent=(time_offset - 0.5, time_offset + z.shape[1] - 0.5, rows - 0.5, -0.5))
        ax.set_yticks(range(rows), (["true", "inferred"] if rows == 2 else ["inferred"]), fontsize="x-small")
        ax.set_ylabel(f"{i}", rotation=0, ha="right", va="center", fontsize="small")
        if i < n - 1:
            ax.set_xticks([])
        for spine in ax.spines.values():
            spine.set_visible(False)
    axes[-1].set_xlabel("time step")
    handles = [Patch(color=c, label=f"true {true_names[k]}") for k, c in true_colors.items()]
    handles += [Patch(color=c, label=est_names[k]) for k, c in est_colors.items()]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(6, len(handles)), fontsize="x-small")
    shown = f" (first {n} of {z.shape[0]} trajectories)" if n < z.shape[0] else ""
    fig.suptitle(title + shown)
    return fig


def plot_co_assignment(z_draws: np.ndarray, mask: np.ndarray, max_steps: int = 300) -> Figure:
    r"""The posterior co-assignment matrix :math:`P_{uv} = \Pr(z_u = z_v)` of pooled time steps.

    Parameters
    ----------
    z_draws : int array (S, N, T)
        Draws of z (e.g. the thinned draws after burn-in, pooled over chains).
    mask : bool array (N, T)
    max_steps : int
        When more steps are scored, evenly spaced ones are kept (in pooled order), so the picture keeps
        its block structure along time; trajectory boundaries are drawn as lines.
    """
    z_draws, mask = np.asarray(z_draws), np.asarray(mask, dtype=bool)
    flat = np.flatnonzero(mask.ravel())
    if flat.size > max_steps:
        keep = flat[np.unique(np.linspace(0, flat.size - 1, max_steps).round().astype(int))]
        sub = np.zeros(mask.size, dtype=bool)
        sub[keep] = True
        mask = sub.reshape(mask.shape)
    P = co_assignment(list(z_draws), mask)
    seq = np.nonzero(mask)[0]
    fig = Figure(figsize=(6.4, 5.6), layout="constrained")
    ax = fig.subplots()
    im = ax.imshow(P, vmin=0, vmax=1, cmap="viridis", interpolation="nearest")
    for b in np.flatnonzero(np.diff(seq)) + 0.5:
        ax.axhline(b, color="white", lw=0.6)
        ax.axvline(b, color="white", lw=0.6)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlabel("time steps, trajectory by trajectory")
    fig.colorbar(im, ax=ax, shrink=0.8, label="P(same skill)")
    shown = f", {P.shape[0]} of {flat.size} steps" if P.shape[0] < flat.size else ""
    ax.set_title(f"posterior co-assignment ({z_draws.shape[0]} draws{shown})")
    return fig


def _heatmap(fig, ax, values, rows, cols, title, cmap="RdBu_r", symmetric=True, colorbar_label=None,
             annotate=False):
    values = np.asarray(values, dtype=np.float64)
    vmax = float(np.nanmax(np.abs(values))) if values.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    kw = dict(vmin=-vmax, vmax=vmax) if symmetric else {}
    im = ax.imshow(values, aspect="auto", cmap=cmap, interpolation="nearest", **kw)
    if annotate and values.size <= 300:
        for (i, j), v in np.ndenumerate(values):
            ax.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize="x-small",
                    color="white" if abs(v) > 0.6 * vmax else "black")
    if rows is not None:
        ax.set_yticks(range(len(rows)), rows, fontsize="x-small")
    if cols is not None and len(cols) <= 40:
        ax.set_xticks(range(len(cols)), cols, rotation=45, ha="right", fontsize="x-small")
    ax.set_title(title, fontsize="medium")
    fig.colorbar(im, ax=ax, shrink=0.8, label=colorbar_label)


def plot_skill_parameters(segmentation: xr.Dataset, used_modes: Sequence[int] | None = None,
                          feature_names: Sequence[str] | None = None,
                          mode_names: dict | None = None) -> Figure:
    """The parameters of the skills of a chosen segmentation.

    - reward weights ``theta_w`` (irl, single): a heatmap of w, skill by feature (features named by the
      domain when given), with the inverse temperatures ``theta_tau`` beside it;
    - AR matrices ``theta_A`` and noise covariances ``theta_Sigma`` (ar): one heatmap of A per skill and the
      noise scales sqrt(diag Sigma), skill by dimension;
    - anything else of shape (mode,) or (mode, d) (e.g. the subgoal's goal index): bars or a heatmap.

    Parameters
    ----------
    segmentation : xarray.Dataset
        ``theta_<name>`` variables with a leading ``mode`` dimension (``segmentation.nc``).
    used_modes : sequence of int, optional
        The skills to show (default: those ``segmentation.z`` uses in its mask).
    feature_names : sequence of str, optional
        Names of the reward features (columns of w).
    mode_names : dict int -> str, optional
        Row labels of the skills (default ``skill k``).
    """
    if used_modes is None:
        used_modes = [int(k) for k in np.unique(segmentation["z"].values[segmentation["mask"].values])]
    used = list(used_modes)
    names = [mode_names.get(k, f"skill {k}") if mode_names else f"skill {k}" for k in used]
    if "theta_w" in segmentation and segmentation["theta_w"].ndim == 2:
        w = np.asarray(segmentation["theta_w"].values)[used]
        cols = list(feature_names) if feature_names is not None and len(feature_names) == w.shape[1] else None
        has_tau = "theta_tau" in segmentation and segmentation["theta_tau"].ndim == 1
        fig = Figure(figsize=(min(4 + 0.45 * w.shape[1], 14), 1.6 + 0.35 * len(used)), layout="constrained")
        axes = fig.subplots(1, 2 if has_tau else 1, squeeze=False, width_ratios=(5, 1) if has_tau else None)[0]
        _heatmap(fig, axes[0], w, names, cols if cols is not None else [f"phi_{j}" for j in range(w.shape[1])],
                 "reward weights w per skill", colorbar_label="w", annotate=True)
        if has_tau:
            tau = np.asarray(segmentation["theta_tau"].values)[used]
            axes[1].barh(range(len(used)), tau, color="0.45")
            axes[1].set_yticks(range(len(used)), [""] * len(used))
            axes[1].invert_yaxis()
            axes[1].set_title("tau", fontsize="medium")
        return fig
    if "theta_A" in segmentation and segmentation["theta_A"].ndim == 3:
        A = np.asarray(segmentation["theta_A"].values)[used]
        shown = used[:12]
        ncols = min(4, len(shown) + 1)
        nrows = -(-(len(shown) + 1) // ncols)
        fig = Figure(figsize=(3.1 * ncols, 2.8 * nrows), layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
        for ax, k, name in zip(axes, range(len(shown)), names):
            _heatmap(fig, ax, A[k], None, None, f"A of {name}")
        ax = axes[len(shown)]
        if "theta_Sigma" in segmentation and segmentation["theta_Sigma"].ndim == 3:
            sigma = np.asarray(segmentation["theta_Sigma"].values)[used]
            scales = np.sqrt(np.clip(np.diagonal(sigma, axis1=-2, axis2=-1), 0, None))
            _heatmap(fig, ax, scales, names, [str(d) for d in range(scales.shape[1])],
                     "noise scales sqrt(diag Sigma)", cmap="viridis", symmetric=False)
            ax.set_xlabel("dimension")
        else:
            ax.set_visible(False)
        for ax in axes[len(shown) + 1:]:
            ax.set_visible(False)
        more = f" (first 12 of {len(used)} skills)" if len(used) > 12 else ""
        fig.suptitle("AR dynamics x_t = A x_{t-1..t-r} + noise, per skill" + more)
        return fig
    params = [v for v in segmentation.data_vars if str(v).startswith("theta_") and segmentation[v].ndim <= 2]
    if not params:
        raise ValueError("the segmentation holds no theta_<name> parameters of shape (mode,) or (mode, d)")
    fig = Figure(figsize=(8, (1.2 + 0.3 * len(used)) * len(params)), layout="constrained")
    axes = fig.subplots(len(params), 1, squeeze=False)[:, 0]
    for ax, v in zip(axes, params):
        vals = np.asarray(segmentation[v].values)[used]
        if vals.ndim == 1:
            ax.barh(range(len(used)), vals, color="0.45")
            ax.set_yticks(range(len(used)), names, fontsize="x-small")
            ax.invert_yaxis()
            for y, x in enumerate(vals):
                ax.text(x, y, f" {x:.4g}", va="center", fontsize="x-small")
            ax.set_title(str(v)[6:], fontsize="medium")
        else:
            _heatmap(fig, ax, vals, names, None, str(v)[6:])
    return fig


def plot_acceptance(acceptance: Sequence) -> Figure:
    """Acceptance rate of every move, pooled (bars) and per chain (dots); moves never tried are marked.

    Parameters
    ----------
    acceptance : sequence of :class:`~npbrs.analysis.diagnostics.MoveAcceptance`
    """
    acceptance = list(acceptance)
    fig = Figure(figsize=(7, 3.4), layout="constrained")
    ax = fig.subplots()
    xs = np.arange(len(acceptance))
    top, labelled = 0.05, False
    for x, a in zip(xs, acceptance):
        if a.rate is None:
            ax.text(x, 0.01, "not tried", ha="center", va="bottom", rotation=90, fontsize="small", color="0.4")
            continue
        per = [r for r in a.rate_per_chain if r is not None]
        high = max([a.rate] + per)
        top = max(top, high)
        ax.bar(x, a.rate, color="#4c72b0", width=0.6)
        ax.text(x, high, f"{a.rate:.1%}\n{a.accepted}/{a.tried}", ha="center", va="bottom", fontsize="x-small")
        ax.scatter(np.full(len(per), x), per, color="black", s=12, zorder=3,
                   label=None if labelled else "per chain")
        labelled = True
    ax.set_xticks(xs, [a.move for a in acceptance])
    ax.set_ylim(0, top * 1.35 if top < 0.74 else 1.1)
    ax.set_ylabel("accepted / tried")
    ax.set_title("acceptance rate per move (kept sweeps)")
    if labelled:
        ax.legend(fontsize="small", loc="upper left")
    return fig
