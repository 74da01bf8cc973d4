"""What the models learned from users' own demonstrations read of the file, shared by both kinds.

:mod:`npbrs.domains.demonstrations` learns a lookahead model of continuous demonstrations and
:mod:`npbrs.domains.demonstrations_tabular` a tabular MDP of discrete ones, from a file that names no
simulated domain (:func:`has_simulated_domain`). Both read the same things of it: the number of actions
(the ``num_actions`` attribute where there is one), the file's own ``features`` variable, the ``features``
option (:data:`FEATURE_CHOICES` or a Python callable, :func:`load_feature_callable`), and enough transitions
(:func:`min_transitions`, 5 per action and 20 in all).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError
from npbrs.plugins import import_object

__all__ = ["FEATURE_CHOICES", "MIN_PER_ACTION", "MIN_TOTAL", "has_simulated_domain", "load_feature_callable",
           "min_transitions"]

#: the named choices of the ``features`` option (besides "package.module:function")
FEATURE_CHOICES = ("auto", "rbf", "onehot")
#: the least transitions per action, and in all, a model is learned from
MIN_PER_ACTION, MIN_TOTAL = 5, 20


def min_transitions(num_actions: int) -> int:
    """The least number of transitions a model is learned from: max(20, 5 A)."""
    return max(MIN_TOTAL, MIN_PER_ACTION * int(num_actions))


def has_simulated_domain(ds: xr.Dataset) -> bool:
    """Whether the demonstrations name a domain npbrs can rebuild (attribute ``domain``; the ``timeseries``
    of ``npbrs import`` names none)."""
    return "domain" in ds.attrs and ds.attrs["domain"] != "timeseries"


def load_feature_callable(spec: str, option: str = "--features") -> Callable:
    """The function named by ``"package.module:function"``; ConfigError naming the option otherwise."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"{option} {spec!r}: give one of {', '.join(FEATURE_CHOICES)} or a Python function "
                          "as package.module:function")
    fn = import_object(spec, option)
    if not callable(fn):
        raise ConfigError(f"{option} {spec!r}: {attr!r} is a {type(fn).__name__}, not a function")
    return fn


def _num_actions(ds: xr.Dataset, actions: np.ndarray, source: str) -> int:
    """A: the ``num_actions`` attribute where the file has one (checked against the actions), else the
    largest action + 1."""
    largest = int(actions.max()) if actions.size else 0
    if "num_actions" not in ds.attrs:
        return largest + 1
    given = ds.attrs["num_actions"]
    if isinstance(given, (bool, np.bool_)) or not isinstance(given, (int, np.integer)) or given < 1:
        raise InputError(f"{source}: attribute 'num_actions' must be a positive integer, got {given!r}")
    if largest >= given:
        raise InputError(f"{source}: variable 'action' holds {largest}, outside the num_actions={int(given)} "
                         "actions the file's attribute declares")
    return int(given)


def _check_count(found: int, num_actions: int, source: str) -> None:
    need = min_transitions(num_actions)
    if found < need:
        raise InputError(f"{source}: {found} transitions (s_t, a_t, s_t+1) found inside the trajectories' "
                         f"lengths; learning the dynamics needs at least {need} (5 per action for "
                         f"{num_actions} actions, and 20 in all)")


def _feature_option(features: str, discrete: bool, option: str) -> str:
    if not isinstance(features, str) or not features:
        raise ConfigError(f"{option} must be one of {', '.join(FEATURE_CHOICES)} or package.module:function, "
                          f"got {features!r}")
    if ":" not in features and features not in FEATURE_CHOICES:
        raise ConfigError(f"{option} {features!r}: give one of {', '.join(FEATURE_CHOICES)} or a Python function "
                          "as package.module:function")
    if discrete and features == "rbf":
        raise ConfigError(f"{option} 'rbf' needs continuous states; discrete demonstrations take onehot, auto "
                          "or package.module:function")
    if not discrete and features == "onehot":
        raise ConfigError(f"{option} 'onehot' is for discrete states (state_index); continuous demonstrations "
                          "take rbf, auto or package.module:function")
    return features


def _file_features(ds: xr.Dataset, source: str) -> tuple[np.ndarray | None, list[str]]:
    """The file's ``features`` variable (N, T, F) as float and the features' names, or (None, [])."""
    if "features" not in ds.data_vars:
        return None, []
    var = ds["features"]
    if var.dims != ("trajectory", "time", "feature"):
        raise InputError(f"{source}: variable 'features' has dims {var.dims}, expected ('trajectory', 'time', "
                         "'feature')")
    if not np.issubdtype(var.dtype, np.number) or np.iscomplexobj(var.values):
        raise InputError(f"{source}: variable 'features' has dtype {var.dtype}, expected real numbers")
    if "feature" in var.coords:
        names = [str(x) for x in var["feature"].values]
    else:
        names = [f"features[{j}]" for j in range(var.shape[2])]
    return np.asarray(var.values, dtype=np.float64), names


def _augment(ds: xr.Dataset, phi: np.ndarray, names: list[str]) -> xr.Dataset:
    """The demonstrations with the file's features appended to ``state`` (variables ``feature:NAME``)."""
    state = np.asarray(ds["state"].values, dtype=np.float64)
    own = ([str(x) for x in ds["state_dim"].values] if "state_dim" in ds.coords
           else [f"state[{j}]" for j in range(state.shape[2])])
    # padding steps of either may hold anything (not NaN: the validation reads float step variables)
    full = np.concatenate([state, np.nan_to_num(phi)], axis=2)
    out = ds.drop_vars([v for v in ("state", "final_state", "state_dim") if v in ds.variables])
    out["state"] = (("trajectory", "time", "state_dim"), full)
    return out.assign_coords(state_dim=own + [f"feature:{n}" for n in names])
