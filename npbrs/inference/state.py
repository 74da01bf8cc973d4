"""The sampler's state, its per-sweep info and its static configuration."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax.numpy as jnp

from npbrs.model.bp_hmm import HyperPrior

__all__ = ["BPHMMState", "SweepInfo", "SamplerConfig"]


class BPHMMState(NamedTuple):
    """One chain's state.

    F : (N, K) bool, feature ownership f_ik
    z : (N, T) int32, mode of every step
    eta : (N, K, K), transition weights (entries of unowned features are prior draws)
    theta : pytree with leading axis K, emission parameters (unused slots: draws from p0)
    log_omega : (K,), log feature probabilities
    alpha, gamma, kappa : (), IBP mass, transition concentration, stickiness
    """

    F: jnp.ndarray
    z: jnp.ndarray
    eta: jnp.ndarray
    theta: Any
    log_omega: jnp.ndarray
    alpha: jnp.ndarray
    gamma: jnp.ndarray
    kappa: jnp.ndarray


class SweepInfo(NamedTuple):
    """Counts of one sweep, for diagnostics (acceptance rate = accepted / tried).

    flip_* : shared-feature flips (every (i, k) pair is tried once)
    birth_*, death_* : reversible-jump births and deaths of unique features (one try per sequence)
    split_*, merge_* : split-merge proposals
    hyper_accepted : accepted (gamma, kappa) random-walk steps out of ``hyper_tried``
    saturated : births refused because every one of the K slots was in use (raise K if non-zero)
    """

    flip_accepted: jnp.ndarray
    flip_tried: jnp.ndarray
    birth_accepted: jnp.ndarray
    birth_tried: jnp.ndarray
    death_accepted: jnp.ndarray
    death_tried: jnp.ndarray
    split_accepted: jnp.ndarray
    split_tried: jnp.ndarray
    merge_accepted: jnp.ndarray
    merge_tried: jnp.ndarray
    hyper_accepted: jnp.ndarray
    hyper_tried: jnp.ndarray
    saturated: jnp.ndarray


@dataclass(frozen=True)
class SamplerConfig:
    """Static settings of the sweep (closed over by the jitted sweep).

    num_modes : K, the truncation of the beta process (feature slots)
    hyper : Gamma hyperpriors of alpha, gamma, kappa
    flips, birth_death, split_merge : which moves run
    num_split_merge : split-merge proposals per sweep
    window : (min, max) length of the data window of data-driven births
    sample_hypers : sample alpha, gamma, kappa (else fixed at their initial values)
    hyper_steps, hyper_step_size : random-walk MH steps on (log gamma, log kappa) per sweep and their scale
    init_alpha, init_gamma, init_kappa : starting values (the reference's 5, 1, 25)
    init : starting segmentation, "agglomerative" (conjugate emissions; windows merged by marginal
        likelihood) or "unique" (one feature per sequence); see :mod:`npbrs.inference.init`
    init_window : window length of the agglomerative start
    """

    num_modes: int = 20
    hyper: HyperPrior = field(default_factory=HyperPrior)
    flips: bool = True
    birth_death: bool = True
    split_merge: bool = True
    num_split_merge: int = 2
    window: tuple[int, int] = (15, 100)
    sample_hypers: bool = True
    hyper_steps: int = 20
    hyper_step_size: float = 0.3
    init_alpha: float = 5.0
    init_gamma: float = 1.0
    init_kappa: float = 25.0
    init: str = "agglomerative"
    init_window: int = 10
