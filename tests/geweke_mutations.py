"""The Geweke test's problems and its mutants: samplers with one term of one move broken, for
tests/test_geweke.py and benchmarks/geweke_power.py (which tabulates the test's power against each).

A mutant replaces one function of a module of :mod:`npbrs.inference.moves` (the module that defines it,
where the moves look it up) by a wrapper of the original that breaks one term, inside :func:`applied` (a
``pytest.MonkeyPatch`` context). The sweep looks these functions up when it is traced, and the compiled chain
is cached per sampler object, so every mutant needs a sampler of its own (:func:`problem` makes a fresh one),
traced while the patch is in place; ``hastings = 0`` is the one mutant that is an argument of the compiled
chain.
"""

from __future__ import annotations

import contextlib
import importlib
from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from npbrs.inference import record
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig
from npbrs.model.bp_hmm import HyperPrior
from npbrs.model.emissions.ar_gaussian import ARGaussian

__all__ = ["DEFAULT_MOVES", "MOVES", "MUTANTS", "Mutant", "applied", "problem", "target"]

# the moves whose acceptance the Geweke configuration must exercise: every move the record counts
MOVES = record.MOVES


def problem(dim=1, num_modes=4, alpha_prior=(2.0, 2.0), optin="", min_duration=1):
    """(sampler, data) of the Geweke test: N = 3 sequences of 7, 7 and 5 frames (AR(1), D = ``dim``), K =
    ``num_modes``, alpha ~ Ga(``alpha_prior``), every move of the default sweep on, one split-merge proposal and five
    (gamma, kappa) steps a sweep; ``optin`` "shared" adds the opt-in shared birth/death, "window_splits" puts the
    opt-in window split-merge in place of split-merge (one proposal a sweep), "duration" a minimum duration of 3
    steps (npbrs.model.durations; or any ``min_duration``). A new sampler every call. (K = 6 with alpha ~ Ga(6, 2) makes births from a sequence that already has unique
    features common, where the counting terms of birth/death matter most.)"""
    rng = np.random.default_rng(0)
    ds = xr.Dataset({
        "state": (("trajectory", "time", "state_dim"), rng.normal(size=(3, 7, dim))),
        "length": ("trajectory", [7, 7, 5]),
    })
    em = ARGaussian(dim=dim, order=1, S0=np.eye(dim), nu=dim + 3.0, col_precision=1.0)
    cfg = SamplerConfig(
        num_modes=num_modes, hyper=HyperPrior(*alpha_prior, 2.0, 2.0, 4.0, 1.0), window=(2, 4), num_split_merge=1,
        shared=optin == "shared", window_splits=optin == "window_splits", num_shared=1, hyper_steps=5, hyper_step_size=0.5, init_alpha=1.0, init_gamma=1.0, init_kappa=4.0,
        min_duration=3 if optin == "duration" else min_duration,
    )
    sampler = BPHMMSampler(em, cfg)
    assert cfg.flips and cfg.birth_death and cfg.split_merge and cfg.sample_hypers and em.conjugate
    assert sampler.shared_moves == (optin == "shared") and cfg.window_splits == (optin == "window_splits")
    return sampler, em.prepare(ds)


#: the moves the default sweep runs (the shared birth/death is opt-in: a Geweke configuration of its own)
DEFAULT_MOVES = tuple(m for m in MOVES if not m.startswith("shared_"))


class Mutant(NamedTuple):
    """name: a short label; what: the broken term in words; attr: the function it replaces, as
    ``module.function`` under :mod:`npbrs.inference.moves` (None: the mutant is ``hastings``); breaks: the
    original function -> its broken wrapper; hastings: the Hastings scale it runs with; optin: the opt-in move
    of its problem (:func:`problem`), "" for the default sweep."""

    name: str
    what: str
    attr: str | None
    breaks: Callable | None
    hastings: float = 1.0
    optin: str = ""


def _unique_off_by_one(f):
    # the reverse death of a birth picks among U unique features instead of U + 1
    def broken(birth, U, E, *rest):
        fix = jnp.log(U + 1.0) - jnp.log(jnp.maximum(U, 1).astype(jnp.result_type(float)))
        return f(birth, U, E, *rest) + jnp.where(birth, fix, 0.0)

    return broken


