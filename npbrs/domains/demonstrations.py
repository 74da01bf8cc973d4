"""Models learned from users' own demonstrations: no simulator, no MDP file.

The reward emissions need a model of the world to plan in. For the built-in domains it is the simulator's
(or one learned with the simulator's own features); for demonstrations that come from a robot or a
simulator npbrs did not write (no ``domain`` attribute) everything is learned from the file itself, and
``npbrs run demos.nc --emission rhirl --dynamics learned`` (continuous) or ``--emission irl --dynamics
learned`` (discrete) needs no other option.

**Continuous demonstrations** (``state`` (trajectory, time, state_dim) float, integer ``action``,
``length``): :func:`demonstrations_lookahead` builds a lookahead model (the protocol of
:mod:`npbrs.domains.continuous`) with

- *standardised states*: x = (s - mu) / sigma per state variable, mu and sigma the mean and standard
  deviation over the visited states (steps inside each trajectory's length; sigma = 1 for a variable that
  never changes). Features and dynamics work on x; the model takes and returns states in the file's units;
- *dynamics* learned from the demonstrations' own transitions (s_t, a_t, s_{t+1}) by the forests of
  :class:`~npbrs.model.dynamics.ForestDynamics` (one regression forest per variable of the effect
  x' - x, input [x, onehot(a)]), planned with as :class:`~npbrs.domains.continuous.LearnedLookahead`
  plans: the expected successor by default, ``num_successors`` sampled ones otherwise;
- *reward features* phi(s), in this order:

  1. the file's own ``features`` variable (trajectory, time, feature), when it has one: phi(s_t) as the
     user computed it. Such features are appended to the state as further variables (named
     ``feature:NAME``), so the forests learn how they evolve and the planner sees them at predicted states;
  2. then, by the ``features`` option: ``"auto"`` (the default) adds nothing when the file has features and
     radial basis functions otherwise; ``"rbf"`` adds radial basis functions; ``"package.module:function"``
     adds the values of a Python callable mapping states (m, state_dim) in the file's units to features
     (m, F') (imported when the run starts; it must return finite numbers for every state it is given,
     observed or predicted).

  The radial basis functions (the automatic choice) are phi_j(s) = exp(-|x - c_j|^2 / (2 b^2)),
  j = 1..F with F = ``num_features``, by default (0) min(16, max(4, 2 d)) for d state variables: the centres c_j are the k-means cluster centres (scikit-learn's ``KMeans``,
  ``n_init`` 4, seeded by the run's seed) of the standardised visited states (at most 20,000 of them, a
  seeded random subset beyond that), and the bandwidth b is twice the median over centres of the distance to
  the nearest other centre (1 for a single centre). A skill's reward w . phi(s) is then any smooth function of
  where the visited states lie, peaked where the skill steers to: goal-reaching skills become a bump at
  their goal. With b twice the spacing of the centres, each basis function is felt well beyond its
  neighbours' centres, so a planner a few steps deep sees the slope of the reward from far away
  (receding-horizon planning finds reward only within its horizon, see
  :mod:`npbrs.model.emissions.receding_horizon_irl`): one reward then explains both the approach to a goal
  and holding it, where with b the spacing itself the sampler kept a separate skill for the approach
  (measured on the point mass, 8 x 150 steps, 4 basis functions, depth 2, one chain from one skill per
  trajectory, mean Hamming over sweeps 30 to 60: 0.051 with 4 to 5 skills at twice the spacing, 0.139 with
  7 to 10 skills at the spacing). Fewer distinct
  visited states than F give one centre per distinct state. Why few: every skill's w has F free weights, and
  with many narrow basis functions a new skill fitted to a short window explains its noise better than the
  skill that generated it, so the sampler splits true skills. Measured on the point mass (tests/pointmass.py,
  8 x 150 steps, depth-2 planning, one chain from one skill per trajectory): Hamming 0.07 after 15 sweeps
  with 4 basis functions, 0.15 with 8, 0.48 with 16 (the skills' actions were as predictable with any of
  them given the true segmentation: 97 to 98% of steps right after HMM smoothing).

The rhirl emission plans with this model ``DemonstrationsLookahead.planning_horizon`` = 2 steps deep unless
``emission_options`` set ``horizon``: (A C)^1 + (A C)^2 nodes per observed state instead of the emission's
default depth 3 (for 5 actions 30 nodes instead of 155, a fifth of the trees' memory), and on the point
mass the true skills' actions were as predictable at depth 2 as at depth 3 (98% and 97% of steps right
given the true segmentation after HMM smoothing; 98% at depth 1 too).

Everything is deterministic given the data and the seed; :meth:`DemonstrationsLookahead.describe` returns
the standardisation, the feature specification (centres and bandwidth, callable, file features) and the
forests' settings, which the run writes into ``summary.json`` (``demonstrations_model``).

**Discrete demonstrations** (``state_index``, ``action``, ``length``, no MDP file):
:func:`learned_tabular_mdp` (:mod:`npbrs.domains.demonstrations_tabular`, re-exported here) learns the tabular
model by counting the transitions.

Either model needs at least :func:`min_transitions` transitions (5 per action, and 20 in all): fewer are
reported with how many were found.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import xarray as xr

from npbrs.domains.continuous import LearnedLookahead, continuous_transitions
from npbrs.domains.demonstration_files import (FEATURE_CHOICES, _augment, _check_count, _feature_option,
                                               _file_features, _num_actions, has_simulated_domain,
                                               load_feature_callable, min_transitions)
from npbrs.domains.demonstrations_tabular import learned_tabular_mdp
from npbrs.errors import ConfigError, InputError
from npbrs.model.dynamics import ForestDynamics
from npbrs.plugins import one_line

__all__ = [
    "DemonstrationsLookahead",
    "FEATURE_CHOICES",
    "FeatureMap",
    "Standardisation",
    "default_num_features",
    "demonstrations_lookahead",
    "has_simulated_domain",
    "learned_tabular_mdp",
    "load_feature_callable",
    "min_transitions",
    "rbf_features",
]

#: the most standardised states k-means reads
_KMEANS_MAX_POINTS = 20_000


# --- standardisation ----------------------------------------------------------------------------------
class Standardisation(NamedTuple):
    """x = (s - mean) / scale per state variable.

    Attributes
    ----------
    mean, scale : float (d,)
        The visited states' mean and standard deviation (scale 1 where it is 0).
    """

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def of(cls, states: np.ndarray) -> "Standardisation":
        """The standardisation of visited states (n, d)."""
        mean = states.mean(axis=0)
        scale = states.std(axis=0)
        return cls(mean, np.where(scale > 0, scale, 1.0))

    def apply(self, states: np.ndarray) -> np.ndarray:
        """x of states (..., d)."""
        return (np.asarray(states, dtype=np.float64) - self.mean) / self.scale

    def invert(self, x: np.ndarray) -> np.ndarray:
        """States (..., d) of standardised x."""
        return np.asarray(x, dtype=np.float64) * self.scale + self.mean


class _StandardisedForest:
    """A :class:`~npbrs.model.dynamics.ForestDynamics` fitted on standardised states, taking and returning
    states in the file's units (the ``expected`` / ``successors`` of ForestDynamics)."""

    def __init__(self, forest, standardisation: Standardisation):
        self.forest, self.standardisation = forest, standardisation

    def expected(self, states, actions):
        return self.standardisation.invert(self.forest.expected(self.standardisation.apply(states), actions))

    def successors(self, states, actions, num, rng):
        return self.standardisation.invert(
            self.forest.successors(self.standardisation.apply(states), actions, num=num, rng=rng))


