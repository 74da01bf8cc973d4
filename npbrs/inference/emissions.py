"""The emission registry: every emission ``npbrs run --emission NAME`` knows, and how a run builds it.

An emission's capabilities are attributes of its class (:class:`npbrs.model.emissions.base.Emission`):
``name``, ``observes`` ("states" or "actions"), ``reads`` (the demonstrations' "state" or "state_index"),
``discount_interval`` (None for an emission that does not plan), ``update_mode`` and ``policy`` (how the
replay evaluation makes a mode act). What needs the domains (resolving the tabular MDP, the lookahead
model of continuous domains, the reward features of demonstrations without a domain) is the builder's part,
registered here with :func:`register`, one per emission, in the order the command line lists them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import xarray as xr

from npbrs.errors import ConfigError, InputError
from npbrs.model.emissions.ar_gaussian import ARGaussian
from npbrs.model.emissions.maxent_irl import MaxEntIRL
from npbrs.model.emissions.receding_horizon_irl import RecedingHorizonIRL
from npbrs.model.emissions.single import SingleReward
from npbrs.model.emissions.subgoal import Subgoal

__all__ = ["EMISSIONS", "build_emission", "demonstrations", "emission_class", "prepare_data", "register"]

#: every registered emission class by its name, in the order of registration (the command line's)
EMISSIONS: dict[str, type] = {}
_BUILDERS: dict[str, Callable] = {}


def register(cls: type):
    """Register emission class ``cls`` under ``cls.name`` with the decorated builder
    ``build(cfg, ds) -> (emission, demonstrations it reads)``."""
    def decorate(build):
        EMISSIONS[cls.name] = cls
        _BUILDERS[cls.name] = build
        return build

    return decorate


def emission_class(name: str) -> type:
    """The emission class registered as ``name`` (ConfigError naming the known ones otherwise)."""
    try:
        return EMISSIONS[name]
    except KeyError:
        raise ConfigError(f"unknown emission {name!r}; choose one of {', '.join(EMISSIONS)}") from None


def build_emission(cfg, ds: xr.Dataset):
    """(emission, demonstrations it reads): the emission named by ``cfg`` (a RunConfig), configured for the
    demonstrations ``ds``; ConfigError for an ``emission_options`` key its constructor does not take."""
    if cfg.discount is not None:  # the planner's discount reaches the emission as one of its options
        cfg = dataclasses.replace(cfg, emission_options={**cfg.emission_options, "discount": float(cfg.discount)})
    try:
        return _BUILDERS[emission_class(cfg.emission).name](cfg, ds)
    except TypeError as exc:  # an emission_options key the emission's constructor does not take
        raise ConfigError(f"emission_options for the {cfg.emission} emission: {exc}") from None


def demonstrations(cfg):
    """(demonstrations, notes): ``cfg.demos`` loaded, and with --mdp given a ``domain`` attribute npbrs does
    not know dropped (the MDP file is the model; the run then has no simulated domain to evaluate in) with a
    note saying so."""
    from npbrs.domains import CONTINUOUS_DOMAIN_NAMES, DOMAIN_NAMES, TASK_DOMAIN_NAMES
    from npbrs.domains.demonstrations import has_simulated_domain
    from npbrs.io import load_demonstrations

    ds = load_demonstrations(cfg.demos)
    known = DOMAIN_NAMES + CONTINUOUS_DOMAIN_NAMES + TASK_DOMAIN_NAMES
    if not cfg.mdp or not has_simulated_domain(ds) or str(ds.attrs["domain"]) in known:
        return ds, []
    note = (f"{cfg.demos}: the file's attribute domain = {str(ds.attrs['domain'])!r} names no domain npbrs knows; "
            f"ignored, since --mdp gives the model (no replay evaluation in a simulated domain)")
    ds = ds.copy()
    ds.attrs = {k: v for k, v in ds.attrs.items() if k not in ("domain", "domain_params")}
    return ds, [note]


# --- the builders ---------------------------------------------------------------------------------------
@register(ARGaussian)
def _build_ar(cfg, ds):
    """The AR emission on ``ds``, or for discrete demonstrations (``state_index``, no ``state``) on their
    continuous view (:func:`npbrs.domains.replay.continuous_view`, features of the --mdp or the domain)."""
    if "state" not in ds and "state_index" in ds:
        from npbrs.domains.replay import continuous_view
        from npbrs.domains.tabular import load_mdp

        ds = continuous_view(ds, mdp=load_mdp(cfg.mdp) if cfg.mdp else None)
    return ARGaussian.from_dataset(ds, order=cfg.ar_order, **cfg.emission_options), ds


def _tabular(cls):
    """The builder of a reward emission of discrete demonstrations on their resolved MDP."""
    def build(cfg, ds):
        if "state_index" not in ds:
            raise InputError(f"{cfg.demos}: the {cfg.emission} emission needs discrete demonstrations "
                             "('state_index' and 'action'); use --emission rhirl --dynamics learned or --emission "
                             "ar for continuous 'state' data")
        mdp, described = _resolve_mdp(cfg, ds)
        emission = cls.from_dataset(mdp, ds, **cfg.emission_options)
        if described is not None:
            emission.demonstrations_model = described
        return emission, ds

    build.__doc__ = f"The {cls.name} emission on the demonstrations' MDP (:func:`_resolve_mdp`)."
    return build


register(MaxEntIRL)(_tabular(MaxEntIRL))
register(Subgoal)(_tabular(Subgoal))
register(SingleReward)(_tabular(SingleReward))


@register(RecedingHorizonIRL)
def _build_rhirl(cfg, ds):
    """The rhirl emission planning with :func:`_lookahead_model`'s model."""
    model, ds = _lookahead_model(cfg, ds)
    # a model learned from demonstrations without a domain says how deep to plan unless the options do
    options = {"horizon": model.planning_horizon, **cfg.emission_options} \
        if hasattr(model, "planning_horizon") else cfg.emission_options
    try:
        emission = RecedingHorizonIRL(model, **options)
    except TypeError as exc:
        raise ConfigError(f"rhirl emission_options: {exc}") from None
    if hasattr(model, "describe"):
        emission.demonstrations_model = model.describe()
    return emission, ds