def _birth_slot_dropped(f):
    # a birth's choice of slot (1/E) and its death's reverse (1/(E + 1)) left out of the ratio
    def broken(birth, U, E, *rest):
        Ef = E.astype(jnp.result_type(float))
        return f(birth, U, E, *rest) - jnp.where(birth, jnp.log(jnp.maximum(Ef, 1.0)), -jnp.log(Ef + 1.0))

    return broken


def _birth_density_dropped(f):
    # the data-driven proposal's density q(theta*) left out of births and deaths
    def broken(birth, U, E, log_q_star, log_q_old, lp0_new, lp0_old):
        return f(birth, U, E, 0.0 * log_q_star, 0.0 * log_q_old, lp0_new, lp0_old)

    return broken


def _partner_dropped(f):
    # the split-merge partner choice treated as symmetric: q(k_j) of the reverse move taken equal to the forward
    def broken(is_split, log_sel_fwd, log_sel_rev, *rest):
        return f(is_split, log_sel_fwd, log_sel_fwd, *rest)

    return broken


def _split_slot_dropped(f):
    # a split's choice of free slot (1/E) and a merge's reverse (1/(E + 1)) left out
    def broken(is_split, log_sel_fwd, log_sel_rev, log_q_alloc, E, *rest):
        Ef = E.astype(jnp.result_type(float))
        drop = jnp.where(is_split, jnp.log(jnp.maximum(Ef, 1.0)), -jnp.log(Ef + 1.0))
        return f(is_split, log_sel_fwd, log_sel_rev, log_q_alloc, E, *rest) - drop

    return broken


def _jacobian_dropped(f):
    # the random walk on (log gamma, log kappa) without the Jacobian log gamma + log kappa
    def broken(lg, lk, *rest):
        return f(lg, lk, *rest) - lg - lk

    return broken


def _alpha_jacobian_dropped(f):
    # the random walk on log alpha without the Jacobian log alpha
    def broken(la, *rest):
        return f(la, *rest) - la

    return broken


def _eta_transposed(f):
    # eta_i | z, F with the transition counts transposed (n_kj for n_jk): z and its mask read backwards
    def broken(key, F, z, mask, gamma, kappa, *rest):
        return f(key, F, z[:, ::-1], mask[:, ::-1], gamma, kappa, *rest)

    return broken


def _eta_prior(f):
    # eta_i | F without the transition counts: a draw from the prior, as if z had no transitions
    def broken(key, F, z, mask, gamma, kappa, *rest):
        return f(key, F, z, jnp.zeros_like(mask), gamma, kappa, *rest)

    return broken


def _marginals_markov(f):
    """sequence_log_marginals(F, eta, log_lik, mask, min_duration) without its minimum duration."""
    def broken(F, eta, log_lik, mask, min_duration=1):
        return f(F, eta, log_lik, mask)

    return broken


def _path_markov(f):
    """path_log_joint(init, trans, log_lik, z, mask, min_duration) without its minimum duration: the path's
    density under the plain Markov chain (pi at the forced steps too)."""
    def broken(init, trans, log_lik, z, mask, min_duration=1):
        return f(init, trans, log_lik, z, mask)

    return broken


def _counts_markov(f):
    """transition_counts(z, mask, K, min_duration) without its minimum duration: every scored transition."""
    def broken(z, mask, num_modes, min_duration=1):
        return f(z, mask, num_modes)

    return broken


def _owner_set_dropped(f):
    """The owner set's proposal probability P(S) missing from a shared birth's (and death's) ratio."""
    def broken(birth, D, E, log_q_star, log_q_old, log_p_set, lp0_new, lp0_old):
        return f(birth, D, E, log_q_star, log_q_old, 0.0 * log_p_set, lp0_new, lp0_old)

    return broken


def _shared_slot_dropped(f):
    """The free-slot choice 1/E (a death's reverse 1/(E + 1)) missing from the shared move's ratio."""
    def broken(birth, D, E, *rest):
        Ef = E.astype(jnp.result_type(float))
        return f(birth, D, E, *rest) + jnp.where(birth, jnp.log(jnp.maximum(Ef, 1.0)), -jnp.log(Ef + 1.0))

    return broken


