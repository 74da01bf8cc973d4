r"""Vector autoregressive Gaussian emission with a matrix-normal inverse-Wishart prior.

Mode k generates :math:`y_t = A_k \bar y_t + e_t`, :math:`e_t \sim N(0, \Sigma_k)`, where
:math:`\bar y_t = [y_{t-1}; \dots; y_{t-r}]` stacks the r previous frames (the first r frames of a sequence
are only regressors). Prior (Fox et al. 2009/2014, with the reference implementation's defaults):

.. math::
    \Sigma_k \sim \mathrm{IW}(\nu, S_0),\qquad A_k \mid \Sigma_k \sim \mathcal{MN}(M, \Sigma_k, K^{-1}),

with M = 0, column precision K = 0.5 I, :math:`\nu = D + 2` and :math:`S_0` = 0.5 times the empirical
covariance of the first differences of all sequences (:meth:`ARGaussian.from_dataset`). With sufficient
statistics :math:`S_{\bar y\bar y} = \sum \bar y\bar y^\top`, :math:`S_{y\bar y} = \sum y\bar y^\top`,
:math:`S_{yy} = \sum yy^\top`, n, the posterior is MNIW with :math:`S'_{\bar y\bar y} = S_{\bar y\bar y} + K`,
:math:`M' = (S_{y\bar y} + MK) S'^{-1}_{\bar y\bar y}`, :math:`\nu' = \nu + n` and
:math:`S' = S_0 + S_{yy} + MKM^\top - M' S'_{\bar y\bar y} M'^\top`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import multigammaln

from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions.base import Emission
from npbrs.model import variates

__all__ = ["ARGaussian", "ARParams", "ARData", "ARStats"]

_LOG_PI = float(np.log(np.pi))
_LOG_2PI = float(np.log(2 * np.pi))


class ARParams(NamedTuple):
    """A: (K, D, D*r) dynamics matrices; Sigma: (K, D, D) noise covariances."""

    A: jnp.ndarray
    Sigma: jnp.ndarray


class ARData(NamedTuple):
    """Y: (N, T', D) targets; X: (N, T', D*r) regressors; mask: (N, T') scored steps."""

    Y: jnp.ndarray
    X: jnp.ndarray
    mask: jnp.ndarray


class ARStats(NamedTuple):
    """Per-mode sufficient statistics: Sxx (K, P, P), Syx (K, D, P), Syy (K, D, D), n (K,)."""

    Sxx: jnp.ndarray
    Syx: jnp.ndarray
    Syy: jnp.ndarray
    n: jnp.ndarray


def _logdet_pd(M):
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(jnp.linalg.cholesky(M), axis1=-2, axis2=-1)), -1)


def _sym(M):
    return 0.5 * (M + jnp.swapaxes(M, -1, -2))


