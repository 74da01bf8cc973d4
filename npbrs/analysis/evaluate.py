"""The thesis's measure of inferred skills (3.4.2, Tables 3.1 and 3.2): replay them under the true rewards.

For demonstrations simulated in a discrete domain (:mod:`npbrs.domains`), a run's chosen segmentation z
and the parameters theta of its modes are judged by *using* them: the policy of every inferred mode acts,
mode z_t at step t, in the exogenous randomness of the demonstration it segments (the same cars, the same
hoops), and every step earns the reward of the *true* skill of that step (:mod:`npbrs.domains.replay`).
Replaying the experts with the true segmentation gives the expert's reward, so the ratio of the two says
how much of the expert's behaviour the inferred skills reproduce.

The policy of an inferred mode depends on the emission:

- ``irl`` and ``single`` (:class:`~npbrs.model.emissions.maxent_irl.MaxEntIRL` and its subclass
  :class:`~npbrs.model.emissions.single.SingleReward`): the Boltzmann policy ``theta.log_pi[k]`` (K, S, A)
  of the mode's reward;
- ``subgoal`` (:class:`~npbrs.model.emissions.subgoal.Subgoal`): the Boltzmann policy of the reward
  ``goal_reward`` at the mode's goal state, planned on the full state space with the emission's discount,
  temperature and sweeps (the emission itself keeps it only at the visited states);
- ``ar`` (:class:`~npbrs.model.emissions.ar_gaussian.ARGaussian`, the thesis's uncontrolled LDS comparator,
  run on :func:`~npbrs.domains.replay.continuous_view`): the mode has no policy of its own, so it gets the
  empirical one of the steps assigned to it: in each state, the action those steps took most often
  (ties to the lowest action); in a state they never visited, the mode's most frequent action overall.

By default every policy acts greedily (its most probable action, ties to the lowest index), as the experts
do; ``greedy=False`` draws actions from the policies instead (the AR mode's from its empirical frequencies).
A mode that z never uses never acts, so its policy is immaterial (an empty AR mode gets action 0).

An emission scores steps t' = 0..T'-1 of its own (``mask``, ``z`` of shape (N, T')), which are the dataset's
steps t = t' + ``time_offset`` (the AR emission drops its first ``order`` steps, which are regressors only);
the dataset steps before the offset take the mode of the first scored step (:func:`dataset_segmentation`).

Continuous domains (``rhirl``, :class:`~npbrs.model.emissions.receding_horizon_irl.RecedingHorizonIRL`):
the policy of mode k is the emission's own depth-h planner with reward w_k, planning with the emission's
lookahead model (the true simulator or the learned model it was fitted with) from the replayed state, acting
greedily (or drawing from its Boltzmann policy with ``greedy=False``); the world is the true simulator with
the demonstration's randomness (:func:`~npbrs.domains.replay.replay_continuous`), and the expert's reward
is the planner experts' replay with the true segmentation.
"""

from __future__ import annotations

import numpy as np

from npbrs.analysis.metrics import count_skills, count_switches, majority_labels
from npbrs.domains import FactoredDomain, domain_from_dataset
from npbrs.domains.experts import greedy_policy
from npbrs.domains.replay import (
    replay_continuous,
    replay_continuous_experts,
    replay_experts,
    replay_segmentation,
)
from npbrs.errors import ConfigError, InputError

__all__ = ["dataset_segmentation", "evaluate_segmentation", "mode_policies", "planner_policy"]


def dataset_segmentation(z, time_offset: int, num_steps: int) -> np.ndarray:
    """An emission's segmentation (N, T') on the dataset's steps (N, T): ``out[:, t] = z[:, t - offset]``.

    Parameters
    ----------
    z : int array (N, T')
        Modes of the emission's steps, T' = ``num_steps`` - ``time_offset``.
    time_offset : int >= 0
        The emission's ``time_offset``.
    num_steps : int
        T, the dataset's steps.

    Returns
    -------
    int array (N, T)
        The first ``time_offset`` steps take the mode of step ``time_offset``.
    """
    z = np.asarray(z)
    if z.ndim != 2 or z.shape[1] + time_offset != num_steps or z.shape[1] < 1:
        raise InputError(f"the segmentation has shape {z.shape}; with the emission's time offset {time_offset} "
                         f"a dataset of {num_steps} steps needs (N, {num_steps - time_offset})")
    return np.concatenate([np.repeat(z[:, :1], time_offset, axis=1), z], axis=1).astype(np.int64)


