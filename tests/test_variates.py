"""npbrs.model.variates: the sweep's gamma variates are exact Gamma(a, 1) draws, finite for tiny shapes, and
compile to a fraction of jax.random.loggamma's program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats as st
from scipy.special import digamma, polygamma

from npbrs.model import variates

SHAPES = np.array([0.05, 0.3, 1.0, 2.5, 40.0])
N = 20_000


@pytest.fixture(scope="module", params=[1, 4], ids=["one-candidate", "four-candidates"])
def draws(request):
    """(candidates, (len(SHAPES), N) draws): with one candidate about 5% of the elements reject their first
    proposal, so the while loop's later rounds are exercised too."""
    m = request.param
    f = jax.jit(lambda k: variates.loggamma(k, jnp.asarray(SHAPES)[:, None], (len(SHAPES), N), candidates=m))
    return m, np.exp(np.asarray(f(jax.random.key(11))))


def test_draws_follow_the_gamma_cdf(draws):
    m, x = draws
    for a, row in zip(SHAPES, x):
        assert np.isfinite(row).all() and (row > 0).all(), (m, a)
        p = st.kstest(row, st.gamma(a).cdf).pvalue
        assert p > 1e-3, (m, a, p)


def test_the_check_detects_a_shape_off_by_five_percent(draws):
    """Power of the test above: the same draws against Gamma(1.05 a) are rejected at every shape but the
    smallest, where 20,000 draws cannot tell 5% apart."""
    m, x = draws
    for a, row in zip(SHAPES[1:], x[1:]):
        p = st.kstest(row, st.gamma(1.05 * a).cdf).pvalue
        assert p < 1e-6, (m, a, p)


@pytest.mark.parametrize("a", [1e-3, 1e-6])
def test_tiny_shapes_are_finite_in_log_space(a):
    """log G for a = 1e-6 is about -1e6 / E: finite, with the mean digamma(a) and variance trigamma(a)."""
    lx = np.asarray(jax.jit(lambda k: variates.loggamma(k, a, (N,)))(jax.random.key(5)))
    assert np.isfinite(lx).all()
    se = np.sqrt(polygamma(1, a) / N)
    assert abs(lx.mean() - digamma(a)) < 4 * se, (lx.mean(), digamma(a), se)
    assert abs(lx.var() / polygamma(1, a) - 1) < 0.1


def test_dtypes_and_broadcasting():
    # jitted, as the sweep calls them (op by op, each call would compile its while loop's pieces separately)
    gamma = jax.jit(variates.gamma, static_argnums=(2,))
    loggamma = jax.jit(variates.loggamma)
    a = jnp.asarray([[0.5], [3.0]], jnp.float32)
    x = gamma(jax.random.key(0), a, (2, 7))
    assert x.shape == (2, 7) and x.dtype == jnp.float32 and bool(jnp.all(x > 0))
    assert loggamma(jax.random.key(0), jnp.ones((3, 4))).shape == (3, 4)
    assert loggamma(jax.random.key(0), 2.0).shape == ()
    same = loggamma(jax.random.key(4), jnp.full((5,), 2.0))
    assert np.array_equal(same, loggamma(jax.random.key(4), jnp.full((5,), 2.0)))  # one key, one draw


def test_the_program_is_a_fraction_of_jax_loggammas():
    """What the module is for: the compiled program of one call on eta's shape, in HLO text."""
    k, a = jax.random.key(0), jnp.ones((6, 20, 21))
    ours = len(jax.jit(variates.loggamma).lower(k, a).compile().as_text())
    theirs = len(jax.jit(jax.random.loggamma).lower(k, a).compile().as_text())
    assert ours < 0.4 * theirs, (ours, theirs)


def test_shapes_without_a_draw_give_nan_not_a_hang():
    """A NaN, infinite or negative shape (a chain gone non-finite) ends at once with NaN, a zero shape with
    log 0 (the point mass at 0); the valid elements of the same call keep their draws."""
    a = jnp.asarray([2.0, jnp.nan, jnp.inf, 0.0, -1.0, 0.5])
    lx = np.asarray(jax.jit(variates.loggamma)(jax.random.key(2), a))
    assert np.isfinite(lx[[0, 5]]).all() and np.isnan(lx[[1, 2, 4]]).all() and lx[3] == -np.inf, lx
