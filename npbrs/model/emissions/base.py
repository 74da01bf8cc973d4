"""The emission interface: what every skill model gives the BP-AR-HMM sampler.

The sampler never knows which emission it has. An emission turns a demonstrations Dataset into a data
pytree (whose ``mask`` field, shape (N, T), marks the scored steps), and then only ever exchanges arrays:

- ``log_likelihood(theta, data) -> (N, T, K)``: log p(y_t | theta_k, past) for every step and mode, 0 at
  unscored steps;
- ``update(key, theta, data, z) -> theta``: a draw (or fit) of every mode's parameters given assignments;
- ``propose(key, data, weights) -> (theta_k, log_q)`` and ``log_proposal``: a data-driven proposal for a new
  mode, built from the steps selected by ``weights`` (N, T) (a window of one sequence), with its density;
- ``sample_prior`` / ``log_prior``: the base measure p0 of one mode's parameters, vectorised over K;
- ``simulate(key, theta, z, data)``: new observations given the modes (for Geweke tests and simulation).

Conjugate emissions also give ``suff_stats``, ``log_marginal`` and ``point_estimate`` (theta integrated out),
which the collapsed split-merge move uses. Parameters are pytrees whose leaves have a leading axis K.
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
    """Base class of emissions. Subclasses are static configuration (hashable by identity) closed over by
    jitted sweeps; all arrays travel through the method arguments."""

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
    #: number of leading steps of every sequence that are only regressors (AR order); the HMM's step t
    #: corresponds to the dataset's time index t + time_offset
    time_offset: int = 0

    # --- data -----------------------------------------------------------------------------------
    @abc.abstractmethod
    def prepare(self, dataset) -> PyTree:
        """Arrays this emission needs from a demonstrations Dataset; must have a ``mask`` (N, T) field."""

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

    @abc.abstractmethod
    def propose(self, key, data: PyTree, weights: jnp.ndarray) -> tuple[PyTree, jnp.ndarray]:
        """A data-driven proposal for one new mode from the steps weighted by ``weights`` (N, T) and the
        log density of the returned parameters under that proposal."""

    @abc.abstractmethod
    def log_proposal(self, theta_k: PyTree, data: PyTree, weights: jnp.ndarray) -> jnp.ndarray:
        """log q(theta_k | window) of ``propose``."""

    # --- batched proposals (optional; the birth move uses these) -----------------------------------
    def proposal_context(self, data: PyTree, weights: jnp.ndarray) -> PyTree:
        """What proposals from M windows ``weights`` (M, N, T) share and that does not depend on the chain's
        state (say, a fit to each window), computed for all M at once: a pytree with leading axis M.

        The birth/death move draws every sequence's window before its sequential scan and calls this once,
        so an expensive fit runs batched rather than once per sequence. Default: the weights themselves."""
        return weights

    def propose_from(self, key, data: PyTree, context: PyTree) -> tuple[PyTree, jnp.ndarray]:
        """:meth:`propose` given one window's :meth:`proposal_context` (leading axis removed)."""
        return self.propose(key, data, context)

    def propose_batch(self, keys, data: PyTree, context: PyTree) -> tuple[PyTree, jnp.ndarray]:
        """:meth:`propose_from` for M keys and contexts at once: (parameters with leading axis M, (M,))."""
        return jax.vmap(self.propose_from, in_axes=(0, None, 0))(keys, data, context)

    def sample_prior_batch(self, keys) -> PyTree:
        """One independent draw from p0 per key (M keys): leaves with leading axis M."""
        return jax.vmap(lambda key: tree_take(self.sample_prior(key, 1), 0))(keys)

    def log_proposal_from(self, theta_k: PyTree, data: PyTree, context: PyTree) -> jnp.ndarray:
        """:meth:`log_proposal` given one window's :meth:`proposal_context` (leading axis removed)."""
        return self.log_proposal(theta_k, data, context)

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