class ARGaussian(Emission):
    """AR(r) Gaussian emission with an MNIW prior.

    Parameters
    ----------
    dim : int, D
    order : int, r >= 1
    S0 : (D, D) inverse-Wishart scale
    nu : float, inverse-Wishart degrees of freedom, > D + 1 so that the prior mean of Sigma exists (default D + 2)
    col_precision : float, K = col_precision * I (default 0.5)
    """

    name = "ar"
    policy = "empirical"
    exact_update = True
    conjugate = True

    def __init__(self, dim: int, order: int = 1, S0=None, nu: float | None = None, col_precision: float = 0.5):
        if order < 1:
            raise InputError(f"AR order must be >= 1, got {order}")
        self.dim = int(dim)
        self.order = int(order)
        self.time_offset = self.order
        self.P = self.dim * self.order
        self.S0 = np.eye(self.dim) if S0 is None else np.asarray(S0, dtype=float)
        self.nu = float(self.dim + 2 if nu is None else nu)
        if not self.nu > self.dim + 1:  # also refuses NaN
            # the posterior mean of Sigma, S_n / (nu_n - D - 1), which split-merge allocates with, needs it: at
            # or below, a mode with no data has no mean, and every split was refused without a word
            raise ConfigError(f"ar emission: nu (the inverse-Wishart degrees of freedom) must be greater than "
                              f"D + 1 = {self.dim + 1} for {self.dim}-dimensional states, got {nu}")
        self.K0 = col_precision * np.eye(self.P)
        self.M0 = np.zeros((self.dim, self.P))
        if self.S0.shape != (self.dim, self.dim):
            raise InputError(f"S0 must have shape ({self.dim}, {self.dim}), got {self.S0.shape}")
        self._S0_device = jnp.asarray(self.S0, jnp.result_type(float))

    @classmethod
    def from_dataset(cls, dataset, order: int = 1, scale: float = 0.5, **kwargs) -> "ARGaussian":
        """The reference prior for a Dataset with a ``state`` variable: S0 = scale * cov(first differences)."""
        state, lengths = _state_and_lengths(dataset, order)
        diffs = [np.diff(state[i, : lengths[i]], axis=0) for i in range(state.shape[0])]
        d = np.concatenate(diffs, 0)
        cov = np.atleast_2d(np.cov(d, rowvar=False)) if d.shape[0] >= 2 else np.zeros((d.shape[1],) * 2)
        if not np.isfinite(cov).all() or not np.trace(cov) > 0:
            raise InputError("variable 'state' does not vary from step to step (the covariance of its first "
                             "differences is zero or undefined), so the AR prior's scale cannot be set; "
                             "give data that move, or the prior scale S0 explicitly")
        cov = cov + 1e-8 * np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        return cls(dim=state.shape[-1], order=order, S0=scale * cov, **kwargs)

    # --- data -------------------------------------------------------------------------------------
    def prepare(self, dataset) -> ARData:
        state, lengths = _state_and_lengths(dataset, self.order)
        if state.shape[-1] != self.dim:
            raise InputError(f"variable 'state' has {state.shape[-1]} columns but the emission expects {self.dim}")
        r = self.order
        N, T, D = state.shape
        Y = state[:, r:]
        X = np.concatenate([state[:, r - l - 1 : T - l - 1] for l in range(r)], axis=-1)
        mask = np.arange(T - r)[None, :] < (lengths[:, None] - r)
        Y = np.where(mask[..., None], Y, 0.0)
        X = np.where(mask[..., None], X, 0.0)
        return ARData(*jax.device_put((Y, X, mask)))  # device_put: jnp.asarray compiles a program per shape

    # --- prior ------------------------------------------------------------------------------------
    def _prior_natural(self, dtype):
        # S0 is data-dependent: as a device array it reaches XLA as an argument, not as a literal, so data
        # sets of one shape share one compiled sweep (and one persistent-cache entry)
        S0 = self._S0_device if self._S0_device.dtype == dtype else jnp.asarray(self.S0, dtype)
        return (jnp.asarray(self.M0, dtype), jnp.asarray(self.K0, dtype), jnp.asarray(self.nu, dtype), S0)

    def sample_prior(self, key, num_modes: int) -> ARParams:
        M, K, nu, S = self._prior_natural(jnp.result_type(float))
        b = lambda x: jnp.broadcast_to(x, (num_modes,) + jnp.shape(x))
        return _sample_mniw(key, b(M), b(K), b(nu), b(S))

    def log_prior(self, theta: ARParams) -> jnp.ndarray:
        M, K, nu, S = self._prior_natural(theta.A.dtype)
        return _log_mniw(theta.A, theta.Sigma, M, K, nu, S)

    # --- likelihood -------------------------------------------------------------------------------
    def log_likelihood(self, theta: ARParams, data: ARData) -> jnp.ndarray:
        L = jnp.linalg.cholesky(theta.Sigma)  # (K, D, D)
        pred = jnp.einsum("kdp,ntp->ntkd", theta.A, data.X)
        resid = data.Y[:, :, None, :] - pred  # (N, T, K, D)
        L_inv = jax.scipy.linalg.solve_triangular(L, jnp.broadcast_to(jnp.eye(self.dim, dtype=L.dtype), L.shape),
                                                  lower=True)
        quad = jnp.sum(jnp.einsum("kde,ntke->ntkd", L_inv, resid) ** 2, -1)
        logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), -1)
        ll = -0.5 * (self.dim * _LOG_2PI + logdet[None, None, :] + quad)
        return jnp.where(data.mask[..., None], ll, 0.0)

    # --- conjugate machinery ------------------------------------------------------------------------
    def suff_stats(self, data: ARData, weights) -> ARStats:
        w = weights * data.mask[..., None]
        Sxx = jnp.einsum("ntk,ntp,ntq->kpq", w, data.X, data.X)
        Syx = jnp.einsum("ntk,ntd,ntp->kdp", w, data.Y, data.X)
        Syy = jnp.einsum("ntk,ntd,nte->kde", w, data.Y, data.Y)
        return ARStats(Sxx, Syx, Syy, w.sum((0, 1)))

    def _posterior(self, stats: ARStats):
        M0, K0, nu0, S0 = self._prior_natural(stats.Sxx.dtype)
        Sxx = stats.Sxx + K0
        Syx = stats.Syx + M0 @ K0
        Syy = stats.Syy + M0 @ K0 @ M0.T
        Mn = jnp.linalg.solve(Sxx, jnp.swapaxes(Syx, -1, -2))
        Mn = jnp.swapaxes(Mn, -1, -2)  # Syx Sxx^{-1}
        Sn = _sym(S0 + Syy - Mn @ jnp.swapaxes(Syx, -1, -2))
        return Mn, Sxx, nu0 + stats.n, Sn

    def log_marginal(self, stats: ARStats) -> jnp.ndarray:
        _, K0, nu0, S0 = self._prior_natural(stats.Sxx.dtype)
        Mn, Kn, nun, Sn = self._posterior(stats)
        D = self.dim
        return (
            -0.5 * stats.n * D * _LOG_PI
            + 0.5 * D * (_logdet_pd(K0) - _logdet_pd(Kn))
            + 0.5 * nu0 * _logdet_pd(S0)
            - 0.5 * nun * _logdet_pd(Sn)
            + multigammaln(0.5 * nun, D)
            - multigammaln(0.5 * nu0, D)
        )

    def point_estimate(self, stats: ARStats) -> ARParams:
        Mn, _, nun, Sn = self._posterior(stats)
        return ARParams(Mn, Sn / (nun - self.dim - 1)[..., None, None])

    def log_posterior(self, theta: ARParams, stats: ARStats) -> jnp.ndarray:
        """log p(theta_k | data of mode k) per mode, the MNIW posterior density."""
        Mn, Kn, nun, Sn = self._posterior(stats)
        return _log_mniw(theta.A, theta.Sigma, Mn, Kn, nun, Sn)

    def update(self, key, theta: ARParams, data: ARData, z) -> ARParams:
        K = theta.A.shape[0]
        stats = self.suff_stats(data, jax.nn.one_hot(z, K, dtype=data.Y.dtype))
        Mn, Kn, nun, Sn = self._posterior(stats)
        return _sample_mniw(key, Mn, Kn, nun, Sn)

    # --- proposals for new modes --------------------------------------------------------------------
    def _window_stats(self, data, weights):
        return self.suff_stats(data, weights[..., None].astype(data.Y.dtype))

    def propose_from(self, key, data: ARData, weights):
        """theta* from the 50/50 mixture of p0 and the MNIW posterior given the window's steps (the context
        is the window's weights (N, T))."""
        k_mix, k_draw = jax.random.split(key)
        stats = self._window_stats(data, weights)
        post = self._posterior(stats)
        prior = self._prior_natural(stats.Sxx.dtype)
        use_post = jax.random.bernoulli(k_mix, 0.5)
        # one draw from the chosen component (one sampler call site keeps compilation short)
        params = [jnp.where(use_post, b[0], a) for a, b in zip(prior, post)]
        one = _sample_mniw(k_draw, *(x[None] for x in params))
        theta = jax.tree.map(lambda x: x[0], one)
        return theta, self.log_proposal_from(theta, data, weights)

    def log_proposal_from(self, theta_k: ARParams, data: ARData, weights):
        """log (0.5 p0(theta_k) + 0.5 p(theta_k | window's steps))."""
        stats = self._window_stats(data, weights)
        one = jax.tree.map(lambda x: x[None], theta_k)
        lp = self.log_prior(one)[0]
        lq = self.log_posterior(one, stats)[0]
        return jnp.logaddexp(lp, lq) + jnp.log(0.5)

    # --- simulation ---------------------------------------------------------------------------------
    def simulate(self, key, theta: ARParams, z, data: ARData) -> ARData:
        """New targets given modes: y_t = A_{z_t} ybar_t + e_t, regressors rebuilt from the new targets;
        the first r frames (the initial regressors) are kept."""
        N, T, D = data.Y.shape
        L = jnp.linalg.cholesky(theta.Sigma)
        noise = jax.random.normal(key, (N, T, D), data.Y.dtype)

        def seq(x0, zs, eps):
            def step(x, inp):
                k, e = inp
                y = theta.A[k] @ x + L[k] @ e
                x_next = jnp.concatenate([y, x[:-D]]) if self.order > 1 else y
                return x_next, (y, x)

            _, (ys, xs) = jax.lax.scan(step, x0, (zs, eps))
            return ys, xs

        Y, X = jax.vmap(seq)(data.X[:, 0], z, noise)
        m = data.mask[..., None]
        return ARData(jnp.where(m, Y, 0.0), jnp.where(m, X, 0.0), data.mask)

    def restore(self, description: dict) -> ARParams:
        return ARParams(jnp.asarray(description["A"]), jnp.asarray(description["Sigma"]))


