"""The NumPyro model is the source of truth: every collapsed density and every acceptance ratio the sampler
uses is checked against ``bp_hmm_model`` (through ``numpyro.infer.util.log_density``), with z summed by
enumerating every path and omega integrated numerically, on a tiny AR(1) problem (N=2, T'=4 and 3, K=3)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import xarray as xr
from jax.flatten_util import ravel_pytree
from numpyro import handlers
from numpyro.infer.util import log_density
from scipy import integrate
from scipy.special import gammaln, logsumexp

from npbrs.inference import moves
from npbrs.inference.moves import births, splitmerge
from npbrs.inference.state import BPHMMState, SamplerConfig
from npbrs.model.bp_hmm import (
    HyperPrior,
    SwitchingChain,
    bp_hmm_model,
    log_feature_prior_collapsed,
    log_z_prior_collapsed,
    transition_counts,
)
from npbrs.model import variates
from npbrs.model.emissions.ar_gaussian import ARGaussian, ARParams

K = 3
HYPER = HyperPrior(2.0, 2.0, 2.0, 2.0, 4.0, 1.0)
ALPHA, GAMMA, KAPPA = 1.5, 1.2, 2.0
NUM_DRAWS = 20000
Z_MAX = 4.5


# --- the tiny problem and the model's densities -----------------------------------------------------------


def _emission():
    return ARGaussian(dim=1, order=1, S0=np.eye(1), nu=4.0, col_precision=1.0)


def _data(lengths=(5, 4), seed=0):
    """AR(1), D=1: T' = length - 1 scored steps per sequence (the first frame is only a regressor)."""
    rng = np.random.default_rng(seed)
    state = rng.normal(size=(len(lengths), max(lengths), 1))
    ds = xr.Dataset(
        {"state": (("trajectory", "time", "state_dim"), state), "length": ("trajectory", np.array(lengths))}
    )
    return _emission().prepare(ds)


def _theta():
    """Three distinguishable but overlapping modes, so that no acceptance probability is 0 or 1."""
    return ARParams(A=jnp.array([0.8, 0.0, -0.6]).reshape(K, 1, 1), Sigma=jnp.array([0.6, 1.0, 1.8]).reshape(K, 1, 1))


def _state(F, theta=None, seed=1, N=2):
    rng = np.random.default_rng(seed)
    eta = rng.gamma(GAMMA + KAPPA * np.eye(K), size=(N, K, K))
    return BPHMMState(
        F=jnp.asarray(F, bool), z=jnp.zeros((N, 4), jnp.int32), eta=jnp.asarray(eta),
        theta=_theta() if theta is None else theta, log_omega=jnp.log(jnp.array([0.5, 0.6, 0.4])),
        alpha=jnp.asarray(ALPHA), gamma=jnp.asarray(GAMMA), kappa=jnp.asarray(KAPPA),
    )


def _model_args(em, data, num_modes=K):
    return (em, data, num_modes, HYPER, em.sample_prior(jax.random.key(0), 1))


def _params(state, z):
    flat = jax.vmap(lambda t: ravel_pytree(t)[0])(state.theta)
    return dict(
        alpha=state.alpha, gamma=state.gamma, kappa=state.kappa, omega=jnp.exp(state.log_omega),
        F=state.F.astype(float), eta=state.eta, theta=flat, z=z,
    )


def _all_paths(mask, num_modes=K):
    """Every joint path over the scored steps (padding held at state 0): (M, N, T)."""
    mask = np.asarray(mask)
    per_seq = []
    for m in mask:
        S = int(m.sum())
        p = np.array(list(itertools.product(range(num_modes), repeat=S)), dtype=np.int32)
        per_seq.append(np.concatenate([p, np.zeros((len(p), len(m) - S), np.int32)], 1))
    joint = [np.stack(c) for c in itertools.product(*per_seq)]
    return jnp.asarray(np.stack(joint))


class _Model:
    """log_density of bp_hmm_model, and its log marginal with z summed over every path."""

    def __init__(self, em, data, num_modes=K):
        args = _model_args(em, data, num_modes)
        self.paths = _all_paths(data.mask, num_modes)
        self._ld = jax.jit(lambda params: log_density(bp_hmm_model, args, {}, params)[0])
        self._ld_paths = jax.jit(
            jax.vmap(lambda params, z: log_density(bp_hmm_model, args, {}, {**params, "z": z})[0], (None, 0))
        )

        def sites(params, names):
            _, tr = log_density(bp_hmm_model, args, {}, params)
            return sum(jnp.sum(tr[n]["fn"].log_prob(tr[n]["value"])) for n in names)

        self._sites = jax.jit(sites, static_argnums=1)

    def log_joint(self, state, z):
        return float(self._ld(_params(state, z)))

    def site_log_prob(self, state, names, z=None):
        """Sum of the log densities of the named sample sites."""
        z = jnp.zeros(state.F.shape[:1] + self.paths.shape[2:], jnp.int32) if z is None else z
        return float(self._sites(_params(state, z), tuple(names)))

    def log_marginal_z(self, state):
        """log sum_z p(everything) from the model: z enumerated."""
        params = _params(state, self.paths[0])
        return float(logsumexp(np.asarray(self._ld_paths(params, self.paths))))

    def log_marginal_z_omega(self, state, k):
        """log sum_z int p(everything) d omega_k: z enumerated, omega_k integrated by quadrature.

        With a = alpha / K and omega_k = u^(1/a), the Beta(a, 1) prior is uniform in u, which removes the
        integrable singularity at 0; the model's density is evaluated as it stands and the Jacobian added.
        """
        a = float(state.alpha) / state.F.shape[1]
        ref = self.log_marginal_z(state)

        def integrand(u):
            x = u ** (1.0 / a)
            log_om = state.log_omega.at[k].set(np.log(x))
            val = self.log_marginal_z(state._replace(log_omega=log_om))
            log_jac = -np.log(a) + (1.0 / a - 1.0) * np.log(u)
            return np.exp(val + log_jac - ref)

        value, err = integrate.quad(integrand, 0.0, 1.0, epsabs=0.0, epsrel=1e-11, limit=200)
        assert err < 1e-9 * value
        return ref + np.log(value)


