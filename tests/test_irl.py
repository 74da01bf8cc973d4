"""The tabular MDP file format and the reward emissions (irl, subgoal, single): bad input, the likelihood,
recovery of an expert's reward and goal, exactness of the sampled updates, proposals, jit and vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from jax.scipy.special import gammaln

from npbrs.domains.tabular import (
    TabularMDP,
    gridworld,
    load_mdp,
    save_mdp,
    validate_demonstrations_fit,
    validate_mdp,
)
from npbrs.errors import ConfigError, InputError
from npbrs.inference.programs import fingerprint
from npbrs.model.emissions.maxent_irl import MaxEntIRL
from npbrs.model.emissions.single import SingleReward
from npbrs.model.emissions.subgoal import Subgoal
from npbrs.model.planning import boltzmann_log_policy, soft_value_iteration, value_iteration


def demos_dataset(states, actions, lengths=None):
    states, actions = np.asarray(states), np.asarray(actions)
    lengths = np.full(states.shape[0], states.shape[1]) if lengths is None else np.asarray(lengths)
    return xr.Dataset({"state_index": (("trajectory", "time"), states),
                       "action": (("trajectory", "time"), actions), "length": ("trajectory", lengths)})


def expert_demos(mdp, reward, discount, num_traj, horizon, seed, starts=None):
    """Trajectories of an optimal expert (uniform over tied optimal actions) and its optimal-action sets."""
    q, _ = value_iteration(jnp.asarray(reward, float)[None], mdp.next_state, mdp.prob, discount, 500)
    q = np.asarray(q[0])
    best = q >= q.max(1, keepdims=True) - 1e-9
    rng = np.random.default_rng(seed)
    starts = rng.choice(mdp.num_states, num_traj, replace=False) if starts is None else starts
    states, actions = np.zeros((num_traj, horizon), int), np.zeros((num_traj, horizon), int)
    for n, s in enumerate(starts):
        for t in range(horizon):
            a = rng.choice(np.flatnonzero(best[s]))
            states[n, t], actions[n, t] = s, a
            s = mdp.next_state[s, a, rng.choice(mdp.prob.shape[2], p=mdp.prob[s, a])]
    return states, actions, best


# --- the MDP file ---------------------------------------------------------------------------------------
def write_raw(path, mdp, dims=None):
    dims = dims or {"next_state": ("state", "action", "branch"), "prob": ("state", "action", "branch"),
                    "features": ("state", "feature")}
    xr.Dataset({k: (dims[k], np.asarray(v)) for k, v in mdp._asdict().items() if v is not None}).to_netcdf(
        path, engine="h5netcdf")


def test_mdp_file_round_trip(tmp_path):
    mdp = gridworld(3, slip=0.2, features="coords")
    save_mdp(mdp, tmp_path / "grid.nc")
    loaded = load_mdp(tmp_path / "grid.nc")
    for name in TabularMDP._fields:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(mdp, name))
    assert [p.name for p in tmp_path.iterdir()] == ["grid.nc"]


def _bad(field, edit):
    def make():
        mdp = gridworld(3, slip=0.2)._asdict()
        mdp[field] = edit(mdp[field].copy())
        return TabularMDP(**mdp)
    return make


def _set(index, value):
    def edit(x):
        x[index] = value
        return x
    return edit


@pytest.mark.parametrize("make, match", [
    (_bad("prob", _set((1, 2, 0), 0.5)), r"'prob' at \(state, action\)=\(1, 2\) sums to"),
    (_bad("prob", _set((4, 0, 0), -0.1)), r"'prob' at \(state, action, branch\)=\(4, 0, 0\) is negative"),
    (_bad("next_state", _set((2, 1, 3), 9)), r"'next_state' at \(state, action, branch\)=\(2, 1, 3\) is 9"),
    (_bad("next_state", _set((0, 0, 0), -1)), r"'next_state' .* is -1, outside the states \[0, 9\)"),
    (_bad("next_state", lambda x: x.astype(float)), r"'next_state' must hold integers"),
    (_bad("features", _set((3, 5), np.nan)), r"'features' at \(state, feature\)=\(3, 5\) is not finite"),
    (_bad("features", lambda x: None), r"variable 'features' is missing"),
])
def test_bad_mdp_files_name_the_variable(tmp_path, make, match):
    path = tmp_path / "bad.nc"
    write_raw(path, make())
    with pytest.raises(InputError, match=match) as info:
        load_mdp(path)
    assert str(path) in str(info.value)


def test_bad_mdp_dims_and_broken_files(tmp_path):
    path = tmp_path / "dims.nc"
    write_raw(path, gridworld(2), {"next_state": ("s", "a", "b"), "prob": ("state", "action", "branch"),
                                   "features": ("state", "feature")})
    with pytest.raises(InputError, match=r"'next_state' has dims \('s', 'a', 'b'\)"):
        load_mdp(path)
    with pytest.raises(InputError, match=r"user.nc: variable 'features' must have shape \(state=9, feature\)"):
        validate_mdp(_bad("features", lambda x: x[:4])(), "user.nc")
    (tmp_path / "junk.nc").write_text("not netcdf")
    with pytest.raises(InputError, match="not a readable netCDF"):
        load_mdp(tmp_path / "junk.nc")
    with pytest.raises(InputError, match="no such MDP file"):
        load_mdp(tmp_path / "missing.nc")
    with pytest.raises(InputError, match="'prob'"):
        save_mdp(_bad("prob", _set((0, 0, 0), 2.0))(), tmp_path / "never.nc")
    assert not (tmp_path / "never.nc").exists()


# --- demonstrations against the MDP ---------------------------------------------------------------------
GOOD_STATES = np.array([[0, 1, 2, -1], [3, 4, 5, 6]])
GOOD_ACTIONS = np.array([[0, 1, 2, 99], [3, 0, 1, 2]])


@pytest.mark.parametrize("states, actions, lengths, match", [
    (GOOD_STATES + np.array([[0, 0, 0, 0], [0, 9, 0, 0]]), GOOD_ACTIONS, [3, 4],
     r"'state_index' at \(trajectory, time\)=\(1, 1\) is 13, outside the states \[0, 9\)"),
    (GOOD_STATES, np.where(GOOD_ACTIONS == 3, 4, GOOD_ACTIONS), [3, 4],
     r"'action' at \(trajectory, time\)=\(1, 0\) is 4, outside the actions \[0, 4\)"),
    (GOOD_STATES, GOOD_ACTIONS, [4, 4], r"'state_index' at \(trajectory, time\)=\(0, 3\) is -1"),
    (GOOD_STATES, np.where(GOOD_ACTIONS == 1, np.nan, GOOD_ACTIONS), [3, 4],
     r"'action' at \(trajectory, time\)=\(0, 1\) is nan"),
    (GOOD_STATES + 0.5, GOOD_ACTIONS, [3, 4], r"'state_index' at \(trajectory, time\)=\(0, 0\) is 0.5, not an integer"),
    (GOOD_STATES, GOOD_ACTIONS, [3, 5], r"'length' at trajectory=1 is 5"),
])
def test_demonstrations_that_do_not_fit_the_mdp(states, actions, lengths, match):
    with pytest.raises(InputError, match=match):
        MaxEntIRL(gridworld(3)).prepare(demos_dataset(states, actions, lengths))


def test_padding_is_masked_and_missing_variables_are_named():
    state, action, mask = validate_demonstrations_fit(demos_dataset(GOOD_STATES, GOOD_ACTIONS, [3, 4]),
                                                      gridworld(3))
    np.testing.assert_array_equal(mask, [[1, 1, 1, 0], [1, 1, 1, 1]])
    assert state[0, 3] == 0 and action[0, 3] == 0
    ds = demos_dataset(GOOD_STATES, GOOD_ACTIONS, [3, 4]).drop_vars("action")
    with pytest.raises(InputError, match="'action' is missing"):
        validate_demonstrations_fit(ds, gridworld(3))


# --- the irl emission -----------------------------------------------------------------------------------
@functools.cache
def swamp_problem():
    """An 8 x 8 grid: goal in the far corner, a swamp wall in column 4, features (goal, swamp); expert demos
    from 16 starts."""
    rows, cols = np.divmod(np.arange(64), 8)
    goal, swamp = (rows == 7) & (cols == 7), (rows >= 1) & (rows <= 5) & (cols == 4)
    mdp = gridworld(8)._replace(features=np.stack([goal, swamp], 1).astype(float))
    reward = 1.0 * goal - 1.0 * swamp
    states, actions, best = expert_demos(mdp, reward, 0.9, 16, 14, seed=0)
    return mdp, states, actions, best


def test_irl_reproduces_the_expert_on_held_out_states():
    mdp, states, actions, best = swamp_problem()
    held_out = np.setdiff1d(np.arange(64), states)
    assert held_out.size >= 10
    emission = MaxEntIRL(mdp, discount=0.9, fit_steps=100, learning_rate=0.2)
    data = emission.prepare(demos_dataset(states, actions))
    update = jax.jit(emission.update)
    theta = emission.sample_prior(jax.random.key(0), 2)
    for i in range(2):
        theta = update(jax.random.key(i + 1), theta, data, jnp.zeros(states.shape, int))
    greedy = np.asarray(theta.log_pi[0]).argmax(1)
    assert best[held_out, greedy[held_out]].mean() >= 0.95
    assert best[np.arange(64), greedy].mean() >= 0.95
    assert theta.w[0, 0] > 1.0 and theta.w[0, 1] < -0.5  # goal attracts, swamp repels


def test_log_likelihood_under_jit_and_vmap_over_chains():
    mdp = gridworld(4, slip=0.1)
    emission = MaxEntIRL(mdp, fit_steps=3, fit_sweeps=2, propose_steps=3, num_iters=40)
    data = emission.prepare(demos_dataset(GOOD_STATES, GOOD_ACTIONS, [3, 4]))
    num_chains, num_modes = 3, 4
    thetas = jax.jit(jax.vmap(lambda k: emission.sample_prior(k, num_modes)))(jax.random.split(jax.random.key(1), 3))
    ll = jax.jit(jax.vmap(emission.log_likelihood, in_axes=(0, None)))(thetas, data)
    assert ll.shape == (num_chains, 2, 4, num_modes)
    np.testing.assert_array_equal(ll[:, 0, 3], 0.0)
    expected = thetas.log_pi[:, :, GOOD_STATES[1, 2], GOOD_ACTIONS[1, 2]]
    np.testing.assert_allclose(ll[:, 1, 2], expected, rtol=1e-12)

    @jax.jit
    def sweep(key, theta, data, z):
        return emission.update(key, theta, data, z)

    z = jnp.asarray(np.array([[0, 0, 1, 3], [1, 1, 1, 1]]))
    keys = jax.random.split(jax.random.key(2), num_chains)
    new = jax.vmap(sweep, in_axes=(0, 0, None, None))(keys, thetas, data, z)
    assert jax.tree.map(jnp.shape, new) == jax.tree.map(jnp.shape, thetas)
    assert not np.allclose(new.w[0], new.w[1])
    # mode 2 has no steps: a prior draw; its cached policy is the policy of its w
    params = jax.jit(emission.params)(new.w[0], new.tau[0])
    np.testing.assert_allclose(params.log_pi, new.log_pi[0], rtol=1e-10, atol=1e-12)


def two_state_problem(tau_prior):
    mdp = TabularMDP(np.array([[[0], [1]], [[1], [0]]], np.int32), np.ones((2, 2, 1)), np.array([[0.0], [1.0]]))
    states = np.array([[0] * 8 + [1] * 8])
    actions = np.array([[1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1]])
    emission = MaxEntIRL(mdp, discount=0.8, tau=1.0, prior_scale=1.5, mode="sample", tau_prior=tau_prior,
                         num_iters=60, mala_steps=2)
    return emission, emission.prepare(demos_dataset(states, actions))


@pytest.mark.parametrize("tau_prior", [None, (3.0, 2.0)])
def test_sampled_updates_target_the_exact_posterior(tau_prior):
    """Many independent chains of update (MALA on w, MH on tau) against the posterior by quadrature."""
    emission, data = two_state_problem(tau_prior)
    w_grid = np.linspace(-8, 8, 801)
    tau_grid = np.linspace(0.01, 6, 300) if tau_prior else np.ones(1)
    ww, tt = (g.reshape(-1) for g in np.meshgrid(w_grid, tau_grid))
    q, _ = soft_value_iteration(ww[:, None] * np.array([0.0, 1.0]), emission.mdp.next_state, emission.mdp.prob,
                                0.8, tt[:, None], 60)
    log_pi = boltzmann_log_policy(q, tt[:, None, None])
    counts = np.zeros((2, 2))
    np.add.at(counts, (np.asarray(data.state[0]), np.asarray(data.action[0])), 1.0)
    log_post = np.asarray(jnp.sum(log_pi * counts, (1, 2))) - 0.5 * (ww / 1.5) ** 2
    if tau_prior:
        a, b = tau_prior
        log_post += a * np.log(b) - gammaln(a) + (a - 1) * np.log(tt) - b * tt
    post = np.exp(log_post - log_post.max())
    post /= post.sum()

    num_chains = 500
    z = jnp.zeros(data.mask.shape, int)

    def chain(key):
        key_init, key_run = jax.random.split(key)
        theta = emission.sample_prior(key_init, 1)
        theta = jax.lax.fori_loop(0, 25, lambda i, th: emission.update(jax.random.fold_in(key_run, i), th,
                                                                        data, z), theta)
        return theta.w[0, 0], theta.tau[0]

    w, tau = jax.jit(jax.vmap(chain))(jax.random.split(jax.random.key(3), num_chains))
    for draws, grid in ((np.asarray(w), ww), (np.asarray(tau), tt)) if tau_prior else ((np.asarray(w), ww),):
        mean = post @ grid
        sd = np.sqrt(post @ (grid - mean) ** 2)
        assert abs(draws.mean() - mean) < 4.0 * sd / np.sqrt(num_chains)
        second = (draws - mean) ** 2
        assert abs(second.mean() - sd**2) < 4.0 * second.std() / np.sqrt(num_chains)


def test_by_blocks_computes_the_active_modes_only():
    from npbrs.model.emissions.optim import by_blocks

    calls = []
    fn = lambda x, y: (calls.append(x.shape), (2.0 * x + y, x * y))[1]
    x, y = jnp.arange(10.0), jnp.arange(10.0) ** 2
    out = (jnp.full(10, -1.0), jnp.full(10, -2.0))
    blocked = jax.jit(lambda a: by_blocks(fn, a, out, x, y, block=3))
    for active in ([1, 0, 0, 1, 1, 0, 1, 1, 0, 0], [0] * 10, [1] * 10, [0] * 9 + [1]):
        active = np.asarray(active, bool)
        got = blocked(jnp.asarray(active))
        assert set(calls) == {(3,)}  # traced once, on blocks of 3
        for g, want, fill in zip(got, (2.0 * x + y, x * y), out):
            np.testing.assert_array_equal(np.asarray(g)[active], np.asarray(want)[active])
            # blocks are whole: an inactive mode is either left alone or computed like an active one
            rest = np.asarray(g)[~active]
            assert np.all((rest == np.asarray(fill)[~active]) | (rest == np.asarray(want)[~active]))
        if not active.any():  # no block runs: out unchanged
            np.testing.assert_array_equal(got[0], out[0])


def test_the_map_update_fits_the_modes_with_steps_as_a_fit_of_all_modes_would():
    # the update fits FIT blocks of the used modes only; each used mode's w must be, bit for bit, the fit of
    # all K modes at once (the unused ones take p0 draws either way), also vmapped over chains that use
    # different numbers of modes
    mdp = gridworld(4, slip=0.1)
    emission = MaxEntIRL(mdp, fit_steps=4, fit_sweeps=2, num_iters=30)
    data = emission.prepare(demos_dataset(GOOD_STATES, GOOD_ACTIONS, [3, 4]))
    num_modes = 7
    thetas = jax.vmap(lambda k: emission.sample_prior(k, num_modes))(jax.random.split(jax.random.key(3), 2))
    zs = jnp.asarray(np.array([[[0, 0, 1, 3], [1, 1, 1, 1]], [[6, 5, 4, 3], [2, 1, 0, 0]]]))
    keys = jax.random.split(jax.random.key(5), 2)
    new = jax.jit(jax.vmap(emission.update))(keys, thetas, jax.tree.map(lambda a: jnp.stack([a, a]), data), zs)

    def all_modes(theta, z):
        counts = emission._mode_counts(data, z, num_modes)
        return emission._fit(theta.w, theta.tau, counts, theta.values, emission.fit_steps)

    full = jax.jit(jax.vmap(all_modes))(thetas, zs)
    for c in range(2):
        used = np.isin(np.arange(num_modes), np.asarray(zs[c])[np.asarray(data.mask)])
        assert used.sum() == (2, 6)[c]
        np.testing.assert_array_equal(np.asarray(new.w[c])[used], np.asarray(full[c])[used])


def test_empty_modes_are_redrawn_from_the_prior_in_map_mode_too():
    emission, data = two_state_problem(None)
    emission = MaxEntIRL(emission.mdp, discount=0.8, prior_scale=1.5, num_iters=60, fit_steps=5)
    z = jnp.zeros(data.mask.shape, int)
    theta = emission.sample_prior(jax.random.key(0), 3)
    keys = jax.random.split(jax.random.key(4), 400)
    new = jax.jit(jax.vmap(lambda k: emission.update(k, theta, data, z)))(keys)
    np.testing.assert_allclose(new.w[:, 0], np.broadcast_to(new.w[0, 0], (400, 1)))  # a deterministic fit
    w = np.asarray(new.w[:, 1:, 0])
    assert abs(w.mean()) < 4.0 * 1.5 / np.sqrt(w.size)
    assert abs(w.var() / 1.5**2 - 1.0) < 4.0 * np.sqrt(2.0 / w.size)


def test_proposal_density_is_recomputed_exactly():
    mdp, states, actions, _ = swamp_problem()
    emission = MaxEntIRL(mdp, discount=0.9, one_hot=True, tau_prior=(2.0, 2.0), propose_steps=20)
    data = emission.prepare(demos_dataset(states, actions))
    window = jnp.zeros(states.shape).at[2:4, 3:13].set(1.0)
    propose = jax.jit(emission.propose)
    log_proposal = jax.jit(emission.log_proposal)
    draws = [propose(jax.random.key(i), data, window) for i in range(6)]
    for theta_k, log_q in draws:
        assert theta_k.w.shape == (64,) and theta_k.log_pi.shape == (64, 4)
        np.testing.assert_allclose(log_proposal(theta_k, data, window), log_q, rtol=1e-10)
    # the fitted component explains the window better than the prior's mean reward
    context = jax.jit(emission.proposal_context)  # one program per number of windows (op by op: dozens)
    w_fit = context(data, window[None])[0]
    # the batched fits of several windows are the fits of each window alone
    other = jnp.zeros(states.shape).at[0, 5:20].set(1.0)
    both = context(data, jnp.stack([other, window]))
    np.testing.assert_allclose(both[1], w_fit, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(both[0], context(data, other[None])[0], rtol=1e-9, atol=1e-12)
    theta_k, log_q = draws[0]
    np.testing.assert_allclose(jax.jit(emission.log_proposal_from)(theta_k, data, w_fit), log_q, rtol=1e-10)
    theta = jax.jit(emission.params)(jnp.stack([w_fit, jnp.zeros(64)]), jnp.ones(2))
    fitted, uniform = jnp.sum(jax.jit(emission.log_likelihood)(theta, data) * window[..., None], axis=(0, 1))
    assert fitted > uniform + 5.0


def test_simulate_draws_actions_from_the_mode_policies():
    mdp = gridworld(3, slip=0.1)
    emission = MaxEntIRL(mdp, num_iters=40)
    states = np.array([[4] * 3000, [0] * 3000])
    data = emission.prepare(demos_dataset(states, np.zeros_like(states), [3000, 2000]))
    theta = emission.sample_prior(jax.random.key(5), 2)
    z = jnp.asarray(np.array([[1] * 3000, [0] * 3000]))
    new = jax.jit(emission.simulate)(jax.random.key(6), theta, z, data)
    np.testing.assert_array_equal(new.state, data.state)
    np.testing.assert_array_equal(new.action[1, 2000:], 0)
    for n, s, k, length in ((0, 4, 1, 3000), (1, 0, 0, 2000)):
        freq = np.bincount(np.asarray(new.action[n, :length]), minlength=4) / length
        p = np.exp(np.asarray(theta.log_pi[k, s]))
        assert np.all(np.abs(freq - p) < 5.0 * np.sqrt(p * (1 - p) / length) + 1e-12)


# --- the subgoal and single emissions ---------------------------------------------------------------------
def test_subgoal_recovers_the_goals_of_two_skills():
    mdp = gridworld(6, slip=0.1)
    goals = (5, 30)
    parts = [expert_demos(mdp, np.eye(36)[g], 0.95, 6, 15, seed=g) for g in goals]
    states = np.concatenate([p[0] for p in parts])
    actions = np.concatenate([p[1] for p in parts])
    ds = demos_dataset(states, actions)
    with pytest.raises(ConfigError, match="no candidate goals"):
        Subgoal(mdp).prepare(ds)
    emission = Subgoal.from_dataset(mdp, ds)
    assert emission.num_goals == np.unique(states).size
    np.testing.assert_array_equal(emission.goals, np.unique(states))
    before = fingerprint(emission)
    data = emission.prepare(ds)
    assert fingerprint(emission) == before  # preparing changes nothing in the emission
    # the candidates stay those of the data set it was built from when another is prepared
    other = emission.prepare(demos_dataset(states[:1], actions[:1]))
    assert other.table.shape[0] == emission.num_goals and fingerprint(emission) == before
    given = Subgoal.from_dataset(mdp, ds, goals=[30, 5])
    np.testing.assert_array_equal(given.goals, [5, 30])
    z = jnp.asarray(np.repeat([0, 1], 6)[:, None] * np.ones((1, 15), int))
    theta = emission.sample_prior(jax.random.key(0), 3)
    update = jax.jit(emission.update)
    for i in range(5):
        theta = update(jax.random.key(i), theta, data, z)
        assert emission.describe(theta)["goal_state"][:2].tolist() == list(goals)
    window = jnp.zeros(states.shape).at[7].set(1.0)
    theta_k, log_q = jax.jit(emission.propose)(jax.random.key(9), data, window)
    np.testing.assert_allclose(emission.log_proposal(theta_k, data, window), log_q, rtol=1e-12)
    log_q_all = emission._log_q(data, window)
    assert int(emission.goals[int(jnp.argmax(log_q_all))]) == goals[1]
    np.testing.assert_allclose(jax.scipy.special.logsumexp(log_q_all), 0.0, atol=1e-12)
    ll = emission.log_likelihood(theta, data)
    assert ll.shape == (12, 15, 3)
    assert float(ll[:6, :, 0].sum()) > float(ll[:6, :, 1].sum())


def test_single_reward_ties_every_mode():
    mdp, states, actions, best = swamp_problem()
    emission = SingleReward(mdp, discount=0.9, fit_steps=100, learning_rate=0.2)
    assert not emission.exact_update and emission.name == "single"
    data = emission.prepare(demos_dataset(states, actions))
    theta = emission.sample_prior(jax.random.key(0), 3)
    z = jnp.asarray(np.random.default_rng(0).integers(0, 3, states.shape))
    theta = jax.jit(emission.update)(jax.random.key(1), theta, data, z)
    for leaf in theta:
        np.testing.assert_array_equal(leaf[0], leaf[2])
    ll = emission.log_likelihood(theta, data)
    np.testing.assert_array_equal(ll[..., 0], ll[..., 1])
    greedy = np.asarray(theta.log_pi[0]).argmax(1)
    assert best[np.arange(64), greedy].mean() >= 0.95


def test_start_steps_and_the_proposals_learning_rate_are_their_own_options():
    mdp = gridworld(4, slip=0.1)
    data = MaxEntIRL(mdp).prepare(demos_dataset(GOOD_STATES, GOOD_ACTIONS, [3, 4]))
    z = jnp.asarray(np.array([[0, 0, 1, 1], [1, 1, 1, 1]]))
    base = dict(fit_sweeps=2, num_iters=30)
    # the fitted start's fit (fit) takes start_steps; the proposals' window fit keeps propose_steps
    a = MaxEntIRL(mdp, propose_steps=7, **base)
    b = MaxEntIRL(mdp, propose_steps=3, start_steps=7, **base)
    np.testing.assert_array_equal(a.fit(data, z, 2).w, b.fit(data, z, 2).w)
    weights = jnp.ones((1,) + z.shape)
    assert not np.allclose(a.proposal_context(data, weights), b.proposal_context(data, weights))
    np.testing.assert_array_equal(b.proposal_context(data, weights),
                                  MaxEntIRL(mdp, propose_steps=3, **base).proposal_context(data, weights))
    # a sharper proposal: its own learning rate moves the window fit further, the start's fit stays
    c = MaxEntIRL(mdp, propose_steps=3, propose_learning_rate=0.5, **base)
    assert np.abs(c.proposal_context(data, weights)).max() > np.abs(b.proposal_context(data, weights)).max()
    np.testing.assert_array_equal(c.fit(data, z, 2).w, MaxEntIRL(mdp, propose_steps=3, **base).fit(data, z, 2).w)
    for bad, match in ((dict(start_steps=0), "start_steps=0"), (dict(propose_learning_rate=-0.1),
                                                                 "propose_learning_rate=-0.1")):
        with pytest.raises(ConfigError, match=match):
            MaxEntIRL(mdp, **bad)
