"""The opt-in shared birth/death (``SamplerConfig(shared=True)``) against the default sweep on the three-reward
6 x 6 gridworld of tests/test_irl_segmentation.py: data seeds 0-7, key 0, from the unique or the fitted start.

    python benchmarks/shared_births.py unique 60
    python benchmarks/shared_births.py fitted 60

Prints, per configuration, the Hamming distance of every data seed's last state, their median and mean, the
skills found and the wall time of the 8 runs (compile included). docs/results/shared_births.md holds the figures.
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' gridworld demonstrations

from npbrs._jaxsetup import configure_jax, prepare_environment  # noqa: E402

prepare_environment(devices=1)
configure_jax(enable_x64=True)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from goal_gridworld import demonstrations  # noqa: E402

from npbrs.analysis.metrics import count_skills, hamming_distance  # noqa: E402
from npbrs.domains.tabular import gridworld  # noqa: E402
from npbrs.inference.sampler import BPHMMSampler  # noqa: E402
from npbrs.inference.state import SamplerConfig  # noqa: E402
from npbrs.model.emissions.maxent_irl import MaxEntIRL  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    init_kind = argv[0] if argv else "fitted"
    sweeps = int(argv[1]) if len(argv) > 1 else 60
    size = 6
    goals = [0, size - 1, size * size - 1]
    emission = MaxEntIRL(gridworld(size), discount=0.9, tau=5.0)
    for shared_on in (False, True):
        sampler = BPHMMSampler(emission, SamplerConfig(num_modes=10, init=init_kind, shared=shared_on))
        init, sweep = jax.jit(sampler.init), jax.jit(sampler.sweep)
        hs, ks, t0 = [], [], time.time()
        for seed in range(8):
            ds = demonstrations(np.random.default_rng(seed), size, goals, N=6, T=120)
            data = emission.prepare(ds)
            F0, z0 = sampler.initial_segmentation(data)
            state = init(jax.random.key(0), data, jnp.asarray(F0), jnp.asarray(z0))
            for t in range(sweeps):
                state, _ = sweep(jax.random.fold_in(jax.random.key(1), t), state, data)
            mask, z = np.asarray(data.mask), np.asarray(state.z)
            hs.append(hamming_distance(z, ds["true_skill"].values, mask))
            ks.append(count_skills(z, mask))
        print(f"{init_kind} shared {shared_on}: hamming {np.round(hs, 3)} median {np.median(hs):.3f} "
              f"mean {np.mean(hs):.3f} skills {ks} wall {time.time() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