# the AR emission's likelihood and prior and the sequences' marginals, each one compiled program per shape: called
# op by op (as the tests below used to) they compiled a few hundred small programs
_seq_log_marginals = jax.jit(moves.sequence_log_marginals)
_log_lik = jax.jit(lambda theta, data: _emission().log_likelihood(theta, data))
_log_prior = jax.jit(lambda theta: _emission().log_prior(theta))


@pytest.fixture(scope="module")
def tiny():
    em = _emission()
    data = _data()
    return em, data, _Model(em, data)


# --- (a) the switching chain ------------------------------------------------------------------------------


def _hand_chain_log_prob(F, eta, mask, z):
    total = 0.0
    for i in range(F.shape[0]):
        own = np.flatnonzero(F[i])
        if z[i, 0] not in own:
            return -np.inf
        total -= np.log(len(own))
        for t in range(1, int(mask[i].sum())):
            j, k = z[i, t - 1], z[i, t]
            if k not in own:
                return -np.inf
            total += np.log(eta[i, j, k] / eta[i, j, own].sum())
    return total


def test_switching_chain_log_prob_by_hand():
    rng = np.random.default_rng(2)
    F = np.array([[1, 0, 1], [1, 1, 1]], bool)
    eta = rng.gamma(1.0, size=(2, K, K))
    mask = np.array([[True] * 5, [True] * 3 + [False] * 2])
    chain = SwitchingChain(jnp.asarray(F), jnp.asarray(eta), jnp.asarray(mask))
    cases = [
        np.array([[0, 0, 2, 2, 0], [1, 2, 0, 1, 1]]),
        np.array([[2, 0, 2, 0, 2], [0, 0, 0, 2, 1]]),  # padding (last two of row 1) holds anything
        np.array([[0, 1, 2, 2, 0], [1, 2, 0, 1, 1]]),  # visits state 1, not owned by sequence 0
        np.array([[1, 0, 2, 2, 0], [1, 2, 0, 1, 1]]),  # starts in an unowned state
    ]
    for z in cases:
        ref = _hand_chain_log_prob(F, eta, mask, z)
        got = float(chain.log_prob(jnp.asarray(z)))
        if np.isfinite(ref):
            np.testing.assert_allclose(got, ref, rtol=1e-12)
        else:
            assert got == -np.inf


def test_switching_chain_samples_follow_its_log_prob():
    """Frequencies of SwitchingChain.sample paths (per sequence) as z-scores against exp(log_prob)."""
    rng = np.random.default_rng(3)
    F = np.array([[1, 0, 1], [1, 1, 1]], bool)
    eta = rng.gamma(1.0, size=(2, K, K)) + np.eye(K)
    T = 4
    mask = np.ones((2, T), bool)
    chain = SwitchingChain(jnp.asarray(F), jnp.asarray(eta), jnp.asarray(mask))
    keys = jax.random.split(jax.random.key(4), NUM_DRAWS)
    zs = np.asarray(jax.jit(jax.vmap(chain.sample))(keys))
    paths = np.array(list(itertools.product(range(K), repeat=T)))
    index = (zs * K ** np.arange(T - 1, -1, -1)).sum(-1)  # (draws, N)
    for i in range(2):
        p = np.array([np.exp(_hand_chain_log_prob(F[i : i + 1], eta[i : i + 1], mask[i : i + 1], z[None])) for z in paths])
        np.testing.assert_allclose(p.sum(), 1.0, rtol=1e-12)
        counts = np.bincount(index[:, i], minlength=len(paths))
        assert counts[p == 0].sum() == 0
        common = NUM_DRAWS * p >= 20
        cp = np.append(p[common], p[~common].sum())
        cn = np.append(counts[common], counts[~common].sum())
        z = (cn - NUM_DRAWS * cp) / np.sqrt(NUM_DRAWS * cp * (1 - cp) + 1e-300)
        assert np.max(np.abs(z)) < Z_MAX, z


# --- (b) the collapsed feature prior ------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", [0.7, 3.0])
@pytest.mark.parametrize(
    "F",
    [
        [[1, 0, 1, 0], [1, 1, 0, 0], [0, 1, 0, 0]],
        [[1, 1, 1, 1], [1, 0, 0, 0], [1, 0, 0, 1]],
        [[0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]],
    ],
)
def test_feature_prior_is_the_model_integrated_over_omega(F, alpha):
    """log p(F | alpha) = log int prod_k Beta(omega_k; alpha/K, 1) prod_i Bern(f_ik; omega_k) d omega, with
    the two densities taken from the model's ``omega`` and ``F`` sites and each column integrated by quad.

    The integrand factorises over columns, so with omega_ref fixed and g(omega) the sites' log density,
    int exp(g) = exp(sum_k I_k - (K - 1) g(omega_ref)), I_k = log int exp(g(omega_ref with omega_k = x)) dx."""
    F = np.asarray(F, bool)
    N, K4 = F.shape
    em = _emission()
    data = _data(lengths=(3,) * N)
    args = (em, data, K4, HYPER, em.sample_prior(jax.random.key(0), 1))
    theta = em.sample_prior(jax.random.key(1), K4)

    @jax.jit
    def g(omega):
        params = dict(
            alpha=jnp.asarray(alpha), gamma=jnp.asarray(1.0), kappa=jnp.asarray(1.0), omega=omega,
            F=jnp.asarray(F, float), eta=jnp.ones((N, K4, K4)),
            theta=jax.vmap(lambda t: ravel_pytree(t)[0])(theta), z=jnp.zeros(data.mask.shape, jnp.int32),
        )
        _, tr = log_density(bp_hmm_model, args, {}, params)
        return sum(jnp.sum(tr[n]["fn"].log_prob(tr[n]["value"])) for n in ("omega", "F"))

    a = alpha / K4
    ref = jnp.full((K4,), 0.5)
    g_ref = float(g(ref))
    total = -(K4 - 1) * g_ref
    for k in range(K4):

        def integrand(u, k=k):
            log_jac = -np.log(a) + (1.0 / a - 1.0) * np.log(u)
            return np.exp(float(g(ref.at[k].set(u ** (1.0 / a)))) + log_jac - g_ref)

        value, err = integrate.quad(integrand, 0.0, 1.0, epsabs=0.0, epsrel=1e-12, limit=200)
        assert err < 1e-10 * value
        total += g_ref + np.log(value)
    np.testing.assert_allclose(float(log_feature_prior_collapsed(jnp.asarray(F), alpha)), total, rtol=1e-9)


