"""Distractor reward features: D extra features that the true rewards do not use (``npbrs simulate --distractors``).

A misspecified feature set for IRL: the demonstrations are exactly those of the domain without distractors
(the true weights of the extra features are 0, and the experts plan with the domain's own features), but a
run on the file sees F + D features, so its reward fits must learn to leave the D extra ones alone.

They are written into the demonstrations file, so that every model rebuilt from it
(:func:`npbrs.domains.domain_from_dataset`, which calls :func:`apply_distractors`) has them:

- discrete domains: ``distractor_features`` (distractor_state, distractor), phi_j(s) ~ Uniform[0, 1) per state,
  appended to the domain's features (the tabular MDP's ``features``);
- continuous and task domains (boat, arm, drinks): ``distractor_centre`` (distractor, distractor_dim) and
  ``distractor_scale`` (distractor_dim), radial basis functions phi_j(s) = exp(-|(s - c_j) / scale|^2 / 2) of
  the state, the centres c_j visited states drawn at random, the scale the standard deviation of every state
  variable over the visited states (1 where it is constant).

The random numbers come from a stream of their own (:data:`npbrs.domains.experts.DISTRACTOR_SPAWN_KEY`).
"""

from __future__ import annotations

import copy

import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError

__all__ = ["WithDistractors", "add_distractors", "apply_distractors", "check_distractors"]


def check_distractors(value) -> int:
    """The number of distractors, a whole number >= 0; ConfigError otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ConfigError(f"--distractors must be a whole number >= 0, got {value!r}")
    return int(value)


def _rng(seed: int) -> np.random.Generator:
    from npbrs.domains.experts import DISTRACTOR_SPAWN_KEY

    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(DISTRACTOR_SPAWN_KEY,)))


def add_distractors(ds: xr.Dataset, domain, num: int, seed: int) -> xr.Dataset:
    """``ds`` with ``num`` distractor features of ``domain`` written into it (module docstring)."""
    num = check_distractors(num)
    if num == 0:
        return ds
    rng = _rng(seed)
    ds = ds.copy()
    ds.attrs["distractors"] = num
    if "state_index" in ds and "state" not in ds:
        ds["distractor_features"] = (("distractor_state", "distractor"), rng.random((domain.num_states, num)))
        return ds
    states = np.asarray(ds["state"].values, dtype=np.float64)
    mask = np.arange(ds.sizes["time"])[None, :] < np.asarray(ds["length"].values)[:, None]
    visited = states[mask]
    scale = visited.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    ds["distractor_centre"] = (("distractor", "distractor_dim"), visited[rng.choice(len(visited), size=num)])
    ds["distractor_scale"] = (("distractor_dim",), scale)
    return ds


def _names(num: int) -> tuple[str, ...]:
    return tuple(f"distractor{j}" for j in range(num))


_PROTOCOL = ("name", "params", "state_names", "action_names", "skill_names", "expert_horizon", "expert_discount",
             "num_actions", "num_successors", "params_json", "reset", "step", "successors", "planning_horizon")


class WithDistractors:
    """A continuous (or task) domain, or a lookahead model, with distractor features appended to its own.

    Everything but the features is the wrapped object's: ``features(states)`` is [base features, RBFs],
    ``num_features`` and ``feature_names`` grow by D, ``true_weights`` gets D zero columns, and the learned
    model of a domain that has its own (the arm's) is wrapped the same way.
    """

    def __init__(self, base, centre: np.ndarray, scale: np.ndarray):
        self.base = base
        self.centre = np.asarray(centre, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        # the protocols' members as instance attributes: runtime protocol checks look them up statically
        for attr in _PROTOCOL:
            if hasattr(base, attr):
                setattr(self, attr, getattr(base, attr))
        self.num_features = int(base.num_features) + self.centre.shape[0]
        if hasattr(base, "learned_model"):  # the arm's own learned model, with the same distractors
            self.learned_model = lambda dataset, **kw: WithDistractors(base.learned_model(dataset, **kw), centre,
                                                                       scale)
        if hasattr(base, "feature_names"):
            self.feature_names = tuple(base.feature_names) + _names(self.centre.shape[0])
        if hasattr(base, "true_weights"):
            w = np.asarray(base.true_weights, dtype=np.float64)
            self.true_weights = np.concatenate([w, np.zeros((w.shape[0], self.centre.shape[0]))], axis=1)

    def __getattr__(self, name):
        if name == "base":  # not set yet (copy, unpickling)
            raise AttributeError(name)
        return getattr(self.base, name)

    def __repr__(self) -> str:
        return f"WithDistractors({self.base!r}, {self.centre.shape[0]} distractors)"

    def distractor_features(self, states) -> np.ndarray:
        """The RBFs (..., D) of states (..., d)."""
        states = np.asarray(states, dtype=np.float64)
        diff = (states[..., None, :] - self.centre) / self.scale
        return np.exp(-0.5 * np.sum(diff * diff, axis=-1))

    def features(self, states) -> np.ndarray:
        base = np.asarray(self.base.features(states), dtype=np.float64)
        return np.concatenate([base, self.distractor_features(states)], axis=-1)


def apply_distractors(domain, dataset):
    """``domain`` with the distractor features the dataset carries (unchanged when it has none)."""
    if "distractor_features" in dataset:
        extra = np.asarray(dataset["distractor_features"].values, dtype=np.float64)
        if extra.ndim != 2 or extra.shape[0] != domain.num_states:
            raise InputError(f"variable 'distractor_features' has shape {extra.shape}; the {domain.name} domain "
                             f"has {domain.num_states} states (expected ({domain.num_states}, D))")
        new = copy.copy(domain)
        exact_rewards = domain.true_rewards  # the experts' rewards, bit for bit (distractors weigh 0)
        new.__dict__.pop("mdp", None)
        new.features = np.concatenate([domain.features, extra], axis=1)
        new.true_weights = np.concatenate([domain.true_weights, np.zeros((domain.num_skills, extra.shape[1]))],
                                          axis=1)
        new.feature_names = tuple(domain.feature_names) + _names(extra.shape[1])
        for array in (new.features, new.true_weights):
            array.flags.writeable = False
        new.__dict__["true_rewards"] = exact_rewards
        return new
    if "distractor_centre" in dataset:
        centre = np.asarray(dataset["distractor_centre"].values, dtype=np.float64)
        scale = np.asarray(dataset["distractor_scale"].values, dtype=np.float64) \
            if "distractor_scale" in dataset else np.ones(centre.shape[-1])
        dim = len(getattr(domain, "state_names", ())) or centre.shape[-1]
        if centre.ndim != 2 or centre.shape[1] != dim or scale.shape != (dim,):
            raise InputError(f"variables 'distractor_centre' {centre.shape} and 'distractor_scale' {scale.shape} "
                             f"do not fit the {domain.name} domain's {dim} state variables")
        return WithDistractors(domain, centre, scale)
    return domain
