"""Expert policies of the true skills, and demonstrations that switch between them (thesis 3.4.1).

The thesis trained one optimal agent per true reward with Q-learning; here each expert is the exact optimal
policy of its reward, by value iteration on the domain's true model (the limit Q-learning approximates):

    Q_k(s, a) = r_k(s) + gamma * sum_b prob[s, a, b] * V_k(next_state[s, a, b]),   V_k(s) = max_a Q_k(s, a)

with discount ``gamma`` (:data:`DEFAULT_DISCOUNT` = 0.95, an effective horizon of 20 steps, well beyond the
thesis domains' look-ahead of 4 to 6 steps). The expert acts greedily; ties (within a relative 1e-9) go to
the lowest action index, so every expert is deterministic.

Demonstrations (:func:`simulate_switching`) act at every step with the expert of the active skill, which
is sticky: it is kept with probability 1 - switch_prob and otherwise replaced by one of the other skills,
uniformly.

Noisy and misspecified demonstrators (every domain's simulator takes the same two options):
``temperature`` T replaces the greedy expert by a Boltzmann one, P(a | s) = exp(Q(s, a) / T) / sum_b
exp(Q(s, b) / T) with the expert's own Q (here the optimal Q of value iteration); ``epsilon`` E then takes a
uniformly random action with probability E: P(a | s) = (1 - E) P_expert(a | s) + E / A
(:func:`noisy_action_probs`). Their random numbers come from a stream of their own (:func:`noise_rng`), so the
world (exogenous paths, initial positions, skill sequences) is the one the same seed gives without noise,
and with neither option the demonstrations are exactly those of the greedy experts.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import xarray as xr

from npbrs.domains.factored import FactoredDomain, _sample_categorical
from npbrs.domains.registry import get_domain
from npbrs.errors import ConfigError
from npbrs.model.mdp import TabularMDP

__all__ = ["DEFAULT_DISCOUNT", "check_noise", "expert_policies", "greedy_policy", "noise_rng", "noisy_action_probs",
           "noisy_chooser", "simulate_switching", "value_iteration"]

#: spawn keys of the SeedSequence children that seed the demonstrators' noise and the distractor features (far
#: from the children 0, 1, 2, ... the simulators spawn for their worlds)
NOISE_SPAWN_KEY = 2**31 - 2
DISTRACTOR_SPAWN_KEY = 2**31 - 3

#: discount of the experts' value iteration
DEFAULT_DISCOUNT = 0.95


def _transition_matrix(mdp: TabularMDP) -> scipy.sparse.csr_matrix:
    """P[(s, a), s'] as a sparse (S * A, S) matrix (duplicate successors summed)."""
    num_s, num_a, num_b = mdp.next_state.shape
    rows = np.repeat(np.arange(num_s * num_a), num_b)
    return scipy.sparse.csr_matrix((mdp.prob.ravel(), (rows, mdp.next_state.ravel())),
                                   shape=(num_s * num_a, num_s))


def value_iteration(mdp: TabularMDP, rewards: np.ndarray, discount: float = DEFAULT_DISCOUNT,
                    tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Optimal values of state rewards by (hard) value iteration.

    Iterates V <- max_a [r + gamma P_a V] until successive iterates differ by less than
    tol * (1 - gamma) / gamma, which bounds the error of V by ``tol``.

    Parameters
    ----------
    mdp : TabularMDP
    rewards : float array (K, S) or (S,)
        r_k(s), one row per reward.
    discount : float in [0, 1)
    tol : float > 0

    Returns
    -------
    values : float array (K, S) or (S,)
        V_k(s).
    q : float array (K, S, A) or (S, A)
        Q_k(s, a) = r_k(s) + gamma * E[V_k(s') | s, a].
    """
    if not 0.0 <= discount < 1.0:
        raise ConfigError(f"discount must be in [0, 1), got {discount!r}")
    if not tol > 0:
        raise ConfigError(f"tol must be positive, got {tol!r}")
    rewards = np.asarray(rewards, dtype=np.float64)
    single = rewards.ndim == 1
    rewards = np.atleast_2d(rewards)
    num_s, num_a = mdp.num_states, mdp.num_actions
    if rewards.shape[1] != num_s:
        raise ConfigError(f"rewards must have {num_s} states, got shape {rewards.shape}")
    transition = _transition_matrix(mdp)
    threshold = tol * (1.0 - discount) / discount if discount > 0 else np.inf
    values = rewards.copy()
    while True:
        q = rewards[:, :, None] + discount * (transition @ values.T).T.reshape(-1, num_s, num_a)
        new_values = q.max(axis=2)
        converged = np.max(np.abs(new_values - values)) < threshold
        values = new_values
        if converged:
            break
    return (values[0], q[0]) if single else (values, q)


def greedy_policy(q: np.ndarray) -> np.ndarray:
    """argmax_a Q(s, a) over the last axis, ties within 1e-9 * max(1, max |Q|) going to the lowest action."""
    q = np.asarray(q)
    tie = 1e-9 * max(1.0, float(np.max(np.abs(q))))
    return np.argmax(q >= q.max(axis=-1, keepdims=True) - tie, axis=-1)


def expert_policies(domain: FactoredDomain, discount: float = DEFAULT_DISCOUNT) -> np.ndarray:
    """The deterministic optimal policy of every true skill of ``domain``, shape (K, S) of actions."""
    _, q = value_iteration(domain.mdp, domain.true_rewards, discount)
    return greedy_policy(q)


def check_noise(epsilon, temperature) -> tuple[float, float | None]:
    """(epsilon, temperature) checked: epsilon a probability, temperature None or positive; ConfigError."""
    if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float, np.floating)) or not 0.0 <= epsilon <= 1.0:
        raise ConfigError(f"--epsilon must be a probability in [0, 1], got {epsilon!r}")
    if temperature is not None and (isinstance(temperature, bool) or not isinstance(temperature, (int, float, np.floating))
                                    or not np.isfinite(temperature) or not temperature > 0):
        raise ConfigError(f"--temperature must be a positive number, got {temperature!r}")
    return float(epsilon), None if temperature is None else float(temperature)


def noise_rng(seed: int) -> np.random.Generator:
    """The demonstrators' own random stream for ``seed`` (independent of the world's streams)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(NOISE_SPAWN_KEY,)))


def noisy_action_probs(q: np.ndarray, epsilon: float = 0.0, temperature: float | None = None) -> np.ndarray:
    """P(a | s) of a noisy expert from its Q (..., A) (module docstring): greedy (ties to the lowest action) or
    Boltzmann exp(Q / T), mixed with the uniform policy with weight epsilon."""
    q = np.asarray(q, dtype=np.float64)
    num_actions = q.shape[-1]
    if temperature is None:
        probs = np.eye(num_actions)[greedy_policy(q)]
    else:
        logits = (q - q.max(axis=-1, keepdims=True)) / temperature
        probs = np.exp(logits)
        probs /= probs.sum(axis=-1, keepdims=True)
    return (1.0 - epsilon) * probs + epsilon / num_actions


def noisy_chooser(epsilon: float, temperature: float | None, rng: np.random.Generator | None, greedy):
    """choose(q (m, A)) -> actions (m,): ``greedy(q)`` without noise (drawing no random number), else one draw
    per row from :func:`noisy_action_probs` with ``rng``."""
    if epsilon == 0.0 and temperature is None:
        return greedy

    def choose(q):
        return _sample_categorical(rng, noisy_action_probs(q, epsilon, temperature))

    return choose


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_switching(num_trajectories, length, switch_prob, seed,
                    trajectories_name: str = "num_trajectories") -> tuple[int, int, float, int]:
    """The arguments every recorder of switching demonstrations takes, checked: (num_trajectories, length,
    switch_prob, seed) as int, int, float and int, or a ConfigError naming the argument (the first as
    ``trajectories_name``)."""
    num_trajectories = _check_positive_int(trajectories_name, num_trajectories)
    length = _check_positive_int("length", length)
    if isinstance(switch_prob, bool) or not isinstance(switch_prob, (int, float)) \
            or not 0.0 <= switch_prob <= 1.0:
        raise ConfigError(f"switch_prob must be a probability in [0, 1], got {switch_prob!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return num_trajectories, length, float(switch_prob), int(seed)


def simulate_switching(domain: FactoredDomain | str, num_trajectories: int, length: int, switch_prob: float,
                       seed: int, *, discount: float = DEFAULT_DISCOUNT,
                       policies: np.ndarray | None = None, epsilon: float = 0.0,
                       temperature: float | None = None, distractors: int = 0) -> xr.Dataset:
    """Demonstrations that switch between the experts of the true skills.

    Per trajectory: an exogenous path e_0..e_T, a uniform initial position and a uniform first skill z_0;
    then z_t = z_{t-1} with probability 1 - ``switch_prob``, else a uniformly drawn other skill; the agent
    acts with the expert of z_t from its state s_t (:meth:`FactoredDomain.rollout`). The reward of step t is
    the true skill's reward of the state reached, r_{z_t}(s_{t+1}).

    Parameters
    ----------
    domain : FactoredDomain or str
        A domain, or a registered name (default parameters).
    num_trajectories, length : int >= 1
        N and T.
    switch_prob : float in [0, 1]
        The chance per step of switching skill.
    seed : int >= 0
        Seeds a numpy Generator, split into independent streams for the exogenous paths, initial positions
        and skill sequences.
    discount : float in [0, 1)
        The experts' discount (stored as an attribute so the experts can be rebuilt for replay).
    policies : int array (K, S), optional
        The experts, when already computed with :func:`expert_policies` (for ``domain`` and ``discount``).
    epsilon, temperature : float
        Noisy demonstrators (module docstring): a random action with probability epsilon, Boltzmann experts
        exp(Q / temperature) instead of greedy ones (None).
    distractors : int >= 0
        Reward features the true rewards do not use, written into the file (:mod:`npbrs.domains.distractors`).

    Returns
    -------
    xarray.Dataset
        ``state_index``, ``action``, ``true_skill``, ``reward`` (trajectory, time); ``length`` (trajectory);
        the domain's exogenous variables (e.g. ``car_distance`` (trajectory, step, lane) or ``hoop``
        (trajectory, slice)); attributes ``domain``, ``domain_params`` (JSON), ``seed``, ``switch_prob``,
        ``discount``, ``num_states``, ``num_actions`` and the comma-separated ``skill_names`` and
        ``action_names``.
    """
    if isinstance(domain, str):
        domain = get_domain(domain)
    num_trajectories, length, switch_prob, seed = check_switching(num_trajectories, length, switch_prob, seed)
    if isinstance(discount, bool) or not isinstance(discount, (int, float)) or not 0.0 <= discount < 1.0:
        raise ConfigError(f"discount must be in [0, 1), got {discount!r}")
    epsilon, temperature = check_noise(epsilon, temperature)
    noisy = epsilon > 0.0 or temperature is not None
    if noisy:  # the experts' Q, for Boltzmann and epsilon-greedy action probabilities
        _, q = value_iteration(domain.mdp, domain.true_rewards, discount)
        policies = noisy_action_probs(q, epsilon, temperature)
    elif policies is None:
        policies = expert_policies(domain, discount)
    elif np.shape(policies) != (domain.num_skills, domain.num_states) \
            or not np.issubdtype(np.asarray(policies).dtype, np.integer):
        raise ConfigError(f"policies must be integer actions of shape (K, S) = "
                          f"{(domain.num_skills, domain.num_states)}, got shape {np.shape(policies)}")

    rng_exo, rng_position, rng_skill = np.random.default_rng(int(seed)).spawn(3)
    exogenous = domain.sample_exogenous(rng_exo, num_trajectories, length + 1)
    initial_position = domain.sample_initial_position(rng_position, num_trajectories)
    skills = _sticky_skills(rng_skill, num_trajectories, length, domain.num_skills, float(switch_prob))
    path = domain.rollout(exogenous, initial_position, np.asarray(policies), skills,
                          rng=noise_rng(seed) if noisy else None)
    reward = domain.true_rewards[skills, path.next_state_index]

    dims = ("trajectory", "time")
    data_vars = {
        "state_index": (dims, path.state_index),
        "action": (dims, path.action),
        "true_skill": (dims, skills),
        "reward": (dims, reward),
        "length": (("trajectory",), np.full(num_trajectories, length, dtype=np.int64)),
        **domain.exogenous_variables(exogenous),
    }
    attrs = {
        "domain": domain.name,
        "domain_params": domain.params_json(),
        "seed": int(seed),
        "switch_prob": float(switch_prob),
        "discount": float(discount),
        "num_states": domain.num_states,
        "num_actions": domain.num_actions,
        "skill_names": ",".join(domain.skill_names),
        "action_names": ",".join(domain.action_names),
    }
    ds = xr.Dataset(data_vars, attrs=attrs)
    if noisy:
        ds.attrs.update(noise_attrs(epsilon, temperature))
    if distractors:
        from npbrs.domains.distractors import add_distractors

        ds = add_distractors(ds, domain, distractors, seed)
    return ds


def noise_attrs(epsilon: float, temperature: float | None) -> dict:
    """The attributes recording a noisy demonstrator (only written when there is noise)."""
    return {"epsilon": float(epsilon), "temperature": "greedy" if temperature is None else float(temperature)}


def _sticky_skills(rng: np.random.Generator, num_trajectories: int, length: int, num_skills: int,
                   switch_prob: float) -> np.ndarray:
    """Skill sequences (N, T): z_0 uniform; on a switch (probability switch_prob) another skill, uniformly."""
    switch = rng.random((num_trajectories, length)) < switch_prob
    shift = rng.integers(1, num_skills, size=(num_trajectories, length)) * switch
    shift[:, 0] = rng.integers(num_skills, size=num_trajectories)
    return np.cumsum(shift, axis=1) % num_skills
