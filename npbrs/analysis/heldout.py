r"""Held-out evaluation: how well a finished run's skills explain demonstrations it never saw.

For held-out demonstrations y (sequences i = 1..N') and the run's kept draws d = 1..D (the second half of
the thinned draws in ``z_draws.nc``, pooled over chains; at most ``max_draws`` of them, evenly spaced, when
there are more), each draw supplies

- the skills theta^(d) of the modes its training segmentation z^(d) uses (K_d of them; the rest are empty);
- a transition matrix for a *new* sequence: the posterior mean of one sticky Dirichlet row per mode given the
  draw's pooled training transitions n_jk, :math:`\pi^{(d)}_{jk} = (n_{jk} + \gamma + \kappa [j = k]) /
  \sum_l (n_{jl} + \gamma + \kappa [j = l])` over the used modes, with the draw's gamma and kappa; the first
  state is uniform over them (as in the model). A held-out sequence has no features f_i or weights eta_i of
  its own (they were never inferred), so it may use every skill of the draw.

Nothing of the held-out file's ``true_skill`` enters the inference; it is read only to score the result.
Per draw, the forward-backward recursions (:func:`npbrs.model.durations.forward_backward`, under the run's
``min_duration``) give the
one-step predictive p_d(z_t | y_{<t}), the normaliser :math:`c^{(d)}_t = p_d(y_t \mid y_{<t})` and the
smoothed p_d(z_t | y). Then:

- **log-likelihood per step**: the posterior predictive of the held-out data averaged over the draws,
  :math:`\frac{1}{M}\sum_i \log \frac{1}{D}\sum_d p_d(y_i)` (M scored steps), which telescopes into the
  one-step predictives :math:`\log p(y_t \mid y_{<t}, \text{training})` with the draws weighted by how well
  they predicted the sequence so far, :math:`w_d(t) \propto p_d(y_{<t})`. For the action-observing emissions
  (irl, single, subgoal, rhirl) y_t is the action given the state, so this is the **action log-likelihood**
  (``action_log_lik_per_step``, beside the uniform policy's -log A); for ``ar`` it is the **log predictive
  density of the observations** (``state_log_density_per_step``; a density of the continuous states, so
  neither comparable across data sets of other scales nor an accuracy);
- **action accuracy** (action emissions): the fraction of steps whose action is the most probable under the
  same one-step predictive, :math:`\arg\max_a \sum_d w_d(t) \sum_k p_d(z_t = k \mid y_{<t}) \pi_k(a \mid s_t)`
  (computed from the past only, so it is a prediction);
- **segmentation** (when the file has ``true_skill``): per draw, each step's most probable mode under the
  smoother, scored by the Hamming distance after Hungarian alignment (:func:`~npbrs.analysis.metrics.
  hamming_distance`; ``hamming_many_to_one`` beside it, :func:`~npbrs.analysis.metrics.hamming_many_to_one`)
  and by change-point precision, recall and F1 within ``tolerance`` steps
  (:func:`~npbrs.analysis.metrics.change_point_scores`); the figures are means over the draws (labels differ
  between draws, so the draws' marginals are never averaged).

:func:`evaluate_heldout` writes ``heldout.json`` in the run directory and the same figures under ``heldout`` in
``summary.json``. The run's model is rebuilt from its ``config.json`` (the training demonstrations must still
be where it says), or taken from the driver when ``npbrs run --holdout FILE`` evaluates at the end of a run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from scipy.special import logsumexp

from npbrs.errors import ConfigError, InputError

__all__ = ["DEFAULT_MAX_DRAWS", "DEFAULT_TOLERANCE", "HELDOUT_COLUMNS", "evaluate_heldout", "heldout_columns",
           "write_heldout"]

#: at most this many kept draws enter a held-out evaluation (evenly spaced over the pooled kept draws)
DEFAULT_MAX_DRAWS = 20
#: change points within this many steps of a true one count as found
DEFAULT_TOLERANCE = 5



def _observes_actions(cfg) -> bool:
    """The run's emission scores actions given states (rather than continuous states)."""
    from npbrs.inference.emissions import emission_class

    return emission_class(cfg.emission).observes == "actions"


