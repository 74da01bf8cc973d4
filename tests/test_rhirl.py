"""Receding-horizon IRL: finite-horizon backups against brute-force recursion, gradients against finite
differences, the horizon-1 case against a log-linear classifier, and MAP fits on boat demonstrations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.domains import get_domain
from npbrs.domains.continuous import lookahead_tree, planner_actions, simulate_switching
from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions.receding_horizon_irl import RecedingHorizonIRL, RHIRLParams
from npbrs.model.planning import finite_horizon_q


class ToyModel:
    """A 1-D lookahead model with random-looking but deterministic stochastic successors: from x, action a
    leads to x + a - 1 + 0.3 c with probability p_c (c = 0..C-1); features (x, x^2, sin x)."""

    num_features = 3

    def __init__(self, num_actions=2, num_successors=2):
        self.num_actions = num_actions
        self.num_successors = num_successors
        self.branch_prob = np.linspace(1.0, 2.0, num_successors) / np.linspace(1.0, 2.0, num_successors).sum()

    def features(self, states):
        x = states[:, 0]
        return np.stack([x, 0.1 * x**2, np.sin(x)], axis=-1)

    def successors(self, states, actions, rng=None):
        shift = actions[None, :, None] - 1.0 + 0.3 * np.arange(self.num_successors)[None, None, :]
        nxt = states[:, None, None, :] + shift[..., None]
        prob = np.broadcast_to(self.branch_prob, (states.shape[0], actions.size, self.num_successors))
        return nxt, prob.copy()


def brute_q(model, state, w, depth, discount, tau, backup):
    """Q_depth(state, .) by direct recursion over the model."""
    def value(s, d):
        if d == 0:
            return 0.0
        q = q_of(s, d)
        if backup == "max":
            return q.max()
        if backup == "soft":
            return np.log(np.exp(tau * q).sum()) / tau
        p = np.exp(tau * q - (tau * q).max())
        p /= p.sum()
        return float((p * q).sum())

    def q_of(s, d):
        nxt, prob = model.successors(s[None], np.arange(model.num_actions))
        q = np.zeros(model.num_actions)
        for a in range(model.num_actions):
            for c in range(model.num_successors):
                s2 = nxt[0, a, c]
                q[a] += prob[0, a, c] * (model.features(s2[None])[0] @ w + discount * value(s2, d - 1))
        return q

    return q_of(np.asarray(state, float), depth)


@pytest.mark.parametrize("backup", ["soft", "boltzmann", "max"])
def test_finite_horizon_backup_matches_brute_force_recursion(backup):
    model = ToyModel(num_actions=3, num_successors=2)
    states = np.array([[0.3], [-1.2]])
    w = np.array([0.5, -1.0, 2.0])
    tree = lookahead_tree(model, states, 3)
    assert [f.shape for f in tree.features] == [(2, 6, 3), (2, 36, 3), (2, 216, 3)]
    rewards = [np.einsum("mjf,f->jm", f, w) for f in tree.features]
    q = np.asarray(finite_horizon_q(rewards, [p.T for p in tree.prob], 3, 2, 0.9, 1.7, backup)).T
    for m in range(2):
        np.testing.assert_allclose(q[m], brute_q(model, states[m], w, 3, 0.9, 1.7, backup), rtol=1e-10)
    # negative control: another discount gives other values
    q_other = np.asarray(finite_horizon_q(rewards, [p.T for p in tree.prob], 3, 2, 0.5, 1.7, backup)).T
    assert not np.allclose(q_other, q)


def toy_dataset(model, num_traj=2, length=6, seed=0):
    import xarray as xr

    rng = np.random.default_rng(seed)
    state = rng.normal(size=(num_traj, length, 1))
    action = rng.integers(0, model.num_actions, (num_traj, length))
    lengths = np.array([length, length - 2])
    return xr.Dataset({"state": (("trajectory", "time", "state_dim"), state),
                       "action": (("trajectory", "time"), action),
                       "length": (("trajectory",), lengths)})


def test_gradient_of_log_likelihood_matches_finite_differences():
    model = ToyModel(num_actions=3, num_successors=2)
    ds = toy_dataset(model)
    em = RecedingHorizonIRL(model, horizon=2, discount=0.9, tau=0.8, backup="boltzmann")
    data = em.prepare(ds)
    z = jnp.asarray([[0, 1, 1, 0, 1, 0], [1, 1, 0, 0, 0, 0]])
    w = jnp.asarray([[0.3, -0.2, 0.5], [-0.4, 0.1, 0.9]])
    flat = em._flat(data)
    lp, grad = jax.jit(em._log_post_and_grad)(w, flat, z.reshape(-1), flat[3].astype(w.dtype))  # one program

    @jax.jit
    def f(w_):
        ll = em.log_likelihood(RHIRLParams(w_, jnp.full(2, 0.8)), data)  # (N, T, K)
        onehot = jax.nn.one_hot(z, 2)
        return jnp.sum(ll * onehot, axis=(0, 1)) + em.log_prior(RHIRLParams(w_, jnp.full(2, 0.8)))

    np.testing.assert_allclose(lp, f(w), rtol=1e-10)
    eps = 1e-6
    fd = np.zeros(w.shape)
    for k in range(2):
        for j in range(3):
            e = np.zeros(w.shape)
            e[k, j] = eps
            fd[k, j] = (f(w + e)[k] - f(w - e)[k]) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)


def test_horizon_one_with_zero_leaves_is_a_log_linear_classifier():
    model = ToyModel(num_actions=2, num_successors=3)
    ds = toy_dataset(model, seed=3)
    em = RecedingHorizonIRL(model, horizon=1, tau=1.3)
    data = em.prepare(ds)
    w = jnp.asarray([[0.7, -0.3, 1.1]])
    ll = np.asarray(em.log_likelihood(RHIRLParams(w, jnp.full(1, 1.3)), data))[..., 0]
    states = ds.state.values.reshape(-1, 1)
    nxt, prob = model.successors(states, np.arange(2))
    expected_phi = np.einsum("mac,macf->maf", prob, model.features(nxt.reshape(-1, 1)).reshape(nxt.shape[:3] + (3,)))
    logits = 1.3 * expected_phi @ np.asarray(w[0])
    log_p = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    want = log_p[np.arange(len(states)), ds.action.values.reshape(-1)].reshape(ds.action.shape)
    mask = np.arange(6)[None, :] < ds.length.values[:, None]
    np.testing.assert_allclose(ll[mask], want[mask], rtol=1e-10)
    assert np.all(ll[~mask] == 0.0)


def test_bad_inputs_get_clear_errors():
    model = ToyModel()
    with pytest.raises(ConfigError, match="horizon"):
        RecedingHorizonIRL(model, horizon=0)
    with pytest.raises(ConfigError, match="backup"):
        RecedingHorizonIRL(model, backup="max")
    ds = toy_dataset(model)
    ds["action"][0, 1] = 7
    with pytest.raises(InputError, match=r"'action'\[0, 1\] = 7"):
        RecedingHorizonIRL(model).prepare(ds)
    boat = get_domain("boat")
    with pytest.raises(InputError, match="states have 8"):
        RecedingHorizonIRL(boat).prepare(toy_dataset(model))


def test_prepare_is_pure_and_the_preconditioner_travels_with_the_data():
    """prepare leaves the emission as it was (compiled programs are shared by its value), and the mean phi^2
    that scales the Langevin steps is the data's own: two data sets prepared in turn keep theirs."""
    model = ToyModel(num_actions=3, num_successors=2)
    em = RecedingHorizonIRL(model, horizon=2, mode="sample")
    before = dict(vars(em))
    a, b = em.prepare(toy_dataset(model, seed=1)), em.prepare(toy_dataset(model, seed=2))
    assert vars(em).keys() == before.keys() and all(vars(em)[k] is v for k, v in before.items())
    for ds, data in ((toy_dataset(model, seed=1), a), (toy_dataset(model, seed=2), b)):
        mask = np.arange(ds.sizes["time"])[None] < ds.length.values[:, None]
        roots = np.where(mask[..., None], ds.state.values, ds.state.values[:, :1]).reshape(-1, 1)
        phi = lookahead_tree(model, roots, 2).features[0]
        np.testing.assert_allclose(float(data.phi_sq), np.mean(phi**2), rtol=1e-12)
    assert float(a.phi_sq) != float(b.phi_sq)
    # a sampled update reads the data's preconditioner: the same draw as an emission prepared on a alone
    z = jnp.zeros(a.mask.shape, jnp.int32)
    theta = em.sample_prior(jax.random.key(0), 2)
    fresh = RecedingHorizonIRL(model, horizon=2, mode="sample")
    np.testing.assert_array_equal(em.update(jax.random.key(1), theta, a, z).w,
                                  fresh.update(jax.random.key(1), theta, fresh.prepare(toy_dataset(model, seed=1)), z).w)


