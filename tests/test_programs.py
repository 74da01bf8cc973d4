"""Programs shared between runs: the fingerprint tells apart everything a traced program can read."""

import functools

import jax.numpy as jnp
import numpy as np
import pytest

from npbrs.inference import programs
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.emissions.ar_gaussian import ARGaussian


def _fp(x):
    return programs.fingerprint(x)


def test_equal_samplers_have_equal_fingerprints_and_any_difference_shows():
    a = BPHMMSampler(ARGaussian(dim=2), SamplerConfig(num_modes=5))
    b = BPHMMSampler(ARGaussian(dim=2), SamplerConfig(num_modes=5))
    assert a is not b and _fp(a) == _fp(b)
    assert hash(_fp(a)) == hash(_fp(b))
    assert _fp(a) != _fp(BPHMMSampler(ARGaussian(dim=2), SamplerConfig(num_modes=6)))
    assert _fp(a) != _fp(BPHMMSampler(ARGaussian(dim=2, nu=6.0), SamplerConfig(num_modes=5)))
    assert _fp(a) != _fp(BPHMMSampler(ARGaussian(dim=2), SamplerConfig(num_modes=5, split_merge=False)))


def test_arrays_by_content_and_callables_by_identity():
    x = np.zeros((3, 4))
    y = x.copy()
    y[2, 3] = 1e-300
    assert _fp(x) == _fp(x.copy()) and _fp(x) != _fp(y)
    assert _fp(x) != _fp(x.astype(np.float32)) and _fp(x) != _fp(x.reshape(4, 3))
    assert _fp(jnp.asarray(x)) == _fp(jnp.asarray(x.copy())) and _fp(jnp.asarray(x)) != _fp(jnp.asarray(y))
    assert _fp((1, 2.0)) != _fp((1.0, 2.0))  # an int and a float trace differently (weak types)
    assert _fp(0.0) != _fp(-0.0) and _fp(np.float64(0.0)) != _fp(np.float64(-0.0)) and _fp(0.5) == _fp(0.5)

    def f(s):
        return s

    g = functools.partial(np.add, 1)
    h = functools.partial(np.add, 2)
    assert _fp(f) == _fp(f) and _fp(g) != _fp(h) and _fp(f) != _fp(lambda s: s)


def test_unreadable_objects_are_not_shared():
    class Foreign:  # state a fingerprint cannot see
        __module__ = "somewhere.else"

    with pytest.raises(TypeError, match="cannot fingerprint"):
        _fp({"model": Foreign()})
    built = []
    p1 = programs.shared("test", (Foreign(),), lambda: built.append(1) or object())
    p2 = programs.shared("test", (Foreign(),), lambda: built.append(1) or object())
    assert p1 is not p2 and len(built) == 2


def test_the_cache_keeps_the_most_recent_programs_only():
    programs.clear()
    made = [programs.shared("test", (i,), object) for i in range(programs.MAX_PROGRAMS + 2)]
    assert programs.shared("test", (programs.MAX_PROGRAMS + 1,), object) is made[-1]
    assert programs.shared("test", (0,), object) is not made[0]  # evicted, built again
    programs.clear()


@pytest.mark.parametrize("devices", [1, 2])
def test_the_chunk_compiled_ahead_is_the_one_its_first_call_uses(devices):
    """The run driver compiles its chunk on a thread while the chains' start is computed
    (npbrs.inference.ahead.compile_ahead). The program it compiles must be the one the loop's first call then
    runs, for chains on one device and split over two (a mismatch of shapes, weak types or shardings would
    compile a second program, and the ahead compile would only cost time): after the ahead compile and the real
    call, the jitted function holds one executable."""
    import jax

    from npbrs.inference import ahead as ahead_module
    from npbrs.inference.shapes import CompileCounter

    CompileCounter.snapshot()  # its listeners registered before the ahead compile

    if devices > jax.local_device_count():
        pytest.skip("needs two host devices (tests/conftest.py)")
    if not jax.config.jax_compilation_cache_dir:
        pytest.skip("the suite's persistent compilation cache is not set (tests/conftest.py sets it)")
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()[:devices]), ("chain",))
    sharding = None if devices == 1 else jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("chain"))

    @jax.jit
    def chunk(states, keys, start, n, data):
        return states["x"] * data + start + n + keys[:, :1].astype(states["x"].dtype), states["k"] + 1

    def call(states, keys, start, n):
        if sharding is not None:
            states, keys = jax.device_put((states, keys), sharding)
        return chunk(states, keys, start, n, jnp.ones(3))

    call.jitted, call.chain_sharding = chunk, sharding
    states = {"x": jnp.zeros((2, 3)), "k": jnp.zeros((2,), jnp.int32)}
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    ahead = ahead_module.compile_ahead(call, keys, jax.eval_shape(lambda: states), jnp.ones(3))
    assert ahead is not None
    ahead.join()
    assert ahead.seconds is not None
    if sharding is not None:
        jax.device_put((states, keys), sharding)  # the small programs that split the arrays, compiled here
    before = CompileCounter.snapshot()
    call(states, keys, 0, 1)
    call(states, keys, 3, 2)
    after = CompileCounter.since(before)
    assert after["compiles"] == 0 and after["cache_hits"] == 0, after  # neither compiled nor fetched again
    assert chunk._cache_size() == 1
    # a chunk compiled already is not compiled again
    assert ahead_module.compile_ahead(call, keys, jax.eval_shape(lambda: states), jnp.ones(3)) is None


def test_a_run_compiles_at_most_five_programs(tiny_ar_demos, tmp_path):
    # a fresh process (the command line), so that nothing is compiled already: the run's programs (its keys,
    # the start's window statistics and merge gains, the chains' initial states and the chunk of sweeps) come
    # from the persistent cache or are compiled; an eager jnp operation on the data would add a program of
    # its own, and every chain's start used to compile its own pair (two overdispersed starts: seven in all)
    import json
    import subprocess
    import sys

    import tiny

    config = tmp_path / "run.toml"
    config.write_text(tiny.toml(tiny_ar_demos, sweeps=3, seed=1, checkpoint_every=0.0))
    proc = subprocess.run([sys.executable, "-m", "npbrs.cli", "run", "--config", str(config), "--out",
                           str(tmp_path / "run"), "--quiet"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    compile_info = json.loads((tmp_path / "run" / "summary.json").read_text())["compile"]
    # compiles: XLA backend compilations (summary.json's count, from JAX's monitoring events)
    assert 3 <= compile_info["compiles"] <= 5, compile_info
    assert compile_info["cache_hits"] + compile_info["cache_misses"] <= 5, compile_info
