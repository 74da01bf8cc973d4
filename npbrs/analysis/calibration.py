"""Calibration of the reward ratio: the true experts replayed along damaged segmentations.

The tables' reward ratio (:mod:`npbrs.analysis.evaluate`) is the reward of inferred skills replayed along
an inferred segmentation in the demonstrations' world, over the experts' reward along the true segmentation.
How much it can tell apart is measured by replaying the *true experts* in the same demonstrations along the
true segmentation damaged in known ways, scored exactly as the tables score a run (every step rewarded by its
true skill; the ratio to the experts' greedy replay, :func:`~npbrs.domains.replay.replay_experts` or
:func:`~npbrs.domains.replay.replay_continuous_experts`). With true labels z (N, T) and lengths L_n:

``experts``
    z itself. Greedy, this is the denominator's own replay, so its ratio is 1 by construction (a check).
``merged A+B``
    For each unordered pair of true skills i < j: z with j's steps relabelled i (expert i acts for both),
    and z with i's relabelled j. Each direction is kept (``variants``); the row's figure is the better of
    the two (the larger reward), taken separately for the greedy and the stochastic replay: the most
    favourable case of a run that learned one skill for two.
``one skill``
    One expert k acting at every step; every k is kept, the row's figure is the best k (as for merged).
``shift -D`` / ``shift +D``
    Every switch D steps earlier / later: z'_t = z_{t+D} / z_{t-D} within each trajectory, the indices
    clipped to [0, L_n - 1] (the edges padded with the trajectory's last / first label).

Each is replayed greedily (the experts' deterministic policies, as the tables' runs act by default) and
stochastically: the Boltzmann experts P(a | s) = exp(Q_k(s, a) / T) / sum_b exp(Q_k(s, b) / T) with the
experts' own Q (:func:`npbrs.domains.experts.noisy_action_probs`; value iteration in a factored domain, the
depth-h planner's Q in a continuous or task domain, :func:`npbrs.domains.continuous.expert_policy`), which is
how ``npbrs simulate --temperature T`` makes noisy experts. The temperature is T = 1 / tau with tau the
inverse temperature of the emission a table fits (a fitted mode's stochastic policy is exp(tau Q_k), see
:func:`npbrs.analysis.evaluate.mode_policies` and :func:`~npbrs.analysis.evaluate.planner_policy`): by default
the ``tau`` default of :class:`~npbrs.model.emissions.maxent_irl.MaxEntIRL` (factored domains) or
:class:`~npbrs.model.emissions.receding_horizon_irl.RecedingHorizonIRL` (continuous and task domains), read
from their signatures (:func:`default_tau`); a caller fitting another ``tau`` passes it. The stochastic
figure is the mean over ``num_seeds`` action-draw streams ``default_rng([seed, i])``, the same streams for
every row (in a task domain, whose dynamics draw no random numbers, all the rows' labellings are replayed in
one batch, each in its own copy of the demonstrations, and stream i draws for the whole batch); its
``stochastic_sd`` is their standard deviation. The denominator is always the greedy experts'
replay, as :func:`~npbrs.analysis.evaluate.evaluate_segmentation` divides a stochastic replay by it.

Replay is :func:`~npbrs.domains.replay.replay_segmentation` in factored domains (``kind`` "factored") and
:func:`~npbrs.domains.replay.replay_continuous` in continuous and task domains (``kind`` "continuous",
"task"; the world's randomness rebuilt from the ``seed`` attribute).
"""

from __future__ import annotations

import inspect
from typing import NamedTuple

import numpy as np
import xarray as xr

from npbrs.domains.registry import KINDS, domain_from_dataset
from npbrs.domains.replay import (
    replay_continuous,
    replay_continuous_experts,
    replay_experts,
    replay_segmentation,
)
from npbrs.errors import ConfigError, InputError

__all__ = ["Calibration", "calibration", "default_tau", "markdown_section", "mean_sd", "merged_labels",
           "shifted_labels", "summarize"]

#: the steps the shifted rows move every switch by, by default
DEFAULT_SHIFT = 5
#: action-draw streams the stochastic rows average over, by default
DEFAULT_SEEDS = 3