def _no_domain_features(cfg):
    """ConfigError when --features is set for demonstrations whose features come from a domain or an MDP."""
    if cfg.features != "auto":
        raise ConfigError(f"--features {cfg.features!r} is for demonstrations without a simulated domain or an "
                          "--mdp file (their own features are used)")


def _lookahead_model(cfg, ds):
    """The rhirl emission's lookahead model and the demonstrations it plans from: the simulated continuous
    domain's own model (``--dynamics true``) or one learned from the demonstrations (``learned``,
    :func:`npbrs.domains.continuous.learned_lookahead`); for demonstrations without a simulated domain, the
    model learned from them alone, dynamics and features (:func:`npbrs.domains.demonstrations.demonstrations_lookahead`,
    which appends the file's ``features`` to the states)."""
    from npbrs.domains import domain_from_dataset
    from npbrs.domains.continuous import is_continuous_domain
    from npbrs.domains.demonstrations import demonstrations_lookahead, has_simulated_domain

    if "state" not in ds or "action" not in ds:
        raise InputError(f"{cfg.demos}: the rhirl emission needs continuous demonstrations ('state' and 'action')")
    if not has_simulated_domain(ds):
        if cfg.dynamics != "learned":
            raise InputError(f"{cfg.demos}: the file names no simulated domain (attribute 'domain'), so there is no "
                             "true model to plan with; use --dynamics learned (a model learned from the "
                             "demonstrations themselves)")
        try:
            return demonstrations_lookahead(ds, features=cfg.features, num_features=cfg.num_features,
                                            **{"seed": cfg.seed, **cfg.dynamics_options})
        except TypeError as exc:
            raise ConfigError(f"dynamics_options: {exc}") from None
    _no_domain_features(cfg)
    domain = domain_from_dataset(ds)
    if not is_continuous_domain(domain):
        raise InputError(f"{cfg.demos}: domain {domain.name!r} is discrete; use --emission irl")
    if cfg.dynamics == "learned" and hasattr(domain, "learned_model"):  # the domain's own (the arm domains)
        try:
            return domain.learned_model(ds, **{"seed": cfg.seed, **cfg.dynamics_options}), ds
        except TypeError as exc:
            raise ConfigError(f"dynamics_options: {exc}") from None
    if cfg.dynamics == "learned":
        from npbrs.domains.continuous import learned_lookahead

        try:
            return learned_lookahead(domain, ds, **{"seed": cfg.seed, **cfg.dynamics_options}), ds
        except TypeError as exc:
            raise ConfigError(f"dynamics_options: {exc}") from None
    return domain, ds


def _resolve_mdp(cfg, ds):
    """The tabular MDP of discrete demonstrations and, when it was counted from them, its description: the
    --mdp file, the simulated domain's own or learned model, or for demonstrations without either the model
    counted from their transitions (:func:`npbrs.domains.demonstrations.learned_tabular_mdp`)."""
    from npbrs.domains.demonstrations import has_simulated_domain, learned_tabular_mdp

    if cfg.mdp:
        from npbrs.domains.tabular import load_mdp

        _no_domain_features(cfg)
        return load_mdp(cfg.mdp), None
    if not has_simulated_domain(ds):
        if cfg.dynamics != "learned":
            raise InputError(f"{cfg.demos}: no --mdp given and the file names no simulated domain; give the MDP "
                             "file (--mdp) or learn the model from the demonstrations (--dynamics learned)")
        return learned_tabular_mdp(ds, features=cfg.features)
    _no_domain_features(cfg)
    from npbrs.domains import domain_from_dataset

    domain = domain_from_dataset(ds)
    if cfg.dynamics == "learned":
        from npbrs.model.dynamics import learned_mdp

        return learned_mdp(domain, ds), None
    return domain.mdp, None


def prepare_data(cfg, ds: xr.Dataset):
    """(emission, demonstrations it reads, data at their own shape, data padded to the shape bucket).

    The sampler runs on the padded data (``cfg.pad_time``, :mod:`npbrs.inference.shapes`); outputs use the
    unpadded shapes."""
    from npbrs.inference.shapes import bucket_length, pad_time

    emission, ds = build_emission(cfg, ds)
    data_out = emission.prepare(ds)
    if not cfg.pad_time:
        return emission, ds, data_out, data_out
    T = int(data_out.mask.shape[1])
    return emission, ds, data_out, emission.prepare(pad_time(ds, bucket_length(T) + emission.time_offset))
