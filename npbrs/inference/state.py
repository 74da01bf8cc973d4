"""The sampler's state, the infos of its moves and of a sweep, and its static configuration.

The move infos live here, next to the state, rather than in the modules of their moves, because
:class:`SweepInfo` nests them and the moves import the state; each move module re-exports its own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax.numpy as jnp

from npbrs.model.bp_hmm import HyperPrior

__all__ = [
    "BPHMMState",
    "FlipInfo",
    "BirthDeathInfo",
    "ZInfo",
    "SharedInfo",
    "SplitMergeInfo",
    "HyperInfo",
    "ThetaInfo",
    "EtaInfo",
    "OmegaAlphaInfo",
    "SweepInfo",
    "SamplerConfig",
]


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


class FlipInfo(NamedTuple):
    """What one pass of feature flips (:func:`npbrs.inference.moves.flip_features`) did.

    accepted : (), flips accepted, over every (i, k) pair
    tried : (), flips tried: the (i, k) pairs whose flip leaves sequence i a feature (the others are refused)
    """

    accepted: jnp.ndarray
    tried: jnp.ndarray


class BirthDeathInfo(NamedTuple):
    """What one reversible-jump pass (:func:`npbrs.inference.moves.birth_death`, one try per sequence) did.

    birth_accepted, birth_tried : births accepted, and births proposed with a free slot to take
    death_accepted, death_tried : deaths accepted, and deaths proposed of a sequence that has a unique
        feature and another one left after it
    saturated : births refused because every one of the K slots was in use (raise K if non-zero)
    """

    birth_accepted: jnp.ndarray
    birth_tried: jnp.ndarray
    death_accepted: jnp.ndarray
    death_tried: jnp.ndarray
    saturated: jnp.ndarray


class SharedInfo(NamedTuple):
    """What the shared birth/death proposals (:func:`npbrs.inference.moves.shared_birth_death`) did: booleans
    for one proposal, in a :class:`SweepInfo` counts over the sweep's proposals.

    birth_accepted, birth_tried : shared births accepted, and proposed with a free slot to take
    death_accepted, death_tried : shared deaths accepted, and proposed that leave every owner a feature
    """

    birth_accepted: jnp.ndarray
    birth_tried: jnp.ndarray
    death_accepted: jnp.ndarray
    death_tried: jnp.ndarray


class ZInfo(NamedTuple):
    """What the blocked FFBS of z (:func:`npbrs.inference.moves.update_z`) computed on the way.

    log_marginal : (N,), log p(x_i | F_i, eta_i, theta) with z summed out, from the forward filter
    """

    log_marginal: jnp.ndarray


class SplitMergeInfo(NamedTuple):
    """What split-merge proposals (:func:`npbrs.inference.moves.split_merge`) did: for one proposal booleans,
    in a :class:`SweepInfo` counts over the sweep's proposals.

    split_accepted, split_tried : splits accepted, and splits proposed with a free slot to take
    merge_accepted, merge_tried : merges accepted, and merges proposed that a split could reverse
    """

    split_accepted: jnp.ndarray
    split_tried: jnp.ndarray
    merge_accepted: jnp.ndarray
    merge_tried: jnp.ndarray


class HyperInfo(NamedTuple):
    """What the random walk on (log gamma, log kappa) (:func:`npbrs.inference.moves.update_gamma_kappa`) did;
    the draw of eta | z, F, gamma, kappa after it is exact.

    accepted : (), steps accepted
    tried : (), steps taken (the configured ``hyper_steps``; 0 when the hyperparameters are held fixed)
    """

    accepted: jnp.ndarray
    tried: jnp.ndarray


class ThetaInfo(NamedTuple):
    """The update of theta | z (the emission's ``update``) reports nothing: an exact conditional draw, or the
    emission's point fit, has no acceptance to count."""


class EtaInfo(NamedTuple):
    """The draw of eta | z, F (:func:`npbrs.inference.moves.update_eta`) reports nothing: an exact Gibbs draw."""


class OmegaAlphaInfo(NamedTuple):
    """What the random walk on log alpha (:func:`npbrs.inference.moves.update_omega_alpha`) did; the draw of
    omega | F, alpha after it is exact. A run's records count these steps with the (gamma, kappa) steps
    (``hyper_accepted`` / ``hyper_tried``).

    accepted : (), steps accepted
    tried : (), steps taken (the configured ``hyper_steps``; 0 when the hyperparameters are held fixed)
    """

    accepted: jnp.ndarray
    tried: jnp.ndarray


class SweepInfo(NamedTuple):
    """The infos of one sweep's moves, in the order the sweep runs them (acceptance rate = accepted / tried).
    A move the configuration turns off reports zero counts.

    flip : :class:`FlipInfo`, shared-feature flips (every (i, k) pair is tried once)
    birth_death : :class:`BirthDeathInfo`, reversible-jump births and deaths of unique features
    shared : :class:`SharedInfo`, counts over the sweep's shared birth/death proposals
    z : :class:`ZInfo`, the FFBS of z
    split_merge : :class:`SplitMergeInfo`, counts over the sweep's split-merge proposals
    theta, eta : :class:`ThetaInfo`, :class:`EtaInfo` (empty)
    omega_alpha : :class:`OmegaAlphaInfo`, the log alpha random-walk steps
    hyper : :class:`HyperInfo`, the (gamma, kappa) random-walk steps

    The flat counts a run records (``flip_accepted``, ..., ``saturated``) are
    :func:`npbrs.inference.record.sweep_counts` of it.
    """

    flip: FlipInfo
    birth_death: BirthDeathInfo
    shared: SharedInfo
    z: ZInfo
    split_merge: SplitMergeInfo
    theta: ThetaInfo
    eta: EtaInfo
    omega_alpha: OmegaAlphaInfo
    hyper: HyperInfo


@dataclass(frozen=True)
class SamplerConfig:
    """Static settings of the sweep (closed over by the jitted sweep).

    num_modes : K, the truncation of the beta process (feature slots)
    hyper : Gamma hyperpriors of alpha, gamma, kappa
    flips, birth_death, split_merge : which moves run
    num_split_merge : split-merge proposals per sweep
    shared, num_shared : shared birth/death proposals of whole features (:mod:`npbrs.inference.moves.shared`,
        off by default) and how many per sweep; window_splits: split-merge with window-fitted parameters
        (:mod:`npbrs.inference.moves.windowsplit`, off by default, ``num_shared`` proposals a sweep, counted as the
        sweep's splits and merges)
    window : (min, max) length of the data window of data-driven births
    sample_hypers : sample alpha, gamma, kappa (else fixed at their initial values)
    hyper_steps, hyper_step_size : random-walk MH steps on (log gamma, log kappa) per sweep and their scale
    init_alpha, init_gamma, init_kappa : starting values (the reference's 5, 1, 25)
    init : starting segmentation, "auto" (agglomerative for conjugate emissions, fitted for irl, subgoal and
        rhirl, unique otherwise), "agglomerative" (conjugate emissions, windows merged by marginal likelihood;
        unique for the others), "fitted" (emissions with a point fit: windows fitted and merged by held-out
        likelihood) or "unique" (one feature per sequence); see :mod:`npbrs.inference.init`
    init_window : window length of the agglomerative and fitted starts (0: the default, 10 steps)
    min_duration : the shortest segment in steps (1, the default: any; see :mod:`npbrs.model.durations`)
    """

    num_modes: int = 20
    hyper: HyperPrior = field(default_factory=HyperPrior)
    flips: bool = True
    birth_death: bool = True
    split_merge: bool = True
    num_split_merge: int = 2
    shared: bool = False
    window_splits: bool = False
    num_shared: int = 2
    window: tuple[int, int] = (15, 100)
    sample_hypers: bool = True
    hyper_steps: int = 20
    hyper_step_size: float = 0.3
    init_alpha: float = 5.0
    init_gamma: float = 1.0
    init_kappa: float = 25.0
    init: str = "auto"
    init_window: int = 0
    min_duration: int = 1