def _state_and_lengths(dataset, order):
    if "state" not in dataset:
        raise InputError("the ar emission needs a continuous variable 'state' (trajectory, time, state_dim)")
    state = np.asarray(dataset["state"].values, dtype=float)
    if state.ndim != 3:
        raise InputError(f"variable 'state' must have dims (trajectory, time, state_dim), got shape {state.shape}")
    lengths = np.asarray(dataset["length"].values, dtype=int)
    short = np.flatnonzero(lengths <= order)
    if short.size:
        raise InputError(
            f"trajectory {int(short[0])} has {int(lengths[short[0]])} steps; an AR({order}) model needs at least {order + 1}"
        )
    return state, lengths


def _wishart_chol(key, nu, scale_chol):
    """Lower Cholesky factor of a Wishart(nu, L L^T) draw by the Bartlett decomposition (batched)."""
    D = scale_chol.shape[-1]
    k_chi, k_norm = jax.random.split(key)
    batch = scale_chol.shape[:-2]
    df = nu[..., None] - jnp.arange(D, dtype=scale_chol.dtype)
    chi2 = 2.0 * variates.gamma(k_chi, 0.5 * df, dtype=scale_chol.dtype)
    normals = jax.random.normal(k_norm, batch + (D, D), scale_chol.dtype)
    B = jnp.tril(normals, -1) + jnp.sqrt(chi2)[..., None] * jnp.eye(D, dtype=scale_chol.dtype)
    return scale_chol @ B


