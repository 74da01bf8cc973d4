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
    # the chance of leaving a bin is near the lane's speed (exactly so for a uniform position in the bin)
    for lane, speed in enumerate(domain.params.closing_prob):
        moved = 1.0 - stay[..., lane].mean()
        assert abs(moved - speed) < 0.06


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