class Calibration(NamedTuple):
    """The calibration rows of one set of demonstrations.

    Attributes
    ----------
    domain : str
        The demonstrations' domain.
    rows : list of dict
        One per row, in order: ``row`` (its label), ``greedy`` and ``stochastic`` (reward ratios; None when
        the experts' reward is 0), ``stochastic_sd`` (over the seeds), ``greedy_reward`` and
        ``stochastic_reward`` (per trajectory), and ``variants`` {label: [greedy ratio, stochastic ratio]}
        of the directions (merged) or experts (one skill) the row's figures are the best of ({} otherwise).
    expert_reward : float
        The denominator: the greedy experts' reward per trajectory along the true segmentation.
    recorded_ratio : float or None
        The demonstrations' own recorded ``reward`` per trajectory over ``expert_reward`` (1 for greedy
        simulated experts; other for noisy or teleoperated demonstrations), None without a ``reward``.
    temperature : float
        T of the stochastic rows.
    num_seeds : int
    shift : int
    """

    domain: str
    rows: list
    expert_reward: float
    recorded_ratio: float | None
    temperature: float
    num_seeds: int
    shift: int


def default_tau(kind: str) -> float:
    """The default inverse temperature of the emission a table fits in a domain of ``kind``: the ``tau``
    default of MaxEntIRL (``"factored"``) or of RecedingHorizonIRL (``"continuous"``, ``"task"``)."""
    if kind == "factored":
        from npbrs.model.emissions.maxent_irl import MaxEntIRL as emission
    elif kind in ("continuous", "task"):
        from npbrs.model.emissions.receding_horizon_irl import RecedingHorizonIRL as emission
    else:
        raise ConfigError(f"calibration: unknown domain kind {kind!r}; known kinds: {', '.join(KINDS)}")
    return float(inspect.signature(emission.__init__).parameters["tau"].default)


def _step_mask(demos) -> np.ndarray:
    z = np.asarray(demos["true_skill"].values)
    return np.arange(z.shape[1])[None, :] < np.asarray(demos["length"].values)[:, None]


def shifted_labels(labels, lengths, shift: int) -> np.ndarray:
    """Labels (N, T) with every switch ``shift`` steps later (negative: earlier): out[n, t] = labels[n,
    clip(t - shift, 0, L_n - 1)] for t < L_n, 0 after (module docstring).

    Parameters
    ----------
    labels : int array (N, T)
    lengths : int array (N,)
    shift : int

    Returns
    -------
    int array (N, T)
    """
    labels = np.asarray(labels)
    lengths = np.asarray(lengths)
    steps = np.arange(labels.shape[1])[None, :]
    index = np.clip(steps - int(shift), 0, lengths[:, None] - 1)
    return np.where(steps < lengths[:, None], np.take_along_axis(labels, index, axis=1), 0).astype(np.int64)


def merged_labels(labels, into: int, merged: int) -> np.ndarray:
    """Labels with skill ``merged``'s steps relabelled ``into`` (expert ``into`` acts for both)."""
    labels = np.asarray(labels)
    return np.where(labels == merged, into, labels).astype(np.int64)


def _replayer(demos, domain, temperature: float, seed: int):
    """(experts' greedy reward per trajectory, replay(labellings [(N, T)], stream i or None) -> [reward per
    trajectory]): greedy with None, else the Boltzmann experts drawing their actions from
    ``default_rng([seed, i])`` (afresh for every labelling; a task domain's, replayed in one batch, from one)."""

    def rng(stream):
        return None if stream is None else np.random.default_rng([int(seed), int(stream)])

    kind = getattr(domain, "kind", None)
    if kind == "factored":
        from npbrs.domains.experts import DEFAULT_DISCOUNT, greedy_policy, noisy_action_probs, value_iteration

        if "state_index" not in demos:
            raise InputError(f"calibration: the {domain.name} demonstrations have no 'state_index' variable, "
                             "which replay in a factored domain needs")
        _, q = value_iteration(domain.mdp, domain.true_rewards, float(demos.attrs.get("discount", DEFAULT_DISCOUNT)))
        greedy, boltzmann = greedy_policy(q), noisy_action_probs(q, 0.0, temperature)
        expert = float(replay_experts(demos, domain=domain).reward.mean())

        def replay(labelings, stream):
            policies = greedy if stream is None else boltzmann
            return [float(replay_segmentation(demos, policies, z, rng=rng(stream), domain=domain).reward.mean())
                    for z in labelings]

        return expert, replay
    if kind in ("continuous", "task"):
        from npbrs.domains.continuous import expert_policy

        if "state" not in demos:
            raise InputError(f"calibration: the {domain.name} demonstrations have no 'state' variable, which "
                             f"replay in a {kind} domain needs")
        greedy = expert_policy(domain)
        expert = float(replay_continuous_experts(demos, domain=domain).reward.mean())

        def policy(stream):
            return greedy if stream is None else expert_policy(domain, 0.0, temperature, rng(stream))

        def replay(labelings, stream):
            if kind == "continuous":  # the world's random numbers depend on the batch: one replay each
                return [float(replay_continuous(demos, policy(stream), z, domain=domain).reward.mean())
                        for z in labelings]
            # a task domain's dynamics draw nothing: the labellings replay at once, each in a copy of the demos
            stacked = xr.concat([demos] * len(labelings), dim="trajectory")
            reward = replay_continuous(stacked, policy(stream), np.concatenate(labelings), domain=domain).reward
            return [float(part.mean()) for part in np.split(reward, len(labelings))]

        return expert, replay
    raise ConfigError(f"calibration: domain {domain.name!r} is of kind {kind!r}, which the replay "
                      f"machinery does not support (known kinds: {', '.join(KINDS)})")


