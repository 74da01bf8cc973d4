"""Planning on tabular MDPs given as successor arrays: soft (maximum causal entropy) and hard value iteration,
Boltzmann policies, discounted occupancies and expected feature counts.

The MDP is ``next_state[s, a, b]`` (the b-th successor of action a in state s) with probability
``prob[s, a, b]`` (:class:`npbrs.model.mdp.TabularMDP`). Rewards are **state rewards** ``r(s)`` of the state
being left, so a backup is

    Q(s, a) = r(s) + discount * sum_b prob[s, a, b] V(next_state[s, a, b]).

Since r(s) does not depend on a, its immediate term cancels in the Boltzmann policy at s: the action
probabilities at s depend on r only through the values of the successors of s. The other common convention,
the reward of the state reached (Q(s, a) = E[r(s') + discount V(s')], as the domains score r(s_{t+1})),
gives exactly the same policies at inverse temperature discount * tau: with U = Q - r(s) the recursions
coincide. Hard value iteration's argmax policies are the same under both.

Every solver is vectorised over K reward functions (leading axis K) and runs a fixed number of sweeps with
``lax.scan``, so :func:`soft_value_iteration` is differentiable by ordinary (unrolled) reverse-mode autodiff
through the sweeps. :func:`demonstration_log_likelihood` instead gives the gradient of a demonstrations'
log-likelihood in closed form at the soft fixed point (empirical minus expected state counts, one adjoint
linear system solved by warm-startable fixed-length sweeps): the same gradient as unrolled autodiff once the
sweeps have converged, several times cheaper, and what the reward emissions use. Inside the sweeps values
are held as (S, K) so that a successor gather reads K contiguous numbers.

The backups of lookahead trees (:func:`finite_horizon_q`, receding-horizon planning) live with the trees in
:mod:`npbrs.model.lookahead`, the sparse layouts of the successor arrays (:func:`transitions`) in
:mod:`npbrs.model.sparse`; both are re-exported here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from npbrs.model.lookahead import LOOKAHEAD_BACKUPS, finite_horizon_q
from npbrs.model.sparse import SparseRows, Transitions, _apply, transitions

__all__ = [
    "SparseRows",
    "Transitions",
    "DemoLikelihood",
    "transitions",
    "soft_value_iteration",
    "value_iteration",
    "boltzmann_log_policy",
    "epsilon_mixture_log_policy",
    "policy_transition_matrix",
    "occupancy",
    "expected_feature_counts",
    "demonstration_log_likelihood",
    "LOOKAHEAD_BACKUPS",
    "finite_horizon_q",
]


class DemoLikelihood(NamedTuple):
    """What :func:`demonstration_log_likelihood` returns (leading axis K everywhere).

    Attributes
    ----------
    log_lik : float (K,)
        sum_{s, a} C_k(s, a) log pi_k(a | s) (log mix_k with epsilon > 0).
    grad : float (K, S)
        d log_lik / d r_k = tau (n_k - d_k): empirical minus expected discounted state counts.
    values : float (K, S)
        The soft values V_k the policy came from (a warm start for the next call).
    visits : float (K, S)
        d_k, the expected discounted visits (a warm start for the next call).
    log_pi : float (K, S, A)
        The Boltzmann log-policies (their epsilon-mixtures when epsilon > 0).
    """

    log_lik: jnp.ndarray
    grad: jnp.ndarray
    values: jnp.ndarray
    visits: jnp.ndarray
    log_pi: jnp.ndarray


def _expected_next(v_sk, next_state, prob):
    """E[V(s') | s, a] for every (s, a) and reward: (S, A, K) from values (S, K)."""
    # Unrolled over the (static, small) branch axis so that XLA fuses each gather into the multiply-add
    # instead of materialising an (S, A, B, K) array: about 4x faster on CPU at S = 10^4, K = 20.
    return sum(prob[:, :, b, None] * v_sk[next_state[:, :, b]] for b in range(next_state.shape[2]))


def _backup(next_state, prob, layout, dtype):
    """The map V (S, K) -> E[V(s') | s, a] (S, A, K), from the layout when given, else the raw arrays."""
    if layout is not None:
        def expected(v_sk):
            y = _apply(layout.forward, v_sk)
            if layout.forward_index is not None:  # one row per distinct distribution, gathered to its pairs
                y = y[layout.forward_index]
            return y.reshape(layout.num_states, layout.num_actions, -1)

        return expected
    prob = jnp.asarray(prob, dtype)
    return lambda v_sk: _expected_next(v_sk, next_state, prob)


def _iterate(rewards, expected_next, discount, num_iters, v_init, value_of_q):
    """Shared fixed-length value iteration; ``value_of_q`` maps Q (S, A, K) to V (S, K)."""
    num_rewards, num_states = rewards.shape
    r_sk = rewards.T[:, None, :]
    if v_init is None:
        v0 = jnp.zeros((num_states, num_rewards), rewards.dtype)
    else:
        v0 = jnp.asarray(v_init, dtype=rewards.dtype).T

    def sweep(v_sk, _):
        return value_of_q(r_sk + discount * expected_next(v_sk)), None

    v_sk, _ = lax.scan(sweep, v0, None, length=num_iters)
    q_sak = r_sk + discount * expected_next(v_sk)
    return jnp.transpose(q_sak, (2, 0, 1)), value_of_q(q_sak).T


def soft_value_iteration(rewards, next_state, prob, discount, tau, num_iters, v_init=None, *, layout=None):
    """Soft (maximum causal entropy) value iteration for K state rewards at once.

    Runs ``num_iters`` sweeps of

        Q(s, a) = r(s) + discount * sum_b prob[s, a, b] V(next_state[s, a, b]),
        V(s)    = (1 / tau) log sum_a exp(tau Q(s, a)),

    from ``V = v_init`` (0 when None), then one last Q backup, so the returned Q is consistent with the
    returned V. The soft Bellman operator is a discount-contraction in the sup norm: the error in V after n
    sweeps is at most discount^n ||v_init - V*||, so a warm start from a nearby reward's values (the last
    sweep's) needs fewer sweeps. As tau -> infinity this is hard value iteration.

    Differentiable in ``rewards`` (and ``prob``) by unrolled autodiff through the fixed-length scan.

    Parameters
    ----------
    rewards : float (K, S)
        State rewards r_k(s).
    next_state : int (S, A, B)
    prob : float (S, A, B)
    discount : float in [0, 1)
    tau : float or float (K, 1)
        Inverse temperature (rationality) of the Boltzmann policy; a (K, 1) array gives one per reward.
    num_iters : int
        Number of sweeps (static).
    v_init : float (K, S), optional
        Starting values.
    layout : Transitions, optional
        :func:`transitions` of the same arrays (then ``next_state`` and ``prob`` are not read): the same
        backups, faster when many branches are unused.

    Returns
    -------
    Q : float (K, S, A)
    V : float (K, S)
    """
    rewards = jnp.asarray(rewards)
    tau_k = jnp.reshape(jnp.asarray(tau, dtype=rewards.dtype), (-1,))

    def soft_max(q_sak):
        return jax.nn.logsumexp(q_sak * tau_k, axis=1) / tau_k

    expected_next = _backup(next_state, prob, layout, rewards.dtype)
    return _iterate(rewards, expected_next, discount, num_iters, v_init, soft_max)


def value_iteration(rewards, next_state, prob, discount, num_iters, v_init=None, *, layout=None):
    """Hard (optimal) value iteration for K state rewards at once: the experts' planner.

    Runs ``num_iters`` sweeps of Q(s, a) = r(s) + discount * E[V(s') | s, a], V(s) = max_a Q(s, a) from
    ``v_init`` (0 when None). An optimal policy is ``argmax(Q, axis=-1)``.

    Parameters
    ----------
    rewards : float (K, S)
    next_state : int (S, A, B)
    prob : float (S, A, B)
    discount : float in [0, 1)
    num_iters : int
    v_init : float (K, S), optional
    layout : Transitions, optional
        As in :func:`soft_value_iteration`.

    Returns
    -------
    Q : float (K, S, A)
    V : float (K, S)
    """
    rewards = jnp.asarray(rewards)
    expected_next = _backup(next_state, prob, layout, rewards.dtype)
    return _iterate(rewards, expected_next, discount, num_iters, v_init, lambda q: jnp.max(q, axis=1))


def boltzmann_log_policy(q, tau):
    """log pi(a | s) = tau Q(s, a) - log sum_a' exp(tau Q(s, a')) (thesis eq. 3.2).

    For the Q of :func:`soft_value_iteration` this equals tau (Q(s, a) - V(s)).

    Parameters
    ----------
    q : float (..., S, A)
    tau : float, or float (..., 1, 1) broadcasting against ``q``

    Returns
    -------
    float (..., S, A)
    """
    return jax.nn.log_softmax(tau * q, axis=-1)


def epsilon_mixture_log_policy(log_pi, epsilon: float):
    """log((1 - epsilon) pi(a | s) + epsilon / A): a uniformly random action with probability epsilon in (0, 1)."""
    return jnp.logaddexp(math.log1p(-epsilon) + log_pi, math.log(epsilon / log_pi.shape[-1]))


def policy_transition_matrix(log_pi, next_state, prob):
    """Dense state-to-state transition matrix of a policy.

    P_pi[k, s, s'] = sum_{a, b} pi_k(a | s) prob[s, a, b] [next_state[s, a, b] = s'].

    Parameters
    ----------
    log_pi : float (K, S, A)
    next_state : int (S, A, B)
    prob : float (S, A, B)

    Returns
    -------
    float (K, S, S)
    """
    num_policies, num_states, _ = log_pi.shape
    mass = jnp.exp(log_pi)[..., None] * prob
    rows = jnp.broadcast_to(jnp.arange(num_states)[:, None, None], next_state.shape)
    flat = (rows * num_states + next_state).reshape(-1)
    dense = jnp.zeros((num_policies, num_states * num_states), log_pi.dtype)
    dense = dense.at[:, flat].add(mass.reshape(num_policies, -1))
    return dense.reshape(num_policies, num_states, num_states)


def occupancy(log_pi, next_state, prob, discount, p0):
    """Discounted state visitation of each policy, by an exact dense linear solve.

    d_k = sum_t discount^t p0_k P_pi_k^t, i.e. the solution of (I - discount P_pi_k^T) d_k = p0_k; it sums
    to sum(p0) / (1 - discount). O(K S^3): meant for small MDPs (tests, evaluation, hand checks).

    Parameters
    ----------
    log_pi : float (K, S, A)
    next_state : int (S, A, B)
    prob : float (S, A, B)
    discount : float in [0, 1)
    p0 : float (S,) or (K, S)
        Initial state distribution (or any start weights).

    Returns
    -------
    float (K, S)
    """
    p_pi = policy_transition_matrix(log_pi, next_state, prob)
    eye = jnp.eye(p_pi.shape[-1], dtype=p_pi.dtype)
    rhs = jnp.broadcast_to(jnp.asarray(p0, p_pi.dtype), p_pi.shape[:2])
    return jnp.linalg.solve(eye - discount * jnp.swapaxes(p_pi, -1, -2), rhs[..., None])[..., 0]


def expected_feature_counts(log_pi, next_state, prob, discount, p0, features):
    """Discounted expected feature counts mu_k = sum_s d_k(s) phi(s) with d_k from :func:`occupancy`.

    Parameters
    ----------
    log_pi : float (K, S, A)
    next_state : int (S, A, B)
    prob : float (S, A, B)
    discount : float in [0, 1)
    p0 : float (S,) or (K, S)
    features : float (S, F)

    Returns
    -------
    float (K, F)
    """
    return occupancy(log_pi, next_state, prob, discount, p0) @ features


def demonstration_log_likelihood(
    rewards, counts, layout, discount, tau, num_iters, v_init=None, d_init=None, epsilon: float = 0.0
) -> DemoLikelihood:
    """Log-likelihood of weighted state-action counts under each reward's Boltzmann policy, and its gradient.

    With C_k(s, a) the (weighted) number of steps taking a in s, n_k(s) = sum_a C_k(s, a) and
    m_k(s') = sum_{s, a} C_k(s, a) P(s' | s, a) the expected next-state counts,

        L_k = sum_{s, a} C_k(s, a) log pi_k(a | s) = tau sum_{s, a} C_k(s, a) (Q_k(s, a) - V_k(s)),
        dL_k / dr_k = tau (n_k - d_k),   d_k = (I - discount P_pi_k^T)^{-1} (n_k - discount m_k),

    i.e. empirical minus expected discounted state counts (times phi: feature counts), the expectation
    starting from the weights n_k - discount m_k. This is the implicit-function gradient at the soft fixed
    point. V comes from ``num_iters`` soft sweeps from ``v_init`` (0 when None) and d from ``num_iters``
    sweeps of d <- n - discount m + discount P_pi^T d from ``d_init`` (n - discount m when None); warm
    starts from a nearby reward's V and d need few sweeps. With both starts None the result is a fixed
    function of the rewards. With ``epsilon`` > 0 the policy is the mixture
    mix = (1 - epsilon) pi + epsilon / A (:func:`epsilon_mixture_log_policy`): L_k = sum C_k log mix_k, whose
    gradient is the one above for the counts C_k (1 - epsilon) pi_k / mix_k (the responsibilities of the
    Boltzmann component at these rewards; the formula holds for any non-negative counts).

    Parameters
    ----------
    rewards : float (K, S)
    counts : float (K, S, A)
    layout : Transitions
        :func:`transitions` of the MDP's successor arrays.
    discount : float in [0, 1)
    tau : float or float (K, 1)
    num_iters : int
    v_init, d_init : float (K, S), optional
    epsilon : float in [0, 1), static

    Returns
    -------
    DemoLikelihood
    """
    num_rewards, num_states = rewards.shape
    tau_k = jnp.reshape(jnp.asarray(tau, rewards.dtype), (-1, 1, 1))
    q, v = soft_value_iteration(rewards, None, None, discount, tau_k[:, 0], num_iters, v_init, layout=layout)
    log_pi = boltzmann_log_policy(q, tau_k)
    pi_sak = jnp.transpose(jnp.exp(log_pi), (1, 2, 0))
    if epsilon:  # static: epsilon = 0 keeps the plain Boltzmann computation
        log_mix = epsilon_mixture_log_policy(log_pi, epsilon)
        log_lik = jnp.sum(counts * log_mix, axis=(1, 2))
        counts, log_pi = counts * jnp.exp(math.log1p(-epsilon) + log_pi - log_mix), log_mix
    n_k = counts.sum(-1)
    m_k = _apply(layout.backward, jnp.transpose(counts, (1, 2, 0)).reshape(-1, num_rewards)).T
    source = (n_k - discount * m_k).T
    d0 = source if d_init is None else jnp.asarray(d_init, rewards.dtype).T

    def sweep(d_sk, _):
        spread = (pi_sak * d_sk[:, None, :]).reshape(-1, num_rewards)
        return source + discount * _apply(layout.backward, spread), None

    d_sk, _ = lax.scan(sweep, d0, None, length=num_iters)
    grad = tau_k[:, :, 0] * (n_k - d_sk.T)
    if not epsilon:
        log_lik = jnp.sum(counts * log_pi, axis=(1, 2))
    return DemoLikelihood(log_lik, grad, v, d_sk.T, log_pi)
