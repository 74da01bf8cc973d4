"""The receding-horizon IRL emission ("rhirl"): skills of continuous domains as depth-h Boltzmann planners.

Model (thesis 4.4; MacGlashan and Littman 2015). Mode k has a linear reward of the state reached,
r_k(s') = w_k . phi(s'), and acts by planning h steps ahead with a lookahead model (the domain's true
simulator or a learned one, :mod:`npbrs.domains.continuous`): Q_k(s, a) is the depth-h finite-horizon
backup of :func:`npbrs.model.planning.finite_horizon_q` over the lookahead tree of s, from zero leaves,
with discount ``discount`` and node values by ``backup`` ("soft": (1/tau) log sum_a exp(tau Q), the
maximum-entropy choice and the default; "boltzmann": the Boltzmann average sum_a softmax(tau Q)_a Q_a of
MacGlashan and Littman's differentiable sparse sampling). Step t in mode k emits its action with

    p(a_t | s_t, z_t = k) = exp(tau Q_k(s_t, a_t)) / sum_a exp(tau Q_k(s_t, a)).

As in the irl emission the states are conditioned on, not modelled (the transitions do not depend on the
skill). Transitions do not depend on w either, so the lookahead tree of every observed state (its
(A C)^k nodes at every level k = 1..h and their features phi, C successors per action: exhaustive for a
deterministic model, ``successors`` sampled ones otherwise) is built once, in :meth:`prepare`; after that
the likelihood of w is a pure JAX function (contract the stored features with w, back up, softmax) and its
gradient comes from ``jax.grad``. The planner in the sampler's inner loop never calls the simulator.

Defaults and why: ``horizon`` 3 (27 leaves per observed state for 3 actions: the tree of 4,000 steps fits
in a few MB, and at a boat speed of 1 per step a boat within 3 units ahead is seen); ``num_successors`` is
the model's own (1 for the true boat model); ``discount`` 0.95 (as the discrete experts); ``tau`` 1 (with a
fixed tau, the scale of w is the decisiveness, set a priori by ``prior_scale`` 10). Receding-horizon
planning finds reward only within its horizon, so the domains' reward features are radial basis functions
with widths much larger than the distance a step covers (the boat domain's boats are Gaussians of
standard deviation 4, four steps, and its sides 5, a quarter of the river, see :mod:`npbrs.domains.boat`):
their gradient is felt at every node of a 3-step tree, so even a depth-3 planner steers towards (or away
from) a boat 10 units off. (Measured on boat demonstrations of 8 x 500 steps with depth-6 experts: hard-max
planners of depth 2, 3 and 4 with the true weights replay 0.99 to 1.0 of the experts' reward.)

Base measure p0: w_k ~ N(0, prior_scale^2 I); tau fixed. Updates given z (weights W_k(n, t) = [z_nt = k]):
- ``mode="map"`` (the thesis): ``fit_steps`` Adam steps (cosine-decayed ``learning_rate``) on
  log p0(w_k) + sum_t W_k(t) log p(a_t | s_t, w_k), warm-started from the current w_k: a point fit,
  ``exact_update`` False;
- ``mode="sample"``: ``mala_steps`` Metropolis-adjusted Langevin steps on the same log posterior with step
  size mala_step_size^2 / (1 / prior_scale^2 + tau^2 n_k mean(phi^2)) (fixed during the update), an exact
  kernel (``exact_update`` True).
A mode with no steps is redrawn from p0. Proposal for a new mode from a window of steps: the same Adam fit
from w = 0 with ``propose_steps`` steps (deterministic, so :meth:`log_proposal` recomputes it), then
w* ~ 0.5 N(w_fit, proposal_scale^2 I) + 0.5 p0. :meth:`fit` (the fitted start of chains) is that fit, from
w = 0 with ``propose_steps`` steps, of every mode given assignments z.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from npbrs.model.lookahead import LookaheadModel, lookahead_tree
from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions import optim
from npbrs.model.emissions.base import Emission
from npbrs.model.planning import LOOKAHEAD_BACKUPS, finite_horizon_q

__all__ = ["BLOCK_ELEMENTS", "SPLIT_ELEMENTS", "RecedingHorizonIRL", "RHIRLData", "RHIRLParams"]

#: :meth:`RecedingHorizonIRL.log_likelihood` goes in blocks of modes past this many node rewards (tree nodes x
#: steps x modes; 2^29 float64: 4 GiB an array), blocks of at most :data:`BLOCK_ELEMENTS` (2^27: 1 GiB)
SPLIT_ELEMENTS, BLOCK_ELEMENTS = 2**29, 2**27


class RHIRLParams(NamedTuple):
    """Parameters of K modes.

    Attributes
    ----------
    w : float (K, F)
        Reward weights.
    tau : float (K,)
        Inverse temperatures (fixed at the emission's ``tau``).
    """

    w: jnp.ndarray
    tau: jnp.ndarray


class RHIRLData(NamedTuple):
    """Demonstrations with the lookahead trees of their states.

    Attributes
    ----------
    features : tuple of h float arrays ((A C)^k, N, T, F)
        phi of every node of level k of the tree of every observed state (node axis first, the layout
        :func:`~npbrs.model.planning.finite_horizon_q` reduces fastest).
    prob : tuple of h float arrays ((A C)^k, N, T)
        Branch probabilities of the nodes.
    action : int32 (N, T)
        Actions (0 at padded steps).
    mask : bool (N, T)
        Scored steps.
    phi_sq : float ()
        The mean of phi^2 over the first level of the trees (1 where that is 0), which scales the Langevin
        step size of ``mode="sample"``. It is a property of the data and travels with them, so preparing
        another data set (held-out, or another shape bucket) changes nothing in the emission.
    """

    features: tuple
    prob: tuple
    action: jnp.ndarray
    mask: jnp.ndarray
    phi_sq: jnp.ndarray


class RecedingHorizonIRL(Emission):
    """Receding-horizon IRL emission over a lookahead model (see the module docstring).

    Parameters
    ----------
    model : LookaheadModel
        The dynamics the planner looks ahead with (a continuous domain's true model, or a learned one).
    horizon : int
        h, the lookahead depth.
    discount : float in (0, 1]
    tau : float > 0
        Inverse temperature of the backups and of the action likelihood.
    backup : "soft" or "boltzmann"
    prior_scale : float > 0
    mode : "map" or "sample"
    fit_steps, learning_rate : Adam steps and initial learning rate of the map fit per update.
    mala_steps, mala_step_size : Langevin steps per update in sample mode and their relative step size.
    propose_steps, proposal_scale : the proposal's window fit and the spread of its Gaussian component.
    start_steps : int, optional
        Adam steps of :meth:`fit` (the fitted start's rewards); None: ``propose_steps``.
    propose_window : int
        The most steps a proposal's window fit reads (the sampler's windows are at most 100 long).
    tree_seed : int
        Seeds the Generator handed to ``model.successors`` when the trees are built (sampled successors).
    """

    name = "rhirl"
    observes, discount_interval, update_mode, policy = "actions", "(0, 1]", "option", "planner"
    fits = True

    def __init__(
        self,
        model: LookaheadModel,
        horizon: int = 3,
        discount: float = 0.95,
        tau: float = 1.0,
        backup: str = "soft",
        prior_scale: float = 10.0,
        mode: str = "map",
        fit_steps: int = 15,
        learning_rate: float = 0.3,
        mala_steps: int = 3,
        mala_step_size: float = 0.5,
        propose_steps: int = 30,
        proposal_scale: float = 0.5,
        propose_window: int = 100,
        tree_seed: int = 0,
        start_steps: int | None = None,
    ):
        optim.check_options(
            self.name, mode,
            positive=dict(tau=tau, prior_scale=prior_scale, learning_rate=learning_rate,
                          mala_step_size=mala_step_size, proposal_scale=proposal_scale),
            counts=dict(horizon=horizon, fit_steps=fit_steps, mala_steps=mala_steps, propose_steps=propose_steps,
                        propose_window=propose_window,
                        start_steps=propose_steps if start_steps is None else start_steps),
            conditions=[(backup in LOOKAHEAD_BACKUPS and backup != "max",
                         f"backup must be 'soft' or 'boltzmann', got {backup!r}"),
                        (0.0 < discount <= 1.0, f"discount must be in (0, 1], got {discount}")])
        for attr in ("num_actions", "num_successors", "num_features", "features", "successors"):
            if not hasattr(model, attr):
                raise ConfigError(f"{self.name} emission: the lookahead model has no {attr!r} "
                                  "(see npbrs.domains.continuous)")
        self.model = model
        self.horizon = int(horizon)
        self.discount = float(discount)
        self.tau = float(tau)
        self.backup = backup
        self.prior_scale = float(prior_scale)
        self.mode = mode
        self.exact_update = mode == "sample"
        self.fit_steps, self.learning_rate = int(fit_steps), float(learning_rate)
        self.mala_steps, self.mala_step_size = int(mala_steps), float(mala_step_size)
        self.propose_steps, self.proposal_scale = int(propose_steps), float(proposal_scale)
        self.start_steps = self.propose_steps if start_steps is None else int(start_steps)
        self.propose_window = int(propose_window)
        self.tree_seed = int(tree_seed)
        self.num_actions = int(model.num_actions)
        self.num_successors = int(model.num_successors)

    @property
    def num_weights(self) -> int:
        """F: the length of every w_k."""
        return int(self.model.num_features)

    # --- data -----------------------------------------------------------------------------------
    def prepare(self, dataset) -> RHIRLData:
        """The lookahead trees of every observed state, the actions and the mask of a Dataset.

        Raises InputError naming the variable when states or actions do not fit the model.
        """
        for name in ("state", "action", "length"):
            if name not in dataset:
                raise InputError(f"demonstrations: the {self.name} emission needs variable {name!r}")
        states = np.asarray(dataset["state"].values, dtype=np.float64)
        action = np.asarray(dataset["action"].values)
        lengths = np.asarray(dataset["length"].values)
        if states.ndim != 3:
            raise InputError(f"demonstrations: 'state' must be (trajectory, time, state_dim), got {states.shape}")
        num_traj, num_steps, dim = states.shape
        expected = getattr(self.model, "state_names", None)
        if expected is not None and len(expected) != dim:
            raise InputError(f"demonstrations: 'state' has {dim} dimensions; the lookahead model's states have "
                             f"{len(expected)} ({', '.join(expected)})")
        mask = np.arange(num_steps)[None, :] < lengths[:, None]
        if action.shape != (num_traj, num_steps) or not np.issubdtype(action.dtype, np.integer):
            raise InputError(f"demonstrations: 'action' must be integers of shape {(num_traj, num_steps)}, "
                             f"got {action.dtype} {action.shape}")
        bad = mask & ((action < 0) | (action >= self.num_actions))
        if bad.any():
            n, t = map(int, np.argwhere(bad)[0])
            raise InputError(f"demonstrations: 'action'[{n}, {t}] = {int(action[n, t])} is outside the model's "
                             f"{self.num_actions} actions")
        if not np.isfinite(states[mask]).all():
            raise InputError("demonstrations: 'state' has NaN or infinite values at scored steps")
        roots = np.where(mask[..., None], states, states[:, :1]).reshape(-1, dim)
        tree = lookahead_tree(self.model, roots, self.horizon, np.random.default_rng(self.tree_seed))
        phi_sq = float(np.mean(tree.features[0] ** 2)) or 1.0
        shape = (num_traj, num_steps)
        return RHIRLData(
            tuple(jnp.asarray(np.moveaxis(f, 1, 0).reshape((f.shape[1],) + shape + f.shape[2:]))
                  for f in tree.features),
            tuple(jnp.asarray(p.T.reshape((p.shape[1],) + shape)) for p in tree.prob),
            jnp.asarray(np.where(mask, action, 0), jnp.int32),
            jnp.asarray(mask),
            jnp.asarray(phi_sq, jnp.result_type(float)),
        )

    # --- planning -------------------------------------------------------------------------------
    def _q(self, w, tau, features, prob):
        """Q_k(s, a) for weights w (K, F) at trees of node-leading layout: (A, N, T, K)."""
        rewards = [jnp.einsum("jntf,kf->jntk", f, w) for f in features]
        probs = [p[..., None] for p in prob]
        return finite_horizon_q(rewards, probs, self.num_actions, self.num_successors, self.discount,
                                tau, self.backup)

    def log_policy(self, theta: RHIRLParams, data: RHIRLData) -> jnp.ndarray:
        """log pi_k(a | s_t) for every action, step and mode: (A, N, T, K)."""
        q = self._q(theta.w, theta.tau, data.features, data.prob)
        return jax.nn.log_softmax(theta.tau * q, axis=0)

    def _chosen(self, log_pi, action):
        """log pi_k(a_t | s_t): (N, T, K) from (A, N, T, K)."""
        return jnp.take_along_axis(log_pi, action[None, :, :, None], axis=0)[0]

    def action_values(self, w, states, rng=None) -> np.ndarray:
        """Q (m, A) at arbitrary states for per-state weights w (m, F) (or (F,)), planning with the model
        (builds the states' trees: for replaying inferred skills outside the data)."""
        states = np.asarray(states, dtype=np.float64)
        tree = lookahead_tree(self.model, states, self.horizon, rng)
        w = jnp.broadcast_to(jnp.asarray(w, jnp.result_type(float)), (len(states), self.num_weights))
        rewards = [jnp.einsum("mjf,mf->jm", jnp.asarray(f), w) for f in tree.features]
        q = finite_horizon_q(rewards, [jnp.asarray(p).T for p in tree.prob], self.num_actions,
                             self.num_successors, self.discount, self.tau, self.backup)
        return np.asarray(q).T

    # --- fits and moves -------------------------------------------------------------------------
    @staticmethod
    def _flat(data: RHIRLData):
        """The data's steps in one axis: features (n_k, M, F), prob (n_k, M), action (M,), mask (M,)."""
        m = data.mask.size
        return (tuple(f.reshape((f.shape[0], m, f.shape[-1])) for f in data.features),
                tuple(p.reshape((p.shape[0], m)) for p in data.prob), data.action.reshape(m), data.mask.reshape(m))

    def _step_log_lik(self, w_step, features, prob, action):
        """log pi(a_t | s_t) with each step's own weights w_step (M, F), on flat steps: (M,)."""
        rewards = [jnp.einsum("jmf,mf->jm", f, w_step) for f in features]
        q = finite_horizon_q(rewards, prob, self.num_actions, self.num_successors, self.discount,
                             self.tau, self.backup)
        log_pi = jax.nn.log_softmax(self.tau * q, axis=0)
        return jnp.take_along_axis(log_pi, action[None], axis=0)[0]

    def _log_post_and_grad(self, w, flat, mode, weight):
        """log p0(w_k) + sum_t weight_t [mode_t = k] log pi_k(a_t | s_t) per mode (K,) and its gradient
        (K, F), on flat steps with one mode each (mode (M,), weight (M,)): each step is planned only with
        its own mode's reward, K times cheaper than scoring every step under every mode."""
        features, prob, action, _ = flat
        num_modes = w.shape[0]

        def per_mode(w_):
            ll = weight * self._step_log_lik(w_[mode], features, prob, action)
            return jax.ops.segment_sum(ll, mode, num_modes) + optim.log_normal(w_, 0.0, self.prior_scale)

        def total(w_):
            lp = per_mode(w_)
            return jnp.sum(lp), lp

        (_, lp), grad = jax.value_and_grad(total, has_aux=True)(w)
        return lp, grad

    def _fit(self, w0, flat, mode, weight, num_steps):
        """``num_steps`` Adam steps towards the MAP of every mode from w0: (K, F)."""

        def grad_fn(w, carry):
            return self._log_post_and_grad(w, flat, mode, weight)[1], carry

        return optim.adam_fit(grad_fn, w0, (), self.learning_rate, num_steps)

    def _mala(self, key, w, flat, mode, weight, phi_sq):
        """``mala_steps`` MALA steps per mode on log p0(w) + sum log pi_w of its steps: (K, F)."""
        n_k = jax.ops.segment_sum(weight, mode, w.shape[0])
        h = optim.langevin_step_size(self.mala_step_size, self.prior_scale, self.tau, n_k, phi_sq)
        return optim.mala(key, w, lambda w_: self._log_post_and_grad(w_, flat, mode, weight), h, self.mala_steps)

    # --- the base measure p0 --------------------------------------------------------------------
    def _prior_w(self, key, num_modes):
        return self.prior_scale * jax.random.normal(key, (num_modes, self.num_weights))

    def sample_prior(self, key, num_modes: int) -> RHIRLParams:
        """w_k ~ N(0, prior_scale^2 I), tau_k = tau."""
        return RHIRLParams(self._prior_w(key, num_modes), jnp.full((num_modes,), self.tau))

    def log_prior(self, theta: RHIRLParams) -> jnp.ndarray:
        """log p0(w_k): (K,)."""
        return optim.log_normal(theta.w, 0.0, self.prior_scale)

    # --- likelihood and updates -----------------------------------------------------------------
    def log_likelihood(self, theta: RHIRLParams, data: RHIRLData) -> jnp.ndarray:
        """log pi_k(a_t | s_t) for every step and mode: (N, T, K), 0 at padded steps.

        The rewards of every tree node under every mode are held at once while ``nodes x steps x K`` <=
        :data:`SPLIT_ELEMENTS` (every documented run); past that the modes go in blocks of at most
        :data:`BLOCK_ELEMENTS` node rewards (a sequential ``lax.map``), so that a deep tree of many actions
        under many modes (the fitted start's 128 window fits of 16-action drinks at depth 3: 50 GB at once)
        keeps to about a GB per block. A mode's column agrees with the single block's to rounding (1e-15)."""
        K = theta.w.shape[0]
        per_mode = sum(f.shape[0] for f in data.features) * data.mask.size
        block = max(1, BLOCK_ELEMENTS // per_mode)

        def whole(th):
            return jnp.where(data.mask[..., None], self._chosen(self.log_policy(th, data), data.action), 0.0)

        if per_mode * K <= SPLIT_ELEMENTS:
            return whole(theta)
        blocks = -(-K // block)
        pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], blocks * block - K, 0)]).reshape(
            (blocks, block) + x.shape[1:])
        per_block = lax.map(lambda th: whole(RHIRLParams(*th)), (pad(theta.w), pad(theta.tau)))
        return jnp.moveaxis(per_block, 0, -2).reshape(data.mask.shape + (blocks * block,))[..., :K]

    def update(self, key, theta: RHIRLParams, data: RHIRLData, z) -> RHIRLParams:
        """New w of every mode given z (N, T): MAP fit or MALA steps; empty modes from p0."""
        key_w, key_prior = jax.random.split(key)
        num_modes = theta.w.shape[0]
        flat = self._flat(data)
        mode = jnp.clip(z.reshape(-1), 0, num_modes - 1)
        weight = flat[3].astype(theta.w.dtype)
        if self.mode == "map":
            w = self._fit(theta.w, flat, mode, weight, self.fit_steps)
        else:
            w = self._mala(key_w, theta.w, flat, mode, weight, data.phi_sq)
        empty = jax.ops.segment_sum(weight, mode, num_modes) == 0
        return RHIRLParams(jnp.where(empty[:, None], self._prior_w(key_prior, num_modes), w), theta.tau)

    def fit(self, data: RHIRLData, z, num_modes: int) -> RHIRLParams:
        """``start_steps`` Adam steps from w = 0 towards the MAP of every mode given z (N, T), tau_k = ``tau``."""
        flat = self._flat(data)
        dtype = jnp.result_type(float)
        w0 = jnp.zeros((num_modes, self.num_weights), dtype)
        w = self._fit(w0, flat, jnp.clip(z.reshape(-1), 0, num_modes - 1), flat[3].astype(dtype), self.start_steps)
        return RHIRLParams(w, jnp.full((num_modes,), self.tau, dtype))

    def _window_fit(self, data, weights):
        """The MAP fit of one mode to the steps weighted by ``weights`` (N, T), from w = 0. Only the
        ``propose_window`` steps of largest weight enter (every step of the sampler's windows, which are at
        most that long), so a proposal costs a window's planning, not the whole data's."""
        features, prob, action, mask = self._flat(data)
        weight = jnp.where(mask, weights.reshape(-1), 0.0)
        size = min(self.propose_window, weight.shape[0])
        weight, index = lax.top_k(weight, size)
        flat = (tuple(f[:, index] for f in features), tuple(p[:, index] for p in prob), action[index], None)
        w0 = jnp.zeros((1, self.num_weights), jnp.result_type(float))
        return self._fit(w0, flat, jnp.zeros(size, jnp.int32), weight.astype(w0.dtype), self.propose_steps)[0]

    def propose_from(self, key, data: RHIRLData, weights) -> tuple[RHIRLParams, jnp.ndarray]:
        """w* ~ 0.5 N(w_fit(window), proposal_scale^2 I) + 0.5 p0 (the context is the window's weights)."""
        key_mix, key_noise, key_prior = jax.random.split(key, 3)
        w_fit = self._window_fit(data, weights)
        w = optim.mixture_proposal(key_mix, key_noise, w_fit, self._prior_w(key_prior, 1)[0], self.proposal_scale)
        return (RHIRLParams(w, jnp.asarray(self.tau, w.dtype)),
                optim.mixture_log_density(w, w_fit, self.proposal_scale, self.prior_scale))

    def log_proposal_from(self, theta_k: RHIRLParams, data: RHIRLData, weights) -> jnp.ndarray:
        """log q(w_k | window) of :meth:`propose_from` (the window fit recomputed)."""
        return optim.mixture_log_density(theta_k.w, self._window_fit(data, weights), self.proposal_scale,
                                         self.prior_scale)

    def simulate(self, key, theta: RHIRLParams, z, data: RHIRLData) -> RHIRLData:
        """New actions a_t ~ pi_{z_t}(. | s_t) at the data's states (held fixed); padded steps keep theirs."""
        log_pi = self.log_policy(theta, data)
        mode = jnp.clip(z, 0, theta.w.shape[0] - 1)
        logits = jnp.moveaxis(jnp.take_along_axis(log_pi, mode[None, :, :, None], axis=3)[..., 0], 0, -1)
        action = jax.random.categorical(key, logits).astype(data.action.dtype)
        return data._replace(action=jnp.where(data.mask, action, data.action))

    # --- reporting ------------------------------------------------------------------------------
    def restore(self, description: dict) -> RHIRLParams:
        """Parameters from stored weights and temperatures (:meth:`describe`'s ``w`` and ``tau``)."""
        return RHIRLParams(jnp.asarray(description["w"]), jnp.asarray(description["tau"]))
