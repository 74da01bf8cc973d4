"""Getting it right: the full sweep (flips, birth/death, shared birth/death, split-merge, hyperparameters) leaves the model's joint
invariant on a tiny problem, with every move tried and accepted, on first and second moments of label-invariant
statistics; and the same harness catches a sweep with one term of one move broken (tests/geweke_mutations.py,
whose power table is docs/results/geweke_power.md)."""

import jax
import numpy as np
import pytest

import geweke_mutations as gm
from npbrs.inference.geweke import STAT_NAMES, geweke_test

Z_MAX = 4.5
SIZE = dict(num_forward=3000, num_chain=24000, chains=8)


def _zs(res):
    return dict(zip(res.names, np.round(res.z, 2)))


def _assert_every_move_accepted(res, moves=gm.DEFAULT_MOVES):
    for move in moves:
        acc, tried = getattr(res.info, f"{move}_accepted"), getattr(res.info, f"{move}_tried")
        assert 0 < acc <= tried, (move, acc, tried)


@pytest.fixture(autouse=True)
def _release_compiled_programs(request):
    """Drop JAX's compiled programs after each slow test. Every slow test here compiles a sampler of its own (a
    mutant's is run once), and each compiled CPU program holds about 4,000 memory maps: a worker that kept the
    slow set's programs passed the kernel's limit of 65,530 maps and aborted inside XLA (twice, at the last
    mutant, in its persistent-cache write). The module's fixtures keep results, not programs; the three default
    tests share one program and keep it."""
    yield
    if request.node.get_closest_marker("slow"):
        jax.clear_caches()


@pytest.fixture(scope="module")
def setup():
    return gm.problem()


@pytest.fixture(scope="module")
def real_shared():
    """The real sampler with the opt-in shared birth/death on, at the test's size, key 0."""
    sampler, data = gm.problem(optin="shared")
    return geweke_test(sampler, data, jax.random.key(0), **SIZE)


@pytest.fixture(scope="module")
def real_window_splits():
    """The real sampler with the opt-in window split-merge in place of split-merge, the test's size, key 0."""
    sampler, data = gm.problem(optin="window_splits")
    return geweke_test(sampler, data, jax.random.key(0), **SIZE)


@pytest.fixture(scope="module")
def real_duration():
    """The real sampler with a minimum duration of 3 steps (npbrs.model.durations), the test's size, key 0."""
    sampler, data = gm.problem(optin="duration")
    return geweke_test(sampler, data, jax.random.key(0), **SIZE)


@pytest.fixture(scope="module")
def real(setup):
    """The real sampler at the test's size, key 0 (the mutants below run the same forward draws)."""
    sampler, data = setup
    return geweke_test(sampler, data, jax.random.key(0), **SIZE)


def test_full_sweep_gets_it_right(real):
    res = real
    print(_zs(res))
    assert len(res.z) == len(STAT_NAMES) == 18 and np.all(np.isfinite(res.z))
    assert np.all(np.abs(res.z) < Z_MAX), _zs(res)
    # every move actually ran, and moved: the chain visits several feature counts
    assert len(np.unique(res.chain[:, 1])) >= 5
    _assert_every_move_accepted(res)


def test_sweep_without_hastings_corrections_fails(setup):
    """Negative control at no compile cost (the Hastings scale is an argument of the compiled chain): with the
    log proposal ratios of births, deaths, splits and merges dropped (hastings=0) the chain samples the wrong
    joint, and the harness sees it."""
    sampler, data = setup
    res = geweke_test(sampler, data, jax.random.key(1), num_forward=1000, num_chain=6000, hastings=0.0, chains=8)
    print(_zs(res))
    assert np.max(np.abs(res.z)) > Z_MAX, _zs(res)


@pytest.mark.slow
def test_shared_birth_death_gets_it_right(real_shared):
    """The opt-in shared birth/death of whole features (npbrs.inference.moves.shared) in the full sweep: the same
    harness, every move (the shared ones included) tried and accepted. Its own compiled chain, so slow; its two
    mutants below fail where it passes (max |z| 10.3 and 8.7 when measured, against 1.5)."""
    res = real_shared
    print(_zs(res))
    assert np.all(np.isfinite(res.z)) and np.all(np.abs(res.z) < Z_MAX), _zs(res)
    _assert_every_move_accepted(res, gm.MOVES)


