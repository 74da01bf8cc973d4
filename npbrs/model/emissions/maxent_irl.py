"""The maximum-entropy IRL emission ("irl"): each skill is a reward, each step an action of its Boltzmann policy.

Model (thesis eq. 3.2; Ziebart's maximum causal entropy IRL). Mode k has a linear state reward
r_k(s) = w_k . phi(s) (or r_k(s) = w_k[s] with ``one_hot``) and an inverse temperature tau_k. Soft value
iteration on the tabular MDP gives Q_k (see :mod:`npbrs.model.planning`), and step t of a sequence in mode
k emits its action with

    p(a_t | s_t, z_t = k) = pi_k(a_t | s_t) = exp(tau_k Q_k(s_t, a_t)) / sum_a exp(tau_k Q_k(s_t, a)).

With ``epsilon`` > 0 (a noisy demonstrator: a uniformly random action with probability epsilon, fixed and
shared by all modes) the action likelihood is the mixture

    p(a_t | s_t, z_t = k) = mix_k(a_t | s_t) = (1 - epsilon) pi_k(a_t | s_t) + epsilon / A,

and every use of pi below (the cached ``log_pi``, the fits, MALA, the temperature step) is of mix_k; the
gradient of sum C log mix_k is the closed form below applied to the counts C (1 - epsilon) pi_k / mix_k
(:func:`~npbrs.model.planning.demonstration_log_likelihood`). epsilon = 0 (the default) is the plain policy.

The states are conditioned on, not modelled: the transition T(s' | s, a) does not depend on the skill, so
it cancels from every comparison the sampler makes and the likelihood is the action likelihood only.

Base measure p0: w_k ~ N(0, prior_scale^2 I). Temperature: by default tau_k = ``tau`` for every mode,
fixed. Since pi depends on (w, tau) only through tau w (Q scales with r), a fixed tau just sets the units
of w, and ``prior_scale`` then sets how decisive skills are a priori. With ``tau_prior=(a, b)`` every mode
has its own tau_k ~ Gamma(a, rate b), which makes the prior on the decisiveness tau_k |w_k| heavier-tailed;
``update`` then ends with a Metropolis-Hastings step on log tau_k given w_k (log-normal random walk with
the Jacobian term), and proposals draw tau_k from its prior.

Q is the output of ``num_iters`` soft sweeps from V = 0, a fixed function of (w, tau); the parameters carry
it as a cache (``log_pi``, with the values), computed whenever w or tau change, so ``log_likelihood`` is a
gather and the sampler may call it freely.

Updates, given assignments z: let C_k(s, a) count the steps of mode k taking a in s.
- ``mode="map"`` (the thesis): w_k is moved towards argmax log p0(w) + sum C_k log pi_w by ``fit_steps``
  Adam steps (cosine-decayed learning rate), warm-started from the current w_k; each step uses the
  closed-form log-likelihood gradient tau Phi^T (n - d) (empirical minus expected feature counts,
  :func:`~npbrs.model.planning.demonstration_log_likelihood`) with the values V and visits d carried from
  the previous step and advanced ``fit_sweeps`` sweeps, so they track the fixed point as w moves (the first
  step starts V at the last sweep's values). A point fit: ``exact_update`` is False.
- ``mode="sample"`` (Bayesian IRL): ``mala_steps`` Metropolis-adjusted Langevin steps on the same log
  posterior with Q from the fixed-length solve, step size mala_step_size^2 / (1 / prior_scale^2 +
  tau_k^2 n_k mean(phi^2)) per mode (a scalar preconditioner set by the number of assigned steps, fixed
  during the update so the kernel is exact): ``exact_update`` is True.
In both modes a mode with no assigned steps is redrawn from p0: its exact conditional, and in map mode a
fresh draw (rather than the MAP w = 0, a uniform policy) keeps unused slots distinct and ready for births.

Proposal for a new mode from a window of steps (weights): w_fit is the same Adam fit started from w = 0
and V = 0 with ``propose_steps`` steps (deterministic, so :meth:`log_proposal` recomputes it exactly);
then w* ~ 0.5 N(w_fit, proposal_scale^2 I) + 0.5 p0, and tau* = ``tau`` (or from its prior). :meth:`fit`
(the fitted start of chains) is that fit for every mode given assignments z, with tau_k = ``tau``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln

from npbrs.model.mdp import TabularMDP, validate_demonstrations_fit, validate_mdp
from npbrs.model.emissions import optim
from npbrs.model.emissions.base import Emission, tree_take
from npbrs.model import variates
from npbrs.model.planning import (
    boltzmann_log_policy,
    demonstration_log_likelihood,
    epsilon_mixture_log_policy,
    soft_value_iteration,
    transitions,
)

__all__ = ["MaxEntIRL", "IRLParams", "IRLData", "default_num_iters"]


class IRLParams(NamedTuple):
    """Parameters of K reward modes; ``values`` and ``log_pi`` are functions of (w, tau), kept as a cache.

    Attributes
    ----------
    w : float (K, F)
        Reward weights (F = S with ``one_hot``).
    tau : float (K,)
        Inverse temperatures.
    values : float (K, S)
        Soft values V_k.
    log_pi : float (K, S, A)
        Boltzmann log-policies log pi_k(a | s) (the mixtures log mix_k(a | s) with epsilon > 0).
    """

    w: jnp.ndarray
    tau: jnp.ndarray
    values: jnp.ndarray
    log_pi: jnp.ndarray


class IRLData(NamedTuple):
    """Demonstrations on a tabular MDP.

    Attributes
    ----------
    state : int32 (N, T)
        State indices (0 at padded steps).
    action : int32 (N, T)
        Actions (0 at padded steps).
    mask : bool (N, T)
        Scored steps.
    """

    state: jnp.ndarray
    action: jnp.ndarray
    mask: jnp.ndarray


def default_num_iters(discount: float, tol: float = 1e-4) -> int:
    """Sweeps that shrink a value error by ``tol``: ceil(log tol / log discount) (1 when discount = 0)."""
    return 1 if discount == 0.0 else max(1, math.ceil(math.log(tol) / math.log(discount)))


def _log_gamma_density(x, shape, rate):
    return shape * jnp.log(rate) - gammaln(shape) + (shape - 1.0) * jnp.log(x) - rate * x


class MaxEntIRL(Emission):
    """Maximum-entropy IRL emission on a tabular MDP (see the module docstring for the model and moves).

    Parameters
    ----------
    mdp : TabularMDP
    discount : float in [0, 1)
    tau : float > 0
        Inverse temperature (the fixed value, or the start and the proposals' fit value when sampled).
    num_iters : int, optional
        Soft value-iteration sweeps from V = 0 defining Q; default :func:`default_num_iters` (discount).
    prior_scale : float > 0
        Standard deviation of the Gaussian prior on every reward weight.
    one_hot : bool
        Use r(s) = w[s] (F = S) instead of the MDP's features.
    mode : "map" or "sample"
    tau_prior : (shape, rate), optional
        Gamma prior of per-mode temperatures; None keeps tau fixed.
    epsilon : float in [0, 1)
        Probability of a uniformly random action (the epsilon-mixture likelihood); 0 is the plain policy.
    fit_steps, fit_sweeps, learning_rate :
        Adam steps of the map fit, value/visit sweeps per step, initial learning rate.
    mala_steps, mala_step_size :
        Langevin steps per update in sample mode and their relative step size.
    propose_steps, proposal_scale :
        Adam steps of the proposal's window fit and the spread of its Gaussian component.
    start_steps : int, optional
        Adam steps of :meth:`fit` (the fitted start's rewards); None: ``propose_steps``.
    propose_learning_rate : float, optional
        Initial learning rate of the proposal's window fit (None: ``learning_rate``). 0.3: a fit from w = 0 in
        ``propose_steps`` steps at the map update's 0.1 stopped far short of the window's MAP, and births of a
        skill that a merged one explained almost as well were refused (docs/results/shared_births.md).
    tau_step : float
        Standard deviation of the log-normal random walk on tau_k.
    """

    name = "irl"
    observes, reads, discount_interval = "actions", "state_index", "[0, 1)"
    update_mode, policy = "option", "boltzmann"
    fits = True

    @classmethod
    def from_dataset(cls, mdp: TabularMDP, dataset, **options) -> "MaxEntIRL":
        """The emission on ``mdp`` for the demonstrations ``dataset`` (the constructor's ``options``). The MDP
        emissions are built this way by the run (:class:`~npbrs.model.emissions.subgoal.Subgoal` takes its
        candidate goals from the dataset); here the dataset is not needed."""
        return cls(mdp, **options)

    def __init__(
        self,
        mdp: TabularMDP,
        discount: float = 0.95,
        tau: float = 1.0,
        num_iters: int | None = None,
        prior_scale: float = 1.0,
        one_hot: bool = False,
        mode: str = "map",
        tau_prior: tuple[float, float] | None = None,
        fit_steps: int = 30,
        fit_sweeps: int = 5,
        learning_rate: float = 0.1,
        mala_steps: int = 3,
        mala_step_size: float = 0.5,
        propose_steps: int = 30,
        proposal_scale: float = 0.5,
        tau_step: float = 0.2,
        epsilon: float = 0.0,
        start_steps: int | None = None,
        propose_learning_rate: float | None = 0.3,
    ):
        eps_ok = isinstance(epsilon, (int, float)) and not isinstance(epsilon, bool) and 0.0 <= epsilon < 1.0
        bad_tau_prior = tau_prior is not None and (len(tau_prior) != 2 or not min(tau_prior) > 0)
        optim.check_options(
            self.name, mode,
            positive=dict(tau=tau, prior_scale=prior_scale, learning_rate=learning_rate,
                          mala_step_size=mala_step_size, proposal_scale=proposal_scale, tau_step=tau_step,
                          propose_learning_rate=(learning_rate if propose_learning_rate is None
                                                 else propose_learning_rate)),
            counts=dict(fit_steps=fit_steps, fit_sweeps=fit_sweeps, mala_steps=mala_steps,
                        propose_steps=propose_steps, num_iters=1 if num_iters is None else num_iters,
                        start_steps=propose_steps if start_steps is None else start_steps),
            conditions=[(0.0 <= discount < 1.0, f"discount must be in [0, 1), got {discount}"),
                        (eps_ok, f"epsilon must be a number in [0, 1), got {epsilon!r}")],
            extra_bad=[f"tau_prior={tau_prior}"] if bad_tau_prior else [])
        mdp = validate_mdp(mdp, source="mdp")
        self.mdp = mdp
        self.discount = float(discount)
        self.tau = float(tau)
        self.num_iters = default_num_iters(discount) if num_iters is None else int(num_iters)
        self.prior_scale = float(prior_scale)
        self.one_hot = bool(one_hot)
        self.mode = mode
        self.exact_update = mode == "sample"
        self.tau_prior = None if tau_prior is None else (float(tau_prior[0]), float(tau_prior[1]))
        self.fit_steps, self.fit_sweeps = int(fit_steps), int(fit_sweeps)
        self.learning_rate = float(learning_rate)
        self.mala_steps, self.mala_step_size = int(mala_steps), float(mala_step_size)
        self.propose_steps, self.proposal_scale = int(propose_steps), float(proposal_scale)
        self.start_steps = self.propose_steps if start_steps is None else int(start_steps)
        self.propose_learning_rate = (self.learning_rate if propose_learning_rate is None
                                      else float(propose_learning_rate))
        self.tau_step = float(tau_step)
        self.epsilon = float(epsilon)
        self._layout = transitions(mdp.next_state, mdp.prob)
        self._features = None if self.one_hot else jax.device_put(np.asarray(mdp.features))
        # mean phi^2 per weight, for the Langevin preconditioner (one-hot: each weight sees ~1/S of the steps)
        self._phi_sq = 1.0 / mdp.num_states if self.one_hot else float(np.mean(mdp.features**2))

    @property
    def num_weights(self) -> int:
        """F: the length of every w_k."""
        return self.mdp.num_states if self.one_hot else self.mdp.num_features

    # --- data -----------------------------------------------------------------------------------
    def prepare(self, dataset) -> IRLData:
        """State indices, actions and the mask of a demonstrations Dataset, validated against the MDP.

        Raises InputError naming the variable when a state or an action is outside the MDP.
        """
        state, action, mask = validate_demonstrations_fit(dataset, self.mdp, source="demonstrations")
        return IRLData(*jax.device_put((np.asarray(state), np.asarray(action), np.asarray(mask))))

    # --- rewards and planning -------------------------------------------------------------------
    def rewards(self, w):
        """r_k(s) = w_k . phi(s) (or w_k[s]): (K, F) -> (K, S)."""
        return w if self.one_hot else w @ self._features.T

    def _grad_w(self, grad_r):
        return grad_r if self.one_hot else grad_r @ self._features

    def params(self, w, tau) -> IRLParams:
        """Parameters of modes with weights w (K, F) and temperatures tau (K,), with their policies."""
        q, v = soft_value_iteration(self.rewards(w), None, None, self.discount, tau[:, None], self.num_iters,
                                    layout=self._layout)
        log_pi = boltzmann_log_policy(q, tau[:, None, None])
        if self.epsilon:  # static: epsilon = 0 keeps the plain policy's computation
            log_pi = epsilon_mixture_log_policy(log_pi, self.epsilon)
        return IRLParams(w, tau, v, log_pi)

    def _counts(self, data, onehot_weights):
        """C_k(s, a) = sum_{n,t} weights[n, t, k] [s_nt = s, a_nt = a] over scored steps: (K, S, A)."""
        num_states, num_actions = self.mdp.num_states, self.mdp.num_actions
        flat = (data.state * num_actions + data.action).reshape(-1)
        weights = jnp.where(data.mask[..., None], onehot_weights, 0.0).reshape(flat.shape[0], -1)
        counts = jnp.zeros((weights.shape[1], num_states * num_actions), weights.dtype)
        return counts.at[:, flat].add(weights.T).reshape(-1, num_states, num_actions)

    def _mode_counts(self, data, z, num_modes):
        return self._counts(data, jax.nn.one_hot(jnp.clip(z, 0, num_modes - 1), num_modes))

    def _demo(self, w, tau, counts, num_iters, v_init=None, d_init=None):
        return demonstration_log_likelihood(self.rewards(w), counts, self._layout, self.discount,
                                            tau[:, None], num_iters, v_init, d_init, self.epsilon)

    def _log_prior_w(self, w):
        return optim.log_normal(w, 0.0, self.prior_scale)

    def _log_post(self, w, tau, counts):
        """log p0(w) + sum C log pi_w and its gradient, from the fixed-length solve: ((K,), (K, F))."""
        demo = self._demo(w, tau, counts, self.num_iters)
        return demo.log_lik + self._log_prior_w(w), self._grad_w(demo.grad) - w / self.prior_scale**2

    # --- point fit and Langevin moves -----------------------------------------------------------
    def _fit(self, w0, tau, counts, v0, num_steps, learning_rate=None):
        """``num_steps`` Adam steps towards the MAP of every mode from w0 (warm V from v0): (K, F). Each
        step advances the values V and visits d ``fit_sweeps`` sweeps from the previous step's."""

        def grad_fn(w, carry):
            demo = self._demo(w, tau, counts, self.fit_sweeps, *carry)
            return self._grad_w(demo.grad) - w / self.prior_scale**2, (demo.values, demo.visits)

        rate = self.learning_rate if learning_rate is None else learning_rate
        return optim.adam_fit(grad_fn, w0, (v0, counts.sum(-1)), rate, num_steps)

    def _mala(self, key, w, tau, counts):
        """``mala_steps`` MALA steps on log p0(w) + sum C log pi_w, independently per mode: (K, F)."""
        h = optim.langevin_step_size(self.mala_step_size, self.prior_scale, tau, counts.sum((1, 2)), self._phi_sq)
        return optim.mala(key, w, lambda w_: self._log_post(w_, tau, counts), h, self.mala_steps)

    def _tau_step(self, key, w, tau, counts):
        """One MH step on log tau_k | w_k, C_k (log-normal random walk), every mode: (K,)."""
        a, b = self.tau_prior
        key_walk, key_accept = jax.random.split(key)
        tau_new = tau * jnp.exp(self.tau_step * jax.random.normal(key_walk, tau.shape, tau.dtype))
        both = self._demo(jnp.concatenate([w, w]), jnp.concatenate([tau, tau_new]),
                          jnp.concatenate([counts, counts]), self.num_iters)
        ll, ll_new = jnp.split(both.log_lik, 2)
        log_ratio = (ll_new - ll + _log_gamma_density(tau_new, a, b) - _log_gamma_density(tau, a, b)
                     + jnp.log(tau_new) - jnp.log(tau))
        accept = jnp.log(jax.random.uniform(key_accept, tau.shape, tau.dtype)) < log_ratio
        return jnp.where(accept, tau_new, tau)

    # --- the base measure p0 --------------------------------------------------------------------
    def _prior_draw(self, key, num_modes):
        key_w, key_tau = jax.random.split(key)
        w = self.prior_scale * jax.random.normal(key_w, (num_modes, self.num_weights))
        if self.tau_prior is None:
            tau = jnp.full((num_modes,), self.tau)
        else:
            a, b = self.tau_prior
            tau = variates.gamma(key_tau, a, (num_modes,)) / b
        return w, tau

    def sample_prior(self, key, num_modes: int) -> IRLParams:
        """w_k ~ N(0, prior_scale^2 I) (and tau_k ~ Gamma(a, b) when sampled), with their policies."""
        return self.params(*self._prior_draw(key, num_modes))

    def log_prior(self, theta: IRLParams) -> jnp.ndarray:
        """log p0(w_k) (+ log Gamma(tau_k; a, b) when tau is sampled): (K,)."""
        lp = self._log_prior_w(theta.w)
        if self.tau_prior is not None:
            lp = lp + _log_gamma_density(theta.tau, *self.tau_prior)
        return lp

    # --- likelihood and updates -----------------------------------------------------------------
    def log_likelihood(self, theta: IRLParams, data: IRLData) -> jnp.ndarray:
        """log pi_k(a_t | s_t) for every step and mode: (N, T, K), 0 at padded steps."""
        num_modes, num_states, num_actions = theta.log_pi.shape
        flat = data.state * num_actions + data.action
        ll = jnp.moveaxis(theta.log_pi.reshape(num_modes, num_states * num_actions)[:, flat], 0, -1)
        return jnp.where(data.mask[..., None], ll, 0.0)

    def update(self, key, theta: IRLParams, data: IRLData, z) -> IRLParams:
        """New w (and tau) of every mode given z (N, T): MAP fit or MALA steps; empty modes from p0. The map
        fits run for the modes with steps only (:func:`optim.by_blocks`): the others take p0 draws."""
        key_w, key_tau, key_prior = jax.random.split(key, 3)
        num_modes = theta.w.shape[0]
        counts = self._mode_counts(data, z, num_modes)
        empty = counts.sum((1, 2)) == 0
        if self.mode == "map":
            fit = lambda w, tau, c, v: self._fit(w, tau, c, v, self.fit_steps)
            w = optim.by_blocks(fit, ~empty, theta.w, theta.w, theta.tau, counts, theta.values)
        else:
            w = self._mala(key_w, theta.w, theta.tau, counts)
        tau = theta.tau if self.tau_prior is None else self._tau_step(key_tau, w, theta.tau, counts)
        w_prior, tau_prior = self._prior_draw(key_prior, num_modes)
        return self.params(jnp.where(empty[:, None], w_prior, w), jnp.where(empty, tau_prior, tau))

    def _window_fits(self, data, weights):
        """The deterministic Adam fits to M windows (M, N, T) at once, from w = 0 and V = 0: (M, F)."""
        return self._fits_from_zero(self._counts(data, jnp.moveaxis(weights, 0, -1)))

    def _fits_from_zero(self, counts, steps=None):
        """Adam steps from w = 0 and V = 0 for the counts (M, S, A) of M modes: (M, F). ``steps`` None: the
        proposals' fit (``propose_steps`` at ``propose_learning_rate``); else ``steps`` at ``learning_rate``."""
        num = counts.shape[0]
        w0 = jnp.zeros((num, self.num_weights), counts.dtype)
        v0 = jnp.zeros((num, self.mdp.num_states), counts.dtype)
        tau = jnp.full((num,), self.tau)
        if steps is None:
            return self._fit(w0, tau, counts, v0, self.propose_steps, self.propose_learning_rate)
        return self._fit(w0, tau, counts, v0, steps)

    def fit(self, data: IRLData, z, num_modes: int) -> IRLParams:
        """The fit from w = 0 (``start_steps`` Adam steps) of every mode given z (N, T), with tau_k = ``tau``:
        the MAP rewards of the fitted start."""
        w = self._fits_from_zero(self._mode_counts(data, z, num_modes), self.start_steps)
        return self.params(w, jnp.full((num_modes,), self.tau, w.dtype))

    def _log_q(self, w, tau, w_fit):
        log_q = optim.mixture_log_density(w, w_fit, self.proposal_scale, self.prior_scale)
        if self.tau_prior is not None:
            log_q = log_q + _log_gamma_density(tau, *self.tau_prior)
        return log_q

    def proposal_context(self, data: IRLData, weights) -> jnp.ndarray:
        """The window fits w_fit of M windows (M, N, T), batched: (M, F)."""
        return self._window_fits(data, weights)

    def _propose_weights(self, key, w_fit):
        key_mix, key_noise, key_prior = jax.random.split(key, 3)
        w_prior, tau = self._prior_draw(key_prior, 1)
        w = optim.mixture_proposal(key_mix, key_noise, w_fit, w_prior[0], self.proposal_scale)
        return w, tau[0], self._log_q(w, tau[0], w_fit)

    def propose_from(self, key, data: IRLData, w_fit) -> tuple[IRLParams, jnp.ndarray]:
        """w* ~ 0.5 N(w_fit, proposal_scale^2 I) + 0.5 p0 (tau* fixed or from its prior)."""
        w, tau, log_q = self._propose_weights(key, w_fit)
        return tree_take(self.params(w[None], tau[None]), 0), log_q

    def propose_batch(self, keys, data: IRLData, w_fit) -> tuple[IRLParams, jnp.ndarray]:
        """:meth:`propose_from` for M windows, with one batched solve for the M policies."""
        w, tau, log_q = jax.vmap(self._propose_weights)(keys, w_fit)
        return self.params(w, tau), log_q

    def _prior_draws(self, keys):
        w, tau = jax.vmap(lambda key: self._prior_draw(key, 1))(keys)
        return w[:, 0], tau[:, 0]

    def sample_prior_batch(self, keys) -> IRLParams:
        """One independent p0 draw per key, with one batched solve for the policies."""
        return self.params(*self._prior_draws(keys))

    def sample_prior_unowned(self, keys) -> IRLParams:
        """The draws of :meth:`sample_prior_batch` without their policies (values and log_pi 0): a dead slot's
        policy is never read before the update of theta solves it again, and the solve is a sweep's cost."""
        w, tau = self._prior_draws(keys)
        S, A = self.mdp.num_states, self.mdp.num_actions
        return IRLParams(w, tau, jnp.zeros((w.shape[0], S), w.dtype), jnp.zeros((w.shape[0], S, A), w.dtype))

    def log_proposal_from(self, theta_k: IRLParams, data: IRLData, w_fit) -> jnp.ndarray:
        """log q(w_k, tau_k | window) of :meth:`propose_from`, given the window's fit."""
        return self._log_q(theta_k.w, theta_k.tau, w_fit)


    def simulate(self, key, theta: IRLParams, z, data: IRLData) -> IRLData:
        """New actions a_t ~ pi_{z_t}(. | s_t) at the data's states (the states are held fixed: the
        emission models actions given states, eq. 3.2); padded steps keep their values."""
        mode = jnp.clip(z, 0, theta.log_pi.shape[0] - 1)
        logits = theta.log_pi[mode, data.state]
        action = jax.random.categorical(key, logits).astype(data.action.dtype)
        return data._replace(action=jnp.where(data.mask, action, data.action))

    # --- reporting ------------------------------------------------------------------------------
    def describe(self, theta: IRLParams) -> dict:
        """The reward weights and temperatures of every mode."""
        return {"w": theta.w, "tau": theta.tau}

    def restore(self, description: dict) -> IRLParams:
        """Parameters (with their policies) from stored weights and temperatures."""
        return self.params(jnp.asarray(description["w"]), jnp.asarray(description["tau"]))
