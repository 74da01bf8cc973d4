"""Demonstration domains behind one interface, and one registry of them by name.

The base classes live in modules named for them: :mod:`npbrs.domains.factored` (:class:`FactoredDomain`,
the discrete domains of an agent position and an exogenous Markov chain, with :class:`DomainEnv` and
:class:`Rollout`), :mod:`npbrs.domains.continuous` (the continuous-domain protocol) and
:mod:`npbrs.domains.registry` (:func:`get_domain` builds a domain by name, "highway", "quadcopter",
"highway_continuous", "boat", "arm" or "drinks", with optional parameters, and :func:`domain_from_dataset`
rebuilds the one a demonstrations Dataset was simulated in). Every domain class declares its ``kind``;
:data:`DOMAIN_NAMES`, :data:`CONTINUOUS_DOMAIN_NAMES` and :data:`TASK_DOMAIN_NAMES` are the names of each
kind (:func:`npbrs.domains.registry.domain_names`), computed on first use so that importing this package
imports no domain module.
"""

from __future__ import annotations

from npbrs.domains.factored import DomainEnv, FactoredDomain, Rollout
from npbrs.domains.registry import domain_from_dataset, domain_names, get_domain

__all__ = [
    "TASK_DOMAIN_NAMES",
    "CONTINUOUS_DOMAIN_NAMES",
    "DOMAIN_NAMES",
    "DomainEnv",
    "FactoredDomain",
    "Rollout",
    "domain_from_dataset",
    "domain_names",
    "get_domain",
]

# the names of each kind of domain: DOMAIN_NAMES the tabular (factored) ones, CONTINUOUS_DOMAIN_NAMES the
# continuous ones with switching experts, TASK_DOMAIN_NAMES those whose demonstrations follow a task
_KIND_OF_NAMES = {"DOMAIN_NAMES": "factored", "CONTINUOUS_DOMAIN_NAMES": "continuous", "TASK_DOMAIN_NAMES": "task"}


def __getattr__(name: str):
    if name in _KIND_OF_NAMES:
        value = domain_names(_KIND_OF_NAMES[name])
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
