"""End to end: demonstrations switching between 3 reward functions in a gridworld are segmented by the
BP-HMM sampler with the maximum-entropy IRL emission (Hamming <= 0.1)."""

import jax
import numpy as np
import xarray as xr

from npbrs.analysis.metrics import count_skills, hamming_distance
from npbrs.domains.tabular import gridworld
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.maxent_irl import MaxEntIRL
from npbrs.model.planning import value_iteration


def _demonstrations(rng, mdp, size, goals, N=6, T=120, switch=0.03):
    S = mdp.num_states
    rewards = np.zeros((len(goals), S))
    for k, g in enumerate(goals):
        rewards[k, g] = 1.0
    q, _ = value_iteration(rewards, mdp.next_state, mdp.prob, 0.9, 200)
    policy = np.asarray(q).argmax(-1)  # (K, S)
    states = np.zeros((N, T), int)
    actions = np.zeros((N, T), int)
    skills = np.zeros((N, T), int)
    for i in range(N):
        s, k = rng.integers(S), rng.integers(len(goals))
        for t in range(T):
            if t > 0 and rng.random() < switch:
                k = (k + rng.integers(1, len(goals))) % len(goals)
            a = policy[k, s]
            states[i, t], actions[i, t], skills[i, t] = s, a, k
            s = mdp.next_state[s, a, 0]
    return xr.Dataset({
        "state_index": (("trajectory", "time"), states),
        "action": (("trajectory", "time"), actions),
        "length": ("trajectory", np.full(N, T)),
        "true_skill": (("trajectory", "time"), skills),
    })


def test_three_reward_gridworld_is_segmented():
    size = 6
    mdp = gridworld(size)
    goals = [0, size - 1, size * size - 1]  # three corners: an expert at its goal bumps into the wall
    ds = _demonstrations(np.random.default_rng(0), mdp, size, goals)
    emission = MaxEntIRL(mdp, discount=0.9, tau=5.0)
    data = emission.prepare(ds)
    sampler = BPHMMSampler(emission, SamplerConfig(num_modes=10))
    state = sampler.init(jax.random.key(0), data)
    sweep = jax.jit(sampler.sweep)
    for t in range(60):
        state, _ = sweep(jax.random.fold_in(jax.random.key(1), t), state, data)
    mask = np.asarray(data.mask)
    z = np.asarray(state.z)
    truth = ds["true_skill"].values
    assert hamming_distance(z, truth, mask) <= 0.1
    assert count_skills(z, mask) <= 5