@pytest.mark.slow
def test_window_split_merge_gets_it_right(real_window_splits):
    """The opt-in split-merge with window-fitted parameters (npbrs.inference.moves.windowsplit), for every
    emission, in place of the conjugate split-merge: the same harness, splits and merges tried and accepted (max
    |z| 1.9 when measured; its two mutants below 15.9 and 9.4)."""
    res = real_window_splits
    print(_zs(res))
    assert np.all(np.isfinite(res.z)) and np.all(np.abs(res.z) < Z_MAX), _zs(res)
    _assert_every_move_accepted(res)


@pytest.mark.slow
def test_minimum_duration_gets_it_right(real_duration):
    """Every move under a minimum duration of 3 steps (segments of the 7-frame sequences last 3 steps or more,
    but the last): the filters of the flips and births, FFBS, split-merge's restricted allocations, the free
    transitions' counts of eta and (gamma, kappa), and the model's prior of z, all on the expanded chain."""
    res = real_duration
    print(_zs(res))
    assert np.all(np.isfinite(res.z)) and np.all(np.abs(res.z) < Z_MAX), _zs(res)
    _assert_every_move_accepted(res)


@pytest.mark.slow
def test_two_dimensional_states_get_it_right():
    """D = 2: matrix-valued AR coefficients and a 2 x 2 inverse-Wishart covariance through every move."""
    sampler, data = gm.problem(dim=2)
    res = geweke_test(sampler, data, jax.random.key(2), **SIZE)
    print(_zs(res))
    assert np.all(np.isfinite(res.z)) and np.all(np.abs(res.z) < Z_MAX), _zs(res)
    _assert_every_move_accepted(res)


# the mutants this test sees at its size on every key of docs/results/geweke_power.md; of the others, unique_U
# and birth_q (max |z| 2.4 to 3.4: the terms matter only in rare births) are caught by the exact birth/death
# frequencies of test_model_consistency (test_birth_frequency_catches_a_broken_count); the eta mutants by
# nothing; duration_flips (max |z| 2.0 and 1.8) by tests/test_durations.py's exact flip frequency
DETECTED = ("birth_log_E", "shared_set", "shared_log_E", "window_alloc", "window_pair", "partner", "split_log_E",
            "jacobian", "alpha_jacobian", "duration_counts", "duration_alloc")


@pytest.mark.slow
@pytest.mark.parametrize("mutant", [m for m in gm.MUTANTS if m.name in DETECTED], ids=lambda m: m.name)
def test_a_broken_term_fails_where_the_real_sampler_passes(mutant, request):
    """Each mutant (one term of one move broken, a chain compiled of its own) fails the test that the real
    sampler passes, on the same forward draws and the same size (about a minute each: a compile and a run)."""
    real = request.getfixturevalue(f"real_{mutant.optin}" if mutant.optin else "real")
    assert np.max(np.abs(real.z)) < Z_MAX, _zs(real)
    with gm.applied(mutant):
        sampler, data = gm.problem(optin=mutant.optin)
        res = geweke_test(sampler, data, jax.random.key(0), hastings=mutant.hastings, **SIZE)
    print(mutant.name, _zs(res))
    assert np.max(np.abs(res.z)) > Z_MAX, (mutant.what, _zs(res))


def test_every_mutant_breaks_a_function_the_sweep_calls():
    """Each mutant's target (``module.function`` under npbrs.inference.moves) exists and is called when the sweep
    is traced under the patch, and the patch is gone afterwards: a mutant whose function moved, or that the sweep
    no longer looks up where it is patched, would leave the sampler intact and its power row meaningless. By
    abstract evaluation only (nothing compiles). The mutants of one problem are applied together, each with its
    own call counter (mutants of one function wrap each other), so the sweep is traced once per problem."""
    groups = {}
    for mutant in gm.MUTANTS:
        if mutant.attr is not None:
            groups.setdefault(mutant.optin, []).append(mutant)
    for optin, mutants in groups.items():
        calls = {m.name: 0 for m in mutants}
        originals = {m.attr: getattr(*gm.target(m.attr)) for m in mutants}

        def counted(mutant, f):
            broken = mutant.breaks(f)

            def wrapper(*args):
                calls[mutant.name] += 1
                return broken(*args)

            return wrapper

        with pytest.MonkeyPatch.context() as mp:
            for m in mutants:
                module, name = gm.target(m.attr)
                mp.setattr(module, name, counted(m, getattr(module, name)))
            sampler, data = gm.problem(optin=optin)
            F0, z0 = sampler.initial_segmentation(data)
            state = jax.eval_shape(lambda k: sampler.init(k, data, F0, z0), jax.random.key(0))
            jax.eval_shape(lambda k, s: sampler.sweep(k, s, data), jax.random.key(1), state)
        assert all(calls.values()), (optin, calls)
        for attr, original in originals.items():
            assert getattr(*gm.target(attr)) is original, attr
