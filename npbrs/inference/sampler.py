"""The BP-AR-HMM sampler: initialisation, one jitted sweep, and the log joint from the NumPyro model.

BlackJAX-style: :class:`BPHMMSampler` closes over the static configuration (emission, truncation, moves) and
exposes pure functions ``init(key, data) -> state`` and ``sweep(key, state, data, hastings) -> (state, info)``;
callers jit, vmap over chains and scan over sweeps.

The sweep, in order (each step exact given the others, see :mod:`npbrs.inference.moves`):
1. flips of every f_ik given omega, z summed out;
2. reversible-jump birth/death of unique features (z, omega integrated out), then, opt-in, shared birth/death of
   whole features and the window split-merge (:mod:`npbrs.inference.moves.shared`, ``.windowsplit``);
3. blocked FFBS of z;
4. split-merge proposals (theta, eta, omega integrated out; conjugate emissions; not with the window split-merge);
5. theta | z (emission update), eta | z, F;
6. omega | F and alpha | omega; (gamma, kappa) | eta with unowned eta refreshed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer.util import log_density

from npbrs.inference.moves import births, conditionals, flips, marginals, shared, splitmerge, windowsplit
from npbrs.inference.init import chain_segmentations, start_of
from npbrs.inference.state import (BirthDeathInfo, BPHMMState, EtaInfo, FlipInfo, SamplerConfig, SharedInfo,
                                   SplitMergeInfo, SweepInfo)
from npbrs.model.bp_hmm import bp_hmm_model
from npbrs.model.emissions.base import Emission

__all__ = ["BPHMMSampler"]


class BPHMMSampler:
    """Static configuration of a BP-AR-HMM chain.

    Parameters
    ----------
    emission : Emission
    config : SamplerConfig
    """

    def __init__(self, emission: Emission, config: SamplerConfig = SamplerConfig()):
        self.emission = emission
        self.config = config
        # the structure of one mode's parameters, for the model's flattening (the values are never read):
        # zeros of the abstract shapes, as drawing from the prior eagerly compiled its samplers in every process
        self._template = jax.tree.map(lambda s: jax.device_put(np.zeros(s.shape, s.dtype)),
                                      jax.eval_shape(lambda: emission.sample_prior(jax.random.key(0), 1)))

    @property
    def shared_moves(self) -> bool:
        """Whether the sweep runs shared birth/death proposals (``config.shared``, with births on)."""
        cfg = self.config
        return bool(cfg.shared) and cfg.birth_death and cfg.num_shared > 0

    # --- state ------------------------------------------------------------------------------------
    def init(self, key, data, F=None, z=None) -> BPHMMState:
        """A starting state from features F (N, K) and modes z (N, T) (default: the configured ``init``, see
        :mod:`npbrs.inference.init`): theta and eta from their conditionals given z, omega from its
        conditional given F, hyperparameters at their configured starting values. Under the fitted start the
        emission's update of theta begins at the modes' point fits given z rather than at prior draws."""
        cfg = self.config
        K = cfg.num_modes
        dtype = jnp.result_type(float)
        if F is None or z is None:
            F, z = self.initial_segmentation(data)
        F = jnp.asarray(F, bool)
        z = jnp.asarray(z, jnp.int32)
        k_theta, k_prior, k_eta, k_omega = jax.random.split(key, 4)
        theta0 = self.emission.sample_prior(k_prior, K)
        if start_of(cfg.init, self.emission) == "fitted":
            theta0 = self.emission.fit(data, z, K)
        theta = self.emission.update(k_theta, theta0, data, z)
        alpha = jnp.asarray(cfg.init_alpha, dtype)
        gamma = jnp.asarray(cfg.init_gamma, dtype)
        kappa = jnp.asarray(cfg.init_kappa, dtype)
        eta = conditionals.sample_eta(k_eta, F, z, data.mask, gamma, kappa, cfg.min_duration)
        log_omega, _, _ = conditionals.sample_omega_alpha(k_omega, F, alpha, SamplerConfig(sample_hypers=False))
        return BPHMMState(F, z, eta, theta, log_omega, alpha, gamma, kappa)

    def initial_segmentation(self, data):
        """(F, z) of the configured starting point, chain 0's of :meth:`initial_segmentations` (numpy; not
        jittable for the agglomerative and fitted starts)."""
        F, z = self.initial_segmentations(data, 1, 0, "same")
        return F[0], z[0]

    def initial_segmentations(self, data, chains: int, seed: int, spread: str = "overdispersed"):
        """F (C, N, K) and z (C, N, T): every chain's start (:func:`npbrs.inference.init.chain_segmentations`);
        chain 0's is :meth:`initial_segmentation`'s, and with ``spread = "same"`` every chain's is."""
        cfg = self.config
        return chain_segmentations(self.emission, data, cfg.num_modes, chains, seed, base=cfg.init,
                                   window=cfg.init_window, spread=spread, min_duration=cfg.min_duration)

    # --- the sweep --------------------------------------------------------------------------------
    def sweep(self, key, state: BPHMMState, data, hastings=1.0) -> tuple[BPHMMState, SweepInfo]:
        """One full sweep: the moves of :mod:`npbrs.inference.moves` in turn, each ``(state, info)``.
        ``hastings`` scales the log proposal ratios of births, deaths, splits and merges. Returns the new
        state and the :class:`SweepInfo` nesting the moves' infos (zero counts for a move turned off)."""
        cfg, em = self.config, self.emission
        mask = data.mask
        dtype = jnp.result_type(float)
        hastings = jnp.asarray(hastings, dtype)
        k_flip, k_bd, k_z, k_sm, k_theta, k_eta, k_omega, k_hyp = jax.random.split(key, 8)
        zero = jnp.zeros((), jnp.int32)
        log_lik = em.log_likelihood(state.theta, data)

        flip = FlipInfo(accepted=zero, tried=zero)
        if cfg.flips:
            state, flip = flips.flip_features(k_flip, state, log_lik, mask, cfg.min_duration)
        bd = BirthDeathInfo(birth_accepted=zero, birth_tried=zero, death_accepted=zero, death_tried=zero,
                            saturated=zero)
        if cfg.birth_death:
            state, bd, log_lik = births.birth_death(k_bd, state, data, log_lik, em, cfg, hastings)
        sh = SharedInfo(zero, zero, zero, zero)
        if self.shared_moves:
            # a key of its own (folded in, so the other moves' keys are those of a sweep without this move)
            state, sh, log_lik = shared.shared_birth_death(jax.random.fold_in(key, 8), state, data, log_lik, em, cfg,
                                                           hastings)
        sm = SplitMergeInfo(zero, zero, zero, zero)
        if cfg.window_splits and cfg.num_shared > 0:
            # on (F, theta) with z summed out, so before z's draw; a key of its own, as for the shared births
            state, sm, log_lik = windowsplit.window_split_merge(jax.random.fold_in(key, 9), state, data, log_lik, em,
                                                                cfg, hastings)
        state, z_info = conditionals.update_z(k_z, state, log_lik, mask, cfg.min_duration)
        if cfg.split_merge and em.conjugate and cfg.num_split_merge > 0 and not cfg.window_splits:
            move = lambda st, kk: splitmerge.split_merge(kk, st, data, em, hastings,  # noqa: E731
                                                         min_duration=cfg.min_duration)
            state, per_proposal = jax.lax.scan(move,
                                               state, jax.random.split(k_sm, cfg.num_split_merge))
            sm = jax.tree.map(lambda c: c.sum().astype(jnp.int32), per_proposal)
        state, theta_info = conditionals.update_theta(k_theta, state, data, em)
        eta_info = EtaInfo()
        if not cfg.sample_hypers:  # else the (gamma, kappa) move below draws all of eta | z, F, gamma, kappa
            state, eta_info = conditionals.update_eta(k_eta, state, mask, cfg.min_duration)
        state, omega_info = conditionals.update_omega_alpha(k_omega, state, cfg)
        state, hyper = conditionals.update_gamma_kappa(k_hyp, state, mask, cfg)
        info = SweepInfo(flip=flip, birth_death=bd, shared=sh, z=z_info, split_merge=sm, theta=theta_info, eta=eta_info,
                         omega_alpha=omega_info, hyper=hyper)
        return state, info

    # --- densities --------------------------------------------------------------------------------
    def model_params(self, state: BPHMMState) -> dict:
        """The state as values of the NumPyro model's sites."""
        flat = jax.vmap(lambda t: jax.flatten_util.ravel_pytree(t)[0])(state.theta)
        # exp(log(tiny)) rounds below the smallest normal float and XLA flushes it to 0 (in float32 a rare
        # feature's omega at its floor froze a boat chain): keep omega > 0 so that its Beta density is finite
        omega = jnp.maximum(jnp.exp(state.log_omega), jnp.finfo(state.log_omega.dtype).tiny)
        return dict(
            alpha=state.alpha, gamma=state.gamma, kappa=state.kappa, omega=omega,
            F=state.F.astype(jnp.result_type(float)), eta=state.eta, theta=flat, z=state.z,
        )

    def model_log_density(self, state: BPHMMState, data) -> jnp.ndarray:
        """log p(X, z, F, eta, theta, omega, alpha, gamma, kappa): the NumPyro model's joint density."""
        lp, _ = log_density(
            bp_hmm_model, (self.emission, data, self.config.num_modes, self.config.hyper, self._template,
                           self.config.min_duration), {},
            self.model_params(state),
        )
        return lp

    def log_joint(self, state: BPHMMState, data) -> jnp.ndarray:
        """The model's log density with the auxiliary variables integrated out: transition weights of
        features a sequence does not own and parameters of modes no sequence owns are exact prior draws
        given the rest, so their prior terms are removed (they integrate to one). This is the label-invariant
        log joint reported in diagnostics; the full density is :meth:`model_log_density`."""
        K = self.config.num_modes
        Ff = state.F.astype(state.eta.dtype)
        owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
        conc = state.gamma + state.kappa * jnp.eye(K, dtype=state.eta.dtype)
        lg = jax.scipy.stats.gamma.logpdf(state.eta, jnp.broadcast_to(conc, state.eta.shape))
        aux_eta = jnp.sum(jnp.where(owned, 0.0, lg))
        used = state.F.any(0)
        aux_theta = jnp.sum(jnp.where(used, 0.0, self.emission.log_prior(state.theta)))
        return self.model_log_density(state, data) - aux_eta - aux_theta

    def sequence_log_likelihoods(self, state: BPHMMState, data) -> jnp.ndarray:
        """log p(x_i | F_i, eta_i, theta) with z summed out, per sequence (N,) (pointwise terms for LOO)."""
        log_lik = self.emission.log_likelihood(state.theta, data)
        return marginals.sequence_log_marginals(state.F, state.eta, log_lik, data.mask, self.config.min_duration)

    def active_features(self, state: BPHMMState) -> jnp.ndarray:
        """Number of slots owned by at least one sequence."""
        return jnp.sum(state.F.any(0))

    def used_modes(self, state: BPHMMState, data) -> jnp.ndarray:
        """Number of modes that hold at least one scored step."""
        K = self.config.num_modes
        used = jax.nn.one_hot(state.z, K, dtype=bool) & data.mask[..., None]
        return jnp.sum(used.any((0, 1)))