def _sample_mniw(key, M, K, nu, S):
    r"""Draw (A, Sigma) from MNIW(M, K, nu, S): Sigma ~ IW(nu, S), A | Sigma ~ MN(M, Sigma, K^{-1}).

    Sigma^{-1} ~ Wishart(nu, S^{-1}) by Bartlett; A = M + chol(Sigma) G chol(K^{-1})^T.
    """
    k_w, k_a = jax.random.split(key)
    S_inv = jnp.linalg.inv(S)
    Lw = _wishart_chol(k_w, nu, jnp.linalg.cholesky(_sym(S_inv)))
    precision = Lw @ jnp.swapaxes(Lw, -1, -2)
    Sigma = _sym(jnp.linalg.inv(precision))
    Ls = jnp.linalg.cholesky(Sigma)
    Lk = jnp.linalg.cholesky(_sym(jnp.linalg.inv(K)))
    G = jax.random.normal(k_a, M.shape, M.dtype)
    A = M + Ls @ G @ jnp.swapaxes(Lk, -1, -2)
    return ARParams(A, Sigma)


def _log_mniw(A, Sigma, M, K, nu, S):
    """log MNIW density of (A, Sigma), batched over leading axes."""
    D, P = A.shape[-2], A.shape[-1]
    Ls = jnp.linalg.cholesky(Sigma)
    logdet_sigma = 2.0 * jnp.sum(jnp.log(jnp.diagonal(Ls, axis1=-2, axis2=-1)), -1)
    Sigma_inv = jnp.linalg.inv(Sigma)
    R = A - M
    quad_mn = jnp.trace(K @ jnp.swapaxes(R, -1, -2) @ Sigma_inv @ R, axis1=-2, axis2=-1)
    log_mn = -0.5 * D * P * _LOG_2PI + 0.5 * D * _logdet_pd(K) - 0.5 * P * logdet_sigma - 0.5 * quad_mn
    log_iw = (
        0.5 * nu * _logdet_pd(S)
        - 0.5 * nu * D * np.log(2.0)
        - multigammaln(0.5 * nu, D)
        - 0.5 * (nu + D + 1) * logdet_sigma
        - 0.5 * jnp.trace(S @ Sigma_inv, axis1=-2, axis2=-1)
    )
    return log_mn + log_iw