# --- features -----------------------------------------------------------------------------------------
def rbf_features(x: np.ndarray, num: int, seed: int) -> tuple[np.ndarray, float]:
    """Centres (F, d) and bandwidth of the radial basis functions of standardised states x (n, d) (module
    docstring): k-means centres (F = min(num, distinct states)), bandwidth twice the median distance from a
    centre to its nearest other centre."""
    from sklearn.cluster import KMeans

    rng = np.random.default_rng(seed)
    if len(x) > _KMEANS_MAX_POINTS:
        x = x[np.sort(rng.choice(len(x), _KMEANS_MAX_POINTS, replace=False))]
    distinct = np.unique(x, axis=0)
    num = min(int(num), len(distinct))
    if num == len(distinct):
        centres = distinct
    else:
        centres = KMeans(n_clusters=num, n_init=4, random_state=seed).fit(x).cluster_centers_
    if num == 1:
        return centres, 1.0
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    bandwidth = 2.0 * float(np.median(gaps.min(axis=1)))
    return centres, bandwidth if bandwidth > 0 else 1.0


class FeatureMap:
    """phi(s) of states in the file's units: the file's features (state columns ``file_columns``), then the
    radial basis functions or the user's callable of the first ``state_dim`` columns (module docstring).

    Parameters
    ----------
    state_dim : int
        d, the file's own state variables (the state the callable and the RBFs read).
    standardisation : Standardisation
        Of the whole (augmented) state.
    file_columns : int
        How many state columns after the first d are the file's features.
    centres, bandwidth : float (F, d) and float, optional
        The radial basis functions (on the standardised first d columns).
    fn, spec : callable and its "package.module:function", optional
    names : list of str
        The names of the file's features (length ``file_columns``).
    """

    def __init__(self, state_dim: int, standardisation: Standardisation, file_columns: int = 0, *,
                 centres=None, bandwidth: float | None = None, fn=None, spec: str | None = None,
                 names=(), option: str = "--features"):
        self.state_dim, self.standardisation, self.file_columns = int(state_dim), standardisation, int(file_columns)
        self.centres = None if centres is None else np.asarray(centres, dtype=np.float64)
        self.bandwidth = bandwidth
        self.fn, self.spec, self.option = fn, spec, option
        self.file_names = list(names)
        self._fn_width = None

    def probe(self, states: np.ndarray) -> None:
        """Call the user's function once on the visited states (m, D) to learn its width and check it."""
        if self.fn is not None:
            self._fn_width = self._call(states).shape[1]

    def _call(self, states: np.ndarray) -> np.ndarray:
        own = np.ascontiguousarray(states[:, : self.state_dim])
        try:
            out = self.fn(own)
        except Exception as exc:  # noqa: BLE001 - the user's function failing on these states is the user's
            raise ConfigError(f"{self.option} {self.spec!r} fails on states of shape {own.shape} (state_dim "
                              f"{self.state_dim}): {type(exc).__name__}: {one_line(exc)}") from None
        try:
            out = np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{self.option} {self.spec!r} returned something that is not an array of numbers "
                              f"({one_line(exc)})") from None
        if out.ndim == 1 and len(own) and out.shape[0] == len(own):
            out = out[:, None]
        if out.ndim != 2 or out.shape[0] != len(own) or out.shape[1] < 1:
            raise ConfigError(f"{self.option} {self.spec!r} returned an array of shape {out.shape} for states of "
                              f"shape {own.shape}; it must map states (m, {self.state_dim}) to features (m, F)")
        if self._fn_width is not None and out.shape[1] != self._fn_width:
            raise ConfigError(f"{self.option} {self.spec!r} returned {out.shape[1]} features, before "
                              f"{self._fn_width}")
        bad = ~np.isfinite(out).all(axis=1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ConfigError(f"{self.option} {self.spec!r} returned NaN or infinite features at the state "
                              f"{np.array2string(own[row], precision=4, separator=', ')}")
        return out

    @property
    def num_features(self) -> int:
        rbf = 0 if self.centres is None else len(self.centres)
        return self.file_columns + rbf + (self._fn_width or 0)

    @property
    def names(self) -> list[str]:
        rbf = [] if self.centres is None else [f"rbf{j}" for j in range(len(self.centres))]
        fn = [f"{self.spec}[{j}]" for j in range(self._fn_width or 0)]
        return list(self.file_names) + rbf + fn

    def __call__(self, states) -> np.ndarray:
        """phi (m, F) of states (m, D)."""
        states = np.asarray(states, dtype=np.float64)
        parts = [states[:, self.state_dim : self.state_dim + self.file_columns]]
        if self.centres is not None:
            x = self.standardisation.apply(states)[:, : self.state_dim]
            # |x - c|^2 = |x|^2 - 2 x.c + |c|^2: no (m, F, d) array for the millions of nodes of a tree
            sq = (x**2).sum(1)[:, None] - 2.0 * x @ self.centres.T + (self.centres**2).sum(1)[None, :]
            parts.append(np.exp(-np.maximum(sq, 0.0) / (2.0 * self.bandwidth**2)))
        if self.fn is not None:
            parts.append(self._call(states))
        return np.concatenate(parts, axis=1)

    def describe(self) -> dict:
        """The specification, as JSON-ready values."""
        out: dict = {"names": self.names}
        if self.file_columns:
            out["file_features"] = list(self.file_names)
        if self.centres is not None:
            out["rbf"] = {"centres": self.centres.tolist(), "bandwidth": float(self.bandwidth),
                          "space": "standardised state"}
        if self.fn is not None:
            out["callable"] = self.spec
        return out


class DemonstrationsLookahead(LearnedLookahead):
    """The lookahead model of continuous demonstrations without a domain (module docstring).

    Attributes beyond :class:`~npbrs.domains.continuous.LearnedLookahead`'s: ``standardisation``,
    ``feature_map`` (:class:`FeatureMap`), ``feature_names``, ``num_transitions``, ``settings`` (the
    forests' options), ``planning_horizon`` (the rhirl emission's default depth with this model).
    """

    planning_horizon = 2

    def __init__(self, dynamics: _StandardisedForest, feature_map: FeatureMap, num_actions: int,
                 state_names, num_successors: int, num_transitions: int, settings: dict):
        holder = _FeatureHolder(feature_map, num_actions, state_names)
        super().__init__(dynamics, holder, num_successors)
        self.standardisation = dynamics.standardisation
        self.feature_map = feature_map
        self.feature_names = tuple(feature_map.names)
        self.num_transitions = int(num_transitions)
        self.settings = dict(settings)

    def describe(self) -> dict:
        """Everything the model was built from, as JSON-ready values (``summary.json``'s
        ``demonstrations_model``)."""
        return {
            "kind": "continuous: forests learned from the demonstrations' transitions",
            "state_names": list(self.state_names),
            "standardisation": {"mean": self.standardisation.mean.tolist(),
                                "scale": self.standardisation.scale.tolist()},
            "features": self.feature_map.describe(),
            "num_actions": self.num_actions,
            "num_successors": self.num_successors,
            "planning_horizon": self.planning_horizon,
            "transitions": self.num_transitions,
            "forests": self.settings,
        }


class _FeatureHolder:
    """What :class:`~npbrs.domains.continuous.LearnedLookahead` reads of a domain."""

    def __init__(self, feature_map: FeatureMap, num_actions: int, state_names):
        self.features = feature_map
        self.num_features = feature_map.num_features
        self.num_actions = int(num_actions)
        self.state_names = tuple(state_names)


def default_num_features(state_dim: int) -> int:
    """F, the number of radial basis functions of d state variables when none is given: min(16, max(4, 2 d))."""
    return min(16, max(4, 2 * int(state_dim)))


def demonstrations_lookahead(ds: xr.Dataset, *, features: str = "auto", num_features: int = 0, seed: int = 0,
                             num_successors: int = 1, n_estimators: int = 10, max_samples: float = 0.55,
                             source: str = "demonstrations", option: str = "--features", **forest_kwargs
                             ) -> tuple[DemonstrationsLookahead, xr.Dataset]:
    """The lookahead model of continuous demonstrations without a domain (module docstring).

    Parameters
    ----------
    ds : xarray.Dataset
        ``state`` (trajectory, time, state_dim) float, ``action`` (trajectory, time) int, ``length``;
        optionally ``features`` (trajectory, time, feature), ``final_state`` and the attribute ``num_actions``.
    features : "auto", "rbf" or "package.module:function"
    num_features : int >= 0
        The number of radial basis functions; 0 for :func:`default_num_features` of the state's dimension.
    seed : int
        Seeds k-means and the forests.
    num_successors, n_estimators, max_samples, **forest_kwargs
        As for :func:`npbrs.domains.continuous.learned_lookahead` and
        :class:`~npbrs.model.dynamics.ForestDynamics`.
    source, option : str
        What error messages call the data and the features option.

    Returns
    -------
    model : DemonstrationsLookahead
    demonstrations : xarray.Dataset
        ``ds``, with the file's features appended to ``state`` when it has them (the states the model plans
        from); ``ds`` itself otherwise.
    """
    features = _feature_option(features, discrete=False, option=option)
    if isinstance(num_features, bool) or not isinstance(num_features, (int, np.integer)) or num_features < 0:
        raise ConfigError(f"num_features must be a whole number >= 0 (0: automatic), got {num_features!r}")
    for name in ("state", "action"):
        if name not in ds.data_vars:
            raise InputError(f"{source}: the rhirl emission needs variable {name!r} (continuous states and the "
                             "discrete actions taken in them)")
    action = np.asarray(ds["action"].values)
    if not np.issubdtype(action.dtype, np.integer):
        raise InputError(f"{source}: variable 'action' has dtype {action.dtype}; npbrs needs discrete actions "
                         "(integer indices 0..A-1): discretise continuous actions first")
    phi_file, file_names = _file_features(ds, source)
    if phi_file is not None:
        ds = _augment(ds, phi_file, file_names)
    lengths = np.asarray(ds["length"].values)
    mask = np.arange(ds.sizes["time"])[None, :] < lengths[:, None]
    visited = np.asarray(ds["state"].values, dtype=np.float64)[mask]
    num_actions = _num_actions(ds, action[mask], source)
    s, a, s_next = continuous_transitions(ds)
    _check_count(len(s), num_actions, source)
    dim = visited.shape[1]
    own_dim = dim - len(file_names)
    standardisation = Standardisation.of(visited)
    forest = ForestDynamics(n_estimators=n_estimators, max_samples=max_samples, seed=seed, **forest_kwargs)
    forest.fit(standardisation.apply(s), a, standardisation.apply(s_next), discrete=False, num_actions=num_actions)
    centres = bandwidth = fn = None
    if features == "rbf" or (features == "auto" and phi_file is None):
        centres, bandwidth = rbf_features(standardisation.apply(visited)[:, :own_dim],
                                          num_features or default_num_features(own_dim), seed)
    elif ":" in features:
        fn = load_feature_callable(features, option)
    feature_map = FeatureMap(own_dim, standardisation, len(file_names), centres=centres, bandwidth=bandwidth,
                             fn=fn, spec=features if fn is not None else None, names=file_names, option=option)
    feature_map.probe(visited)
    state_names = ([str(x) for x in ds["state_dim"].values] if "state_dim" in ds.coords
                   else [f"state[{j}]" for j in range(dim)])
    settings = {"n_estimators": n_estimators, "max_samples": max_samples, "seed": seed, **forest_kwargs}
    model = DemonstrationsLookahead(_StandardisedForest(forest, standardisation), feature_map, num_actions,
                                    state_names, num_successors, len(s), settings)
    return model, ds


