r"""What the reward emissions (irl, single, rhirl) share: their option checks, the Adam MAP fit, MALA, and
the density of the data-driven proposal for a new mode.

Each reward emission has modes k = 1..K with weights w_k (F,) and a log posterior

.. math:: \log p(w_k \mid \text{steps of } k) = \log N(w_k; 0, \sigma_0^2 I) + \sum_t W_k(t) \log \pi_{w_k}(a_t \mid s_t)
          + \text{const},

where the emission supplies the likelihood and its gradient (a closed-form expected-feature-count gradient
for irl, ``jax.grad`` through the finite-horizon planner for rhirl). The modes are independent given z, so
every function here works on all K modes at once: arrays with a leading mode axis, one call of the
emission's log posterior (K,) and gradient (K, F) per step for all modes together.

- :func:`adam_fit`: ``num_steps`` Adam steps (cosine-decayed learning rate) towards the MAP of every mode,
  the thesis's point fit; the gradient function may carry state between steps (irl carries the soft values
  and visits, so each step advances them a few sweeps rather than solving from scratch).
- :func:`mala_init` / :func:`mala_kernel` / :func:`mala`: Metropolis-adjusted Langevin steps, independent
  per mode, with a per-mode step size h_k fixed during the update (so every step is an exact kernel):

  .. math:: w' = w + \tfrac{h}{2} \nabla \log p(w) + \sqrt{h}\,\xi,\qquad
            \log q(x \mid y) = -\lVert x - y - \tfrac{h}{2}\nabla\log p(y) \rVert^2 / (2h),

  accepted with probability min(1, p(w') q(w | w') / (p(w) q(w' | w))). :func:`langevin_step_size` gives
  the scalar preconditioner h_k = s^2 / (1/\sigma_0^2 + \tau^2 n_k \overline{\phi^2}) (prior precision plus
  the likelihood's curvature scale for n_k assigned steps).
- :func:`mixture_proposal` / :func:`mixture_log_density`: the proposal
  w* ~ 0.5 N(w_fit, s_q^2 I) + 0.5 p0 around a window's fit and its density.
- :func:`by_blocks`: a per-mode computation for the modes in use only, a few at a time, so that a sweep's cost
  follows the modes a run uses rather than the truncation K.

Why not BlackJAX's ``mala``: it is not a dependency of npbrs, and it would not keep the draws: it
parametrises the step as ``step_size * grad + sqrt(2 step_size) noise``, accepts by its own uniform draw and
energy difference, and runs one chain with a scalar log density, so vmapping it over the K modes would
evaluate the likelihood of every step K times (rhirl scores each step under its own mode only, once for all
modes). The kernel below follows its shape instead: a ``MALAState``, and a pure
``kernel(key, state, ...) -> (state, info)``.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from npbrs.errors import ConfigError

__all__ = [
    "check_options", "log_normal", "adam_fit", "MALAState", "MALAInfo", "mala_init", "mala_kernel", "mala",
    "langevin_step_size", "mixture_proposal", "mixture_log_density", "by_blocks", "BLOCK",
]

#: modes computed together by :func:`by_blocks`
BLOCK = 4


def check_options(name: str, mode: str, positive: dict, counts: dict, conditions=(), extra_bad=()) -> None:
    """ConfigError naming the first bad option of a reward emission ``name``.

    In order: ``mode`` must be "map" or "sample"; then every ``(ok, message)`` of ``conditions`` (the
    emission's own ranges, such as its discount's) must hold; then every value of ``positive`` must be > 0
    and every value of ``counts`` a whole number >= 1, reported together with the caller's ``extra_bad``
    ("name=value" strings) in one message.
    """
    if mode not in ("map", "sample"):
        raise ConfigError(f"{name} emission: mode must be 'map' or 'sample', got {mode!r}")
    for ok, message in conditions:
        if not ok:
            raise ConfigError(f"{name} emission: {message}")
    bad = [f"{k}={v}" for k, v in positive.items() if not v > 0]
    bad += [f"{k}={v}" for k, v in counts.items() if int(v) != v or v < 1]
    bad += list(extra_bad)
    if bad:
        raise ConfigError(f"{name} emission: need positive values (whole numbers of steps); got " + ", ".join(bad))


def log_normal(x, mean, scale):
    """sum over the last axis of log N(x; mean, scale^2)."""
    z = (x - mean) / scale
    return jnp.sum(-0.5 * z * z - jnp.log(scale) - 0.5 * math.log(2.0 * math.pi), axis=-1)


def adam_fit(grad_fn: Callable, w0, carry0, learning_rate: float, num_steps: int):
    """``num_steps`` Adam steps of ascent on every mode's log posterior from ``w0`` (K, F): the MAP fit.

    Parameters
    ----------
    grad_fn : (w (K, F), carry) -> (gradient of the log posterior (K, F), carry)
        ``carry`` is whatever the gradient computation keeps between steps (a warm start; ``()`` if none).
    w0 : float (K, F)
    carry0 : pytree
    learning_rate : float
        The initial learning rate, cosine-decayed to 0.05 of it over the ``num_steps`` steps.

    Returns
    -------
    float (K, F), the weights after the last step.
    """
    schedule = optax.cosine_decay_schedule(learning_rate, num_steps, alpha=0.05)
    optimizer = optax.adam(schedule)

    def step(state, _):
        w, carry, opt_state = state
        grad, carry = grad_fn(w, carry)
        updates, opt_state = optimizer.update(-grad, opt_state, w)
        return (optax.apply_updates(w, updates), carry, opt_state), None

    (w, _, _), _ = lax.scan(step, (w0, carry0, optimizer.init(w0)), None, length=num_steps)
    return w


class MALAState(NamedTuple):
    """The state of K independent Langevin chains, one per mode.

    Attributes
    ----------
    position : float (K, F)
    logdensity : float (K,)
        log p(w_k) of every mode (up to a constant).
    logdensity_grad : float (K, F)
    """

    position: jnp.ndarray
    logdensity: jnp.ndarray
    logdensity_grad: jnp.ndarray


class MALAInfo(NamedTuple):
    """What one MALA step did, per mode.

    Attributes
    ----------
    is_accepted : bool (K,)
    log_ratio : float (K,)
        The log Metropolis-Hastings ratio of the proposal.
    """

    is_accepted: jnp.ndarray
    log_ratio: jnp.ndarray


def mala_init(position, logdensity_fn: Callable) -> MALAState:
    """The chains' state at ``position`` (K, F); ``logdensity_fn(w) -> ((K,), (K, F))``."""
    return MALAState(position, *logdensity_fn(position))


