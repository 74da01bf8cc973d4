"""Lookahead models and trees: what receding-horizon planners need of a world, and their backups.

Exact value functions do not exist in continuous state spaces, so the skills of a continuous domain act
by planning a few steps ahead (receding-horizon planning; the ``rhirl`` emission,
:mod:`npbrs.model.emissions.receding_horizon_irl`). What a planner needs of a world is a **lookahead
model** (:class:`LookaheadModel`), any object with

``num_actions`` : int
    A, the discrete actions (indices 0..A-1).
``num_successors`` : int
    C, the branches :meth:`successors` returns per (state, action): 1 for a deterministic model; the
    number of sampled (or enumerated) successors otherwise.
``num_features`` : int
    F, the length of the reward features.
``features(states)`` : float (m, d) -> float (m, F)
    Reward features phi(s); a skill's reward is r(s') = w . phi(s') of the state reached.
``successors(states, actions, rng)`` : float (m, d), int (A',), numpy Generator or None ->
    (next_states float (m, A', C, d), prob float (m, A', C))
    The successors of every state under each of the given actions and their probabilities (each (m, a)
    row sums to 1). ``rng`` is for models that sample successors; deterministic ones ignore it.

The model layer owns the protocol; the domains implement it (a simulator's true dynamics,
:mod:`npbrs.domains.continuous`, or dynamics learned from demonstrations).

Lookahead trees (:func:`lookahead_tree`) enumerate, from each root state, all A actions and the C branches of
each, h levels deep: (A C)^k nodes at level k, node j's child for (a, c) being j * A * C + a * C + c, the
layout :func:`finite_horizon_q` backs up. Transitions do not depend on the reward weights, so a tree is built
once per data set and every likelihood evaluation is a pure JAX function of the weights (gather, contract,
backups).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from npbrs.errors import ConfigError, InputError

__all__ = ["LOOKAHEAD_BACKUPS", "LookaheadModel", "LookaheadTree", "finite_horizon_q", "lookahead_tree"]


@runtime_checkable
class LookaheadModel(Protocol):
    """What planners need of a model (module docstring)."""

    num_actions: int
    num_successors: int
    num_features: int

    def features(self, states: np.ndarray) -> np.ndarray: ...

    def successors(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator | None
                   ) -> tuple[np.ndarray, np.ndarray]: ...


class LookaheadTree(NamedTuple):
    """The lookahead trees of m root states, level by level (module docstring).

    Attributes
    ----------
    features : tuple of h float arrays (m, (A C)^k, F), k = 1..h
        phi of every node below the roots.
    prob : tuple of h float arrays (m, (A C)^k)
        The probability of the branch leading to every node, given its parent and action.
    num_actions, num_successors : int
    """

    features: tuple
    prob: tuple
    num_actions: int
    num_successors: int


def lookahead_tree(model: LookaheadModel, states: np.ndarray, horizon: int,
                   rng: np.random.Generator | None = None, chunk: int = 4096) -> LookaheadTree:
    """Expand every root state h levels deep under every action and branch of ``model``.

    Parameters
    ----------
    model : LookaheadModel
    states : float (m, d)
    horizon : int >= 1
    rng : numpy Generator, optional
        Passed to ``model.successors`` (models that sample successors).
    chunk : int
        Nodes expanded per call of ``model.successors`` (bounds memory).

    Returns
    -------
    LookaheadTree
    """
    if int(horizon) != horizon or horizon < 1:
        raise ConfigError(f"lookahead horizon must be a positive integer, got {horizon!r}")
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2:
        raise InputError(f"lookahead roots must be states of shape (m, d), got {states.shape}")
    num_roots, dim = states.shape
    num_a, num_c = int(model.num_actions), int(model.num_successors)
    actions = np.arange(num_a)
    frontier = states
    features, probs = [], []
    for _ in range(int(horizon)):
        nxt, pr = [], []
        for start in range(0, frontier.shape[0], chunk):
            s, p = model.successors(frontier[start:start + chunk], actions, rng)
            nxt.append(np.asarray(s, dtype=np.float64).reshape(-1, num_a * num_c, dim))
            pr.append(np.asarray(p, dtype=np.float64).reshape(-1, num_a * num_c))
        frontier = np.concatenate(nxt).reshape(-1, dim)
        level_prob = np.concatenate(pr).reshape(num_roots, -1)
        phi = np.asarray(model.features(frontier), dtype=np.float64)
        features.append(phi.reshape(num_roots, level_prob.shape[1], -1))
        probs.append(level_prob)
    return LookaheadTree(tuple(features), tuple(probs), num_a, num_c)


#: the value of a lookahead node from its action values, see :func:`finite_horizon_q`
LOOKAHEAD_BACKUPS = ("soft", "boltzmann", "max")


def finite_horizon_q(rewards, prob, num_actions, num_successors, discount, tau, backup="soft", leaf=None):
    """Depth-h action values of the roots of lookahead trees (receding-horizon planning, sparse sampling).

    A tree of depth h has (A C)^k nodes at level k = 0..h (one root at level 0): node j at level k has, for
    every action a and branch c, the child j * A * C + a * C + c at level k + 1, reached with probability
    ``prob[k][child]`` (the C branches of one (node, a) sum to 1; C = 1 for a deterministic model; unused
    branches have probability 0). Rewards are those of the state reached, r(s'). The recursion is

        V_h(node) = leaf(node) (0 when ``leaf`` is None),
        Q_{k-1}(node, a) = sum_c p(child) [r(child) + discount V_k(child)],   child = (node, a, c),
        V_{k-1}(node) = the backup over a of Q_{k-1}(node, .),

    with ``backup`` one of :data:`LOOKAHEAD_BACKUPS`:

    - ``"soft"``: V = (1 / tau) log sum_a exp(tau Q_a) (maximum causal entropy; the irl emission's choice);
    - ``"boltzmann"``: V = sum_a softmax(tau Q)_a Q_a (the Boltzmann average of MacGlashan and Littman's
      differentiable sparse sampling);
    - ``"max"``: V = max_a Q_a (the optimal finite-horizon planner; experts).

    Returns Q at the roots. Pure jnp, so ``jax.grad`` differentiates it in rewards (and leaf values).
    The node axis comes first and any batch axes (roots, rewards) after it: reductions over actions and
    branches then run over leading axes, vectorised along the long batch axes (about 10x faster on CPU
    than reducing a trailing axis of length A).

    Parameters
    ----------
    rewards : sequence of h float arrays ((A C)^k, ...), k = 1..h
        r(s') of every node below the roots, level by level, with batch axes ``...`` (e.g. (M, K)).
    prob : sequence of h float arrays ((A C)^k, ...) broadcasting against ``rewards``
        The branch probability of every node.
    num_actions, num_successors : int
        A and C.
    discount : float
    tau : float or array broadcasting against the batch axes (e.g. (K,) for one per reward)
        Inverse temperature of the soft and Boltzmann backups (ignored by ``"max"``).
    backup : str
    leaf : float array ((A C)^h, ...), optional
        Values of the deepest nodes.

    Returns
    -------
    float (A, ...)
        Q_h(root, a).
    """
    if backup not in LOOKAHEAD_BACKUPS:
        raise ValueError(f"backup must be one of {LOOKAHEAD_BACKUPS}, got {backup!r}")
    depth = len(rewards)
    if depth < 1 or len(prob) != depth:
        raise ValueError(f"need one reward and one probability array per level, got {len(rewards)} and {len(prob)}")
    tau = jnp.asarray(tau)

    def node_value(q):  # q: (parents, A, ...)
        if backup == "max":
            return jnp.max(q, axis=1)
        if backup == "soft":
            return jax.nn.logsumexp(tau * q, axis=1) / tau
        return jnp.sum(jax.nn.softmax(tau * q, axis=1) * q, axis=1)

    value = None if leaf is None else jnp.asarray(leaf)
    q = None
    for level in range(depth - 1, -1, -1):
        r = jnp.asarray(rewards[level])
        target = r if value is None else r + discount * value
        weighted = jnp.asarray(prob[level]) * target
        parents = weighted.shape[0] // (num_actions * num_successors)
        q = weighted.reshape((parents, num_actions, num_successors) + weighted.shape[1:]).sum(2)
        if level > 0:
            value = node_value(q)
    return q[0]