def _row(label: str, measured: dict, ratio) -> dict:
    """A row from its variants' {name: (greedy reward, [stochastic reward per seed])}: the best variant per
    column (the largest reward), with every variant's ratios."""
    greedy = max(g for g, _ in measured.values())
    best = max(measured.values(), key=lambda m: np.mean(m[1]))[1]
    spread = float(np.std(best, ddof=1)) if len(best) > 1 else 0.0
    sd = ratio(spread)
    return {"row": label, "greedy": ratio(greedy), "stochastic": ratio(float(np.mean(best))),
            "stochastic_sd": None if sd is None else abs(sd),
            "greedy_reward": greedy, "stochastic_reward": float(np.mean(best)),
            "variants": {} if len(measured) == 1 else
            {name: [ratio(g), ratio(float(np.mean(st)))] for name, (g, st) in measured.items()}}


def calibration(demos, *, tau: float | None = None, seed: int = 0, num_seeds: int = DEFAULT_SEEDS,
                shift: int = DEFAULT_SHIFT, domain=None) -> Calibration:
    """The calibration rows of simulated demonstrations (module docstring).

    Parameters
    ----------
    demos : xarray.Dataset
        Demonstrations simulated in a registered domain (``domain`` attribute, ``true_skill``, ``length``,
        and what its replay reads).
    tau : float > 0, optional
        The fitted emission's inverse temperature; T = 1 / tau (default :func:`default_tau` of the kind).
    seed : int
        Seeds the stochastic rows' action draws.
    num_seeds : int >= 1
        Action-draw streams averaged per stochastic row.
    shift : int >= 1
        D of the shifted rows.
    domain : optional
        The demonstrations' domain (default: rebuilt from their attributes).

    Returns
    -------
    Calibration
    """
    if "true_skill" not in demos:
        raise InputError("calibration: the demonstrations have no 'true_skill' variable, so there are no true "
                         "experts to replay")
    if "length" not in demos:
        raise InputError("calibration: the demonstrations have no 'length' variable")
    if domain is None:
        if "domain" not in demos.attrs:
            raise InputError("calibration: the demonstrations have no 'domain' attribute; calibration needs "
                             "demonstrations simulated in a registered domain")
        domain = domain_from_dataset(demos)
    for name, value, low in (("num_seeds", num_seeds, 1), ("shift", shift, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ConfigError(f"calibration: {name} must be an integer >= {low}, got {value!r}")
    tau = default_tau(getattr(domain, "kind", None)) if tau is None else tau
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not np.isfinite(tau) or not tau > 0:
        raise ConfigError(f"calibration: tau must be a positive number, got {tau!r}")
    temperature = 1.0 / float(tau)
    expert, replay = _replayer(demos, domain, temperature, seed)
    mask = _step_mask(demos)
    truth = np.where(mask, np.asarray(demos["true_skill"].values), 0).astype(np.int64)
    lengths = np.asarray(demos["length"].values)
    names = list(domain.skill_names)

    def ratio(reward):
        return None if expert == 0 else reward / expert

    plan = [("experts", {"true": truth})]
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            plan.append((f"merged {names[i]}+{names[j]}", {f"{names[i]} acts": merged_labels(truth, i, j),
                                                          f"{names[j]} acts": merged_labels(truth, j, i)}))
    plan.append(("one skill", {f"{name} acts": np.where(mask, k, 0) for k, name in enumerate(names)}))
    plan.append((f"shift -{shift}", {"earlier": shifted_labels(truth, lengths, -shift)}))
    plan.append((f"shift +{shift}", {"later": shifted_labels(truth, lengths, shift)}))
    labelings = [z for _, variants in plan for z in variants.values()]
    greedy_all = replay(labelings, None)
    draws_all = [replay(labelings, i) for i in range(int(num_seeds))]

    rows, start = [], 0
    for label, variants in plan:
        measured = {name: (greedy_all[start + v], [draws[start + v] for draws in draws_all])
                    for v, name in enumerate(variants)}
        start += len(variants)
        rows.append(_row(label, measured, ratio))
    recorded = None
    if "reward" in demos:
        recorded = ratio(float(np.where(mask, np.asarray(demos["reward"].values), 0.0).sum(axis=1).mean()))
    return Calibration(domain.name, rows, expert, recorded, temperature, int(num_seeds), int(shift))


def mean_sd(values, digits: int = 3) -> str:
    """'mean' or 'mean ± sd' (over runs) of the non-missing values; '—' when none (the tables' format)."""
    values = np.array([v for v in values if v is not None], dtype=float)
    if values.size == 0:
        return "—"
    if values.size == 1:
        return f"{values[0]:.{digits}f}"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def summarize(calibrations) -> list[dict]:
    """The rows of one or several Calibrations (one per run, the same domain) as strings: ``row``,
    ``greedy``, ``stochastic`` (mean ± sd over runs; one run's stochastic figure ± sd over its seeds) and
    ``detail`` (every variant's mean greedy / stochastic ratio)."""
    calibrations = [calibrations] if isinstance(calibrations, Calibration) else list(calibrations)
    if not calibrations:
        raise InputError("calibration: no calibrations to summarize")
    labels = [r["row"] for r in calibrations[0].rows]
    if any([r["row"] for r in c.rows] != labels for c in calibrations):
        raise InputError("calibration: the calibrations to summarize have different rows (different domains)")
    out = []
    for index, label in enumerate(labels):
        rows = [c.rows[index] for c in calibrations]
        stochastic = mean_sd([r["stochastic"] for r in rows])
        if len(rows) == 1 and rows[0]["stochastic"] is not None and calibrations[0].num_seeds > 1:
            stochastic += f" ± {rows[0]['stochastic_sd']:.3f}"
        detail = "; ".join(
            f"{name}: {mean_sd([r['variants'][name][0] for r in rows])} / "
            f"{mean_sd([r['variants'][name][1] for r in rows])}"
            for name in rows[0]["variants"])
        out.append({"row": label, "greedy": mean_sd([r["greedy"] for r in rows]), "stochastic": stochastic,
                    "detail": detail})
    return out


def markdown_section(calibrations, *, heading: str = "## Calibration") -> str:
    """The calibration section of a table: a paragraph saying what the rows are and a Markdown table of
    :func:`summarize`'s rows."""
    calibrations = [calibrations] if isinstance(calibrations, Calibration) else list(calibrations)
    rows = summarize(calibrations)
    first = calibrations[0]
    runs = len(calibrations)
    over = f"mean ± sd over the {runs} runs (each run's stochastic figure the mean over its seeds)" if runs > 1 \
        else f"one run, the stochastic figure ± sd over its {first.num_seeds} seeds"
    recorded = mean_sd([c.recorded_ratio for c in calibrations])
    lines = [
        heading, "",
        f"What the reward ratio can tell apart: the true experts of the {first.domain} demonstrations "
        f"({runs} run(s)) replayed in them along the true segmentation damaged in known ways, scored as the "
        "tables score a run (ratio to the experts' greedy replay along the true segmentation; "
        "npbrs.analysis.calibration). "
        f"Greedy: the experts' deterministic policies; stochastic: Boltzmann experts exp(Q/T), T = "
        f"{' / '.join(f'{t:g}' for t in dict.fromkeys(c.temperature for c in calibrations))} (1 / the fitted "
        f"emission's tau), mean of "
        f"{first.num_seeds} action-draw seed(s). Merged A+B: B's steps relabelled A (A's expert acts for both) "
        "or A's relabelled B, the better of the two per column; one skill: the best single expert everywhere; "
        f"shift -{first.shift} / +{first.shift}: every switch {first.shift} steps earlier / later. Figures: "
        f"{over}; detail: every variant, greedy / stochastic. The demonstrations as recorded score "
        f"{recorded} of the experts' greedy replay.",
        "",
        "| Calibration replay | Greedy ratio | Stochastic ratio | Detail (greedy / stochastic) |",
        "|---|---|---|---|",
        *(f"| {r['row']} | {r['greedy']} | {r['stochastic']} | {r['detail']} |" for r in rows),
        "",
    ]
    negative = [c.expert_reward for c in calibrations if c.expert_reward < 0]
    if negative:  # the best variant is the one of the largest reward, so the smallest ratio
        lines += [f"The experts' reward is negative in {len(negative)} of the {runs} run(s) (at most "
                  f"{max(negative):.3g} per trajectory): there a larger ratio is a worse replay.", ""]
    return "\n".join(lines)