def _attr(ds, name):
    value = ds.attrs.get(name)
    return None if value is None else str(value)


def _check_compatible(cfg, train: xr.Dataset, held: xr.Dataset, path: str, emission) -> None:
    """InputError (naming the held-out file, the variable and its shape) when ``held`` cannot be scored by the
    run's model, which was built from ``train``."""
    def shape(ds, name):
        return tuple(int(x) for x in ds[name].shape)

    from npbrs.inference.emissions import emission_class

    kind = emission_class(cfg.emission)
    discrete = kind.reads == "state_index"
    if kind.observes == "states" and "state" not in train:
        raise ConfigError(f"{cfg.demos}: held-out evaluation of the ar emission on discrete demonstrations (their "
                          "standardised continuous view) is not supported; run ar on continuous 'state' data")
    needed = ["state_index"] if discrete else ["state"]
    if kind.observes == "actions":
        needed.append("action")
    for name in needed:
        if name not in held:
            have = ", ".join(f"{v} {shape(held, v)}" for v in ("state", "state_index", "action") if v in held)
            raise InputError(f"{path}: variable {name!r} is missing (the run's {cfg.emission} model reads {name!r} "
                             f"like its demonstrations {cfg.demos}, shape {shape(train, name)}); the file has "
                             f"{have or 'neither state nor action'}")
    if not discrete:
        d_train, d_held = train["state"].shape[-1], held["state"].shape[-1]
        if d_train != d_held:
            raise InputError(f"{path}: variable 'state' has shape {shape(held, 'state')}, {d_held} state dimensions; "
                             f"the run's demonstrations {cfg.demos} have {d_train} (shape {shape(train, 'state')})")
    for name in ("domain", "domain_params"):
        a, b = _attr(train, name), _attr(held, name)
        if a != b:
            def said(v):
                return "not set" if v is None else repr(v)

            raise InputError(f"{path}: attribute {name!r} is {said(b)} but in the run's demonstrations {cfg.demos} "
                             f"{said(a)}; held-out demonstrations must come from the same domain")
    if "feature" in train.dims and "features" in train and (
            "features" not in held or held["features"].shape[-1] != train["features"].shape[-1]):
        got = shape(held, "features") if "features" in held else "missing"
        raise InputError(f"{path}: variable 'features' is {got}; the run's demonstrations {cfg.demos} have "
                         f"'features' of shape {shape(train, 'features')} (the run plans with them)")
    if kind.observes == "actions":
        num_actions = _num_actions(emission)
        declared = held.attrs.get("num_actions")
        if declared is not None and int(declared) != num_actions:
            raise InputError(f"{path}: attribute 'num_actions' is {int(declared)} but the run's model has "
                             f"{num_actions} actions")
        action = np.asarray(held["action"].values)
        mask = np.arange(held.sizes["time"])[None, :] < np.asarray(held["length"].values)[:, None]
        bad = mask & ((action < 0) | (action >= num_actions))
        if bad.any():
            n, t = map(int, np.argwhere(bad)[0])
            raise InputError(f"{path}: variable 'action' (shape {shape(held, 'action')}) holds {int(action[n, t])} "
                             f"at [{n}, {t}]; the run's model has {num_actions} actions (0..{num_actions - 1})")


def _num_actions(emission) -> int:
    if hasattr(emission, "mdp"):
        return int(emission.mdp.num_actions)
    return int(emission.num_actions)