@pytest.mark.parametrize(
    "F",
    [
        [[1, 0, 1, 0], [1, 1, 0, 0], [0, 1, 0, 0]],
        [[1, 1, 1, 1], [1, 0, 0, 0], [1, 0, 0, 1]],
        [[0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]],
    ],
)
def test_alpha_move_targets_the_collapsed_feature_prior(F):
    """The log alpha random walk's target differs between any two alphas exactly as log Ga(alpha) + log alpha
    (the Jacobian) + log p(F | alpha) with omega integrated out (:func:`log_feature_prior_collapsed`, itself
    checked against the model by quadrature above)."""
    from npbrs.inference.moves.conditionals import _alpha_log_target

    F = jnp.asarray(F, bool)
    m = F.sum(0).astype(float)

    def ref(a):
        prior = dist.Gamma(HYPER.alpha_shape, HYPER.alpha_rate).log_prob(a)
        return float(prior + jnp.log(a) + log_feature_prior_collapsed(F, a))

    alphas = [0.3, 1.5, 7.0]
    got = [float(_alpha_log_target(jnp.log(a), HYPER, m, F.shape[0])) for a in alphas]
    want = [ref(a) for a in alphas]
    np.testing.assert_allclose(np.diff(got), np.diff(want), rtol=1e-12, atol=1e-12)


def test_gamma_kappa_move_targets_the_collapsed_switching_prior():
    """The (log gamma, log kappa) random walk's target differs between any two (gamma, kappa) exactly as their
    Gamma priors + the Jacobian log gamma + log kappa + log p(z | F, gamma, kappa) with eta integrated out
    (:func:`log_z_prior_collapsed`, checked above against the Polya urn on every path and against the model's
    chain averaged over eta), on z that visit every owned feature of sequences of different lengths."""
    from npbrs.inference.moves.conditionals import _gamma_kappa_log_target

    F = jnp.array([[1, 0, 1, 1], [1, 1, 0, 0], [0, 0, 0, 1]], bool)
    z = jnp.array([[0, 0, 2, 2, 3, 0, 0, 3], [1, 1, 1, 0, 0, 0, 1, 0], [3, 3, 3, 3, 3, 3, 0, 0]], jnp.int32)
    mask = jnp.array([[1] * 8, [1] * 8, [1] * 6 + [0] * 2], bool)
    Ff = F.astype(float)
    owned = (Ff[:, :, None] * Ff[:, None, :]) > 0
    counts = transition_counts(z, mask, 4)

    def ref(g, k):
        prior = (dist.Gamma(HYPER.gamma_shape, HYPER.gamma_rate).log_prob(g)
                 + dist.Gamma(HYPER.kappa_shape, HYPER.kappa_rate).log_prob(k))
        return float(prior + jnp.log(g) + jnp.log(k) + log_z_prior_collapsed(z, F, mask, g, k))

    points = [(0.4, 1.0), (1.2, 2.0), (3.0, 25.0), (0.05, 0.3)]
    got = [float(_gamma_kappa_log_target(jnp.log(g), jnp.log(k), HYPER, counts, owned, Ff.sum(-1)))
           for g, k in points]
    want = [ref(g, k) for g, k in points]
    assert np.all(np.isfinite(want))
    np.testing.assert_allclose(np.diff(got), np.diff(want), rtol=1e-12, atol=1e-10)


# --- (c) the collapsed switching prior ------------------------------------------------------------------------


def _polya_log_prob(z, F, mask, gamma, kappa):
    """log p(z | F) by the Polya urn: each transition out of j is predicted from the counts so far."""
    total = 0.0
    for i in range(F.shape[0]):
        own = np.flatnonzero(F[i])
        if z[i, 0] not in own:
            return -np.inf
        total -= np.log(len(own))
        n = np.zeros((K, K))
        for t in range(1, int(mask[i].sum())):
            j, k = z[i, t - 1], z[i, t]
            if k not in own:
                return -np.inf
            conc = gamma + kappa * (np.arange(K) == j)
            total += np.log((conc[k] + n[j, k]) / (conc[own].sum() + n[j, own].sum()))
            n[j, k] += 1
    return total


def test_z_prior_sums_to_one_over_all_paths():
    F = jnp.array([[True, True, False]])
    mask = jnp.ones((1, 5), bool)
    paths = jnp.asarray(np.array(list(itertools.product(range(K), repeat=5)))[:, None, :])
    lp = jax.vmap(lambda z: log_z_prior_collapsed(z, F, mask, GAMMA, KAPPA))(paths)
    np.testing.assert_allclose(float(jnp.sum(jnp.exp(lp))), 1.0, rtol=1e-12)
    assert np.all(np.asarray(lp)[np.any(np.asarray(paths) == 2, axis=(1, 2))] == -np.inf)


def test_z_prior_matches_polya_urn_on_every_path():
    F = np.array([[1, 0, 1], [1, 1, 1]], bool)
    mask = np.array([[True] * 4, [True] * 3 + [False]])
    paths = np.asarray(_all_paths(mask))
    got = np.asarray(
        jax.vmap(lambda z: log_z_prior_collapsed(z, jnp.asarray(F), jnp.asarray(mask), GAMMA, KAPPA))(jnp.asarray(paths))
    )
    ref = np.array([_polya_log_prob(z, F, mask, GAMMA, KAPPA) for z in paths])
    finite = np.isfinite(ref)
    assert finite.sum() == 2**4 * 3**3
    np.testing.assert_allclose(got[finite], ref[finite], rtol=1e-11)
    assert np.all(got[~finite] == -np.inf)


