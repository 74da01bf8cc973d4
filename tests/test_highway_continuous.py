"""The highway with continuous distances discretised (thesis 4.3.1): the simulated bins, the tabular chain,
and replay consistency."""

import numpy as np

from npbrs.domains import get_domain
from npbrs.domains.experts import simulate_switching
from npbrs.domains.replay import replay_experts
from npbrs.domains.tabular import validate_mdp


def test_binned_paths_follow_the_continuous_process():
    domain = get_domain("highway_continuous")
    distances = domain._distances(domain.sample_exogenous(np.random.default_rng(0), 50, 300))  # (N, T, L)
    before, after = distances[:, :-1], distances[:, 1:]
    down = after == before - 1
    stay = after == before
    respawn = (before == 0) & (after >= domain.params.spawn_min)
    assert np.all(down | stay | respawn)
    # the fastest lane (speed 1) gains exactly one bin per step: never stays, passes bin 0 in one step
    assert not stay[..., 2].any()
    # slower lanes stay in a bin now and then, bin 0 included (a car level for two steps)
    assert stay[..., 0].any() and (stay[..., 0] & (before[..., 0] == 0)).any()
    # The long-run chance of leaving a bin is not the lane's speed v, which the tabular chain uses: a car's path
    # renews at every respawn (d_0 ~ U[spawn_min, D)), and a path from d_0 takes floor(d_0 / v) + 1 steps and
    # moves floor(d_0) + 1 times (its last move the respawn), so by renewal-reward the rate is
    # E[floor(d_0) + 1] / E[floor(d_0 / v) + 1]: 0.633 for v = 0.6 and 0.820 for v = 0.8 at the defaults, a bias
    # of +0.033 and +0.020 of the binned chain (none for v = 1). The paths follow that rate, not v.
    p = domain.params
    d0 = np.linspace(p.spawn_min, p.num_distances, 200_001)[:-1] + 0.5 * (p.num_distances - p.spawn_min) / 200_000
    for lane, speed in enumerate(p.closing_prob):
        moved = 1.0 - stay[..., lane].mean()
        rate = (np.floor(d0) + 1).mean() / (np.floor(d0 / speed) + 1).mean()
        assert abs(moved - rate) < 0.012, (lane, moved, rate)
        if speed < 1:
            assert rate - speed > 0.015  # the stated bias is real, not within the noise (about 0.004)


def test_tabular_chain_differs_from_the_discrete_highway_only_at_bin_zero():
    continuous, discrete = get_domain("highway_continuous"), get_domain("highway")
    mdp = validate_mdp(continuous.mdp)
    assert mdp.next_state.shape[:2] == discrete.mdp.next_state.shape[:2]
    np.testing.assert_array_equal(continuous.features, discrete.features)
    for lane, speed in enumerate(continuous.params.closing_prob):
        succ, prob = continuous.lane_kernel(continuous.params, lane)
        succ_d, prob_d = discrete.lane_kernel(discrete.params, lane)
        np.testing.assert_allclose(prob.sum(axis=1), 1.0)
        assert prob[0][succ[0] == 0].sum() == np.float64(1.0 - speed)
        for k in range(1, continuous.params.num_distances):
            np.testing.assert_allclose(np.bincount(succ[k], prob[k], 6), np.bincount(succ_d[k], prob_d[k], 6))


def test_demonstrations_replay_to_their_own_rewards():
    demos = simulate_switching("highway_continuous", 3, 120, 0.05, seed=2)
    assert demos.attrs["domain"] == "highway_continuous"
    np.testing.assert_allclose(replay_experts(demos).reward, demos["reward"].values.sum(axis=1))