def _heldout_view(cfg, train: xr.Dataset, held: xr.Dataset, path: str) -> xr.Dataset:
    """The held-out demonstrations as the run's emission reads them: for rhirl on demonstrations without a
    domain whose file has ``features``, those appended to the state as for the training data."""
    from npbrs.domains.demonstrations import _augment, _file_features, has_simulated_domain

    from npbrs.inference.emissions import emission_class

    # a planner of continuous states learned from demonstrations without a domain plans with their features
    if emission_class(cfg.emission).policy == "planner" and not has_simulated_domain(train) and "features" in train:
        phi, names = _file_features(held, path)
        return _augment(held, phi, names)
    return held


def _rebuild_emission(cfg):
    """The run's emission, built again from its configuration and training demonstrations (and prepared on
    them when preparing fixes something the parameters refer to, as the subgoal candidates)."""
    from npbrs.inference import guards
    from npbrs.inference.emissions import build_emission
    from npbrs.io import load_demonstrations

    if not cfg.demos or not Path(cfg.demos).is_file():
        raise InputError(f"{cfg.demos or '(none)'}: the run's training demonstrations are needed to rebuild its "
                         "model and are not there")
    train = load_demonstrations(cfg.demos)
    with guards.naming(cfg.demos):
        emission, view = build_emission(cfg, train)
        if getattr(emission, "goals", False) is None:
            emission.prepare(view)
    return emission, train


def _all_action_log_probs(emission, theta, data, num_actions: int) -> np.ndarray:
    """log pi_k(a | s_t) of every action (N, T, K, A): the emission's log-likelihood of each action in turn."""
    import jax.numpy as jnp

    if hasattr(emission, "log_policy"):  # rhirl plans once for all actions
        return np.moveaxis(np.asarray(emission.log_policy(theta, data)), 0, -1)  # (A, N, T, K) -> (N, T, K, A)
    return np.stack([np.asarray(emission.log_likelihood(theta, data._replace(action=jnp.full_like(data.action, a))))
                     for a in range(num_actions)], axis=-1)