def test_z_prior_is_the_model_chain_averaged_over_eta():
    """exp(log_z_prior_collapsed) = E[SwitchingChain(F, eta).prob(z)] with eta drawn from the model's eta site
    given gamma and kappa (Monte Carlo, z-score per path).

    The draws come from the site's own distribution (a Gamma of rate 1 and the site's concentrations) by the
    sweep's exact Gamma sampler (npbrs.model.variates, checked against the CDF in test_variates): JAX's, which
    sampling the site itself uses, takes about 9 s for these 1.8 million variates on this machine."""
    em, data = _emission(), _data()
    args = _model_args(em, data)
    F = jnp.array([[1.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    conditioned = handlers.condition(bp_hmm_model, {"gamma": GAMMA, "kappa": KAPPA, "F": F})
    kinds = []

    def eta_site(key):
        site = handlers.trace(handlers.seed(conditioned, key)).get_trace(*args)["eta"]
        fn = site["fn"]
        while isinstance(fn, (dist.Independent, dist.ExpandedDistribution)):
            fn = fn.base_dist
        kinds.append(type(fn))
        shape = site["value"].shape
        return jnp.broadcast_to(fn.concentration, shape), jnp.broadcast_to(fn.rate, shape)

    conc, rate = jax.jit(eta_site)(jax.random.key(0))
    assert kinds == [dist.Gamma] and np.all(np.asarray(rate) == 1.0), kinds

    def draw_etas(key, num):
        return variates.gamma(key, conc, (num,) + conc.shape)

    paths = [
        np.array([[0, 0, 0, 0], [1, 1, 1, 0]]),
        np.array([[0, 2, 0, 2], [2, 0, 1, 0]]),
        np.array([[2, 2, 0, 0], [0, 1, 2, 0]]),
    ]
    mask = data.mask
    num = 100_000
    etas = jax.jit(draw_etas, static_argnums=1)(jax.random.key(9), num)
    path_probs = jax.jit(jax.vmap(lambda e, z: jnp.exp(SwitchingChain(F.astype(bool), e, mask).log_prob(z)),
                                  in_axes=(0, None)))
    for z in paths:
        z = jnp.asarray(z, jnp.int32)
        probs = np.asarray(path_probs(etas, z))
        exact = float(jnp.exp(log_z_prior_collapsed(z, F.astype(bool), mask, GAMMA, KAPPA)))
        zscore = (probs.mean() - exact) / (probs.std(ddof=1) / np.sqrt(num))
        assert abs(zscore) < Z_MAX, (z, probs.mean(), exact, zscore)


def _eta_conditional_zscores(draw_eta):
    """z-scores of eta | z, F drawn 4,000 times by ``draw_eta`` against the exact conditional: for every owned
    row, pi_j = eta_j / sum_k eta_jk ~ Dir(gamma + kappa [j = k] + n_jk) over the owned k and the row's sum
    C_j ~ Ga(K_i gamma + kappa, 1) (the likelihood of z sees pi only); every unowned entry ~ Ga(gamma +
    kappa [j = k], 1). Transitions are asymmetric (n_01 = 3, n_10 = 0), so transposed counts show."""
    F = jnp.array([[1, 0, 1], [1, 1, 1]], bool)
    z = jnp.array([[0, 2, 0, 2, 0, 2, 2, 0], [0, 1, 1, 2, 0, 1, 0, 1]], jnp.int32)
    mask = jnp.array([[1] * 8, [1] * 6 + [0] * 2], bool)
    num = 4_000
    etas = np.asarray(jax.jit(jax.vmap(lambda k: draw_eta(k, F, z, mask, GAMMA, KAPPA)))(
        jax.random.split(jax.random.key(11), num)))
    counts = np.asarray(transition_counts(z, mask, K))
    Fn = np.asarray(F)
    zs = []
    for i in range(2):
        own = np.flatnonzero(Fn[i])
        for j in range(K):
            conc = GAMMA + KAPPA * (np.arange(K) == j)
            if not Fn[i, j]:
                mean = var = conc  # Ga(conc, 1) entries
                x = etas[:, i, j]
                zs += list((x.mean(0) - mean) / np.sqrt(var / num))
                continue
            a = conc[own] + counts[i, j, own]
            pi = etas[:, i, j, own] / etas[:, i, j, own].sum(-1, keepdims=True)
            mean, var = a / a.sum(), a * (a.sum() - a) / (a.sum() ** 2 * (a.sum() + 1))
            zs += list((pi.mean(0) - mean) / np.sqrt(var / num))
            shape_c = len(own) * GAMMA + KAPPA
            c = etas[:, i, j, own].sum(-1)
            zs.append((c.mean() - shape_c) / np.sqrt(shape_c / num))
            unowned = np.setdiff1d(np.arange(K), own)
            if unowned.size:
                x = etas[:, i, j, unowned]
                zs += list((x.mean(0) - conc[unowned]) / np.sqrt(conc[unowned] / num))
    return np.array(zs)


def test_eta_draws_are_the_exact_conditional_and_the_eta_mutants_are_not():
    """sample_eta draws eta | z, F exactly (means of the normalised rows, their sums and the unowned entries,
    z-scores over 4,000 draws), and the two mutants of the eta update that the Geweke test cannot see
    (tests/geweke_mutations.py: counts transposed, counts ignored) fail the same check."""
    import geweke_mutations as gm
    from npbrs.inference.moves import conditionals

    zs = _eta_conditional_zscores(lambda *a: conditionals.sample_eta(*a))
    assert np.all(np.abs(zs) < Z_MAX), np.round(zs, 2)
    for mutant in (m for m in gm.MUTANTS if m.name.startswith("eta_")):
        with gm.applied(mutant):
            bad = _eta_conditional_zscores(lambda *a: conditionals.sample_eta(*a))
        print(mutant.name, np.round(np.max(np.abs(bad)), 1))
        assert np.max(np.abs(bad)) > Z_MAX, (mutant.name, np.round(bad, 2))


# --- (d) flips: z summed out, omega held ------------------------------------------------------------------


F_START = np.array([[1, 0, 1], [0, 1, 1]], bool)


def test_sequence_marginals_are_the_model_with_z_summed(tiny):
    """sum_i log p(x_i | F_i, eta_i, theta) + the other sites = log sum_z p(everything) from the model."""
    em, data, model = tiny
    for F in (F_START, np.array([[1, 1, 1], [1, 0, 0]], bool)):
        state = _state(F)
        ll = _seq_log_marginals(state.F, state.eta, _log_lik(state.theta, data), data.mask)
        others = model.site_log_prob(state, ["alpha", "gamma", "kappa", "omega", "F", "eta", "theta"])
        np.testing.assert_allclose(float(ll.sum()) + others, model.log_marginal_z(state), rtol=1e-11)


def _all_F(N=2):
    return [np.array(bits, bool).reshape(N, K) for bits in itertools.product([0, 1], repeat=N * K)]


def _flip_index(F):
    return int((F.reshape(-1).astype(int) * 2 ** np.arange(F.size - 1, -1, -1)).sum())


def test_flip_log_ratio_is_the_model_marginal_ratio(tiny):
    """The flip's target part, Delta log p(x_i | f) + log prior odds omega_k / (1 - omega_k), equals the
    difference of the model's log marginals with z summed (every (i, k) from two states)."""
    em, data, model = tiny
    for F in (F_START, np.array([[1, 1, 0], [1, 0, 1]], bool)):
        state = _state(F)
        log_lik = _log_lik(state.theta, data)
        base = model.log_marginal_z(state)
        ll = _seq_log_marginals(state.F, state.eta, log_lik, data.mask)
        omega = np.exp(np.asarray(state.log_omega))
        for i, k in itertools.product(range(2), range(K)):
            Fp = F.copy()
            Fp[i, k] = ~Fp[i, k]
            ref = model.log_marginal_z(state._replace(F=jnp.asarray(Fp)))
            llp = _seq_log_marginals(jnp.asarray(Fp), state.eta, log_lik, data.mask)
            odds = np.log(omega[k] / (1 - omega[k]))
            got = float(llp[i] - ll[i]) + (odds if Fp[i, k] else -odds)
            if Fp[i].any():
                np.testing.assert_allclose(got, ref - base, rtol=1e-10, atol=1e-10)
            else:
                assert ref == -np.inf  # a sequence without features has no density: flip refused


def _exact_flip_scan(dist_F, L, all_F):
    """The distribution of F after one flip_features call: for k = 0..K-1, every row flips f_ik independently
    with probability min(1, exp(L(F') - L(F))) (rows are independent given omega)."""
    for k in range(K):
        new = np.zeros_like(dist_F)
        for s in np.flatnonzero(dist_F):
            F = all_F[s]
            acc = []
            for i in range(F.shape[0]):
                Fp = F.copy()
                Fp[i, k] = ~Fp[i, k]
                d = L[_flip_index(Fp)] - L[s]
                acc.append(min(1.0, np.exp(d)) if np.isfinite(d) else 0.0)
            for flips in itertools.product([False, True], repeat=F.shape[0]):
                Fn = F.copy()
                pr = 1.0
                for i, fl in enumerate(flips):
                    pr *= acc[i] if fl else 1.0 - acc[i]
                    if fl:
                        Fn[i, k] = ~Fn[i, k]
                new[_flip_index(Fn)] += dist_F[s] * pr
        dist_F = new
    return dist_F


FLIP_CALLS = 3


def test_flip_move_transition_frequencies_match_the_model(tiny):
    """Three calls of flip_features from F_START, 20000 times: the frequencies of the final F (64 cells) against
    the exact distribution of the sequential scans over k of Metropolis flips whose acceptance probabilities
    min(1, exp(Delta log sum_z p)) come from the model."""
    em, data, model = tiny
    state = _state(F_START)
    all_F = _all_F()
    L = np.array([model.log_marginal_z(state._replace(F=jnp.asarray(F))) for F in all_F])
    dist_F = np.zeros(len(all_F))
    dist_F[_flip_index(F_START)] = 1.0
    for _ in range(FLIP_CALLS):
        dist_F = _exact_flip_scan(dist_F, L, all_F)
    np.testing.assert_allclose(dist_F.sum(), 1.0, rtol=1e-12)
    assert np.sum(dist_F > 0.01) >= 10 and dist_F.max() < 0.3  # the check has something to see

    log_lik = _log_lik(state.theta, data)

    def calls(key):
        F = state.F
        for c in range(FLIP_CALLS):
            F = moves.flip_features(jax.random.fold_in(key, c), state._replace(F=F), log_lik, data.mask)[0].F
        return F

    keys = jax.random.split(jax.random.key(12), NUM_DRAWS)
    Fs = np.asarray(jax.jit(jax.vmap(calls))(keys))
    counts = np.bincount([_flip_index(F) for F in Fs], minlength=len(all_F))
    assert counts[dist_F == 0].sum() == 0
    common = NUM_DRAWS * dist_F >= 20
    cp = np.append(dist_F[common], dist_F[~common].sum())
    cn = np.append(counts[common], counts[~common].sum())
    keep = cp > 0
    z = (cn[keep] - NUM_DRAWS * cp[keep]) / np.sqrt(NUM_DRAWS * cp[keep] * (1 - cp[keep]))
    assert np.max(np.abs(z)) < Z_MAX, z


# --- birth/death: z and omega_k integrated out --------------------------------------------------------------


F_BIRTH = np.array([[1, 0, 0], [1, 1, 0]], bool)  # slot 2 empty; sequence 0 has no unique feature
THETA_STAR = ARParams(A=jnp.array([[0.3]]), Sigma=jnp.array([[0.8]]))


def _born(state):
    theta = jax.tree.map(lambda x, s: x.at[2].set(s), state.theta, THETA_STAR)
    return state._replace(F=state.F.at[0, 2].set(True), theta=theta)


def test_birth_target_is_the_model_with_omega_integrated(tiny):
    """ll_new - ll_old + log((alpha/K)/N) + log p0(theta*) - log p0(theta_old) equals the difference of the model's
    log marginals with z summed and omega_2 integrated (the birth of slot 2 for sequence 0)."""
    em, data, model = tiny
    state = _state(F_BIRTH)
    born = _born(state)
    ref = model.log_marginal_z_omega(born, 2) - model.log_marginal_z_omega(state, 2)

    ll_old = _seq_log_marginals(state.F, state.eta, _log_lik(state.theta, data), data.mask)
    ll_new = _seq_log_marginals(born.F, born.eta, _log_lik(born.theta, data), data.mask)
    lp0 = _log_prior(born.theta)[2] - _log_prior(state.theta)[2]
    N = 2
    got = float(ll_new.sum() - ll_old.sum() + np.log(ALPHA / K / N) + lp0)
    np.testing.assert_allclose(got, ref, rtol=1e-9)


class _FixedProposal(ARGaussian):
    """The AR emission with a point-mass 'data-driven' proposal theta* of stated log density ``log_q``, which
    makes the acceptance probability of a birth (and of a death) a number the test can compute."""

    def __init__(self, log_q):
        super().__init__(dim=1, order=1, S0=np.eye(1), nu=4.0, col_precision=1.0)
        self.log_q = log_q

    def propose_from(self, key, data, weights):
        return THETA_STAR, jnp.asarray(self.log_q)

    def log_proposal_from(self, theta_k, data, weights):
        return jnp.asarray(self.log_q)


#: one compiled birth/death pass per Hastings function (the mutants of test_birth_frequency_catches_a_broken_count
#: patch it, and need programs of their own); log q*, the state and the data are its arguments, so that every test
#: of one shape shares the program
_BIRTH_PASSES = {}


def _row0_slot2(log_q, state, data, key):
    """f_02 after one birth/death pass of the emission with proposal density ``log_q`` (_FixedProposal), and the
    births tried, for NUM_DRAWS keys."""
    hastings_fn = births._birth_death_log_hastings
    if hastings_fn not in _BIRTH_PASSES:
        def one(kk, state, data, log_q):
            em = _FixedProposal(log_q)
            cfg = SamplerConfig(num_modes=state.F.shape[1], hyper=HYPER, window=(2, 4))
            new, info, _ = moves.birth_death(kk, state, data, em.log_likelihood(state.theta, data), em, cfg, 1.0)
            return new.F[0, 2], info.birth_tried

        _BIRTH_PASSES[hastings_fn] = jax.jit(jax.vmap(one, in_axes=(0, None, None, None)))
    draws = _BIRTH_PASSES[hastings_fn](jax.random.split(key, NUM_DRAWS), state, data, jnp.asarray(log_q, float))
    return jax.tree.map(np.asarray, draws)


def test_birth_and_death_acceptance_frequencies_match_the_model(tiny):
    """Sequence 0 of F_BIRTH must try a birth (no unique feature), into slot 2 (the one empty slot), with
    probability-1 move choices forward; the reverse death is chosen with probability 1/2 and picks slot 2 (its
    one unique feature) with probability 1. So

        log rho_birth = T + log(1/2) + log p0(theta_old) - log q*,
        log rho_death = -T + log q* - log(1/2) - log p0(theta_old),

    with T the model's log marginal ratio (z summed, omega_2 integrated). log q* is chosen to make the exact
    acceptance probabilities 0.4 and 0.3; the move's frequencies must match as z-scores."""
    _, data, model = tiny
    em = _emission()
    state = _state(F_BIRTH)
    born = _born(state)
    target = model.log_marginal_z_omega(born, 2) - model.log_marginal_z_omega(state, 2)
    lp0_old = float(em.log_prior(state.theta)[2])

    p_birth = 0.4
    log_q = target + np.log(0.5) + lp0_old - np.log(p_birth)
    on, tried = _row0_slot2(log_q, state, data, jax.random.key(20))
    assert tried.min() >= 1
    z = (on.mean() - p_birth) / np.sqrt(p_birth * (1 - p_birth) / NUM_DRAWS)
    assert abs(z) < Z_MAX, (on.mean(), p_birth, z)

    p_death = 0.3
    log_q = np.log(p_death) + target + np.log(0.5) + lp0_old
    on, _ = _row0_slot2(log_q, born, data, jax.random.key(21))
    p_off = 0.5 * p_death
    z = ((1 - on.mean()) - p_off) / np.sqrt(p_off * (1 - p_off) / NUM_DRAWS)
    assert abs(z) < Z_MAX, (1 - on.mean(), p_off, z)


K5 = 5
F_COUNTS = np.array([[1, 1, 0, 0, 0], [1, 0, 0, 0, 0]], bool)  # sequence 0: U = 1 unique feature, E = 3 free slots


@pytest.fixture(scope="module")
def counting():
    """K = 5, shorter sequences (T' = 3 and 2, 5^5 paths); sequence 0 owns a shared and a unique feature."""
    em = _emission()
    data = _data(lengths=(4, 3))
    rng = np.random.default_rng(2)
    theta = ARParams(A=jnp.array([0.8, 0.0, -0.6, 0.4, -0.2]).reshape(K5, 1, 1),
                     Sigma=jnp.array([0.6, 1.0, 1.8, 1.3, 0.9]).reshape(K5, 1, 1))
    state = BPHMMState(
        F=jnp.asarray(F_COUNTS), z=jnp.zeros((2, 4), jnp.int32),
        eta=jnp.asarray(rng.gamma(GAMMA + KAPPA * np.eye(K5), size=(2, K5, K5))), theta=theta,
        log_omega=jnp.log(jnp.array([0.5, 0.6, 0.4, 0.3, 0.45])), alpha=jnp.asarray(ALPHA),
        gamma=jnp.asarray(GAMMA), kappa=jnp.asarray(KAPPA),
    )
    born = _born(state)
    model = _Model(em, data, K5)
    target = model.log_marginal_z_omega(born, 2) - model.log_marginal_z_omega(state, 2)
    return em, data, state, born, target


def _counting_z(counting, direction, broken=None):
    """The z-score of the frequency of a birth (f_02 on from F_COUNTS) or of a death (f_02 off from its born
    state) in :func:`test_birth_and_death_acceptance_frequencies_count_unique_features_and_free_slots`, with
    moves.births._birth_death_log_hastings replaced by ``broken(original)`` when given."""
    em, data, state, born, target = counting
    lp0_old = float(em.log_prior(state.theta)[2])
    p_acc = 0.6
    with pytest.MonkeyPatch.context() as mp:
        if broken is not None:
            mp.setattr(births, "_birth_death_log_hastings", broken(births._birth_death_log_hastings))
        if direction == "birth":
            log_q = target + np.log(3 / 2) + lp0_old - np.log(p_acc)
            on, tried = _row0_slot2(log_q, state, data, jax.random.key(22))
            assert tried.min() >= 1
            freq, p = on.mean(), p_acc / 2 / 3
        else:
            log_q = np.log(p_acc) + target + lp0_old - np.log(2 / 3)
            on, _ = _row0_slot2(log_q, born, data, jax.random.key(23))
            freq, p = 1 - on.mean(), p_acc / 2 / 2
    return (freq - p) / np.sqrt(p * (1 - p) / NUM_DRAWS)


def test_birth_and_death_acceptance_frequencies_count_unique_features_and_free_slots(counting):
    """As above with K = 5 and the counting terms away from log 1: sequence 0 of F_COUNTS has U = 1 unique
    feature and E = 3 free slots, so it tries a birth with probability 1/2 and picks slot 2 with 1/3; the reverse
    death (U = 2, E = 2) is chosen with 1/2 and picks slot 2 with 1/2, its reverse birth slot 2 with 1/3. So

        log rho_birth = T + log(3/2) + log p0(theta_old) - log q*,
        log rho_death = -T + log(2/3) + log q* - log p0(theta_old),

    with log q* chosen for acceptance probabilities 0.6 each: f_02 turns on with frequency 0.6 / 6 and off
    with 0.6 / 4."""
    z = [_counting_z(counting, d) for d in ("birth", "death")]
    print("birth, death z:", np.round(z, 2))
    assert np.all(np.abs(z) < Z_MAX), z


def test_birth_frequency_catches_a_broken_count(counting):
    """The exact test has power against the Geweke test's birth mutants (tests/geweke_mutations.py), two of
    which the Geweke test's size cannot see (docs/results/geweke_power.md): with the reverse death's 1/(U + 1)
    as 1/U the birth's acceptance probability rises from 0.6 to 1, with its 1/E left out it falls to 0.2, and
    without the proposal density q* it is another number; each frequency is off by many standard errors."""
    import geweke_mutations as gm

    for name in ("unique_U", "birth_log_E", "birth_q"):
        mutant = next(m for m in gm.MUTANTS if m.name == name)
        z = _counting_z(counting, "birth", mutant.breaks)
        print(name, "birth z:", round(float(z), 1))
        assert abs(z) > 3 * Z_MAX, (name, z)


# --- the collapsed joint of split-merge: theta, eta, omega integrated -------------------------------------


def _log_eta_posterior(eta, F, z, mask, gamma, kappa):
    """log p(eta | z, F): owned rows j of sequence i have eta_j = C pi with C ~ Ga(sum c, 1) and
    pi ~ Dir(c + n) over the owned columns (Jacobian C^-(K_i - 1)); every other entry its Ga(c, 1) prior."""
    total = 0.0
    for i in range(F.shape[0]):
        own = np.flatnonzero(F[i])
        n = np.zeros((K, K))
        for t in range(1, int(mask[i].sum())):
            n[z[i, t - 1], z[i, t]] += 1
        for j in range(K):
            conc = gamma + kappa * (np.arange(K) == j)
            cols = own if F[i, j] else np.array([], int)
            for k in np.setdiff1d(np.arange(K), cols):
                total += (conc[k] - 1) * np.log(eta[i, j, k]) - eta[i, j, k] - gammaln(conc[k])
            if cols.size:
                e, c, a = eta[i, j, cols], conc[cols].sum(), conc[cols] + n[j, cols]
                C = e.sum()
                total += (c - 1) * np.log(C) - C - gammaln(c)
                total += gammaln(a.sum()) - gammaln(a).sum() + np.sum((a - 1) * np.log(e / C))
                total -= (len(cols) - 1) * np.log(C)
    return total


def test_collapsed_log_joint_is_the_model_by_the_candidates_formula(tiny):
    """log p(X, z, F | alpha, gamma, kappa) = log p(everything) - log p(alpha, gamma, kappa)
    - log p(theta | X, z) - log p(eta | z, F) - log p(omega | F), for any (theta, eta, omega): the model's
    joint on the right-hand side, the conditionals written out independently; two draws give the same value."""
    em, data, model = tiny
    F = np.array([[1, 0, 1], [1, 1, 1]], bool)
    z = jnp.array([[0, 2, 2, 0], [1, 1, 0, 0]], jnp.int32)
    mask = np.asarray(data.mask)
    got = float(moves.collapsed_log_joint(jnp.asarray(F), z, data, em, ALPHA, GAMMA, KAPPA))
    stats = em.suff_stats(data, jax.nn.one_hot(z, K))
    for seed in (0, 1):
        key_t, key_e, key_w = jax.random.split(jax.random.key(seed), 3)
        theta = em.sample_prior(key_t, K)
        eta = np.asarray(jax.random.gamma(key_e, 1.5, (2, K, K))) + 0.1
        omega = np.asarray(jax.random.uniform(key_w, (K,), minval=0.1, maxval=0.9))
        state = _state(F, theta=theta)._replace(eta=jnp.asarray(eta), log_omega=jnp.log(jnp.asarray(omega)))
        joint = model.log_joint(state, z) - model.site_log_prob(state, ["alpha", "gamma", "kappa"], z)
        m = F.sum(0)
        log_omega_post = dist.Beta(ALPHA / K + m, 2 - m + 1.0).log_prob(jnp.asarray(omega)).sum()
        ref = (
            joint
            - float(em.log_posterior(theta, stats).sum())
            - _log_eta_posterior(eta, F, np.asarray(z), mask, GAMMA, KAPPA)
            - float(log_omega_post)
        )
        np.testing.assert_allclose(got, ref, rtol=1e-10)


# --- split-merge: detailed balance on every state of a tiny problem ---------------------------------------


def _all_states(num_seq, steps):
    """Every (F, z) with non-empty feature rows and z in the sequence's features: (F (S, N, K), z (S, N, T))."""
    rows = [r for r in itertools.product([False, True], repeat=K) if any(r)]
    Fs, zs = [], []
    for F in itertools.product(rows, repeat=num_seq):
        per_seq = [list(itertools.product(np.flatnonzero(f), repeat=steps)) for f in F]
        for z in itertools.product(*per_seq):
            Fs.append(F)
            zs.append(z)
    return np.array(Fs, bool), np.array(zs, np.int32)


def _split_merge_pairs(num_seq, hastings, num_draws, seed):
    """Draw x ~ pi(F, z) (the collapsed target, exactly, from the enumeration), apply one split-merge
    proposal at each Hastings scale, and count the transitions: per scale (counts (S, S), accepted one-anchor
    splits and merges), then pi (S,) and which draws had one anchor sequence."""
    em = _emission()
    data = _data(lengths=(4,) * num_seq, seed=seed)
    Fs, zs = _all_states(num_seq, 3)
    target = jax.jit(jax.vmap(lambda F, z: moves.collapsed_log_joint(F, z, data, em, ALPHA, GAMMA, KAPPA)))
    log_pi = np.asarray(target(jnp.asarray(Fs), jnp.asarray(zs)))
    assert np.isfinite(log_pi).all()
    pi = np.exp(log_pi - logsumexp(log_pi))
    rng = np.random.default_rng(seed)
    start = rng.choice(len(pi), size=num_draws, p=pi)
    base = _state(Fs[0], N=num_seq)

    def one(key, F, z, h):
        st = base._replace(F=F, z=z)
        same = splitmerge.one_anchor(key, num_seq)
        new, info = moves.split_merge(key, st, data, em, h)
        return new.F, new.z, info.split_accepted, info.merge_accepted, same

    keys = jax.random.split(jax.random.key(seed), num_draws)
    move = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None)))
    code = lambda F, z: [bytes(np.packbits(f)) + bytes(np.asarray(zz, np.uint8)) for f, zz in zip(F, z)]
    index = {c: n for n, c in enumerate(code(Fs, zs))}
    out = []
    for h in hastings:
        F1, z1, sa, ma, same = move(keys, jnp.asarray(Fs[start]), jnp.asarray(zs[start]), jnp.asarray(h))
        end = np.array([index[c] for c in code(np.asarray(F1), np.asarray(z1))])  # every proposal is a valid state
        counts = np.zeros((len(pi), len(pi)))
        np.add.at(counts, (start, end), 1)
        same = np.asarray(same)
        out.append((counts, int(np.sum(sa & same)), int(np.sum(ma & same))))
    return out, pi, same


