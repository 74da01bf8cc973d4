"""The one registry of the built-in domains, by name.

A domain class declares what it can do itself, so that no caller asks which kind of domain it holds:

``name`` : str
    The registry name, stored in a Dataset's ``domain`` attribute.
``kind`` : str, one of :data:`KINDS`
    ``"factored"``: discrete, with an exact tabular ``mdp`` (:class:`~npbrs.domains.factored.FactoredDomain`);
    ``"continuous"``: a simulated lookahead model whose experts switch with a sticky skill sequence
    (:class:`~npbrs.domains.continuous.SwitchingDomain`); ``"task"``: a continuous domain whose
    demonstrations follow a task, the skills switching at goals (:class:`~npbrs.domains.arm.LatticeArm`).
``params_type`` : type
    The frozen dataclass of the domain's parameters.
``simulate_demonstrations(num_trajectories, length, switch_prob, seed, *, epsilon, temperature, distractors)``
    Demonstrations of its true skills (``npbrs simulate``); ``describe_demonstrations(ds)`` says what they are.

:func:`get_domain` builds a domain by name with optional parameters and :func:`domain_from_dataset`
rebuilds the one a demonstrations Dataset was simulated in. Classes are imported on demand (the registry
holds ``"module:Class"`` paths), so that domain modules can import the base classes of this package.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
from collections.abc import Mapping
from typing import Any

from npbrs.errors import ConfigError, InputError

__all__ = ["KINDS", "domain_class", "domain_from_dataset", "domain_names", "get_domain"]

#: the kinds of domain, in the order the registry lists them
KINDS = ("factored", "continuous", "task")

# name -> "module:Class"
_REGISTRY = {
    "highway": "npbrs.domains.highway:HighwayDomain",
    "quadcopter": "npbrs.domains.quadcopter:QuadcopterDomain",
    "highway_continuous": "npbrs.domains.highway_continuous:ContinuousHighwayDomain",
    "boat": "npbrs.domains.boat:BoatDomain",
    "arm": "npbrs.domains.arm:ArmDomain",
    "drinks": "npbrs.domains.drinks:DrinksDomain",
}


def domain_class(name: str) -> type:
    """The class of the domain called ``name``; ConfigError for an unknown name."""
    if name not in _REGISTRY:
        raise ConfigError(f"unknown domain {name!r}; known domains: {', '.join(_REGISTRY)}")
    module_name, _, class_name = _REGISTRY[name].partition(":")
    return getattr(importlib.import_module(module_name), class_name)


def domain_names(kind: str | None = None) -> tuple[str, ...]:
    """The registered names, in registry order: all of them, or those of one ``kind`` (:data:`KINDS`)."""
    if kind is None:
        return tuple(_REGISTRY)
    if kind not in KINDS:
        raise ConfigError(f"unknown domain kind {kind!r}; known kinds: {', '.join(KINDS)}")
    return tuple(name for name in _REGISTRY if domain_class(name).kind == kind)


def get_domain(name: str, params: Mapping[str, Any] | Any = None):
    """The domain called ``name`` with the given parameters (a mapping of field names, an instance of the
    domain's parameters dataclass, or None for the defaults); ConfigError for an unknown name or field."""
    cls = domain_class(name)
    if params is None or isinstance(params, cls.params_type):
        return cls(params)
    if not isinstance(params, Mapping):
        raise ConfigError(f"{name} parameters must be a mapping or a {cls.params_type.__name__}, "
                          f"got {params!r}")
    known = {field.name for field in dataclasses.fields(cls.params_type)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ConfigError(f"unknown {name} parameter(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(known))}")
    return cls(cls.params_type(**params))


def domain_from_dataset(dataset):
    """The domain a demonstrations Dataset was simulated in, from its ``domain`` and ``domain_params``
    attributes, with the distractor features the file carries (:mod:`npbrs.domains.distractors`); InputError
    when they are missing or unreadable."""
    name = dataset.attrs.get("domain")
    if name is None:
        raise InputError("the demonstrations have no 'domain' attribute naming the domain they come from")
    try:
        params = json.loads(dataset.attrs.get("domain_params", "{}"))
    except (TypeError, json.JSONDecodeError) as err:
        raise InputError(f"the demonstrations' 'domain_params' attribute is not JSON: {err}") from None
    if not isinstance(params, dict):
        raise InputError("the demonstrations' 'domain_params' attribute is not a JSON object")
    from npbrs.domains.distractors import apply_distractors

    return apply_distractors(get_domain(str(name), params), dataset)
