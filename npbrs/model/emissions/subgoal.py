"""The subgoal emission ("subgoal"): each skill is a goal state (the BNIRL / CST-style comparator).

Mode k has a goal g_k among G candidate states; its reward is ``goal_reward`` at the goal and 0 elsewhere
(a state reward, collected on leaving the goal), and step t emits its action with the same Boltzmann
likelihood as the irl emission, so only the reward family differs between the two comparators:

    p(a_t | s_t, z_t = k) = pi_{g_k}(a_t | s_t),   pi_g from soft value iteration with temperature tau.

Goals are drawn from the visited states (Michini and How), so the policy of every candidate is computed
once, in ``prepare``, at the visited states only: a (G, U, A) table for U visited states (memory G U A),
carried in the data. The candidates are part of the emission (p0 is uniform over them, and a mode's
parameter is an index among them), so they are fixed when it is built: ``goals``, or the states a Dataset
visits with :meth:`Subgoal.from_dataset` (what ``npbrs run`` does with the training demonstrations); other
data sets (held-out ones) are then prepared against the same candidates.

p0 is uniform over candidates; ``update`` is the exact Gibbs draw
p(g_k | z, data) propto exp(sum_{t: z_t = k} log pi_g(a_t | s_t)) (an empty mode draws from p0), so
``exact_update`` is True. ``propose`` draws g from 0.5 p(g | window) + 0.5 p0. :meth:`fit` (the fitted start
of chains) is the most probable goal of every mode given its steps.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.model.mdp import TabularMDP, validate_demonstrations_fit, validate_mdp
from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions.base import Emission
from npbrs.model.emissions.maxent_irl import default_num_iters
from npbrs.model.planning import boltzmann_log_policy, soft_value_iteration, transitions

__all__ = ["Subgoal", "SubgoalParams", "SubgoalData"]


class SubgoalParams(NamedTuple):
    """Parameters of K subgoal modes.

    Attributes
    ----------
    goal : int32 (K,)
        Index of every mode's goal among the candidates (``Subgoal.goals``).
    """

    goal: jnp.ndarray


class SubgoalData(NamedTuple):
    """Demonstrations with the per-candidate policies at the visited states.

    Attributes
    ----------
    state, action : int32 (N, T)
        State indices and actions (0 at padded steps).
    mask : bool (N, T)
    slot : int32 (N, T)
        Row of each step's state among the visited states.
    table : float (G, U, A)
        log pi_g(a | u) for every candidate goal g and visited state u.
    """

    state: jnp.ndarray
    action: jnp.ndarray
    mask: jnp.ndarray
    slot: jnp.ndarray
    table: jnp.ndarray


class Subgoal(Emission):
    """Goal-state emission on a tabular MDP.

    Parameters
    ----------
    mdp : TabularMDP
    discount : float in [0, 1)
    tau : float > 0
        Inverse temperature of the Boltzmann policies.
    num_iters : int, optional
        Soft value-iteration sweeps; default ``default_num_iters(discount)``.
    goal_reward : float
        Reward at the goal state.
    goals : int array (G,), optional
        Candidate goal states. :meth:`from_dataset` takes the states a Dataset visits; without either, the
        emission has no candidates and cannot prepare data.
    chunk : int
        Candidates planned at once in ``prepare`` (bounds its memory to chunk x S x A).
    """

    name = "subgoal"
    observes, reads, discount_interval = "actions", "state_index", "[0, 1)"
    policy = "subgoal"
    exact_update = True
    fits = True

    def __init__(self, mdp: TabularMDP, discount: float = 0.95, tau: float = 5.0, num_iters: int | None = None,
                 goal_reward: float = 1.0, goals=None, chunk: int = 64):
        if not 0.0 <= discount < 1.0 or not tau > 0 or int(chunk) != chunk or chunk < 1 or (
                num_iters is not None and (int(num_iters) != num_iters or num_iters < 1)):
            raise ConfigError(f"{self.name} emission: need discount in [0, 1), tau > 0 and whole num_iters, "
                              f"chunk >= 1; got discount={discount}, tau={tau}, num_iters={num_iters}, "
                              f"chunk={chunk}")
        self.mdp = validate_mdp(mdp, source="mdp")
        self.discount, self.tau, self.goal_reward = float(discount), float(tau), float(goal_reward)
        self.num_iters = default_num_iters(discount) if num_iters is None else int(num_iters)
        self.chunk = int(chunk)
        self._layout = transitions(self.mdp.next_state, self.mdp.prob)
        self.goals = None if goals is None else self._check_goals(goals)

    def _check_goals(self, goals) -> np.ndarray:
        goals = np.asarray(goals)
        if goals.ndim != 1 or goals.size == 0 or not np.issubdtype(goals.dtype, np.integer):
            raise InputError(f"{self.name} emission: 'goals' must be a non-empty 1-d integer array, got "
                             f"shape {goals.shape} dtype {goals.dtype}")
        bad = (goals < 0) | (goals >= self.mdp.num_states)
        if bad.any():
            raise InputError(f"{self.name} emission: 'goals'[{int(np.argmax(bad))}] = {goals[bad][0]} is "
                             f"outside the states [0, {self.mdp.num_states})")
        return np.unique(goals).astype(np.int32)

    @classmethod
    def from_dataset(cls, mdp: TabularMDP, dataset, **options) -> "Subgoal":
        """The emission whose candidate goals are the states ``dataset`` visits within the trajectories'
        lengths (unless ``goals`` is among the options); the other options are the constructor's.

        Raises InputError naming the variable when the demonstrations do not fit the MDP, or when they have
        no step to take a candidate from."""
        emission = cls(mdp, **options)
        if emission.goals is None:
            state, _, mask = validate_demonstrations_fit(dataset, emission.mdp, source="demonstrations")
            if not mask.any():
                raise InputError("demonstrations: no steps inside the trajectories' lengths; the subgoal "
                                 "emission needs visited states as candidate goals")
            # the candidates are part of the configuration being built, set once before anything uses it
            emission.goals = np.unique(state[mask]).astype(np.int32)
        return emission

    @property
    def num_goals(self) -> int:
        """G, the number of candidate goals."""
        if self.goals is None:
            raise ConfigError(f"{self.name} emission: no candidate goals; pass goals= or build it with "
                              "Subgoal.from_dataset(mdp, dataset) (the states the demonstrations visit)")
        return int(self.goals.size)

    # --- data -----------------------------------------------------------------------------------
    def prepare(self, dataset) -> SubgoalData:
        """Validate the demonstrations against the MDP and plan every candidate goal's policy once, at the
        states they visit."""
        state, action, mask = validate_demonstrations_fit(dataset, self.mdp, source="demonstrations")
        visited, slot = np.unique(np.where(mask, state, state[mask][0] if mask.any() else 0),
                                  return_inverse=True)
        table = self._plan(jnp.asarray(visited.astype(np.int32)))
        return SubgoalData(jnp.asarray(state), jnp.asarray(action), jnp.asarray(mask),
                           jnp.asarray(slot.reshape(state.shape).astype(np.int32)), table)

    def _plan(self, visited):
        """log pi_g(a | u) for all candidates g at the visited states u: (G, U, A), planned in chunks."""
        num_states = self.mdp.num_states
        num_chunks = -(-self.num_goals // self.chunk)
        padded = np.resize(self.goals, num_chunks * self.chunk).reshape(num_chunks, self.chunk)

        @jax.jit
        def plan_chunk(goals):
            rewards = self.goal_reward * jax.nn.one_hot(goals, num_states)
            q, _ = soft_value_iteration(rewards, None, None, self.discount, self.tau, self.num_iters,
                                        layout=self._layout)
            return boltzmann_log_policy(q, self.tau)[:, visited]

        table = jax.lax.map(plan_chunk, jnp.asarray(padded))
        return table.reshape((-1,) + table.shape[2:])[: self.num_goals]

    # --- the base measure p0 --------------------------------------------------------------------
    def sample_prior(self, key, num_modes: int) -> SubgoalParams:
        """Goals uniform over the candidates."""
        return SubgoalParams(jax.random.randint(key, (num_modes,), 0, self.num_goals, dtype=jnp.int32))

    def log_prior(self, theta: SubgoalParams) -> jnp.ndarray:
        """-log G for every mode: (K,)."""
        return jnp.full(theta.goal.shape, -math.log(self.num_goals))

    # --- likelihood and updates -----------------------------------------------------------------
    def _step_index(self, data):
        return data.slot * self.mdp.num_actions + data.action

    def log_likelihood(self, theta: SubgoalParams, data: SubgoalData) -> jnp.ndarray:
        """log pi_{g_k}(a_t | s_t) for every step and mode: (N, T, K), 0 at padded steps."""
        flat_table = data.table.reshape(data.table.shape[0], -1)
        ll = jnp.moveaxis(flat_table[theta.goal][:, self._step_index(data)], 0, -1)
        return jnp.where(data.mask[..., None], ll, 0.0)

    def _goal_scores(self, data, weights):
        """sum_t weights[t, k] log pi_g(a_t | s_t) for every mode and candidate: weights (N, T, K') ->
        (K', G)."""
        flat_table = data.table.reshape(data.table.shape[0], -1)
        weights = jnp.where(data.mask[..., None], weights, 0.0).reshape(-1, weights.shape[-1])
        counts = jnp.zeros((weights.shape[1], flat_table.shape[1]), flat_table.dtype)
        counts = counts.at[:, self._step_index(data).reshape(-1)].add(weights.T)
        return counts @ flat_table.T

    def update(self, key, theta: SubgoalParams, data: SubgoalData, z) -> SubgoalParams:
        """Exact Gibbs draw of every goal given its steps (uniform prior; empty modes draw from p0)."""
        num_modes = theta.goal.shape[0]
        scores = self._goal_scores(data, jax.nn.one_hot(jnp.clip(z, 0, num_modes - 1), num_modes))
        return SubgoalParams(jax.random.categorical(key, scores).astype(jnp.int32))

    def fit(self, data: SubgoalData, z, num_modes: int) -> SubgoalParams:
        """The most probable goal of every mode given z (N, T): argmax_g sum_{t: z_t = k} log pi_g(a_t | s_t)."""
        scores = self._goal_scores(data, jax.nn.one_hot(jnp.clip(z, 0, num_modes - 1), num_modes))
        return SubgoalParams(jnp.argmax(scores, axis=-1).astype(jnp.int32))

    def _log_q(self, data, weights):
        """log (0.5 p(g | window) + 0.5 / G) for every candidate: (G,)."""
        log_post = jax.nn.log_softmax(self._goal_scores(data, weights[..., None])[0])
        return jnp.logaddexp(log_post, -math.log(self.num_goals)) + math.log(0.5)

    def propose_from(self, key, data: SubgoalData, weights) -> tuple[SubgoalParams, jnp.ndarray]:
        """g* ~ 0.5 p(g | steps weighted by ``weights``) + 0.5 p0 (the context is the window's weights)."""
        log_q = self._log_q(data, weights)
        goal = jax.random.categorical(key, log_q).astype(jnp.int32)
        return SubgoalParams(goal), log_q[goal]

    def log_proposal_from(self, theta_k: SubgoalParams, data: SubgoalData, weights) -> jnp.ndarray:
        """log q(g_k | window) of :meth:`propose_from`."""
        return self._log_q(data, weights)[theta_k.goal]

    def simulate(self, key, theta: SubgoalParams, z, data: SubgoalData) -> SubgoalData:
        """New actions a_t ~ pi_{g_{z_t}}(. | s_t) at the data's (fixed) states; padded steps unchanged."""
        goal = theta.goal[jnp.clip(z, 0, theta.goal.shape[0] - 1)]
        action = jax.random.categorical(key, data.table[goal, data.slot]).astype(data.action.dtype)
        return data._replace(action=jnp.where(data.mask, action, data.action))

    # --- reporting ------------------------------------------------------------------------------
    def describe(self, theta: SubgoalParams) -> dict:
        """The goal (index among the candidates, and state) of every mode."""
        return {"goal": theta.goal, "goal_state": jnp.asarray(self.goals)[theta.goal]}

    def restore(self, description: dict) -> SubgoalParams:
        """Parameters from the stored goal indices."""
        return SubgoalParams(jnp.asarray(description["goal"]))