def _balance_z(counts, min_pairs=10):
    """Aggregate z-score of detailed balance: under pi(a) P(a -> b) = pi(b) P(b -> a) the counts of a -> b and
    b -> a (a != b) are Binomial halves of their sum, so sum (c_ab - c_ba)^2 / (c_ab + c_ba) is chi-square with
    one degree of freedom per pair."""
    off = counts - np.diag(np.diag(counts))
    iu = np.triu_indices_from(off, 1)
    ab, ba = off[iu], off.T[iu]
    n = ab + ba
    keep = n >= min_pairs
    chi2 = np.sum((ab[keep] - ba[keep]) ** 2 / n[keep])
    dof = int(keep.sum())
    return (chi2 - dof) / np.sqrt(2 * dof), dof


@pytest.mark.parametrize("num_seq", [1, 2])
def test_split_merge_satisfies_detailed_balance_with_one_or_two_anchor_sequences(num_seq):
    """Every (F, z) of one sequence (T' = 3, K = 3) or two, enumerated with its collapsed target; pairs of
    (start ~ pi, one split-merge proposal) have symmetric counts and the ends are distributed as pi. With one
    sequence only one-anchor moves exist (before they did, the move never changed anything there), and with
    two they mix with two-anchor moves. The negative control drops the Hastings factors (hastings = 0), and
    the same statistic sees it."""
    ((counts, splits, merges), (bad, _, _)), pi, same = _split_merge_pairs(num_seq, (1.0, 0.0), NUM_DRAWS, num_seq)
    assert splits > 100 and merges > 100, (splits, merges)  # one-anchor moves are made and accepted
    assert same.mean() == pytest.approx(1.0 if num_seq == 1 else splitmerge.ONE_ANCHOR, abs=0.02)
    z, dof = _balance_z(counts)
    print(f"detailed balance: z = {z:.2f} over {dof} pairs; one-anchor splits {splits}, merges {merges}")
    assert dof >= 20 and abs(z) < Z_MAX
    ends = counts.sum(0)
    expected = pi * NUM_DRAWS
    big = expected >= 20
    zs_end = (ends[big] - expected[big]) / np.sqrt(expected[big])
    assert np.max(np.abs(zs_end)) < Z_MAX, np.max(np.abs(zs_end))
    z_bad, _ = _balance_z(bad)
    print(f"without Hastings factors: z = {z_bad:.2f}")
    assert z_bad > 3 * Z_MAX