@pytest.fixture(scope="module")
def boat_demos():
    """Boat demonstrations of each true skill alone (no switching): 2 x 80 steps per skill."""
    boat = get_domain("boat", {"expert_horizon": 3})
    out = []
    for skill in range(3):
        ds = simulate_switching(boat, 2, 80, 0.0, seed=10 + skill)
        # simulate_switching draws z_0 uniformly; relabel by replaying with the chosen skill instead
        out.append(_single_skill(boat, ds, skill))
    return boat, out


def _single_skill(boat, ds, skill):
    from npbrs.domains.continuous import expert_policy, rollout, world_rngs

    rng_world, rng_initial, _ = world_rngs(ds.attrs["seed"])
    initial = boat.reset(rng_initial, ds.sizes["trajectory"])
    skills = np.full(ds.true_skill.shape, skill)
    states, actions = rollout(boat, initial, skills, expert_policy(boat), rng_world)
    return ds.assign(state=(("trajectory", "time", "state_dim"), states[:, :-1]),
                     action=(("trajectory", "time"), actions), true_skill=(("trajectory", "time"), skills))


def test_map_fit_recovers_the_ranking_of_actions(boat_demos):
    boat, demos = boat_demos
    em = RecedingHorizonIRL(boat, horizon=3, fit_steps=100)
    agreement = np.zeros((3, 3))
    fitted = []
    update = jax.jit(em.update)
    for skill, ds in enumerate(demos):
        data = em.prepare(ds)
        theta = em.sample_prior(jax.random.key(skill), 1)._replace(w=jnp.zeros((1, 3)))
        z = jnp.zeros(ds.action.shape, jnp.int32)
        for _ in range(2):
            theta = update(jax.random.key(0), theta, data, z)
        fitted.append(np.asarray(theta.w[0]))
    # the fitted reward's planner against each true skill's planner, at the states of every skill's demos
    states = np.concatenate([ds.state.values.reshape(-1, boat.state_dim) for ds in demos])
    for k in range(3):
        q_fit = em.action_values(fitted[k], states)
        for j in range(3):
            q_j = em.action_values(boat.true_weights[j], states)
            agreement[k, j] = np.mean(q_fit.argmax(1) == q_j.argmax(1))
    # each fitted reward agrees best with its own skill (the diagonal), and well
    assert np.all(agreement.argmax(axis=1) == np.arange(3)), agreement
    assert np.all(np.diag(agreement) > 0.8), agreement
    # the sign of the boat weight is recovered: avoid for safe, seek for the two rammers
    assert fitted[0][0] < 0 < min(fitted[1][0], fitted[2][0])
    # and the side preference: left for ram_left, right for ram_right
    assert fitted[1][1] - fitted[1][2] > 0 > fitted[2][1] - fitted[2][2]


