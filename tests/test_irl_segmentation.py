"""End to end: demonstrations switching between 3 reward functions in a gridworld are segmented by the BP-HMM
sampler with the maximum-entropy IRL emission, from its default (fitted) start, over several data and key
seeds: median Hamming <= 0.1, every run <= 0.2 (the per-seed spread of a 60-sweep MAP chain).

One data shape (6 sequences of 120 steps), so one compiled sweep and one compiled start serve every seed.
Measured on data seeds 0-9 x key seed 0 and data seeds 0-4, 9 x key seeds 3, 6 (22 runs): median 0.01, worst
0.10; from the unique start the same runs had median 0.09 and 4 of 10 data seeds above 0.1 (up to 0.19)."""

import jax
import jax.numpy as jnp
import numpy as np
from goal_gridworld import demonstrations

from npbrs.analysis.metrics import count_skills, hamming_distance
from npbrs.domains.tabular import gridworld
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.maxent_irl import MaxEntIRL

#: (data seed, key seed) of every run: the data seeds 1, 4, 9 and key seed 6 failed from the unique start
RUNS = [(0, 0), (1, 0), (4, 0), (9, 0), (0, 6)]
SWEEPS = 60


def test_three_reward_gridworld_is_segmented_over_seeds():
    size = 6
    goals = [0, size - 1, size * size - 1]  # three corners: an expert at its goal bumps into the wall
    emission = MaxEntIRL(gridworld(size), discount=0.9, tau=5.0)
    sampler = BPHMMSampler(emission, SamplerConfig(num_modes=10))
    assert sampler.config.init == "auto"  # the fitted start, for irl
    init, sweep = jax.jit(sampler.init), jax.jit(sampler.sweep)
    hamming, skills = [], []
    for data_seed, key_seed in RUNS:
        ds = demonstrations(np.random.default_rng(data_seed), size, goals, N=6, T=120)
        data = emission.prepare(ds)
        F0, z0 = sampler.initial_segmentation(data)
        state = init(jax.random.key(key_seed), data, jnp.asarray(F0), jnp.asarray(z0))
        for t in range(SWEEPS):
            state, _ = sweep(jax.random.fold_in(jax.random.key(key_seed + 1), t), state, data)
        mask, z = np.asarray(data.mask), np.asarray(state.z)
        hamming.append(hamming_distance(z, ds["true_skill"].values, mask))
        skills.append(count_skills(z, mask))
    assert np.median(hamming) <= 0.1 and max(hamming) <= 0.2, list(zip(RUNS, hamming))
    assert max(skills) <= 5 and np.median(skills) <= 4, list(zip(RUNS, skills))