def _two_regimes(lengths=41, seed=0):
    """Four AR(1) sequences, D = 1: regime A (x' = 0.9 x, noise 0.1) in sequence 0, regime B (x' = -0.9 x,
    noise 1) in sequence 2, and A then B in sequences 1 and 3."""
    rng = np.random.default_rng(seed)
    plans = ["A" * lengths, "A" * (lengths // 2) + "B" * (lengths - lengths // 2), "B" * lengths,
             "A" * (lengths // 2) + "B" * (lengths - lengths // 2)]
    state = np.zeros((4, lengths, 1))
    for i, plan in enumerate(plans):
        x = 1.0
        for t, r in enumerate(plan):
            x = 0.9 * x + 0.1 * rng.normal() if r == "A" else -0.9 * x + rng.normal()
            state[i, t, 0] = x
    ds = xr.Dataset({"state": (("trajectory", "time", "state_dim"), state),
                     "length": ("trajectory", np.full(4, lengths))})
    return _emission().prepare(ds)


@pytest.mark.parametrize("mix", [0.1, 0.0], ids=["uniform-share", "without"])
def test_a_merge_of_features_with_disjoint_owners_is_scored_by_a_bounded_allocation(mix, monkeypatch):
    """Feature 0 holds sequences 0 and 1, feature 1 sequences 2 and 3 (each sequence one feature throughout).
    Their merge is scored by the allocation regenerating that state: the anchors (0 and 2) are forced, and the
    two other owners must each pick the option the state holds ([10], [01]), whose steps then have one path.
    With the uniform share each pick costs at most log(ALLOC_MIX / 3), so the whole at most 2 log(ALLOC_MIX / 3)
    (6.8 nats); without it (the sampler before 2026-12-25) the option [11], which puts each of sequence 1's and
    3's steps with the closer of the anchors' fits, makes the state's own option improbable by far more."""
    monkeypatch.setattr(splitmerge, "ALLOC_MIX", mix)
    data = _two_regimes()
    em = _emission()
    N, T = data.mask.shape
    F = np.zeros((N, 4), bool)
    F[[0, 1], 0] = F[[2, 3], 1] = True
    z = np.where(np.arange(N)[:, None] < 2, 0, 1).repeat(T, 1).astype(np.int32)
    F_m = F.copy()
    F_m[:, 0], F_m[:, 1] = True, False
    log_q, F_back, z_back = splitmerge._allocate(
        jax.random.key(0), jnp.asarray(F_m), jnp.zeros((N, T), jnp.int32), 0, 1, jnp.array([0, 2, 1, 3]),
        jnp.asarray(False), False, jnp.asarray(F), jnp.asarray(z), data, em, GAMMA, KAPPA)
    assert np.array_equal(np.asarray(F_back), F) and np.array_equal(np.asarray(z_back), z)
    bound = 2 * np.log(0.1 / 3.0)  # the bound at the default share, ALLOC_MIX = 0.1
    print(f"log q of the regenerating allocation: {float(log_q):.1f} (mix {mix})")
    if mix > 0:
        assert bound - 1e-9 <= float(log_q) <= 0.0
    else:
        assert float(log_q) < bound - 20.0  # the pathology the uniform share removes