def _greedy_or_probabilities(log_pi: np.ndarray, greedy: bool) -> np.ndarray:
    """Greedy actions (K, S) or normalised probabilities (K, S, A) of log-policies (K, S, A)."""
    if greedy:
        return greedy_policy(log_pi)
    probs = np.exp(log_pi - log_pi.max(axis=-1, keepdims=True))
    return probs / probs.sum(axis=-1, keepdims=True)


def _subgoal_policies(emission, theta, used: np.ndarray, greedy: bool) -> np.ndarray:
    """Policies of every subgoal mode, planned for the modes in ``used`` (the others act uniformly / 0)."""
    import jax.numpy as jnp

    from npbrs.model.planning import boltzmann_log_policy, soft_value_iteration, transitions

    mdp = emission.mdp
    goals = np.asarray(emission.goals)[np.asarray(theta.goal)]
    log_pi = np.full((goals.size, mdp.num_states, mdp.num_actions), -np.log(mdp.num_actions))
    if used.size:
        rewards = np.zeros((used.size, mdp.num_states))
        rewards[np.arange(used.size), goals[used]] = emission.goal_reward
        q, _ = soft_value_iteration(jnp.asarray(rewards), None, None, emission.discount, emission.tau,
                                    emission.num_iters, layout=transitions(mdp.next_state, mdp.prob))
        log_pi[used] = np.asarray(boltzmann_log_policy(q, emission.tau))
    return _greedy_or_probabilities(log_pi, greedy)


def _empirical_policies(states, actions, z, mask, num_modes: int, num_states: int, num_actions: int,
                        greedy: bool) -> np.ndarray:
    """The action frequencies of every mode's steps per state, falling back to the mode's overall ones."""
    counts = np.zeros((num_modes, num_states, num_actions))
    np.add.at(counts, (z[mask], states[mask], actions[mask]), 1.0)
    overall = counts.sum(axis=1, keepdims=True)  # (K, 1, A)
    seen = counts.sum(axis=2, keepdims=True) > 0
    counts = np.where(seen, counts, overall)
    if greedy:
        return counts.argmax(axis=2)
    counts = np.where(counts.sum(axis=2, keepdims=True) > 0, counts, 1.0)  # a mode with no steps: uniform
    return counts / counts.sum(axis=2, keepdims=True)


def mode_policies(ds, emission, z, theta, mask, *, greedy: bool = True,
                  domain: FactoredDomain | None = None) -> np.ndarray:
    """The policy of every inferred mode in the demonstrations' MDP (module docstring).

    Parameters
    ----------
    ds : xarray.Dataset
        Discrete demonstrations (``state_index``, ``action``, ``length``).
    emission : Emission
        The run's emission (irl, single, subgoal or ar).
    z : int array (N, T')
        The inferred segmentation of the emission's steps.
    theta : pytree
        The modes' parameters (leading axis K), as the emission's update returns them.
    mask : bool array (N, T')
        The emission's scored steps.
    greedy : bool
        Return the greedy actions rather than the action probabilities.
    domain : FactoredDomain, optional
        The demonstrations' domain, which sizes the AR modes' policies (default: rebuilt from ``ds``).

    Returns
    -------
    int array (K, S) or float array (K, S, A)
    """
    z, mask = np.asarray(z), np.asarray(mask, dtype=bool)
    policies = _POLICIES.get(getattr(emission, "policy", None))
    if policies is None:
        raise ConfigError(f"the {getattr(emission, 'name', type(emission).__name__)!r} emission has no policy "
                          "to replay; evaluate_segmentation supports irl, single, subgoal and ar")
    return policies(ds, emission, z, theta, mask, greedy, domain)


