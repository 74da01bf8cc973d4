"""Planners against brute force, linear solves and hand-computed values; gradients against finite differences
and against (empirical minus expected) feature counts."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.model.planning import (
    boltzmann_log_policy,
    demonstration_log_likelihood,
    expected_feature_counts,
    occupancy,
    policy_transition_matrix,
    soft_value_iteration,
    transitions,
    value_iteration,
)


def random_mdp(seed, num_states=6, num_actions=3, num_branches=2, deterministic=False):
    rng = np.random.default_rng(seed)
    next_state = rng.integers(0, num_states, (num_states, num_actions, num_branches)).astype(np.int32)
    if deterministic:
        prob = np.zeros(next_state.shape)
        prob[..., 0] = 1.0
    else:
        prob = rng.dirichlet(np.ones(num_branches), (num_states, num_actions))
    return next_state, prob, rng


def dense_transitions(next_state, prob):
    """P[s, a, s'] by brute force."""
    num_states, num_actions, _ = next_state.shape
    p = np.zeros((num_states, num_actions, num_states))
    for s, a, b in itertools.product(*map(range, next_state.shape)):
        p[s, a, next_state[s, a, b]] += prob[s, a, b]
    return p


def test_large_tau_soft_iteration_approaches_hard_iteration():
    next_state, prob, rng = random_mdp(0)
    rewards = jnp.asarray(rng.normal(size=(2, 6)))
    q_hard, v_hard = value_iteration(rewards, next_state, prob, 0.9, 400)
    for tau in (10.0, 1e4):
        q_soft, v_soft = soft_value_iteration(rewards, next_state, prob, 0.9, tau, 400)
        # max <= softmax_tau <= max + log(A) / tau per backup, so 0 <= V_soft - V_hard <= log(A) / (tau (1 - g))
        gap = np.asarray(v_soft - v_hard)
        assert gap.min() >= -1e-9 and gap.max() <= np.log(3) / (tau * 0.1) + 1e-9
    np.testing.assert_allclose(q_soft, q_hard, atol=2e-3)


def test_soft_values_are_entropy_regularised_evaluation_of_their_policy():
    next_state, prob, rng = random_mdp(1)
    rewards = jnp.asarray(rng.normal(size=(1, 6)))
    tau, discount = 0.7, 0.85
    q, v = soft_value_iteration(rewards, next_state, prob, discount, tau, 600)
    pi = np.exp(np.asarray(boltzmann_log_policy(q, tau))[0])
    entropy = -(pi * np.log(pi)).sum(1)
    p_pi = np.einsum("sa,sat->st", pi, dense_transitions(next_state, prob))
    v_ref = np.linalg.solve(np.eye(6) - discount * p_pi, np.asarray(rewards[0]) + entropy / tau)
    np.testing.assert_allclose(v[0], v_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(policy_transition_matrix(jnp.log(pi)[None], next_state, prob)[0], p_pi,
                               atol=1e-14)


def test_state_left_convention_is_state_reached_at_scaled_temperature():
    next_state, prob, rng = random_mdp(10)
    reward, discount, tau = rng.normal(size=6), 0.9, 1.7
    q, _ = soft_value_iteration(jnp.asarray(reward)[None], next_state, prob, discount, tau, 800)
    tau_reached, v = discount * tau, np.zeros(6)
    for _ in range(800):  # Q(s, a) = E[r(s') + discount V(s')], V = softmax value at tau_reached
        q_reached = (prob * (reward[next_state] + discount * v[next_state])).sum(-1)
        v = np.log(np.exp(tau_reached * q_reached).sum(1)) / tau_reached
    np.testing.assert_allclose(boltzmann_log_policy(q, tau)[0], boltzmann_log_policy(q_reached, tau_reached),
                               atol=1e-12)


def test_hard_value_iteration_matches_policy_enumeration():
    next_state, prob, rng = random_mdp(2, num_states=4)
    rewards = rng.normal(size=4)
    p = dense_transitions(next_state, prob)
    best = np.full(4, -np.inf)
    for policy in itertools.product(range(3), repeat=4):
        p_pi = p[np.arange(4), policy]
        best = np.maximum(best, np.linalg.solve(np.eye(4) - 0.8 * p_pi, rewards))
    q, v = value_iteration(jnp.asarray(rewards)[None], next_state, prob, 0.8, 300)
    np.testing.assert_allclose(v[0], best, rtol=1e-10)
    np.testing.assert_allclose(q[0].max(-1), best, rtol=1e-10)


def two_state_mdp():
    """Actions 0 = stay, 1 = switch, deterministic; reward 1 in state 1."""
    next_state = np.array([[[0], [1]], [[1], [0]]], np.int32)
    return next_state, np.ones((2, 2, 1)), jnp.array([[0.0, 1.0]])


def test_two_state_policy_and_occupancy_by_hand():
    # By the symmetry Q(1, .) = 1 + Q(0, reversed .), V1 = V0 + 1, so
    # V0 = gamma V0 + log(1 + e^(tau gamma)) / tau and pi(switch | 0) = pi(stay | 1) = sigmoid(tau gamma).
    next_state, prob, rewards = two_state_mdp()
    discount, tau = 0.9, 2.0
    q, v = soft_value_iteration(rewards, next_state, prob, discount, tau, 800)
    v0 = np.log1p(np.exp(tau * discount)) / (tau * (1 - discount))
    np.testing.assert_allclose(v[0], [v0, v0 + 1.0], rtol=1e-12)
    p = 1.0 / (1.0 + np.exp(-tau * discount))
    log_pi = boltzmann_log_policy(q, tau)
    np.testing.assert_allclose(np.exp(log_pi[0]), [[1 - p, p], [p, 1 - p]], rtol=1e-12)
    # Both rows of P_pi are (1 - p, p), so d = e_0 + gamma / (1 - gamma) (1 - p, p).
    d = occupancy(log_pi, next_state, prob, discount, jnp.array([1.0, 0.0]))
    d_ref = np.array([1.0, 0.0]) + discount / (1 - discount) * np.array([1 - p, p])
    np.testing.assert_allclose(d[0], d_ref, rtol=1e-12)
    mu = expected_feature_counts(log_pi, next_state, prob, discount, jnp.array([1.0, 0.0]), np.eye(2))
    np.testing.assert_allclose(mu[0], d_ref, rtol=1e-12)


def test_occupancy_matches_power_series():
    next_state, prob, rng = random_mdp(3, num_states=5)
    log_pi = jnp.log(jnp.asarray(rng.dirichlet(np.ones(3), (2, 5))))
    p0 = rng.dirichlet(np.ones(5))
    p_pi = np.asarray(policy_transition_matrix(log_pi, next_state, prob))
    d = occupancy(log_pi, next_state, prob, 0.9, p0)
    for k in range(2):
        ref, row = np.zeros(5), p0.copy()
        for t in range(1000):
            ref += 0.9**t * row
            row = row @ p_pi[k]
        np.testing.assert_allclose(d[k], ref, rtol=1e-10)
    np.testing.assert_allclose(d.sum(1), 10.0, rtol=1e-12)


def test_warm_start_and_vectorisation():
    next_state, prob, rng = random_mdp(4)
    rewards = jnp.asarray(rng.normal(size=(3, 6)))
    tau = jnp.array([[0.5], [1.0], [3.0]])
    q, v = soft_value_iteration(rewards, next_state, prob, 0.9, tau, 500)
    for k in range(3):
        q_k, v_k = soft_value_iteration(rewards[k:k + 1], next_state, prob, 0.9, float(tau[k, 0]), 500)
        np.testing.assert_allclose(v[k], v_k[0], rtol=1e-12)
    q1, v1 = soft_value_iteration(rewards, next_state, prob, 0.9, tau, 1, v_init=v)
    np.testing.assert_allclose(v1, v, rtol=1e-12)
    # a nearby reward's values are a better start than 0: same sweeps, smaller error
    _, v_cold = soft_value_iteration(rewards + 0.01, next_state, prob, 0.9, tau, 20)
    _, v_warm = soft_value_iteration(rewards + 0.01, next_state, prob, 0.9, tau, 20, v_init=v)
    _, v_ref = soft_value_iteration(rewards + 0.01, next_state, prob, 0.9, tau, 500)
    assert np.abs(v_warm - v_ref).max() < 0.1 * np.abs(v_cold - v_ref).max()


def sparse_to_dense(rows, num_sources):
    dense = np.zeros((rows.num_targets, num_sources))
    for target, sources, weights in zip(*(np.asarray(x) for x in (rows.target, rows.source, rows.weight))):
        for src, w in zip(sources, weights):
            if src < num_sources:
                dense[target, src] += w
    return dense


def test_transitions_layout_is_the_successor_map_and_its_transpose():
    next_state, prob, rng = random_mdp(5, num_states=7, num_branches=9)
    next_state[:, :, 0] = 3  # a hub with in-degree 21 > width
    prob[0, 1] = np.eye(9)[4]  # padding: a pair with one nonzero branch
    layout = transitions(next_state, prob, width=4)
    p = dense_transitions(next_state, prob).reshape(21, 7)
    np.testing.assert_allclose(sparse_to_dense(layout.forward, 7), p, atol=1e-15)
    np.testing.assert_allclose(sparse_to_dense(layout.backward, 21), p.T, atol=1e-15)
    assert not layout.backward.direct and np.all(np.diff(np.asarray(layout.backward.target)) >= 0)
    rewards = jnp.asarray(rng.normal(size=(2, 7)))
    for solver in (lambda **kw: soft_value_iteration(rewards, next_state, prob, 0.9, 1.3, 50, **kw),
                   lambda **kw: value_iteration(rewards, next_state, prob, 0.9, 50, **kw)):
        np.testing.assert_allclose(solver(layout=layout)[0], solver()[0], rtol=1e-12)
    # a layout is a pytree: it can be passed into jit
    jitted = jax.jit(lambda r, lay: soft_value_iteration(r, None, None, 0.9, 1.3, 50, layout=lay)[1])
    np.testing.assert_allclose(jitted(rewards, layout), soft_value_iteration(rewards, next_state, prob, 0.9,
                                                                             1.3, 50)[1], rtol=1e-12)


def factored_mdp(seed, num_positions=4, num_exogenous=5, num_actions=3, num_branches=4):
    """An agent position moved by the action and an exogenous chain it cannot touch (the structure of
    npbrs.domains.factored): P((p', e') | (p, e), a) = [p' = move(p, a)] P_exo(e' | e), padded branches."""
    rng = np.random.default_rng(seed)
    move = rng.integers(0, num_positions, (num_positions, num_actions))
    exo_next = rng.integers(0, num_exogenous, (num_exogenous, num_branches))
    exo_prob = rng.dirichlet(np.ones(num_branches), num_exogenous) * (rng.random((num_exogenous, num_branches)) < 0.7)
    exo_prob[:, 0] += 0.1
    exo_prob /= exo_prob.sum(1, keepdims=True)
    p, e = np.divmod(np.arange(num_positions * num_exogenous), num_exogenous)
    next_state = (move[p][:, :, None] * num_exogenous + exo_next[e][:, None, :]).astype(np.int32)
    prob = np.broadcast_to(exo_prob[e][:, None, :], next_state.shape).copy()
    return next_state, prob, rng


def test_pairs_with_one_successor_distribution_share_a_row_bit_for_bit():
    next_state, prob, rng = factored_mdp(3)
    shared, plain = transitions(next_state, prob, width=2), transitions(next_state, prob, width=2, distinct=False)
    num_states, num_actions, _ = next_state.shape
    distinct = {(tuple(next_state[s, a][prob[s, a] > 0]), tuple(prob[s, a][prob[s, a] > 0]))
                for s in range(num_states) for a in range(num_actions)}
    assert shared.forward_index is not None and plain.forward_index is None
    assert np.asarray(shared.forward_index).max() + 1 == len(distinct) < num_states * num_actions
    dense = dense_transitions(next_state, prob).reshape(num_states * num_actions, num_states)
    np.testing.assert_allclose(sparse_to_dense(shared.forward, num_states)[np.asarray(shared.forward_index)], dense,
                               atol=1e-15)
    rewards = jnp.asarray(rng.normal(size=(3, num_states)))
    counts = jnp.asarray(rng.random((3, num_states, num_actions)) * (rng.random((3, num_states, num_actions)) < 0.3))
    tau = jnp.asarray([[0.7], [1.0], [2.5]])
    solve = jax.jit(lambda lay: soft_value_iteration(rewards, None, None, 0.9, tau, 60, layout=lay))
    demo = jax.jit(lambda lay: demonstration_log_likelihood(rewards, counts, lay, 0.9, tau, 60))
    for fn in (solve, demo):
        for a, b in zip(jax.tree.leaves(fn(shared)), jax.tree.leaves(fn(plain))):
            assert jnp.array_equal(a, b)  # the same sums in the same order: identical, not merely close
    np.testing.assert_allclose(solve(shared)[0], soft_value_iteration(rewards, next_state, prob, 0.9, tau, 60)[0],
                               rtol=1e-12)
    # successor distributions that are all different keep one row per pair
    assert transitions(*random_mdp(5, num_states=7, num_branches=9)[:2]).forward_index is None


def test_the_thesis_factored_domains_take_the_shared_rows():
    """The highway's and the quadcopter's pairs share their successor distributions (the agent's move and an
    exogenous chain), so their layouts compute each once: a guard on the default's criterion."""
    from npbrs.domains import get_domain

    for name, rows, plain_rows in (("highway", 2030, 6090), ("quadcopter", 1944, 46656)):
        mdp = get_domain(name).mdp
        layout = transitions(mdp.next_state, mdp.prob)
        assert layout.forward_index is not None and layout.forward.source.shape[0] == rows, name
        assert transitions(mdp.next_state, mdp.prob, distinct=False).forward.source.shape[0] == plain_rows, name


def step_log_likelihood(w, features, next_state, prob, discount, tau, states, actions, weights, num_iters):
    q, _ = soft_value_iteration((features @ w)[None], next_state, prob, discount, tau, num_iters)
    return jnp.sum(weights * boltzmann_log_policy(q, tau)[0, states, actions])


def test_gradient_matches_finite_differences():
    next_state, prob, rng = random_mdp(6)
    features = rng.normal(size=(6, 3))
    states, actions = rng.integers(0, 6, 20), rng.integers(0, 3, 20)
    f = lambda w: step_log_likelihood(w, features, next_state, prob, 0.9, 1.5, states, actions, 1.0, 300)
    w = jnp.asarray(rng.normal(size=3))
    grad = jax.grad(f)(w)
    eps = 1e-5
    fd = [(f(w + eps * e) - f(w - eps * e)) / (2 * eps) for e in np.eye(3)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)


def test_discounted_trajectory_gradient_is_feature_count_difference():
    # Deterministic dynamics: sum_t g^t log pi(a_t | s_t) telescopes to tau (sum_t g^t r(s_t) - V(s_0)
    # + g^T V(s_T)), whose gradient is tau (empirical - expected discounted feature counts).
    next_state, prob, rng = random_mdp(7, deterministic=True)
    discount, tau, horizon = 0.8, 1.3, 12
    features = rng.normal(size=(6, 4))
    actions = rng.integers(0, 3, horizon)
    states = [int(rng.integers(6))]
    for a in actions:
        states.append(int(next_state[states[-1], a, 0]))
    states = np.array(states)
    weights = discount ** np.arange(horizon)
    w = jnp.asarray(rng.normal(size=4))
    grad = jax.grad(step_log_likelihood)(w, features, next_state, prob, discount, tau, states[:-1], actions,
                                         weights, 600)
    q, _ = soft_value_iteration((features @ w)[None], next_state, prob, discount, tau, 600)
    start = np.eye(6)[[states[0], states[-1]]]
    mu = expected_feature_counts(jnp.broadcast_to(boltzmann_log_policy(q, tau), (2, 6, 3)), next_state, prob,
                                 discount, start, features)
    empirical = weights @ features[states[:-1]]
    np.testing.assert_allclose(grad, tau * (empirical - mu[0] + discount**horizon * mu[1]), rtol=1e-8)


def test_demonstration_gradient_matches_autodiff_and_occupancy():
    next_state, prob, rng = random_mdp(8, num_states=7)
    next_state[:, 0, :] = 2  # a hub, so the transpose layout has several rows per state
    layout = transitions(next_state, prob, width=3)
    discount, tau = 0.9, jnp.array([[0.7], [1.4]])
    rewards = jnp.asarray(rng.normal(size=(2, 7)))
    counts = jnp.asarray(rng.integers(0, 4, (2, 7, 3)).astype(float))

    def log_lik(r):
        q, _ = soft_value_iteration(r, next_state, prob, discount, tau, 500)
        return jnp.sum(counts * boltzmann_log_policy(q, tau[:, :, None]))

    # each side one compiled program (op by op they compiled about a hundred)
    out = jax.jit(lambda r: demonstration_log_likelihood(r, counts, layout, discount, tau, 500))(rewards)
    np.testing.assert_allclose(out.log_lik.sum(), jax.jit(log_lik)(rewards), rtol=1e-12)
    np.testing.assert_allclose(out.grad, jax.jit(jax.grad(log_lik))(rewards), rtol=1e-9, atol=1e-10)
    # d is the expected discounted visitation from the start weights n - gamma m (empirical minus expected)
    n = np.asarray(counts.sum(-1))
    m = np.einsum("ksa,sat->kt", np.asarray(counts), dense_transitions(next_state, prob))
    d = occupancy(out.log_pi, next_state, prob, discount, n - discount * m)
    np.testing.assert_allclose(out.visits, d, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(out.grad.sum(1), 0.0, atol=1e-9)  # rewards are identified up to a shift
    # warm starts from the answer stay there
    warm = jax.jit(lambda r, v, d: demonstration_log_likelihood(r, counts, layout, discount, tau, 3, v, d))(
        rewards, out.values, out.visits)
    np.testing.assert_allclose(warm.grad, out.grad, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_solver_keeps_dtype_and_jits(dtype):
    next_state, prob, rng = random_mdp(9)
    rewards = jnp.asarray(rng.normal(size=(2, 6)), dtype)
    q, v = jax.jit(soft_value_iteration, static_argnums=(5,))(rewards, next_state, prob, 0.9, 1.0, 50)
    assert q.shape == (2, 6, 3) and v.shape == (2, 6) and q.dtype == dtype and v.dtype == dtype
