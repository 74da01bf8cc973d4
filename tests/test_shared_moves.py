"""The opt-in shared birth/death (npbrs.inference.moves.shared) and window split-merge
(npbrs.inference.moves.windowsplit): off by default, on from a run's options, in the sweep's record, refused with
a clear message when mis-set. Their exactness is the slow Geweke tests' (tests/test_geweke.py:
test_shared_birth_death_gets_it_right, test_window_split_merge_gets_it_right and their mutants)."""

import jax
import numpy as np
import pytest
import xarray as xr

from npbrs.domains.tabular import gridworld
from npbrs.errors import ConfigError
from npbrs.inference.config import RunConfig, sampler_config
from npbrs.inference.record import MOVES, sweep_counts
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.maxent_irl import MaxEntIRL


def test_off_by_default_and_on_from_the_run_options():
    assert SamplerConfig().shared is False and RunConfig(demos="d.nc").shared is False
    cfg = sampler_config(RunConfig(demos="d.nc", shared=True, num_shared=3).validate())
    assert cfg.shared is True and cfg.num_shared == 3
    em = MaxEntIRL(gridworld(3))
    assert not BPHMMSampler(em, SamplerConfig()).shared_moves
    assert BPHMMSampler(em, SamplerConfig(shared=True)).shared_moves
    # it is a birth/death move: off with births, and with no proposals
    assert not BPHMMSampler(em, SamplerConfig(shared=True, birth_death=False)).shared_moves
    assert not BPHMMSampler(em, SamplerConfig(shared=True, num_shared=0)).shared_moves
    assert {"shared_birth", "shared_death"} <= set(MOVES)
    assert SamplerConfig().window_splits is False and RunConfig(demos="d.nc").window_splits is False
    assert sampler_config(RunConfig(demos="d.nc", window_splits=True).validate()).window_splits is True


@pytest.mark.parametrize("options, message", [
    (dict(shared="yes"), "option 'shared' must be true or false, got 'yes'"),
    (dict(window_splits=1), "option 'window_splits' must be true or false, got 1"),
    (dict(num_shared=-1), "num_shared must be >= 0, got -1"),
])
def test_bad_options_are_named(options, message):
    with pytest.raises(ConfigError, match=message):
        RunConfig(demos="d.nc", **options).validate()


def test_the_sweep_counts_its_shared_proposals():
    """By abstract evaluation (nothing compiles): an irl sweep with both moves on reports their counts in the
    record (the window split-merge's as the sweep's splits and merges)."""
    em = MaxEntIRL(gridworld(3), num_iters=3, fit_steps=2, propose_steps=2)
    rng = np.random.default_rng(0)
    ds = xr.Dataset({"state_index": (("trajectory", "time"), rng.integers(0, 9, (2, 12))),
                     "action": (("trajectory", "time"), rng.integers(0, 4, (2, 12))),
                     "length": ("trajectory", [12, 10])})
    data = em.prepare(ds)
    sampler = BPHMMSampler(em, SamplerConfig(num_modes=4, shared=True, window_splits=True, num_shared=2, window=(2, 4),
                                             init="unique"))
    F0, z0 = sampler.initial_segmentation(data)
    state = jax.eval_shape(lambda k: sampler.init(k, data, F0, z0), jax.random.key(0))
    counts = jax.eval_shape(lambda k, s: sweep_counts(sampler.sweep(k, s, data)[1]), jax.random.key(1), state)
    for name in ("shared_birth_accepted", "shared_birth_tried", "shared_death_accepted", "shared_death_tried",
                 "split_accepted", "split_tried", "merge_accepted", "merge_tried"):
        assert getattr(counts, name).shape == () and getattr(counts, name).dtype == np.int32