def test_planner_experts_follow_their_rewards():
    boat = get_domain("boat", {"expert_horizon": 3})
    rng = np.random.default_rng(0)
    states = boat.reset(rng, 40)
    states[:, 2::2] = 50.0  # every boat far away: only the sides matter
    states[:, 3::2] = 25.0
    left = planner_actions(boat, states, boat.true_weights[1], 3, 0.95)
    right = planner_actions(boat, states, boat.true_weights[2], 3, 0.95)
    assert np.all(left == 1) and np.all(right == 2)  # turn towards the preferred bank


def test_log_likelihood_in_blocks_of_modes_is_the_same(monkeypatch):
    """Past SPLIT_ELEMENTS node rewards the modes go in blocks of BLOCK_ELEMENTS (a deep tree of many actions
    under the fitted start's 128 fits); every mode's column is the one the single block gives, the last block
    padded."""
    from npbrs.model.emissions import receding_horizon_irl

    model = ToyModel(num_actions=3, num_successors=2)
    em = RecedingHorizonIRL(model, horizon=2, discount=0.9, tau=0.8)
    data = em.prepare(toy_dataset(model))
    theta = RHIRLParams(jnp.asarray(np.random.default_rng(0).normal(size=(7, 3))), jnp.full(7, 0.8))
    whole = em.log_likelihood(theta, data)
    nodes = sum(f.shape[0] for f in data.features) * data.mask.size
    monkeypatch.setattr(receding_horizon_irl, "SPLIT_ELEMENTS", 7 * nodes)
    assert jnp.array_equal(jax.jit(em.log_likelihood)(theta, data), whole)  # not split: the one program
    monkeypatch.setattr(receding_horizon_irl, "SPLIT_ELEMENTS", 6 * nodes)
    monkeypatch.setattr(receding_horizon_irl, "BLOCK_ELEMENTS", 3 * nodes)  # blocks of 3 modes: 3 + 3 + 1
    blocked = jax.jit(em.log_likelihood)(theta, data)
    assert blocked.shape == whole.shape == data.mask.shape + (7,)
    np.testing.assert_allclose(blocked, whole, rtol=1e-12, atol=1e-12)
