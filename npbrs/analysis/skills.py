"""The skill library: inferred skills written out, read back, and run as options in their domain.

``npbrs skills export RUN --out DIR`` writes ``DIR/skills.json``, one file in this format (version 1)::

    {
      "format": "npbrs-skills", "version": 1,
      "domain": "drinks",                      # the domain the skills act in (npbrs.domains.get_domain)
      "domain_params": {...},                  # its parameters, as in the demonstrations' attributes
      "features": ["near_coffee", ...],        # phi: the reward features, in weight order
      "planner": {                             # what turns a reward into a policy
        "kind": "lookahead",                   #   depth-h exhaustive lookahead on r(s') = w . phi(s')
        "depth": 2, "discount": 0.9,           #   Q_h(s,a) = r(s') + discount V_{h-1}(s'), V_0 = 0
        "backup": "max",                       #   V_h(s) = max_a Q_h(s, a); act greedily, ties to the
        "tau": 1.0,                            #   lowest action (tau: the inverse temperature of the
        "progress_tol": 0.001,                 #   run's Boltzmann likelihood, for stochastic use)
        "max_steps": 80                        #   an option stops when no plan beats staying put by more
      },                                       #   than progress_tol, on a repeated state, or after max_steps
      "skills": [
        {"name": "s0", "mode": 3, "weights": [...], "steps": 412, "share": 0.21,
         "label": "C"}                         # the true or annotated skill holding > 50% of its steps, or null
      ],
      "source": {"run": "...", "emission": "rhirl", "demos": "..."}
    }

A run on demonstrations without a simulated domain (:mod:`npbrs.domains.demonstrations`) exports the same
format with ``"domain": null``, ``"domain_params": {}``, the learned model's feature names and its
``"feature_model"`` (the run's ``demonstrations_model``: the standardisation, the radial basis functions'
centres and bandwidth or the features function, the forests' settings), and the run's own planner
(``"backup"`` its soft or Boltzmann backup, ``"max_steps"`` null): enough to rebuild phi and re-plan; such a
library has no domain to run options in.

``steps`` and ``share`` count the steps of the run's chosen segmentation assigned to the skill. Skills are
the modes used by that segmentation, in order of first use. :func:`library_from_weights` builds the same
library from any weights (e.g. the annotated skills' intents), :func:`load_library` reads the file back
(validating it), and :class:`SkillOption` runs a skill as an option: initiable anywhere, its policy the
planner above, terminating as above.

:func:`commands_to_make` (:mod:`npbrs.analysis.drink_commands`, re-exported here) counts the commands a
person needs to make a drink with a library's skills (thesis Table 5.1).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from npbrs.analysis.drink_commands import commands_to_make
from npbrs.errors import ConfigError, InputError

__all__ = [
    "FORMAT",
    "SkillLibrary",
    "SkillOption",
    "commands_to_make",
    "export_skills",
    "library_from_weights",
    "load_library",
    "run_demonstrations",
]

FORMAT = "npbrs-skills"
VERSION = 1


class SkillLibrary(dict):
    """A skill library as read from ``skills.json`` (a dict with the fields of the module docstring) with
    its domain rebuilt (``.domain``) and the weights as an array (``.weights``, (K, F))."""

    @property
    def domain(self):
        from npbrs.domains import get_domain

        if self["domain"] is None:
            raise ConfigError("the skill library comes from demonstrations without a simulated domain: its skills "
                              "have no domain to run in (their features are in 'feature_model')")
        if "_domain" not in self.__dict__:
            self.__dict__["_domain"] = get_domain(self["domain"], self["domain_params"])
        return self.__dict__["_domain"]

    @property
    def weights(self) -> np.ndarray:
        return np.array([s["weights"] for s in self["skills"]], dtype=np.float64)

    @property
    def names(self) -> list[str]:
        return [s["name"] for s in self["skills"]]

    def option(self, index: int) -> "SkillOption":
        return SkillOption(self.domain, self.weights[index], name=self.names[index], **_planner_args(self))


def _planner_args(library) -> dict:
    p = library["planner"]
    return {"depth": int(p["depth"]), "discount": float(p["discount"]), "max_steps": int(p["max_steps"])}


class SkillOption:
    """A skill as an option of a lattice arm domain (module docstring).

    Parameters
    ----------
    domain : npbrs.domains.arm.LatticeArm
    weights : float (F,)
    depth, discount, max_steps : the planner's settings
    """

    def __init__(self, domain, weights, *, name: str = "", depth: int = 2, discount: float = 0.9,
                 max_steps: int = 80):
        self.domain, self.name = domain, name
        self.weights = np.asarray(weights, dtype=np.float64)
        if self.weights.shape != (domain.num_features,):
            raise ConfigError(f"skill {name!r} has {self.weights.size} weights; the {domain.name} domain has "
                              f"{domain.num_features} features")
        self.depth, self.discount, self.max_steps = int(depth), float(discount), int(max_steps)
        self._memo: dict[bytes, object] = {}

    def run(self, lattice):
        """The option's run from a lattice point (8,) to termination (a :class:`~npbrs.domains.arm.SkillRun`,
        memoised: the planner is deterministic)."""
        lattice = np.asarray(lattice, dtype=np.int64)
        key = lattice.tobytes()
        if key not in self._memo:
            self._memo[key] = self.domain.run_skill(lattice, self.weights, max_steps=self.max_steps,
                                                    depth=self.depth, discount=self.discount)
        return self._memo[key]

    def policy(self, lattice) -> np.ndarray:
        """Greedy actions (N,) at lattice points (N, 8)."""
        q, _ = self.domain.lookahead(lattice, self.weights, self.depth, self.discount)
        return self.domain.greedy(q)

    def terminates(self, lattice) -> np.ndarray:
        """Whether the option stops at lattice points (N, 8) (no plan beats staying put)."""
        lattice = np.asarray(lattice)
        q, _ = self.domain.lookahead(lattice, self.weights, self.depth, self.discount)
        here = self.domain.features_lattice(lattice) @ self.weights
        return self.domain.done(q, here, self.depth, self.discount)


def _check_library(raw, source: str) -> SkillLibrary:
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise InputError(f"{source}: not an npbrs skill library (expected \"format\": \"{FORMAT}\")")
    if raw.get("version") != VERSION:
        raise InputError(f"{source}: skill library version {raw.get('version')!r} is not supported "
                         f"(this npbrs reads version {VERSION})")
    for key in ("domain", "domain_params", "features", "planner", "skills"):
        if key not in raw:
            raise InputError(f"{source}: the skill library has no {key!r}")
    num_features = len(raw["features"])
    if not raw["skills"]:
        raise InputError(f"{source}: the skill library holds no skills")
    for i, skill in enumerate(raw["skills"]):
        w = skill.get("weights")
        if not isinstance(w, list) or len(w) != num_features or not all(
                isinstance(x, (int, float)) and math.isfinite(x) for x in w):
            raise InputError(f"{source}: skill {i} must have {num_features} finite weights (one per feature)")
    for key in ("depth", "discount", "max_steps"):
        if key not in raw["planner"]:
            raise InputError(f"{source}: the planner settings have no {key!r}")
    library = SkillLibrary(raw)
    if raw["domain"] is None:  # learned from demonstrations without a domain: the features come with it
        if not isinstance(raw.get("feature_model"), dict):
            raise InputError(f"{source}: a skill library without a domain needs its 'feature_model'")
        return library
    try:
        domain = library.domain
    except ConfigError as err:
        raise InputError(f"{source}: {err}") from None
    if list(domain.feature_names) != list(raw["features"]):
        raise InputError(f"{source}: the features {raw['features']} are not the {raw['domain']} domain's "
                         f"{list(domain.feature_names)}")
    return library


def load_library(path) -> SkillLibrary:
    """Read and validate ``skills.json`` (a file, or a directory holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "skills.json"
    if not path.exists():
        raise InputError(f"{path}: no such skill library")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not JSON ({err})") from None
    return _check_library(raw, str(path))


def library_from_weights(domain, weights, names, *, depth=None, discount=None, tau: float = 1.0,
                         steps=None, labels=None, source=None) -> SkillLibrary:
    """A library of the given skills (weights (K, F)) in ``domain``, planner settings from the domain's
    parameters unless given."""
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[1] != domain.num_features:
        raise ConfigError(f"weights must be (skills, {domain.num_features}), got {weights.shape}")
    total = None if steps is None else max(int(np.sum(steps)), 1)
    skills = []
    for k, name in enumerate(names):
        entry = {"name": str(name), "weights": [float(x) for x in weights[k]]}
        if steps is not None:
            entry["steps"] = int(steps[k])
            entry["share"] = round(int(steps[k]) / total, 4)
        if labels is not None:
            entry["label"] = labels[k]
        skills.append(entry)
    p = domain.params
    raw = {
        "format": FORMAT, "version": VERSION, "domain": domain.name,
        "domain_params": json.loads(domain.params_json()), "features": list(domain.feature_names),
        "planner": {"kind": "lookahead", "depth": int(p.depth if depth is None else depth),
                    "discount": float(p.discount if discount is None else discount), "backup": "max",
                    "tau": float(tau), "progress_tol": float(p.progress_tol), "max_steps": int(p.max_segment)},
        "skills": skills,
    }
    if source is not None:
        raw["source"] = source
    return _check_library(raw, "skill library")


def run_demonstrations(run_dir, config: dict) -> Path:
    """The demonstrations file of a run: its config's ``demos`` as given, or, when relative and missing
    there, next to the run directory or inside it (runs started from another directory)."""
    given = Path(config.get("demos", ""))
    run_dir = Path(run_dir)
    for candidate in (given, run_dir.parent / given, run_dir / given):
        if candidate.is_file():
            return candidate
    raise InputError(f"{run_dir}: its demonstrations {str(given)!r} are not found (as given, beside the run "
                     "directory or in it)")


def export_skills(run_dir, out) -> Path:
    """Write the skills of a run's chosen segmentation as ``out/skills.json`` (module docstring); returns
    the file's path. The run must be of a reward emission with weights ``w`` over a domain's features."""
    from npbrs.domains import domain_from_dataset
    from npbrs.domains.demonstrations import has_simulated_domain
    from npbrs.inference import rundir
    from npbrs.io import load_demonstrations

    run_dir = Path(run_dir)
    for name in ("config.json", "segmentation.nc"):
        if not (run_dir / name).exists():
            raise InputError(f"{run_dir}: not a finished run directory (no {name})")
    config = rundir.read_config_json(run_dir)
    seg = rundir.read_segmentation(run_dir)
    if "theta_w" not in seg:
        raise InputError(f"{run_dir}: the {config.get('emission')!r} emission has no reward weights 'w' to "
                         "export (skill libraries hold reward skills: rhirl)")
    demos_path = run_demonstrations(run_dir, config)
    ds = load_demonstrations(demos_path)
    z, mask = np.asarray(seg["z"].values), np.asarray(seg["mask"].values, dtype=bool)
    w = np.asarray(seg["theta_w"].values, dtype=np.float64)
    if not has_simulated_domain(ds):
        return _export_without_domain(run_dir, out, config, seg, ds, demos_path, z, mask, w)
    domain = domain_from_dataset(ds)
    if w.shape[1] != domain.num_features:
        raise InputError(f"{run_dir}: the skills have {w.shape[1]} weights; the {domain.name} domain has "
                         f"{domain.num_features} features")
    order, steps, found = _used_modes(seg, ds, z, mask)
    labels = [None if found.get(k) is None else domain.skill_names[found[k]] for k in order]
    options = config.get("emission_options", {}) or {}
    # the depth the run planned at: its summary's (runs written before it was recorded: the options', else the
    # emission's default 3)
    planned = (rundir.read_summary(run_dir) or {}).get("planner", {})
    library = library_from_weights(
        domain, w[order], [f"s{n}" for n in range(len(order))],
        depth=planned.get("horizon", options.get("horizon", 3)),
        discount=planned.get("discount", options.get("discount", 0.95)), tau=options.get("tau", 1.0),
        steps=steps, labels=labels,
        source={"run": str(run_dir.resolve()), "emission": config.get("emission"), "demos": str(demos_path)})
    for entry, k in zip(library["skills"], order):
        entry["mode"] = k
    return _write_library(library, out)


def _used_modes(seg, ds, z, mask):
    """The modes the segmentation uses in order of first use, their step counts and, where the file has true
    skills, the true skill (index) holding more than half of each mode's steps."""
    from npbrs.analysis.metrics import majority_labels

    order = []
    for i in range(z.shape[0]):
        for k in z[i][mask[i]]:
            if int(k) not in order:
                order.append(int(k))
    steps = [int(np.sum((z == k) & mask)) for k in order]
    found = {}
    if "true_skill" in ds:
        offset = int(seg.attrs.get("time_offset", 0))
        truth = np.asarray(ds["true_skill"].values)[:, offset:offset + z.shape[1]]
        found = majority_labels(z, truth, mask)
    return order, steps, found


def _write_library(library, out) -> Path:
    from npbrs.io import atomic_write

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    target = out / "skills.json"
    atomic_write(target, lambda handle: handle.write(json.dumps(dict(library), indent=2).encode()))
    return target


def _export_without_domain(run_dir, out, config, seg, ds, demos_path, z, mask, w) -> Path:
    """The library of a run on demonstrations without a domain (module docstring)."""
    from npbrs.inference import rundir

    try:
        model = (rundir.read_summary(run_dir) or {})["demonstrations_model"]
    except (InputError, KeyError):
        raise InputError(f"{run_dir}: the demonstrations name no simulated domain and the run's summary.json "
                         "holds no 'demonstrations_model' (the features its skills were learned on)") from None
    names = list(model["features"]["names"])
    if w.shape[1] != len(names):
        raise InputError(f"{run_dir}: the skills have {w.shape[1]} weights; the run's learned model has "
                         f"{len(names)} features")
    order, steps, found = _used_modes(seg, ds, z, mask)
    skill_names = [s.strip() for s in str(ds.attrs.get("skill_names", "")).split(",")] \
        if ds.attrs.get("skill_names") else None
    total = max(int(np.sum(steps)), 1)
    skills = []
    for n, k in enumerate(order):
        label = found.get(k)
        if label is not None and skill_names is not None and label < len(skill_names):
            label = skill_names[label]
        skills.append({"name": f"s{n}", "mode": k, "weights": [float(x) for x in w[k]], "steps": steps[n],
                       "share": round(steps[n] / total, 4), "label": None if label is None else
                       (label if isinstance(label, str) else int(label))})
    options = config.get("emission_options", {}) or {}
    raw = {
        "format": FORMAT, "version": VERSION, "domain": None, "domain_params": {}, "features": names,
        "feature_model": model,
        "planner": {"kind": "lookahead", "depth": int(options.get("horizon", model.get("planning_horizon", 3))),
                    "discount": float(options.get("discount", 0.95)), "backup": str(options.get("backup", "soft")),
                    "tau": float(options.get("tau", 1.0)), "max_steps": None},
        "skills": skills,
        "source": {"run": str(run_dir.resolve()), "emission": config.get("emission"), "demos": str(demos_path)},
    }
    return _write_library(_check_library(raw, "skill library"), out)
