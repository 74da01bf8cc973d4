"""Shape buckets: the bucket sizes, time padding, and one compilation shared by data sets of nearby lengths
(a second run of another length in the same bucket compiles nothing; a run of a new shape does)."""

import numpy as np
import pytest
import xarray as xr

from npbrs.inference.shapes import bucket_length, pad_time


def test_bucket_lengths_exact():
    want = {1: 16, 15: 16, 16: 16, 17: 24, 24: 24, 25: 32, 32: 32, 33: 48, 48: 48, 49: 64, 64: 64, 65: 96,
            100: 128, 129: 192, 193: 256, 257: 384, 385: 512, 499: 512, 500: 512, 512: 512, 513: 768, 1000: 1024}
    assert {n: bucket_length(n) for n in want} == want
    buckets = {16 * 2**k for k in range(12)} | {24 * 2**k for k in range(12)}
    for n in range(1, 5000):
        b = bucket_length(n)
        assert b >= n and b in buckets
        assert b == 16 or b <= 1.5 * n  # never more than half again as long
        assert bucket_length(b) == b
    with pytest.raises(ValueError):
        bucket_length(0)


def test_pad_time_fills_and_keeps_lengths():
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), np.ones((2, 5, 3))),
                     "state_index": (("trajectory", "time"), np.full((2, 5), 7)),
                     "length": ("trajectory", np.array([5, 3]))}, attrs={"domain": "x"})
    p = pad_time(ds, 8)
    assert p.sizes["time"] == 8 and p.attrs == {"domain": "x"}
    np.testing.assert_array_equal(p["length"], [5, 3])
    np.testing.assert_array_equal(p["state"][:, :5], 1.0)
    np.testing.assert_array_equal(p["state"][:, 5:], 0.0)
    np.testing.assert_array_equal(p["state_index"][:, 5:], -1)
    assert pad_time(ds, 5) is ds
    with pytest.raises(ValueError):
        pad_time(ds, 4)


def _demos(path, T, seed):
    from npbrs.io import save_demonstrations

    rng = np.random.default_rng(seed)
    N = 3
    truth = (np.arange(T)[None, :] // 12 + np.arange(N)[:, None]) % 2
    x = np.zeros((N, T, 1))
    for i in range(N):
        for t in range(1, T):
            x[i, t] = (0.9 if truth[i, t] else -0.5) * x[i, t - 1] + 0.5 * rng.normal()
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), x),
                     "length": ("trajectory", np.array([T, T - 2, T - 5])),
                     "true_skill": (("trajectory", "time"), truth)})
    save_demonstrations(ds, path)
    return str(path)


def _lowered_chunk(demos, **kw):
    """The HLO text of the run driver's jitted chunk for these demonstrations (lowered, not compiled)."""
    import jax

    from npbrs.inference.run import RunConfig, _make_chunk, prepare_data, sampler_config
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.io import load_demonstrations

    # the start does not enter the chunk's program: the unique one, which compiles nothing
    cfg = RunConfig(demos=demos, emission="ar", chains=1, num_modes=4, init="unique", **kw)
    emission, _, _, data = prepare_data(cfg, load_demonstrations(demos))
    sampler = BPHMMSampler(emission, sampler_config(cfg))
    F0, z0 = sampler.initial_segmentation(data)
    # lowering needs the states' shapes and types only: nothing is compiled
    states = jax.eval_shape(jax.vmap(lambda k: sampler.init(k, data, F0, z0)), jax.random.split(jax.random.key(0), 1))
    chunk = _make_chunk(sampler, data, cfg.chunk, cfg.anneal, 1)
    return chunk.jitted.lower(states, jax.random.split(jax.random.key(1), 1), 0, 2, data).as_text()


def _check_one_compilation(tmp_path, **moves):
    a = _lowered_chunk(_demos(tmp_path / "a.nc", 40, 0), **moves)
    b = _lowered_chunk(_demos(tmp_path / "b.nc", 44, 1), **moves)
    assert a == b
    # the negative control: without padding the second data set's shape, and so its program, differs (the
    # bucket sizes themselves are checked exactly above)
    assert _lowered_chunk(_demos(tmp_path / "c.nc", 44, 1), pad_time=False, **moves) != a


def test_one_compiled_sweep_for_a_bucket_of_lengths(tmp_path):
    """The persistent cache's key is the lowered computation, so identical HLO means one compilation;
    the data (and the AR prior fitted to them) must reach it as arguments, not as literals. (Flips,
    FFBS and the updates; every move in the slow variant below.)"""
    _check_one_compilation(tmp_path, birth_death=False, split_merge=False)


@pytest.mark.slow
def test_one_compiled_sweep_with_every_move(tmp_path):
    _check_one_compilation(tmp_path)


@pytest.fixture
def fresh_cache(tmp_path):
    """An empty persistent compilation cache that keeps every compilation, restored afterwards."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    old = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    cc.reset_cache()
    yield
    jax.config.update("jax_compilation_cache_dir", old[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])
    cc.reset_cache()


@pytest.mark.slow
def test_nearby_lengths_share_one_compilation(tmp_path, fresh_cache):
    import xarray as xr

    from npbrs.inference.run import RunConfig, run

    def go(name, T, seed, **kw):
        cfg = RunConfig(demos=_demos(tmp_path / f"{name}.nc", T, seed), emission="ar", chains=2, sweeps=4, chunk=2,
                        seed=seed, num_modes=4, birth_death=False, split_merge=False, z_thin=2, **kw)
        return run(cfg, tmp_path / name, progress=False)

    def sweeps_compiled():  # the persistent cache's entries of the run driver's chunk of sweeps
        return {p.name for p in (tmp_path / "cache").iterdir() if p.name.startswith("jit_one_chain-")}

    first = go("a", 40, 0)   # 39 scored steps (AR(1)): bucket 48
    after_first = sweeps_compiled()
    second = go("b", 44, 1)  # 43 scored steps, other data: the same bucket
    after_second = sweeps_compiled()
    control = go("c", 44, 1, pad_time=False)  # unpadded: a shape not compiled before
    assert first["compile"]["padded_shape"] == second["compile"]["padded_shape"] == [3, 48]
    assert control["compile"]["padded_shape"] == [3, 43]
    assert len(after_first) == 1 and first["compile"]["cache_misses"] > 0
    # the second data set's sweep is the first's program, from the cache (a few eager operations on the unpadded
    # data, milliseconds of compilation, are not shared)
    assert after_second == after_first and second["compile"]["cache_hits"] > 0
    assert len(sweeps_compiled() - after_second) == 1 and control["compile"]["cache_misses"] > 0
    # outputs have the data's own length, not the bucket's
    z = xr.open_dataset(tmp_path / "b" / "z_draws.nc", engine="h5netcdf")["z"]
    assert z.shape[-1] == 43
    assert second["sweeps"] == 4
