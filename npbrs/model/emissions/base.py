"""The emission interface: what every skill model gives the BP-AR-HMM sampler.

The sampler never knows which emission it has. An emission is static configuration (an MDP, a lookahead
model, prior scales, step counts), closed over by the jitted sweep and fingerprinted by value to share
compiled programs (:mod:`npbrs.inference.programs`), so it never changes after construction. It turns a
demonstrations Dataset into a data pytree, once, and then only ever exchanges arrays. Everything derived from
the data (an AR regressor stack, lookahead trees, per-goal policies, a Langevin preconditioner) travels in
that pytree, never in the emission, so preparing another data set (held-out, or padded to another shape
bucket) cannot change what the emission computes on the first. Parameters are pytrees whose leaves have a
leading mode axis K.

Required (abstract):

- ``prepare(dataset) -> data``: validate a Dataset (InputError naming the variable) and build the data
  pytree; a pure function of the dataset and the emission's configuration. ``data.mask`` (N, T) marks the
  scored steps.
- ``sample_prior(key, K)`` / ``log_prior(theta) -> (K,)``: the base measure p0 of one mode's parameters.
- ``log_likelihood(theta, data) -> (N, T, K)``: log p(y_t | theta_k, past) of every step and mode, 0 at
  unscored steps.
- ``update(key, theta, data, z) -> theta``: a draw (``exact_update``) or a fit of every mode given the
  assignments z (N, T).
- ``propose_from(key, data, context) -> (theta_k, log_q)`` and ``log_proposal_from(theta_k, data, context)``:
  the data-driven proposal of one new mode, from one window's *proposal context* (below), and its density.
- ``simulate(key, theta, z, data) -> data``: new observations given the modes (Geweke tests, simulation).

The proposal of a new mode has one form. The birth/death move draws M windows ``weights`` (M, N, T) (a
random stretch of each sequence) before its sequential scan, calls ``proposal_context(data, weights)`` once
for all M (default: the weights themselves; the irl emission returns its M window fits, computed batched),
and then ``propose_batch`` (default: ``propose_from`` vmapped) and ``log_proposal_from`` on one window's
context. ``propose(key, data, weights)`` and ``log_proposal(theta_k, data, weights)`` are that for a single
window (N, T), for tests and callers outside the sampler; emissions do not override them.

Optional, with defaults:

- ``proposal_context``, ``propose_batch`` and ``sample_prior_batch`` (one p0 draw per key): override to batch
  an expensive computation (the irl emission solves the M policies in one call); ``sample_prior_unowned``, the
  same draws for a dead slot, whose cached policy may be left unsolved;
- ``suff_stats(data, weights)``, ``log_marginal(stats)``, ``point_estimate(stats)``: conjugate emissions
  (``conjugate = True``) integrate theta out for the collapsed split-merge move and the agglomerative start;
- ``fit(data, z, num_modes) -> theta``: deterministic point estimates of every mode given assignments z (a
  MAP reward, the most probable goal), for the fitted start of chains (:mod:`npbrs.inference.init_fitted`);
  emissions that have one set ``fits = True``;
- ``describe(theta) -> dict`` (default: the parameters' named leaves) and ``restore(description)``: what a
  run directory stores and how parameters come back from it.

Class attributes: ``name`` (the command line's), ``exact_update``, ``conjugate``, ``fits`` and ``time_offset``
(below).
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["Emission", "tree_take", "tree_set"]

PyTree = Any


def tree_take(theta: PyTree, k) -> PyTree:
    """Mode ``k`` of a parameter pytree whose leaves have leading axis K."""
    return jax.tree.map(lambda leaf: leaf[k], theta)


def tree_set(theta: PyTree, k, theta_k: PyTree) -> PyTree:
    """Replace mode ``k`` of a parameter pytree by ``theta_k``."""
    return jax.tree.map(lambda leaf, new: leaf.at[k].set(new), theta, theta_k)


class Emission(abc.ABC):
    """Base class of emissions (the interface is described in the module docstring). Subclasses are static
    configuration closed over by jitted sweeps; all arrays travel through the method arguments."""

    #: short name used on the command line and in run directories
    name: str = ""
    #: what the likelihood is a density of: "states" (continuous states) or "actions" (actions given states);
    #: runs compare predictively only within one kind
    observes: str = "states"
    #: the demonstrations' variable of states the emission reads: "state" (continuous) or "state_index"
    reads: str = "state"
    #: the interval of the planner's discount, "[0, 1)" or "(0, 1]"; None for an emission that does not plan
    discount_interval: str | None = None
    #: how ``update`` treats theta: "exact" (conditional draws), "map" (point fits) or "option" (the ``mode``
    #: option chooses: "map", the default, or "sample")
    update_mode: str = "exact"
    #: how the replay evaluation (npbrs.analysis.evaluate) makes a mode act: "boltzmann" (its log-policy),
    #: "subgoal" (planned to its goal), "empirical" (its steps' actions) or "planner" (depth-h lookahead)
    policy: str | None = None
    #: True when ``update`` draws from the exact conditional p(theta | z, data) (the chain is then a
    #: posterior sampler); False for point fits such as MAP IRL
    exact_update: bool = True
    #: True when suff_stats / log_marginal / point_estimate are available (collapsed split-merge)
    conjugate: bool = False
    #: True when :meth:`fit` is available (the fitted start of chains)
    fits: bool = False
    #: number of leading steps of every sequence that are only regressors (AR order); the HMM's step t
    #: corresponds to the dataset's time index t + time_offset
    time_offset: int = 0

    # --- data -----------------------------------------------------------------------------------
    @abc.abstractmethod
    def prepare(self, dataset) -> PyTree:
        """Arrays this emission needs from a demonstrations Dataset, with a ``mask`` (N, T) field; pure (the
        emission is not changed)."""

    # --- the base measure p0 --------------------------------------------------------------------
    @abc.abstractmethod
    def sample_prior(self, key, num_modes: int) -> PyTree:
        """``num_modes`` independent draws from p0 (leaves with leading axis ``num_modes``)."""

    @abc.abstractmethod
    def log_prior(self, theta: PyTree) -> jnp.ndarray:
        """log p0(theta_k) for every mode, shape (K,)."""

    # --- likelihood and updates -----------------------------------------------------------------
    @abc.abstractmethod
    def log_likelihood(self, theta: PyTree, data: PyTree) -> jnp.ndarray:
        """log p(y_t | theta_k, y_{<t}) for every sequence, step and mode: (N, T, K); 0 where not scored."""

    @abc.abstractmethod
    def update(self, key, theta: PyTree, data: PyTree, z: jnp.ndarray) -> PyTree:
        """New parameters of every mode given the assignments z (N, T); modes with no steps are redrawn
        from p0 (exact emissions) or kept (point fits)."""

    # --- proposals of a new mode ----------------------------------------------------------------------
    def proposal_context(self, data: PyTree, weights: jnp.ndarray) -> PyTree:
        """What proposals from M windows ``weights`` (M, N, T) share and that does not depend on the chain's
        state (say, a fit to each window), computed for all M at once: a pytree with leading axis M.

        The birth/death move draws every sequence's window before its sequential scan and calls this once,
        so an expensive fit runs batched rather than once per sequence. Default: the weights themselves."""
        return weights

    @abc.abstractmethod
    def propose_from(self, key, data: PyTree, context: PyTree) -> tuple[PyTree, jnp.ndarray]:
        """A data-driven proposal for one new mode from one window's :meth:`proposal_context` (leading axis
        removed), and the log density of the returned parameters under that proposal."""

    @abc.abstractmethod
    def log_proposal_from(self, theta_k: PyTree, data: PyTree, context: PyTree) -> jnp.ndarray:
        """log q(theta_k | window) of :meth:`propose_from`, given the same context."""

    def propose_batch(self, keys, data: PyTree, context: PyTree) -> tuple[PyTree, jnp.ndarray]:
        """:meth:`propose_from` for M keys and contexts at once: (parameters with leading axis M, (M,))."""
        return jax.vmap(self.propose_from, in_axes=(0, None, 0))(keys, data, context)

    def sample_prior_batch(self, keys) -> PyTree:
        """One independent draw from p0 per key (M keys): leaves with leading axis M."""
        return jax.vmap(lambda key: tree_take(self.sample_prior(key, 1), 0))(keys)

    def sample_prior_unowned(self, keys) -> PyTree:
        """:meth:`sample_prior_batch` for the slots a move leaves owned by no sequence (a death's). Nothing reads
        such a slot's likelihood before the sweep's update of theta redraws it (every empty mode is redrawn
        from p0 there), so an emission whose parameters carry a costly cache (a planner's policy) may leave the
        cache unfilled, as long as the drawn parameters themselves are :meth:`sample_prior_batch`'s."""
        return self.sample_prior_batch(keys)

    def propose(self, key, data: PyTree, weights: jnp.ndarray) -> tuple[PyTree, jnp.ndarray]:
        """:meth:`propose_from` for the single window ``weights`` (N, T)."""
        return self.propose_from(key, data, tree_take(self.proposal_context(data, weights[None]), 0))

    def log_proposal(self, theta_k: PyTree, data: PyTree, weights: jnp.ndarray) -> jnp.ndarray:
        """:meth:`log_proposal_from` for the single window ``weights`` (N, T)."""
        return self.log_proposal_from(theta_k, data, tree_take(self.proposal_context(data, weights[None]), 0))

    @abc.abstractmethod
    def simulate(self, key, theta: PyTree, z: jnp.ndarray, data: PyTree) -> PyTree:
        """New observations given modes z (N, T), returned as a data pytree of the same structure
        (``data`` supplies the shapes, the mask and any fixed inputs such as initial frames)."""

    # --- conjugate extras (optional) ---------------------------------------------------------------
    def suff_stats(self, data: PyTree, weights: jnp.ndarray) -> PyTree:
        """Sufficient statistics of every mode from responsibilities ``weights`` (N, T, K)."""
        raise NotImplementedError(f"emission {self.name!r} is not conjugate")

    def log_marginal(self, stats: PyTree) -> jnp.ndarray:
        """log of the data's marginal likelihood with theta_k integrated against p0, per mode (K,)."""
        raise NotImplementedError(f"emission {self.name!r} is not conjugate")

    def point_estimate(self, stats: PyTree) -> PyTree:
        """Posterior-mean parameters of every mode given sufficient statistics."""
        raise NotImplementedError(f"emission {self.name!r} is not conjugate")

    def fit(self, data: PyTree, z: jnp.ndarray, num_modes: int) -> PyTree:
        """Deterministic point estimates of ``num_modes`` modes given the assignments z (N, T) of the scored steps
        (``fits`` emissions): the fit a proposal makes from a window, from the same starting point, for every
        mode at once. A mode with no steps gets the fit to no data. Jittable."""
        raise NotImplementedError(f"emission {self.name!r} has no point fit")

    # --- reporting and storage -----------------------------------------------------------------------
    def describe(self, theta: PyTree) -> dict:
        """The parameters that define every mode, as a dict of arrays with leading axis K (what run
        directories store and reports show; derived caches such as policies are left out)."""
        return {name: leaf for name, leaf in zip(_leaf_names(theta), jax.tree.leaves(theta))}

    def restore(self, description: dict) -> PyTree:
        """The parameter pytree from :meth:`describe`'s output."""
        raise NotImplementedError(f"emission {self.name!r} cannot restore parameters")


def _leaf_names(theta: PyTree) -> list[str]:
    if hasattr(theta, "_fields"):
        return list(theta._fields)
    return [f"param{i}" for i in range(len(jax.tree.leaves(theta)))]
