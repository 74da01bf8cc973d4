r"""Minimum behaviour durations: once a sequence enters a skill it keeps it for at least D steps.

With ``min_duration`` D > 1 a segment lasts D steps and then, at every step, continues with probability
:math:`\pi_{kk}` or switches to skill :math:`j \ne k` with probability :math:`\pi_{kj}`: its length is D - 1
plus a geometric number of steps (a semi-Markov chain with shifted-geometric durations). The first segment of a
sequence starts at its first step; the last is cut by the sequence's end and may be shorter.

The chain is an ordinary Markov chain on expanded states (k, c), where c = min(steps already spent in the
segment, D - 1), indexed k * D + c: (k, c) -> (k, c + 1) surely for c < D - 1, and from (k, D - 1) the chain
stays with :math:`\pi_{kk}` or enters (j, 0) with :math:`\pi_{kj}`. The forward filter, backward sampler and
smoother of :mod:`npbrs.model.messages` run on it unchanged, with :class:`DurationTransitions` in place of the
(KD, KD) matrix: its products cost O(K^2 + KD) a step rather than O(K^2 D^2). Only the free transitions, those
out of (k, D - 1), carry :math:`\pi`, so they alone are the counts of eta's conditional
(:func:`free_transitions`); a path that leaves a segment before D steps has probability 0.

Every function here with D = 1 returns exactly what the plain Markov chain's does (the same calls), so runs
without the option keep their draws bit for bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp

from npbrs.model import messages

__all__ = ["DurationTransitions", "expand_chain", "expand", "expand_path", "run_lengths", "free_transitions",
           "short_exits", "log_marginal", "ffbs", "path_log_joint", "forward_backward"]


@jax.tree_util.register_pytree_node_class
class DurationTransitions:
    """The transitions of the expanded chain of skill transitions ``trans`` (K, K) and minimum duration D >= 2,
    as the products :mod:`npbrs.model.messages` needs (vectors of length K * D, index k * D + c)."""

    def __init__(self, trans, duration: int):
        self.trans, self.duration = trans, int(duration)

    def tree_flatten(self):
        return (self.trans,), self.duration

    @classmethod
    def tree_unflatten(cls, duration, children):
        return cls(children[0], duration)

    def _parts(self):
        K = self.trans.shape[-1]
        diag = jnp.diagonal(self.trans)
        return K, self.duration, jnp.where(jnp.eye(K, dtype=bool), 0.0, self.trans), diag

    def predict(self, alpha):
        """alpha @ P: the predicted state distribution one step on."""
        K, D, off, diag = self._parts()
        a = alpha.reshape(K, D)
        nxt = jnp.concatenate([(a[:, -1] @ off)[:, None], a[:, :-1]], axis=1)
        return nxt.at[:, -1].add(a[:, -1] * diag).reshape(-1)

    def smooth(self, ratio):
        """P @ ratio: the backward message of the smoother."""
        K, D, off, diag = self._parts()
        r = ratio.reshape(K, D)
        stay = off @ r[:, 0] + diag * r[:, -1]
        return jnp.concatenate([r[:, 1:], stay[:, None]], axis=1).reshape(-1)

    def column(self, b):
        """P[:, b]: the weights of every state before state b."""
        K, D, off, diag = self._parts()
        kb, cb = b // D, b % D
        j, c = jnp.arange(K)[:, None], jnp.arange(D)[None, :]
        enter = jnp.where(c == D - 1, off[:, kb][:, None], 0.0)
        same = j == kb
        shift = jnp.where(same & (c == cb - 1), 1.0, 0.0)
        stay = jnp.where(same & (c == D - 1) & (cb == D - 1), diag[kb], 0.0)
        return jnp.where(cb == 0, enter, shift + stay).astype(self.trans.dtype).reshape(-1)

    def log_predict(self, log_alpha):
        """log(alpha @ P) from log alpha (the log-space filter)."""
        K, D, off, diag = self._parts()
        la = log_alpha.reshape(K, D)
        enter = logsumexp(la[:, -1][:, None] + jnp.log(off), axis=0)
        nxt = jnp.concatenate([enter[:, None], la[:, :-1]], axis=1)
        return nxt.at[:, -1].set(jnp.logaddexp(nxt[:, -1], la[:, -1] + jnp.log(diag))).reshape(-1)

    def log_column(self, b):
        return jnp.log(self.column(b))

    def entries(self, a, b):
        """P[a, b] elementwise for arrays of states a and b."""
        D = self.duration
        ka, ca, kb, cb = a // D, a % D, b // D, b % D
        forced = (ka == kb) & (cb == ca + 1)
        enter = (ca == D - 1) & (cb == 0) & (ka != kb)
        stay = (ka == kb) & (ca == D - 1) & (cb == D - 1)
        one = jnp.ones((), self.trans.dtype)
        return jnp.where(forced, one, jnp.where(enter | stay, self.trans[ka, kb], 0.0 * one))

    def dense(self):
        """The (KD, KD) matrix (for tests and for the model's forward draws)."""
        n = self.trans.shape[-1] * self.duration
        s = jnp.arange(n)
        return self.entries(s[:, None], s[None, :])


def expand_chain(init, trans, duration: int):
    """(init, transitions) of the expanded chain: init (KD,) on the states (k, 0) and the
    :class:`DurationTransitions` (the arguments themselves for duration 1)."""
    if duration == 1:
        return init, trans
    K = init.shape[0]
    return jnp.zeros((K, duration), init.dtype).at[:, 0].set(init).reshape(-1), DurationTransitions(trans, duration)


def expand(init, trans, log_lik, duration: int):
    """:func:`expand_chain` and log_lik (T, KD), repeated over c (the arguments themselves for duration 1)."""
    if duration == 1:
        return init, trans, log_lik
    return *expand_chain(init, trans, duration), jnp.repeat(log_lik, duration, axis=-1)


def run_lengths(z):
    """r[..., t]: the steps of z's current run up to and including t (1 at a switch). z: (..., T)."""
    T = z.shape[-1]
    t = jnp.arange(T)
    switch = jnp.concatenate([jnp.ones(z.shape[:-1] + (1,), bool), z[..., 1:] != z[..., :-1]], axis=-1)
    start = lax.cummax(jnp.where(switch, t, 0), axis=z.ndim - 1)
    return t - start + 1


def expand_path(z, duration: int):
    """The expanded path k * D + min(run length - 1, D - 1) of z (..., T); z itself for duration 1."""
    if duration == 1:
        return z
    return (z * duration + jnp.minimum(run_lengths(z) - 1, duration - 1)).astype(z.dtype)


def free_transitions(z, mask, duration: int):
    """(..., T - 1) bool: the scored transitions t-1 -> t that carry pi, those after at least D steps in the
    segment (every scored transition for duration 1)."""
    scored = mask[..., 1:] & mask[..., :-1]
    if duration == 1:
        return scored
    return scored & (run_lengths(z)[..., :-1] >= duration)


def short_exits(z, mask, duration: int):
    """(...,) bool: whether a scored switch leaves a segment shorter than D (a path of probability 0)."""
    if duration == 1:
        return jnp.zeros(z.shape[:-1], bool)
    switch = (z[..., 1:] != z[..., :-1]) & mask[..., 1:] & mask[..., :-1]
    return jnp.any(switch & (run_lengths(z)[..., :-1] < duration), axis=-1)


def log_marginal(init, trans, log_lik, step_mask, duration: int = 1):
    """:func:`npbrs.model.messages.log_marginal` of the chain with minimum duration D."""
    return messages.log_marginal(*expand(init, trans, log_lik, duration), step_mask)


def ffbs(key, init, trans, log_lik, step_mask, duration: int = 1):
    """:func:`npbrs.model.messages.ffbs` of the chain with minimum duration D: (z (T,) skills, log marginal)."""
    z, log_z = messages.ffbs(key, *expand(init, trans, log_lik, duration), step_mask)
    return (z if duration == 1 else (z // duration).astype(z.dtype)), log_z


def path_log_joint(init, trans, log_lik, z, step_mask, duration: int = 1):
    """:func:`npbrs.model.messages.path_log_joint` of the skill path z under minimum duration D (-inf for a
    path with a short segment)."""
    return messages.path_log_joint(*expand(init, trans, log_lik, duration), expand_path(z, duration), step_mask)


def forward_backward(init, trans, log_lik, step_mask, duration: int = 1):
    """:func:`npbrs.model.messages.forward_backward` of the chain with minimum duration D, its predictive and
    smoothed marginals summed over c: (log marginal, predicted (T, K), smoothed (T, K))."""
    log_z, pred, smooth = messages.forward_backward(*expand(init, trans, log_lik, duration), step_mask)
    if duration == 1:
        return log_z, pred, smooth
    T = pred.shape[0]
    return log_z, pred.reshape(T, -1, duration).sum(-1), smooth.reshape(T, -1, duration).sum(-1)