def _kept_draws(zds, max_draws: int):
    """(chain, zdraw) pairs of the kept draws (the second half of the thinned draws), thinned to max_draws."""
    C, M = zds["z"].shape[:2]
    pairs = [(c, m) for c in range(C) for m in range(M // 2, M)]
    if len(pairs) > max_draws:
        pick = np.unique(np.linspace(0, len(pairs) - 1, max_draws).round().astype(int))
        return [pairs[i] for i in pick], len(pairs)
    return pairs, len(pairs)


def _transitions(z, mask, active, gamma, kappa, min_duration=1):
    """Posterior-mean sticky transition rows over the used modes given pooled training transitions (with a
    minimum duration, the free ones: :func:`npbrs.model.durations.free_transitions`)."""
    import jax.numpy as jnp

    from npbrs.model.durations import free_transitions

    index = {int(k): j for j, k in enumerate(active)}
    K = len(active)
    counts = np.zeros((K, K))
    both = mask[:, 1:] & mask[:, :-1]
    if min_duration > 1:
        both = np.asarray(free_transitions(jnp.asarray(z), jnp.asarray(mask), min_duration))
    src = np.vectorize(index.get)(z[:, :-1][both]) if both.any() else np.zeros(0, int)
    dst = np.vectorize(index.get)(z[:, 1:][both]) if both.any() else np.zeros(0, int)
    np.add.at(counts, (src, dst), 1.0)
    rows = counts + gamma + kappa * np.eye(K)
    return rows / rows.sum(axis=1, keepdims=True)


def evaluate_heldout(run_dir, demos, *, max_draws: int = DEFAULT_MAX_DRAWS, tolerance: int = DEFAULT_TOLERANCE,
                     emission=None, write: bool = True) -> dict:
    """Score a finished run on held-out demonstrations (module docstring).

    Parameters
    ----------
    run_dir : path
        A run directory written by :func:`npbrs.inference.run.run`.
    demos : path
        The held-out demonstrations (netCDF, the format of the run's own).
    max_draws : int >= 1
        At most this many kept draws enter (evenly spaced); forward-backward runs once per draw.
    tolerance : int >= 0
        Steps within which an estimated change point matches a true one.
    emission : Emission, optional
        The run's emission, as the driver built it (default: rebuilt from ``config.json``).
    write : bool
        Write ``heldout.json`` and the ``heldout`` field of ``summary.json``.

    Returns
    -------
    dict
        ``demos``, ``trajectories``, ``steps``, ``draws`` (used), ``kept_draws`` (available), ``observes``,
        ``action_log_lik_per_step``, ``uniform_action_log_lik_per_step`` and ``action_accuracy`` (action
        emissions) or ``state_log_density_per_step`` (ar); with ``true_skill``: ``hamming``,
        ``change_point_precision``, ``change_point_recall``, ``change_point_f1``, ``tolerance``,
        ``switches_per_trajectory``, ``true_switches_per_trajectory``, ``skills_used``.
    """
    import jax
    import jax.numpy as jnp

    from npbrs.analysis.metrics import change_point_scores, count_switches, hamming_distance, hamming_many_to_one
    from npbrs.inference import guards
    from npbrs.inference.programs import restore
    from npbrs.model.durations import forward_backward
    from npbrs.io import load_demonstrations

    if isinstance(max_draws, bool) or not isinstance(max_draws, (int, np.integer)) or max_draws < 1:
        raise ConfigError(f"max_draws must be a positive integer, got {max_draws!r}")
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, np.integer)) or tolerance < 0:
        raise ConfigError(f"--tolerance must be a whole number of steps >= 0, got {tolerance!r}")
    run_dir = Path(run_dir)
    path = str(demos)
    from npbrs.inference import rundir
    from npbrs.inference.config import read_config

    cfg = read_config(run_dir)
    held = load_demonstrations(path)
    zds, post = rundir.read_thinned_draws(run_dir)
    if emission is None:
        emission, train = _rebuild_emission(cfg)
    else:
        train = load_demonstrations(cfg.demos)
    _check_compatible(cfg, train, held, path, emission)
    view = _heldout_view(cfg, train, held, path)
    with guards.naming(path):
        data = emission.prepare(view)
    mask = np.asarray(data.mask, bool)
    if not mask.any():
        raise InputError(f"{path}: no step to score (every trajectory is shorter than the emission's "
                         f"{emission.time_offset} regressor steps)")
    observes_actions = _observes_actions(cfg)
    pairs, available = _kept_draws(zds, int(max_draws))
    names = sorted(v[len("theta_"):] for v in zds.data_vars if v.startswith("theta_"))
    z_all, train_mask = np.asarray(zds["z"].values), np.asarray(zds["mask"].values, bool)
    z_thin = int(zds.attrs.get("z_thin", 1))
    num_sweeps = post["gamma"].shape[1]
    fb = jax.jit(jax.vmap(lambda *a: forward_backward(*a, cfg.min_duration), in_axes=(None, None, 0, 0)))
    num_actions = _num_actions(emission) if observes_actions else 0

    prefix, step_ll, action_probs, decoded = [], [], [], []
    for c, m in pairs:
        theta = restore(emission, {n: np.asarray(zds[f"theta_{n}"].values)[c, min(m, zds[f"theta_{n}"].shape[1] - 1)]
                                   for n in names})
        z_train = z_all[c, m]
        active = np.unique(z_train[train_mask])
        sweep = min((m + 1) * z_thin - 1, num_sweeps - 1)
        trans = _transitions(z_train, train_mask, active, float(post["gamma"][c, sweep]),
                             float(post["kappa"][c, sweep]), cfg.min_duration)
        init = np.full(len(active), 1.0 / len(active))
        ll = np.asarray(emission.log_likelihood(theta, data))[..., active]
        log_z, predicted, smoothed = fb(jnp.asarray(init), jnp.asarray(trans), jnp.asarray(ll), jnp.asarray(mask))
        predicted, smoothed = np.asarray(predicted), np.asarray(smoothed)
        with np.errstate(divide="ignore"):
            log_c = logsumexp(np.log(predicted) + ll, axis=-1)
        log_c = np.where(mask, log_c, 0.0)
        step_ll.append(log_c)
        prefix.append(np.cumsum(log_c, axis=1) - log_c)  # log p_d(y_{<t})
        decoded.append(active[smoothed.argmax(-1)])
        if observes_actions:
            action_probs.append(np.einsum("ntk,ntka->nta", predicted,
                                          np.exp(_all_action_log_probs(emission, theta, data, num_actions)[..., active, :])))
    prefix, step_ll = np.stack(prefix), np.stack(step_ll)  # (D, N, T)
    # the posterior predictive of every held-out sequence, averaged over the draws
    total = logsumexp(step_ll.sum(-1), axis=0) - np.log(len(pairs))  # (N,)
    steps = int(mask.sum())
    result = {"demos": path, "trajectories": int(mask.shape[0]), "steps": steps, "draws": len(pairs),
              "kept_draws": available, "emission": cfg.emission,
              "observes": "actions given states" if observes_actions else "continuous states"}
    if observes_actions:
        weights = np.exp(prefix - logsumexp(prefix, axis=0, keepdims=True))  # w_d(t)
        mixture = np.einsum("dnt,dnta->nta", weights, np.stack(action_probs))
        actions = np.asarray(data.action)
        result["action_log_lik_per_step"] = float(total.sum() / steps)
        result["uniform_action_log_lik_per_step"] = float(-np.log(num_actions))
        result["action_accuracy"] = float((mixture.argmax(-1) == actions)[mask].mean())
    else:
        result["state_log_density_per_step"] = float(total.sum() / steps)
    if "true_skill" in held:
        off = int(emission.time_offset)
        truth = np.asarray(held["true_skill"].values)[:, off : off + mask.shape[1]].astype(np.int64)
        scores = [change_point_scores(z, truth, mask, tolerance=int(tolerance)) for z in decoded]
        result.update({
            "hamming": float(np.mean([hamming_distance(z, truth, mask) for z in decoded])),
            "hamming_many_to_one": float(np.mean([hamming_many_to_one(z, truth, mask) for z in decoded])),
            "change_point_precision": float(np.mean([s["precision"] for s in scores])),
            "change_point_recall": float(np.mean([s["recall"] for s in scores])),
            "change_point_f1": float(np.mean([s["f1"] for s in scores])),
            "tolerance": int(tolerance),
            "switches_per_trajectory": float(np.mean([count_switches(z, mask).mean() for z in decoded])),
            "true_switches_per_trajectory": float(count_switches(truth, mask).mean()),
            "skills_used": float(np.mean([np.unique(z[mask]).size for z in decoded])),
        })
    if write:
        write_heldout(run_dir, result)
    return result


def write_heldout(run_dir, result: dict) -> None:
    """``heldout.json`` first, then the ``heldout`` field of ``summary.json`` (when the run has one)."""
    from npbrs.inference import rundir

    rundir.write_heldout(run_dir, result)


#: the held-out figures of a summary, as table columns: (summary key, column name)
HELDOUT_COLUMNS = (
    ("action_log_lik_per_step", "held-out action log-lik/step"),
    ("action_accuracy", "held-out action accuracy"),
    ("state_log_density_per_step", "held-out log density/step"),
    ("hamming", "held-out Hamming"),
    ("change_point_f1", "held-out change-point F1"),
)


def heldout_columns(summary_or_result: dict) -> dict:
    """The held-out figures of a run's summary (its ``heldout`` field) or of an :func:`evaluate_heldout` result,
    as ``{column name: value}`` for tables (figures the evaluation did not produce are left out)."""
    result = summary_or_result.get("heldout", summary_or_result)
    if not isinstance(result, dict) or "error" in result:
        return {}
    return {name: result[key] for key, name in HELDOUT_COLUMNS if key in result}