def mala_kernel(key, state: MALAState, logdensity_fn: Callable, step_size) -> tuple[MALAState, MALAInfo]:
    """One MALA step of every mode with step sizes ``step_size`` h (K, 1) (see the module docstring)."""
    h = step_size
    w, lp, grad = state

    def log_q(x, y, grad_y):
        return -jnp.sum((x - y - 0.5 * h * grad_y) ** 2, axis=-1) / (2.0 * h[:, 0])

    key_noise, key_accept = jax.random.split(key)
    w_new = w + 0.5 * h * grad + jnp.sqrt(h) * jax.random.normal(key_noise, w.shape, w.dtype)
    lp_new, grad_new = logdensity_fn(w_new)
    log_ratio = lp_new - lp + log_q(w, w_new, grad_new) - log_q(w_new, w, grad)
    accept = jnp.log(jax.random.uniform(key_accept, lp.shape, lp.dtype)) < log_ratio
    new = MALAState(jnp.where(accept[:, None], w_new, w), jnp.where(accept, lp_new, lp),
                    jnp.where(accept[:, None], grad_new, grad))
    return new, MALAInfo(accept, log_ratio)


def mala(key, w, logdensity_fn: Callable, step_size, num_steps: int):
    """``num_steps`` MALA steps of every mode from ``w`` (K, F), one key each (split from ``key``): (K, F)."""

    def step(state, key_step):
        return mala_kernel(key_step, state, logdensity_fn, step_size)[0], None

    state, _ = lax.scan(step, mala_init(w, logdensity_fn), jax.random.split(key, num_steps))
    return state.position


def langevin_step_size(mala_step_size: float, prior_scale: float, tau, num_steps, phi_sq):
    r"""The step sizes h_k = s^2 / (1/\sigma_0^2 + \tau_k^2 n_k \overline{\phi^2}), shape (K, 1).

    ``tau`` is a float or (K,), ``num_steps`` n_k (K,) the (weighted) number of steps of every mode and
    ``phi_sq`` the mean squared feature: together the scale of the likelihood's curvature in w, so a mode
    with many steps takes proportionally smaller steps."""
    precision = 1.0 / prior_scale**2 + tau**2 * num_steps * phi_sq
    return (mala_step_size**2 / precision)[:, None]


def mixture_proposal(key_mix, key_noise, w_fit, w_prior, proposal_scale: float):
    """w* = w_fit + proposal_scale * noise with probability 1/2, else ``w_prior`` (a draw from p0): (F,)."""
    noise = jax.random.normal(key_noise, w_fit.shape, w_fit.dtype)
    return jnp.where(jax.random.bernoulli(key_mix), w_fit + proposal_scale * noise, w_prior)


def mixture_log_density(w, w_fit, proposal_scale: float, prior_scale: float):
    """log (0.5 N(w; w_fit, proposal_scale^2 I) + 0.5 N(w; 0, prior_scale^2 I)) of :func:`mixture_proposal`."""
    return jnp.logaddexp(log_normal(w, w_fit, proposal_scale), log_normal(w, 0.0, prior_scale)) + math.log(0.5)


def by_blocks(fn: Callable, active, out, *args, block: int = BLOCK):
    """``out`` with ``fn(*args)`` written at the ``active`` modes, computed ``block`` modes at a time.

    ``fn`` maps arrays with a leading mode axis to a pytree of ``out``'s structure, mode by mode (row k of its
    result depends on row k of its arguments only, as the reward emissions' fits and solves do). The active
    modes are gathered first and the blocks run in a ``while_loop`` whose trip count is the number of active
    blocks, so the work follows the modes in use; under ``vmap`` (chains) it runs the most any chain needs.
    The last block is filled with inactive modes (or repeats when K is not a multiple of ``block``), whose
    results are written too: callers overwrite or never read the inactive modes' entries.

    Parameters
    ----------
    fn : callable
    active : bool (K,)
    out : pytree of arrays with leading axis K
    args : pytrees of arrays with leading axis K
    """
    num = active.shape[0]
    block = min(block, num)
    order = jnp.argsort(~active, stable=True)  # the active modes first, in their order
    order = jnp.concatenate([order, order[: (-num) % block]])
    take = lambda tree, idx: jax.tree.map(lambda a: a[idx], tree)

    def body(carry):
        i, acc = carry
        idx = lax.dynamic_slice(order, (i * block,), (block,))
        res = fn(*(take(a, idx) for a in args))
        return i + 1, jax.tree.map(lambda o, r: o.at[idx].set(r), acc, res)

    blocks = (active.sum() + block - 1) // block
    return lax.while_loop(lambda c: c[0] < blocks, body, (jnp.int32(0), out))[1]
