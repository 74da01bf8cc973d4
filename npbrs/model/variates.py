r"""Gamma variates for the sweep, exact and with a small compiled program.

``jax.random.gamma`` and ``jax.random.loggamma`` run Marsaglia and Tsang's rejection sampler one element at a
time under ``vmap``: two nested while loops that split the key at every trial. Compiled into the sweep, each
call site costs about 2,000 HLO instructions and, on the suite's tiny AR problem, the four call sites of a
sweep (the AR emission's Wishart draws, its prior draws for births, eta's Dirichlet rows and omega's betas) a
fifth of the sweep's compile time.

:func:`loggamma` is the same sampler with the trials batched: every element gets ``candidates`` proposals
at once (from one uniform draw for the whole array) and keeps the first it accepts; an element that
accepts none (probability below 0.05 ** candidates) draws another batch, in a while loop that runs once unless
that happens. The first accepted proposal of a sequence of independent trials is an exact draw, so the
variates have exactly the Gamma(a, 1) distribution (tests/test_variates.py checks it against the CDF, also
with one candidate, where the loop runs often). Shapes below 1 are boosted in log space,
:math:`\log G_a = \log G_{a+1} - E / a` with :math:`E \sim \mathrm{Exp}(1)`, so that tiny shapes stay finite.
The draws differ from JAX's for the same key.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["gamma", "loggamma"]

#: proposals per element and round; each is accepted with probability at least 0.95
CANDIDATES = 4
#: rounds before an element that accepted nothing is given up as NaN (see :func:`loggamma`)
MAX_ROUNDS = 64


def loggamma(key, a, shape=None, dtype=None, candidates: int = CANDIDATES):
    r"""log of Gamma(a, 1) variates (Marsaglia and Tsang 2000), exact, finite for tiny ``a``.

    Each round takes all its randomness from one uniform draw (one call of the bit generator): ``candidates``
    normals (Box and Muller, in pairs), ``candidates`` uniforms for the acceptance test and, in the first round,
    the uniform of the boost.

    Parameters
    ----------
    key : a PRNG key
    a : shapes, > 0, broadcast to ``shape``
    shape : the output's shape (default ``a``'s)
    dtype : a float dtype (default ``a``'s, or the default float)
    candidates : proposals per element and round (any number >= 1 gives the same distribution)
    """
    dtype = dtype or jnp.result_type(a, float)
    a = jnp.asarray(a, dtype)
    shape = tuple(a.shape if shape is None else shape)
    a = jnp.broadcast_to(a, shape)
    boost = a < 1
    b = jnp.where(boost, a + 1.0, a)
    d = b - 1.0 / 3.0
    c = 1.0 / jnp.sqrt(9.0 * d)
    pairs = (candidates + 1) // 2

    def body(carry):
        r, done, log_x, u_boost = carry
        u = jax.random.uniform(jax.random.fold_in(key, r), (2 * pairs + candidates + 1,) + shape, dtype)
        radius = jnp.sqrt(-2.0 * jnp.log1p(-u[:pairs]))  # 1 - u is in (0, 1]
        angle = (2.0 * jnp.pi) * u[pairs:2 * pairs]
        x = jnp.concatenate([radius * jnp.cos(angle), radius * jnp.sin(angle)])[:candidates]
        v = 1.0 + c * x
        positive = v > 0
        log_v3 = 3.0 * jnp.log(jnp.where(positive, v, 1.0))
        log_u = jnp.log(u[2 * pairs:2 * pairs + candidates])
        ok = positive & (log_u < 0.5 * x * x + d - d * jnp.exp(log_v3) + d * log_v3)
        first = jnp.argmax(ok, axis=0)
        log_new = jnp.log(d) + jnp.take_along_axis(log_v3, first[None], axis=0)[0]
        take = ~done & ok.any(0)
        u_boost = jnp.where(r == 0, u[-1], u_boost)
        return r + 1, done | take, jnp.where(take, log_new, log_x), u_boost

    # a shape that is not a positive finite number has no draw: NaN at once (the sampler's guards see it; a = 0
    # gives log 0, as in jax), and so after MAX_ROUNDS rounds, which a valid shape needs with probability < 0.05**256
    valid = jnp.isfinite(a) & (a > 0)
    zeros = jnp.zeros(shape, dtype)
    init = (jnp.zeros((), jnp.int32), ~valid, zeros, zeros)
    _, done, log_x, u_boost = jax.lax.while_loop(
        lambda carry: ~jnp.all(carry[1]) & (carry[0] < MAX_ROUNDS), body, init)
    # log U = -E with E = -log(1 - U) ~ Exp(1), finite
    log_x = log_x + jnp.where(boost, jnp.log1p(-u_boost) / jnp.where(boost, a, 1.0), 0.0)
    return jnp.where(valid & done, log_x, jnp.where(a == 0, -jnp.inf, jnp.nan))  # Gamma(0) is the point 0


def gamma(key, a, shape=None, dtype=None, candidates: int = CANDIDATES):
    """Gamma(a, 1) variates: ``exp`` of :func:`loggamma` (same arguments)."""
    return jnp.exp(loggamma(key, a, shape, dtype, candidates))