def _boltzmann_policies(ds, emission, z, theta, mask, greedy, domain) -> np.ndarray:
    """The Boltzmann policy ``theta.log_pi`` (K, S, A) of every mode's reward (irl, single)."""
    return _greedy_or_probabilities(np.asarray(theta.log_pi, dtype=np.float64), greedy)


def _planned_subgoal_policies(ds, emission, z, theta, mask, greedy, domain) -> np.ndarray:
    """The subgoal modes' policies, planned for the modes z uses."""
    return _subgoal_policies(emission, theta, np.unique(z[mask]), greedy)


def _ar_policies(ds, emission, z, theta, mask, greedy, domain) -> np.ndarray:
    """The AR modes' empirical policies on the dataset's steps (the regressor steps take the first mode)."""
    states = np.asarray(ds["state_index"].values)
    actions = np.asarray(ds["action"].values)
    num_steps = states.shape[1]
    full_z = dataset_segmentation(z, emission.time_offset, num_steps)
    full_mask = np.arange(num_steps)[None, :] < np.asarray(ds["length"].values)[:, None]
    domain = domain_from_dataset(ds) if domain is None else domain
    return _empirical_policies(states, actions, full_z, full_mask, int(np.asarray(theta.A).shape[0]),
                               domain.num_states, domain.num_actions, greedy)


#: the replay policies of discrete domains by the emission's ``policy`` (its class attribute)
_POLICIES = {"boltzmann": _boltzmann_policies, "subgoal": _planned_subgoal_policies, "empirical": _ar_policies}


def evaluate_segmentation(ds, emission, z, theta, mask, *, greedy: bool = True, seed: int = 0,
                          domain: FactoredDomain | None = None) -> dict:
    """The thesis's table figures of an inferred segmentation of simulated discrete demonstrations.

    Parameters
    ----------
    ds : xarray.Dataset
        Demonstrations written by :func:`npbrs.domains.experts.simulate_switching` (``domain`` attribute,
        ``state_index``, ``action``, ``true_skill``, ``length`` and the exogenous variables).
    emission : Emission
        The run's emission.
    z : int array (N, T')
        The inferred segmentation of the emission's steps (T' = T - ``emission.time_offset``).
    theta : pytree
        The modes' parameters (leading axis K).
    mask : bool array (N, T')
        The emission's scored steps.
    greedy : bool
        Let the inferred policies act greedily (default, as the experts do) rather than stochastically.
    seed : int
        Seeds the action draws of stochastic policies (``greedy=False``).
    domain : FactoredDomain, optional
        The demonstrations' domain (default: rebuilt from their attributes).

    Returns
    -------
    dict
        ``expert_reward_per_trajectory`` (the experts replayed with the true segmentation),
        ``inferred_reward_per_trajectory`` (the inferred modes' policies following z, rewarded by the
        true skills), ``reward_ratio`` (inferred / expert; None when the expert's reward is 0), both means
        over trajectories; ``switches_per_trajectory`` (of z) and ``true_switches_per_trajectory`` (of the
        true skills over the whole trajectories); ``skills_found`` (distinct modes in z); ``skill_labels``
        ``{mode: true skill name, or None when no true skill holds more than half of the mode's steps}``.
    """
    if "domain" in ds.attrs and "state_index" not in ds and "state" in ds and "true_skill" in ds:
        return _evaluate_continuous(ds, emission, z, theta, mask, greedy=greedy, seed=seed, domain=domain)
    if "domain" not in ds.attrs or "state_index" not in ds or "true_skill" not in ds:
        raise InputError("evaluate_segmentation needs demonstrations simulated in a discrete domain "
                         "(a 'domain' attribute and 'state_index' and 'true_skill' variables)")
    domain = domain_from_dataset(ds) if domain is None else domain
    z, mask = _segmentation(z, mask)
    offset = int(emission.time_offset)
    num_steps = ds.sizes["time"]
    full_z = dataset_segmentation(z, offset, num_steps)
    policies = mode_policies(ds, emission, z, theta, mask, greedy=greedy, domain=domain)
    inferred = replay_segmentation(ds, policies, full_z, rng=np.random.default_rng(seed), domain=domain)
    expert = replay_experts(ds, domain=domain)
    expert_reward = float(expert.reward.mean())
    inferred_reward = float(inferred.reward.mean())

    true_skill = np.asarray(ds["true_skill"].values)
    full_mask = np.arange(num_steps)[None, :] < np.asarray(ds["length"].values)[:, None]
    labels = majority_labels(z, true_skill[:, offset:].astype(np.int64), mask)
    return {
        "expert_reward_per_trajectory": expert_reward,
        "inferred_reward_per_trajectory": inferred_reward,
        "reward_ratio": inferred_reward / expert_reward if expert_reward != 0 else None,
        "switches_per_trajectory": float(np.mean(count_switches(z, mask))),
        "true_switches_per_trajectory": float(np.mean(count_switches(true_skill.astype(np.int64), full_mask))),
        "skills_found": int(count_skills(z, mask)),
        "skill_labels": {mode: None if label is None else domain.skill_names[label]
                         for mode, label in labels.items()},
    }