def _window_alloc_dropped(f):
    """The owners' option probabilities missing from the window split-merge's ratio."""
    def broken(split, D, E, log_q_fwd, log_q_rev, log_alloc):
        return f(split, D, E, log_q_fwd, log_q_rev, 0.0 * log_alloc)

    return broken


def _window_pair_dropped(f):
    """The ordered pair's choice 1/(D (D - 1)) (a split's reverse 1/((D + 1) D)) missing."""
    def broken(split, D, E, *rest):
        Df = D.astype(jnp.result_type(float))
        pair = jnp.where(split, -jnp.log(jnp.maximum((Df + 1.0) * Df, 1.0)), jnp.log(jnp.maximum(Df * (Df - 1.0), 1.0)))
        return f(split, D, E, *rest) + pair

    return broken


MUTANTS = (
    Mutant("no_hastings", "births, deaths, splits and merges without their proposal ratios (hastings = 0)",
           None, None, 0.0),
    Mutant("unique_U", "birth: the reverse death's 1/(U + 1) as 1/U", "births._birth_death_log_hastings",
           _unique_off_by_one),
    Mutant("birth_log_E", "birth/death: the slot choice 1/E (1/(E + 1)) missing", "births._birth_death_log_hastings",
           _birth_slot_dropped),
    Mutant("birth_q", "birth/death: the proposal density q(theta*) missing", "births._birth_death_log_hastings",
           _birth_density_dropped),
    Mutant("shared_set", "shared birth/death: the owner set's probability P(S) missing",
           "shared._shared_log_hastings", _owner_set_dropped, optin="shared"),
    Mutant("shared_log_E", "shared birth/death: the slot choice 1/E (1/(E + 1)) missing",
           "shared._shared_log_hastings", _shared_slot_dropped, optin="shared"),
    Mutant("window_alloc", "window split-merge: the owners' option probabilities missing",
           "windowsplit._window_split_log_hastings", _window_alloc_dropped, optin="window_splits"),
    Mutant("window_pair", "window split-merge: the ordered pair's choice 1/(D (D - 1)) missing",
           "windowsplit._window_split_log_hastings", _window_pair_dropped, optin="window_splits"),
    Mutant("partner", "split-merge: the partner-choice ratio q_rev(k_j) / q_fwd(k_j) missing",
           "splitmerge._split_merge_log_hastings", _partner_dropped),
    Mutant("split_log_E", "split-merge: the free-slot choice 1/E (1/(E + 1)) missing",
           "splitmerge._split_merge_log_hastings", _split_slot_dropped),
    Mutant("jacobian", "gamma/kappa: the Jacobian log gamma + log kappa of the log random walk missing",
           "conditionals._gamma_kappa_log_target", _jacobian_dropped),
    Mutant("alpha_jacobian", "alpha: the Jacobian log alpha of the log random walk missing",
           "conditionals._alpha_log_target", _alpha_jacobian_dropped),
    Mutant("eta_transposed", "eta: transition counts transposed (n_kj for n_jk)", "conditionals.sample_eta",
           _eta_transposed),
    Mutant("eta_prior", "eta: transition counts ignored (a prior draw)", "conditionals.sample_eta", _eta_prior),
    Mutant("duration_flips", "minimum duration 3: the flips score features with the plain Markov filter",
           "flips.sequence_log_marginals", _marginals_markov, optin="duration"),
    Mutant("duration_counts", "minimum duration 3: eta's and (gamma, kappa)'s counts include the forced steps",
           "conditionals.transition_counts", _counts_markov, optin="duration"),
    Mutant("duration_alloc",
           "minimum duration 3: split-merge scores its allocations' paths under the plain Markov chain",
           "splitmerge.path_log_joint", _path_markov, optin="duration"),
)


def target(attr: str):
    """(module, name) of a mutant's ``attr``, ``module.function`` under :mod:`npbrs.inference.moves`."""
    module, name = attr.rsplit(".", 1)
    return importlib.import_module(f"npbrs.inference.moves.{module}"), name


@contextlib.contextmanager
def applied(mutant: Mutant):
    """The mutant's function in place of the original while the context lasts."""
    with pytest.MonkeyPatch.context() as mp:
        if mutant.attr is not None:
            module, name = target(mutant.attr)
            mp.setattr(module, name, mutant.breaks(getattr(module, name)))
        yield
