"""Replaying skills in the world of the demonstrations, scored by the true skills (thesis 3.4.2, Table 3.1).

The thesis measures inferred skills by "using the inferred skills in the original trajectories according
to the corresponding inferred segmentation", with reward "assigned according to the original reward
function and switching behaviour". Precisely, for each demonstration n of length L_n:

1. The agent starts where the demonstrator started: p_0 = the position of ``state_index[n, 0]``.
2. The exogenous path e_0..e_T (the cars, the hoops) is the demonstration's own, read from its stored
   exogenous variables, so the replay meets the same world whatever it does.
3. At step t = 0..L_n-1 the agent is in its *replayed* state s_t = (p_t, e_t), not the demonstrated one;
   it acts with the policy of the inferred skill z_t: a_t = policy[z_t, s_t] (greedy) or
   a_t ~ policy[z_t, s_t, :] (stochastic; drawn with the caller's Generator), and moves to
   s_{t+1} = (move[p_t, a_t], e_{t+1}).
4. Step t earns the reward of the *true* skill of step t for the state reached: r_{true_skill[n, t]}(s_{t+1}).

The replay's reward is the sum over t < L_n. Replaying the experts with the true segmentation
(:func:`replay_experts`) reproduces the demonstrations exactly, so its reward is the expert's reward.

:func:`continuous_view` gives discrete demonstrations the continuous ``state`` the AR Gaussian emission
reads (the thesis's LDS comparator runs on the same demonstrations as NPBRS).

Continuous domains (:mod:`npbrs.domains.continuous`) replay the same way (:func:`replay_continuous`): the
agent starts in the demonstration's first state, the world's randomness is the demonstration's own (the
simulation's world Generator, rebuilt from the ``seed`` attribute: a continuous domain's ``step`` draws
the same random numbers whatever the agent does), the policy of z_t acts in the replayed state s_t, and
step t earns r_{true_skill[n, t]}(s_{t+1}) = true_weights[true_skill] . phi(s_{t+1}).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import xarray as xr

from npbrs.domains.experts import DEFAULT_DISCOUNT, expert_policies
from npbrs.domains.factored import FactoredDomain
from npbrs.domains.registry import domain_from_dataset
from npbrs.errors import InputError
from npbrs.model.mdp import TabularMDP, validate_demonstrations_fit

__all__ = ["ContinuousReplay", "Replay", "continuous_view", "replay_continuous", "replay_continuous_experts",
           "replay_experts", "replay_segmentation"]


class Replay(NamedTuple):
    """A replay of skills in the demonstrations' exogenous paths.

    Attributes
    ----------
    reward : float array (N,)
        Total true reward of each trajectory, sum_{t < L_n} r_{true_skill[n, t]}(s_{t+1}).
    step_reward : float array (N, T)
        The reward of every step; 0 at steps t >= L_n.
    state_index : int array (N, T)
        The replayed states s_t (steps t >= L_n are continued with skill 0 and carry no reward).
    action : int array (N, T)
        The replayed actions a_t.
    """

    reward: np.ndarray
    step_reward: np.ndarray
    state_index: np.ndarray
    action: np.ndarray


def _demonstration_arrays(demos, domain: FactoredDomain) -> tuple[np.ndarray, ...]:
    """(initial positions (N,), exogenous paths (N, T + 1), true skills (N, T), step mask (N, T))."""
    for name in ("state_index", "length", "true_skill"):
        if name not in demos:
            raise InputError(f"the demonstrations have no {name!r} variable, which replay needs")
    states = np.asarray(demos["state_index"].values)
    if states.ndim != 2 or tuple(demos["state_index"].dims) != ("trajectory", "time"):
        raise InputError("variable 'state_index' must have dims ('trajectory', 'time')")
    num_traj, num_steps = states.shape
    if num_traj < 1 or num_steps < 1:
        raise InputError("the demonstrations have no steps to replay")
    lengths = np.asarray(demos["length"].values)
    if lengths.shape != (num_traj,) or not np.issubdtype(lengths.dtype, np.integer) \
            or lengths.min() < 1 or lengths.max() > num_steps:
        raise InputError(f"variable 'length' must hold {num_traj} integers in [1, {num_steps}]")
    mask = np.arange(num_steps)[None, :] < lengths[:, None]
    true_skill = np.asarray(demos["true_skill"].values)
    if true_skill.shape != states.shape or not np.issubdtype(true_skill.dtype, np.integer):
        raise InputError(f"variable 'true_skill' must be integers of shape {states.shape}")
    if ((true_skill < 0) | (true_skill >= domain.num_skills))[mask].any():
        raise InputError(f"variable 'true_skill' must hold skill indices in [0, {domain.num_skills})")
    position, _ = domain.split_state_index(states[:, 0])
    exogenous = domain.exogenous_from_dataset(demos)
    if exogenous.shape != (num_traj, num_steps + 1):
        raise InputError(f"the stored exogenous path has {exogenous.shape[1]} steps; replaying "
                         f"{num_steps} steps needs {num_steps + 1}")
    return position, exogenous, np.where(mask, true_skill, 0), mask


def _check_policies(policies, domain: FactoredDomain) -> np.ndarray:
    """Policies as (K, S) actions or (K, S, A) probabilities, validated against the domain."""
    policies = np.asarray(policies)
    num_s, num_a = domain.num_states, domain.num_actions
    if policies.ndim == 2 and policies.shape[1] == num_s:
        if not np.issubdtype(policies.dtype, np.integer) or policies.min() < 0 or policies.max() >= num_a:
            raise InputError(f"greedy policies (K, S) must hold integer actions in [0, {num_a})")
        return policies.astype(np.int64)
    if policies.ndim == 3 and policies.shape[1:] == (num_s, num_a):
        policies = policies.astype(np.float64)
        if not np.isfinite(policies).all() or policies.min() < 0 \
                or not np.allclose(policies.sum(axis=2), 1.0, atol=1e-6):
            raise InputError("stochastic policies (K, S, A) must be finite, non-negative, "
                             "and sum to 1 over actions")
        return policies
    raise InputError(f"policies must have shape (K, S) = (K, {num_s}) of actions or (K, S, A) = (K, {num_s}, "
                     f"{num_a}) of action probabilities, got {policies.shape}")


def replay_segmentation(demos, policies, segmentation, *, rng: np.random.Generator | None = None,
                        domain: FactoredDomain | None = None) -> Replay:
    """Replay inferred skills following an inferred segmentation, scored by the true skills.

    The replay is the one the module docstring describes.

    Parameters
    ----------
    demos : xarray.Dataset
        Demonstrations as :func:`npbrs.domains.experts.simulate_switching` writes them: ``state_index``,
        ``true_skill`` (trajectory, time), ``length`` (trajectory) and the domain's exogenous variables.
    policies : int array (K, S) or float array (K, S, A)
        The inferred skills' greedy actions or action probabilities per state.
    segmentation : int array (N, T)
        The inferred skill z_t of every step, in [0, K) at steps t < L_n (ignored after).
    rng : numpy Generator, optional
        Draws the actions of stochastic policies; required for them.
    domain : FactoredDomain, optional
        The demonstrations' domain (default: rebuilt from their ``domain`` and ``domain_params`` attributes).

    Returns
    -------
    Replay
    """
    domain = domain_from_dataset(demos) if domain is None else domain
    position, exogenous, true_skill, mask = _demonstration_arrays(demos, domain)
    policies = _check_policies(policies, domain)
    z = np.asarray(segmentation)
    if z.shape != mask.shape or not np.issubdtype(z.dtype, np.integer):
        raise InputError(f"the segmentation must be integers of shape (N, T) = {mask.shape}, "
                         f"got {z.dtype} {z.shape}")
    if ((z < 0) | (z >= policies.shape[0]))[mask].any():
        raise InputError("the segmentation must hold skill indices in "
                         f"[0, K = {policies.shape[0]}) at every step")
    path = domain.rollout(exogenous, position, policies, np.where(mask, z, 0), rng)
    step_reward = np.where(mask, domain.true_rewards[true_skill, path.next_state_index], 0.0)
    return Replay(step_reward.sum(axis=1), step_reward, path.state_index, path.action)


def replay_experts(demos, *, policies: np.ndarray | None = None,
                   domain: FactoredDomain | None = None) -> Replay:
    """Replay the experts of the true skills following the true segmentation: the expert's reward.

    Parameters
    ----------
    demos : xarray.Dataset
        As for :func:`replay_segmentation`.
    policies : int array (K, S), optional
        The experts (default: :func:`npbrs.domains.experts.expert_policies` with the demonstrations'
        ``discount`` attribute, or :data:`~npbrs.domains.experts.DEFAULT_DISCOUNT`).
    domain : FactoredDomain, optional
        As for :func:`replay_segmentation`.

    Returns
    -------
    Replay
    """
    if "true_skill" not in demos:
        raise InputError("the demonstrations have no 'true_skill' variable, so there is no expert to replay")
    domain = domain_from_dataset(demos) if domain is None else domain
    if policies is None:
        policies = expert_policies(domain, float(demos.attrs.get("discount", DEFAULT_DISCOUNT)))
    return replay_segmentation(demos, policies, demos["true_skill"].values, domain=domain)


def _independent_columns(diffs: np.ndarray, rtol: float) -> list[int]:
    """Columns of ``diffs`` (M, D), in order, each kept when its part outside the span of the columns kept
    before it has more than ``rtol`` of its norm: a linearly independent set spanning all columns."""
    kept: list[int] = []
    for j in range(diffs.shape[1]):
        column = diffs[:, j]
        norm = np.linalg.norm(column)
        if norm == 0.0:
            continue
        if kept:
            basis = diffs[:, kept]
            column = column - basis @ np.linalg.lstsq(basis, column, rcond=None)[0]
        if np.linalg.norm(column) > rtol * norm:
            kept.append(j)
    return kept


def continuous_view(demos, *, mdp: TabularMDP | None = None, rtol: float = 1e-6) -> xr.Dataset:
    """Discrete demonstrations with a continuous ``state``: the features of each step, standardised.

    Step t becomes the vector ``x_t = [phi(s_t), onehot(a_t)]`` of the MDP's reward features of the state
    and the one-hot action. A VAR model of x (the ar emission) needs the covariance of its first
    differences (its prior scale, :meth:`~npbrs.model.emissions.ar_gaussian.ARGaussian.from_dataset`) to
    be non-singular, which features of a discrete domain rarely give (a one-hot group sums to 1, a feature
    may never change), so only a linearly independent subset of the columns is kept: in order, a column
    stays when its first differences x_{t+1} - x_t (pooled over the steps within each trajectory) are not a
    linear combination of those of the columns kept before it (relative residual above ``rtol``); a
    constant column goes, and of a one-hot group whose every member varies, the last. The kept columns are
    then standardised to mean 0 and variance 1 over the steps within the lengths; padding is 0.

    Parameters
    ----------
    demos : xarray.Dataset
        Discrete demonstrations (``state_index``, ``action``, ``length``).
    mdp : TabularMDP, optional
        The MDP whose ``features`` are phi and whose action count sizes the one-hot (default: the model of
        the domain the demonstrations were simulated in, :func:`~npbrs.domains.domain_from_dataset`).
    rtol : float > 0
        The relative residual below which a column counts as dependent.

    Returns
    -------
    xarray.Dataset
        ``demos`` with ``state`` (trajectory, time, state_dim) added, the coordinate ``state_dim`` naming
        the kept columns (feature names when the domain has them, else ``feature_j``; ``action_NAME``),
        and the attribute ``state_view`` describing the construction.
    """
    if "state" in demos:
        raise InputError("the demonstrations already have a continuous 'state' variable")
    if mdp is None:
        domain = domain_from_dataset(demos)
        mdp, feature_names, action_names = domain.mdp, domain.feature_names, domain.action_names
    else:
        feature_names = tuple(f"feature_{j}" for j in range(mdp.num_features))
        action_names = tuple(str(a) for a in range(mdp.num_actions))
    states, actions, mask = validate_demonstrations_fit(demos, mdp, source="demonstrations")
    onehot = np.eye(mdp.num_actions)[actions]
    raw = np.concatenate([np.asarray(mdp.features, dtype=np.float64)[states], onehot], axis=-1)
    names = np.array([*feature_names, *(f"action_{a}" for a in action_names)])
    within = mask[:, 1:] & mask[:, :-1]
    kept = _independent_columns((raw[:, 1:] - raw[:, :-1])[within], rtol)
    if not kept:
        raise InputError("the demonstrations' features never change between steps (or no trajectory has two "
                         "steps): a continuous view for the ar emission has no columns")
    values = raw[..., kept]
    mean, std = values[mask].mean(axis=0), values[mask].std(axis=0)
    state = np.where(mask[..., None], (values - mean) / std, 0.0)
    view = demos.assign(state=(("trajectory", "time", "state_dim"), state))
    view = view.assign_coords(state_dim=names[kept])
    view.attrs["state_view"] = ("continuous_view: reward features phi(s_t) and one-hot action a_t, linearly "
                                "independent first differences, standardised")
    return view


class ContinuousReplay(NamedTuple):
    """A replay of skills in a continuous domain.

    Attributes
    ----------
    reward : float array (N,)
        Total true reward of each trajectory.
    step_reward : float array (N, T)
        The reward of every step; 0 at steps t >= L_n.
    state : float array (N, T + 1, d)
        The replayed states s_0..s_T.
    action : int array (N, T)
        The replayed actions.
    """

    reward: np.ndarray
    step_reward: np.ndarray
    state: np.ndarray
    action: np.ndarray


def replay_continuous(demos, policy, segmentation, *, domain=None) -> ContinuousReplay:
    """Replay skills in a continuous domain following a segmentation, scored by the true skills.

    Parameters
    ----------
    demos : xarray.Dataset
        Demonstrations written by :func:`npbrs.domains.continuous.simulate_switching` (``state``,
        ``true_skill``, ``length`` and the ``seed`` attribute).
    policy : callable (states (N, d), modes (N,)) -> actions (N,)
        The skills' policies.
    segmentation : int array (N, T)
        The mode acting at every step (ignored at steps t >= L_n, where mode 0 acts unrewarded).
    domain : ContinuousDomain, optional
        Default: rebuilt from the demonstrations' attributes.

    Returns
    -------
    ContinuousReplay
    """
    from npbrs.domains.continuous import rollout, world_rngs

    domain = domain_from_dataset(demos) if domain is None else domain
    for name in ("state", "true_skill", "length"):
        if name not in demos:
            raise InputError(f"the demonstrations have no {name!r} variable, which replay needs")
    if "seed" not in demos.attrs:
        raise InputError("the demonstrations have no 'seed' attribute, so their world cannot be replayed")
    states = np.asarray(demos["state"].values, dtype=np.float64)
    num_traj, num_steps = states.shape[:2]
    mask = np.arange(num_steps)[None, :] < np.asarray(demos["length"].values)[:, None]
    z = np.asarray(segmentation)
    if z.shape != mask.shape or not np.issubdtype(z.dtype, np.integer):
        raise InputError(f"the segmentation must be integers of shape (N, T) = {mask.shape}, got {z.dtype} {z.shape}")
    true_skill = np.where(mask, np.asarray(demos["true_skill"].values), 0)
    rng_world, _, _ = world_rngs(int(demos.attrs["seed"]))
    path, actions = rollout(domain, states[:, 0], np.where(mask, z, 0), policy, rng_world)
    phi = domain.features(path[:, 1:].reshape(-1, path.shape[-1])).reshape(num_traj, num_steps, -1)
    weights = np.asarray(domain.true_weights, dtype=np.float64)[true_skill]
    step_reward = np.where(mask, np.einsum("ntf,ntf->nt", phi, weights), 0.0)
    return ContinuousReplay(step_reward.sum(axis=1), step_reward, path, actions)


def replay_continuous_experts(demos, *, domain=None) -> ContinuousReplay:
    """Replay the planner experts of the true skills following the true segmentation: the expert's reward
    (it reproduces the demonstrations exactly)."""
    from npbrs.domains.continuous import expert_policy

    if "true_skill" not in demos:
        raise InputError("the demonstrations have no 'true_skill' variable, so there is no expert to replay")
    domain = domain_from_dataset(demos) if domain is None else domain
    return replay_continuous(demos, expert_policy(domain), np.asarray(demos["true_skill"].values), domain=domain)