def planner_policy(emission, theta, *, greedy: bool = True, rng: np.random.Generator | None = None):
    """The policies of rhirl modes as a callable (states (m, d), modes (m,)) -> actions (m,): each state's
    mode plans h steps ahead with the emission's lookahead model and acts greedily (ties to the lowest
    action) or draws from its Boltzmann policy exp(tau Q) (``greedy=False``, with ``rng``)."""
    w = np.asarray(theta.w, dtype=np.float64)
    if not greedy and rng is None:
        raise ConfigError("stochastic planner policies need a numpy Generator `rng`")

    def policy(states, modes):
        q = emission.action_values(w[np.asarray(modes)], states)
        if greedy:
            return greedy_policy(q)
        logits = emission.tau * (q - q.max(axis=1, keepdims=True))
        probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        return (probs.cumsum(axis=1) <= rng.random((len(q), 1))).sum(axis=1).clip(max=q.shape[1] - 1)

    return policy


def _segmentation(z, mask) -> tuple[np.ndarray, np.ndarray]:
    """(z, mask) as arrays, or an InputError unless z holds integers of the mask's shape."""
    z, mask = np.asarray(z), np.asarray(mask, dtype=bool)
    if z.shape != mask.shape or not np.issubdtype(z.dtype, np.integer):
        raise InputError(f"the segmentation must be integers of the mask's shape {mask.shape}, "
                         f"got {z.dtype} {z.shape}")
    return z, mask


def _evaluate_continuous(ds, emission, z, theta, mask, *, greedy, seed, domain):
    """evaluate_segmentation for a continuous domain (module docstring)."""
    if getattr(emission, "policy", None) != "planner":
        raise ConfigError(f"the {getattr(emission, 'name', type(emission).__name__)!r} emission has no policy to "
                          "replay in a continuous domain; evaluate_segmentation supports rhirl there")
    domain = domain_from_dataset(ds) if domain is None else domain
    z, mask = _segmentation(z, mask)
    policy = planner_policy(emission, theta, greedy=greedy, rng=np.random.default_rng(seed))
    inferred = replay_continuous(ds, policy, z, domain=domain)
    expert = replay_continuous_experts(ds, domain=domain)
    expert_reward = float(expert.reward.mean())
    inferred_reward = float(inferred.reward.mean())
    true_skill = np.asarray(ds["true_skill"].values).astype(np.int64)
    labels = majority_labels(z, true_skill, mask)
    return {
        "expert_reward_per_trajectory": expert_reward,
        "inferred_reward_per_trajectory": inferred_reward,
        "reward_ratio": inferred_reward / expert_reward if expert_reward != 0 else None,
        "switches_per_trajectory": float(np.mean(count_switches(z, mask))),
        "true_switches_per_trajectory": float(np.mean(count_switches(true_skill, mask))),
        "skills_found": int(count_skills(z, mask)),
        "skill_labels": {mode: None if label is None else domain.skill_names[label]
                         for mode, label in labels.items()},
    }
