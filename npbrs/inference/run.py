"""The multi-chain driver: config, chains in parallel, checkpoints, time limit, run directory.

A run is a directory::

    config.json        the resolved configuration (every option, defaults filled in)
    draws.nc           ArviZ DataTree: posterior (label-invariant quantities per sweep), sample_stats
                       (acceptance counts of every move), log_likelihood (per sequence, for LOO), observed_data
    z_draws.nc         thinned draws of z (chain, zdraw, trajectory, time) and of the emission parameters
    segmentation.nc    the chosen segmentation and its skills' parameters
    checkpoint.npz     everything needed to continue (no pickles); removed only by ``--overwrite``
    summary.json       headline figures (sweeps, wall_s, log_joint, best_log_joint, n_skills, hamming, ...)

Sweep t of chain c uses the key fold_in(chain_key_c, t), so a resumed run produces exactly the draws of an
uninterrupted one. The chosen segmentation is the thinned draw (pooled over chains, second half of the run)
with least squared distance between its co-assignment matrix and the posterior mean co-assignment (Dahl's
least-squares clustering), i.e. the draw closest to all the others in expected pairwise disagreement.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError, NumericalError
from npbrs.inference import guards, programs
from npbrs.inference.init import SPREADS
from npbrs.inference.record import SCALAR_FIELDS, record_arrays, sweep_record
from npbrs.inference.sampler import BPHMMSampler
from npbrs.inference.state import SamplerConfig, SweepInfo
from npbrs.model.bp_hmm import HyperPrior

__all__ = ["RunConfig", "run", "resume", "load_config"]

EMISSIONS = ("ar", "irl", "subgoal", "single", "rhirl")


@dataclass
class RunConfig:
    """Every option of ``npbrs run``, with its default.

    demos : path of the demonstrations netCDF file
    emission : ar (AR Gaussian), irl (maximum-entropy IRL), subgoal, single (one reward for all data),
        rhirl (receding-horizon IRL, continuous domains)
    mdp : tabular MDP netCDF for irl/subgoal/single (default: the simulated domain's own model)
    dynamics : true (the domain's model) or learned (a model learned from the demonstrations)
    chains : number of chains, run in parallel over the CPU cores (default: one per core)
    sweeps : sweeps per chain
    time_limit : seconds from the command's start (compile included) after which the run ends cleanly
    seed : random seed
    num_modes : K, the truncation of the beta process
    ar_order : r of the AR emission
    split_merge, num_split_merge : split-merge proposals (conjugate emissions) and how many per sweep
    birth_death, flips : the other feature moves
    anneal : [start, end] sweeps of linear annealing of the Hastings factors from 0 to 1, or [] for none
    z_thin : keep z (and the emission parameters) every z_thin sweeps
    chunk : sweeps per jitted call (progress and time-limit granularity)
    checkpoint_every : seconds between checkpoints (0: after every chunk)
    emission_options : extra keyword arguments of the emission (e.g. discount, tau for irl)
    dynamics_options : keyword arguments of the learned model of continuous domains (num_successors,
        n_estimators, max_samples; see npbrs.domains.continuous.learned_lookahead)
    features : the reward features of demonstrations without a simulated domain or --mdp (dynamics
        learned): auto (the file's ``features`` variable, else radial basis functions for continuous states
        and one-hot for discrete ones), rbf, onehot, or a Python function "package.module:function"
        (see npbrs.domains.demonstrations)
    num_features : the number of radial basis functions of continuous demonstrations (k-means centres); 0, the
        default, for min(16, max(4, 2 state_dim))
    init : starting segmentation, agglomerative (conjugate emissions) or unique (see npbrs.inference.init)
    init_spread : overdispersed (the default: chain 0 starts from ``init``'s segmentation, every other chain from
        its own, a randomly varied agglomeration or random merges and splits of the start, so that R-hat across
        chains can see chains that stay where they began) or same (every chain from ``init``'s segmentation,
        only theta and eta differ: the behaviour before per-chain starts); see npbrs.inference.init. A one-chain
        run is the same under both
    pad_time : pad the time axis to a shape bucket (npbrs.inference.shapes), so that data sets of nearby
        lengths share one compilation of the sweep (padded steps are unscored; outputs have the data's length)
    discount : the discount of the reward emissions' planner (irl, single, subgoal: soft value iteration;
        rhirl: the lookahead backups), so that it can differ from the demonstrator's; None (the default) keeps
        the emission's own default (0.95); the same as ``emission_options = {discount = ...}``
    holdout : held-out demonstrations scored at the end of the run (npbrs.analysis.heldout: heldout.json and
        ``heldout`` in summary.json); a failure there is a warning, not a failed run
    precision : float64 (default, from Python as on the command line) or float32, the floats the chains run in
        (JAX's ``jax_enable_x64`` is set to match for the duration of :func:`run` and restored after it)
    drop_failed_chains : a chain that goes non-finite (NaN or inf, see npbrs.inference.guards) fails the command
        when the sampler is exact (an emission with ``exact_update`` and no annealing), since its draws can
        then not be trusted to be a numerical accident; true leaves such chains out of the outputs with a
        warning instead (always the case for point-fit emissions and annealed runs)
    """

    demos: str = ""
    emission: str = "ar"
    mdp: str | None = None
    dynamics: str = "true"
    chains: int = field(default_factory=lambda: os.cpu_count() or 1)
    sweeps: int = 200
    time_limit: float | None = None
    seed: int = 0
    num_modes: int = 20
    ar_order: int = 1
    split_merge: bool = True
    num_split_merge: int = 2
    birth_death: bool = True
    flips: bool = True
    anneal: list = field(default_factory=list)
    z_thin: int = 5
    chunk: int = 25
    checkpoint_every: float = 120.0
    emission_options: dict = field(default_factory=dict)
    dynamics_options: dict = field(default_factory=dict)
    features: str = "auto"
    num_features: int = 0
    init: str = "agglomerative"
    init_spread: str = "overdispersed"
    pad_time: bool = True
    discount: float | None = None
    holdout: str | None = None
    precision: str = "float64"
    drop_failed_chains: bool = False

    def validate(self) -> "RunConfig":
        guards.check_config_types(self)
        if self.emission not in EMISSIONS:
            raise ConfigError(f"unknown emission {self.emission!r}; choose one of {', '.join(EMISSIONS)}")
        if self.dynamics not in ("true", "learned"):
            raise ConfigError(f"--dynamics must be 'true' or 'learned', got {self.dynamics!r}")
        for name in ("chains", "sweeps", "num_modes", "ar_order", "z_thin", "chunk"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_modes < 2:
            raise ConfigError(f"num_modes must be >= 2 (births and splits need a free slot), got {self.num_modes}")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0 seconds, got {self.checkpoint_every}")
        if self.num_features < 0:
            raise ConfigError(f"num_features must be >= 0 (0: automatic), got {self.num_features}")
        if not self.features or (":" not in self.features and self.features not in ("auto", "rbf", "onehot")):
            raise ConfigError(f"--features {self.features!r}: give auto, rbf, onehot or a Python function as "
                              "package.module:function")
        if self.init not in ("agglomerative", "unique"):
            raise ConfigError(f"init must be 'agglomerative' or 'unique', got {self.init!r}")
        if self.init_spread not in SPREADS:
            raise ConfigError(f"init_spread must be one of {', '.join(SPREADS)}, got {self.init_spread!r}")
        if self.num_split_merge < 0:
            raise ConfigError(f"num_split_merge must be >= 0, got {self.num_split_merge}")
        if self.time_limit is not None and self.time_limit <= 0:
            raise ConfigError(f"time_limit must be positive, got {self.time_limit}")
        if self.discount is not None:
            if self.emission == "ar":
                raise ConfigError("--discount is the planner's discount of the reward emissions (irl, single, "
                                  "subgoal, rhirl); the ar emission does not plan")
            low_ok = self.discount > 0 if self.emission == "rhirl" else self.discount >= 0
            high_ok = self.discount <= 1 if self.emission == "rhirl" else self.discount < 1
            if not (low_ok and high_ok):
                raise ConfigError(f"--discount must be in {'(0, 1]' if self.emission == 'rhirl' else '[0, 1)'} for "
                                  f"the {self.emission} emission, got {self.discount}")
            given = self.emission_options.get("discount")
            if given is not None and given != self.discount:
                raise ConfigError(f"--discount {self.discount} and emission_options discount = {given} disagree; "
                                  "give one of them")
        if self.precision not in ("float64", "float32"):
            raise ConfigError(f"precision must be 'float64' or 'float32', got {self.precision!r}")
        if self.anneal and (len(self.anneal) != 2 or not 0 <= self.anneal[0] < self.anneal[1]):
            raise ConfigError(f"anneal must be [start, end] with 0 <= start < end, got {self.anneal}")
        return self


def load_config(path) -> RunConfig:
    """A RunConfig from a TOML file (keys as the RunConfig fields); unknown keys are errors."""
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"{path}: unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    cfg = RunConfig(**raw)
    with guards.naming(path):  # the file's values are checked on their own (flags may override them later)
        cfg.validate()
    return cfg


# --- building the problem -----------------------------------------------------------------------------
def build_emission(cfg: RunConfig, ds: xr.Dataset):
    if cfg.discount is not None:  # the planner's discount reaches the emission as one of its options
        cfg = dataclasses.replace(cfg, emission_options={**cfg.emission_options, "discount": float(cfg.discount)})
    try:
        return _build_emission(cfg, ds)
    except TypeError as exc:  # an emission_options key the emission's constructor does not take
        raise ConfigError(f"emission_options for the {cfg.emission} emission: {exc}") from None


def _build_emission(cfg: RunConfig, ds: xr.Dataset):
    """The emission named by the config, configured for the demonstrations, and the demonstrations it reads:
    ``ds`` itself, or for the ar emission on discrete demonstrations (``state_index``, no ``state``) their
    continuous view (:func:`npbrs.domains.replay.continuous_view`, features of the --mdp or the domain)."""
    if cfg.emission == "ar":
        from npbrs.model.emissions.ar_gaussian import ARGaussian

        if "state" not in ds and "state_index" in ds:
            from npbrs.domains.replay import continuous_view
            from npbrs.domains.tabular import load_mdp

            ds = continuous_view(ds, mdp=load_mdp(cfg.mdp) if cfg.mdp else None)
        return ARGaussian.from_dataset(ds, order=cfg.ar_order, **cfg.emission_options), ds
    if cfg.emission == "rhirl":
        from npbrs.model.emissions.receding_horizon_irl import RecedingHorizonIRL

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
    if "state_index" not in ds:
        raise InputError(f"{cfg.demos}: the {cfg.emission} emission needs discrete demonstrations "
                         "('state_index' and 'action'); use --emission rhirl --dynamics learned or --emission "
                         "ar for continuous 'state' data")
    mdp, described = _resolve_mdp(cfg, ds)
    if cfg.emission == "irl":
        from npbrs.model.emissions.maxent_irl import MaxEntIRL

        emission = MaxEntIRL(mdp, **cfg.emission_options)
    elif cfg.emission == "single":
        from npbrs.model.emissions.single import SingleReward

        emission = SingleReward(mdp, **cfg.emission_options)
    else:
        from npbrs.model.emissions.subgoal import Subgoal

        emission = Subgoal.from_dataset(mdp, ds, **cfg.emission_options)
    if described is not None:
        emission.demonstrations_model = described
    return emission, ds


def _no_domain_features(cfg: RunConfig):
    """ConfigError when --features is set for demonstrations whose features come from a domain or an MDP."""
    if cfg.features != "auto":
        raise ConfigError(f"--features {cfg.features!r} is for demonstrations without a simulated domain or an "
                          "--mdp file (their own features are used)")


def _lookahead_model(cfg: RunConfig, ds):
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


def _resolve_mdp(cfg: RunConfig, ds):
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


def prepare_data(cfg: RunConfig, ds: xr.Dataset):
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


def sampler_config(cfg: RunConfig) -> SamplerConfig:
    return SamplerConfig(
        num_modes=cfg.num_modes, hyper=HyperPrior(), flips=cfg.flips, birth_death=cfg.birth_death,
        split_merge=cfg.split_merge, num_split_merge=cfg.num_split_merge, init=cfg.init,
    )


# --- the jitted chunk ---------------------------------------------------------------------------------
def _make_chunk(sampler: BPHMMSampler, data, chunk: int, anneal, chains: int):
    """f(states, keys, start, n) -> (states, records): up to ``chunk`` sweeps of every chain (n dynamic).

    The data enter the compiled computation as an argument (``f.jitted(states, keys, start, n, data)``), never
    as literals, so every data set of one (bucketed) shape shares one compilation; and runs of one process
    whose samplers are equal by value share the jitted function itself (:mod:`npbrs.inference.programs`), so
    a second run of a shape seen before skips tracing, lowering and compilation."""
    jitted, chain_sharding = programs.shared(
        "chunk", (sampler, int(chunk), anneal, int(chains)), lambda: _build_chunk(sampler, chunk, anneal, chains))
    if chain_sharding is None:
        def call(states, keys, start, n):
            return jitted(states, keys, start, n, data)
    else:
        def call(states, keys, start, n):
            # the chains' states and keys enter every call split over the devices as the calls return them:
            # jit compiles once per placement of its arguments, and the first call's (from the initialisation,
            # or a checkpoint) sat on one device, so the second call compiled the whole chunk again
            states, keys = jax.device_put((states, keys), chain_sharding)
            return jitted(states, keys, start, n, data)

    call.jitted = jitted
    return call


def _build_chunk(sampler: BPHMMSampler, chunk: int, anneal, chains: int):
    """(jitted, chain_sharding): the jitted chunk of sweeps, and the sharding of its chain arguments (None when
    the chains run on one device)."""

    def hastings(t):
        if not anneal:
            return 1.0
        a, b = anneal
        return jnp.clip((t - a) / (b - a), 0.0, 1.0)

    def record(st, info, data):
        return record_arrays(sweep_record(sampler, st, info, data))

    def one_chain(state, key, start, n, data):
        # the record's shapes, by abstract evaluation (nothing of it enters the compiled computation)
        shapes = jax.eval_shape(lambda st, k, d: record(*sampler.sweep(k, st, d), d), state, key, data)
        rec0 = jax.tree.map(lambda x: jnp.zeros((chunk,) + x.shape, x.dtype), shapes)

        def body(t, carry):
            st, rec = carry
            st, info = sampler.sweep(jax.random.fold_in(key, start + t), st, data, hastings(start + t))
            rec = jax.tree.map(lambda buf, v: buf.at[t].set(v), rec, record(st, info, data))
            return st, rec

        return jax.lax.fori_loop(0, n, body, (state, rec0))

    batched = jax.vmap(one_chain, in_axes=(0, 0, None, None, None))
    # chains split over the host devices (one per core, see npbrs.cli), vectorised within each device
    d = max(x for x in range(1, jax.local_device_count() + 1) if chains % x == 0)
    if d == 1:
        return jax.jit(batched), None
    # shard_map under jit rather than pmap: each device runs its block of chains as pmap would, but a pmap keeps
    # its compiled programs (about 2,000 memory maps per arm run) after the run is over, so a process that looped
    # over 16 arm runs hit the kernel's map limit and crashed in LLVM ("Cannot allocate memory")
    mesh = jax.sharding.Mesh(np.array(jax.local_devices()[:d]), ("chain",))
    spec, rep = jax.sharding.PartitionSpec("chain"), jax.sharding.PartitionSpec()
    parallel = jax.jit(jax.shard_map(batched, mesh=mesh, in_specs=(spec, spec, rep, rep, rep), out_specs=spec,
                                     check_vma=False))
    return parallel, jax.sharding.NamedSharding(mesh, spec)


# --- checkpoints --------------------------------------------------------------------------------------
def _atomic_write(path: Path, writer):
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"{path}: could not write ({exc.strerror or exc})") from None


def _fsync_dir(directory: Path):
    """Make a rename in ``directory`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_netcdf(obj, path: Path, **kwargs):
    """Write an xarray Dataset or DataTree to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        obj.to_netcdf(str(tmp), **kwargs)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"{path}: could not write ({exc.strerror or exc})") from None


def _save_checkpoint(path: Path, states, sweeps_done, records, z_draws, theta_draws, wall):
    leaves = jax.tree.leaves(states)
    arrays = {f"state_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    for k, v in records.items():
        arrays[f"rec_{k}"] = v
    arrays["z_draws"] = z_draws
    for i, x in enumerate(theta_draws):
        arrays[f"theta_{i}"] = x
    arrays["sweeps_done"] = np.asarray(sweeps_done)
    arrays["wall"] = np.asarray(wall)
    _atomic_write(path, lambda fh: np.savez(fh, **arrays))


def _load_checkpoint(path: Path, template_states):
    arrays = guards.read_checkpoint(path, jax.tree.leaves(template_states))
    treedef = jax.tree.structure(template_states)
    n_leaves = treedef.num_leaves
    states = jax.tree.unflatten(treedef, [jnp.asarray(arrays[f"state_{i}"]) for i in range(n_leaves)])
    records = {k[4:]: v for k, v in arrays.items() if k.startswith("rec_")}
    thetas = [arrays[f"theta_{i}"] for i in range(sum(k.startswith("theta_") for k in arrays))]
    return states, int(arrays["sweeps_done"]), records, arrays["z_draws"], thetas, float(arrays["wall"])


# --- the driver ---------------------------------------------------------------------------------------
def run(cfg: RunConfig, out, overwrite: bool = False, progress: bool = True, _resume: bool = False) -> dict:
    """Run the chains of ``cfg`` into directory ``out`` and return the summary.

    The chains run in ``cfg.precision`` (float64 by default, as on the command line), whatever the calling
    process's JAX setting, which is restored afterwards."""
    t_start = time.time()
    if not isinstance(cfg, RunConfig):
        raise ConfigError(f"run() needs a RunConfig, got {type(cfg).__name__}")
    cfg.validate()
    with jax.enable_x64(cfg.precision == "float64"):
        return _run(cfg, Path(out), overwrite, progress, _resume, t_start)


def _run(cfg: RunConfig, out: Path, overwrite: bool, progress: bool, _resume: bool, t_start: float) -> dict:
    ckpt_path = out / "checkpoint.npz"
    from npbrs.io import load_demonstrations

    ds = load_demonstrations(cfg.demos)  # before the run directory is made: a bad file leaves nothing behind
    ds, notes = _unknown_domain_ignored(cfg, ds)
    from npbrs.inference.shapes import CompileCounter

    compiled_before = CompileCounter.snapshot()
    with guards.naming(cfg.demos):  # messages about the data name the demonstrations file; a model that cannot
        emission, ds, data_out, data = prepare_data(cfg, ds)  # be built leaves no run directory behind either
    if not _resume:
        if out.exists() and any(out.iterdir()) and not overwrite:
            raise ConfigError(f"{out}: run directory exists and is not empty; use --overwrite or --resume")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{out}: cannot create the run directory ({exc.strerror})") from None
        for stale in ("checkpoint.npz", "summary.json", "draws.nc", "z_draws.nc", "segmentation.nc"):
            (out / stale).unlink(missing_ok=True)
        _atomic_write(out / "config.json", lambda fh: fh.write(json.dumps(dataclasses.asdict(cfg), indent=2).encode()))
    T_out = int(data_out.mask.shape[1])
    sampler = BPHMMSampler(emission, sampler_config(cfg))
    C = cfg.chains
    chain_keys = jax.random.split(jax.random.PRNGKey(cfg.seed), C)
    init_keys = jax.vmap(lambda k: jax.random.fold_in(k, 2**31 - 1))(chain_keys)
    # every chain's start (C, N, K) and (C, N, T), arguments of the init program (never constants in it)
    F0, z0 = sampler.initial_segmentations(data, C, cfg.seed, cfg.init_spread)
    # one compiled program, shared with the process's later runs of an equal sampler (eagerly, the emission's
    # fits would leave a compiled scan in JAX's caches for every run of a process)
    init_all = programs.shared("init", (sampler,), lambda: jax.jit(
        jax.vmap(lambda k, d, F, z: sampler.init(k, d, F, z), in_axes=(0, None, 0, 0))))
    states = init_all(init_keys, data, jnp.asarray(F0, bool), jnp.asarray(z0, jnp.int32))
    chunk = cfg.chunk  # the buffer size of one jitted call; fewer sweeps run in it when fewer remain
    chunk_fn = _make_chunk(sampler, data, chunk, cfg.anneal, C)
    truth = _truth(ds, emission, data_out)
    mask = np.asarray(data_out.mask)

    records: dict[str, np.ndarray] = {}
    z_draws = np.zeros((C, 0) + mask.shape, np.int32)
    names = sorted(emission.describe(jax.tree.map(lambda x: x[0], states.theta)))
    described = jax.vmap(emission.describe)(states.theta)
    theta_draws = [np.zeros((C, 0) + np.shape(described[n])[1:], np.asarray(described[n]).dtype) for n in names]
    done, wall_before = 0, 0.0
    if _resume and ckpt_path.exists():
        states, done, records, z_draws, theta_draws, wall_before = _load_checkpoint(ckpt_path, states)
    last_ckpt = time.time()
    bar = _Progress(cfg.sweeps, C, enabled=progress)
    bar.update(done, records)
    sweep_time = None  # measured on calls after the first, which includes compilation
    first_call = True
    first_call_s = None
    stopped_by_time = False
    while done < cfg.sweeps:
        n = min(chunk, cfg.sweeps - done)
        if cfg.time_limit is not None:
            left = cfg.time_limit - (time.time() - t_start)
            n = 1 if sweep_time is None else min(n, int(left / max(sweep_time, 1e-9)))
            if (n <= 0 or left <= 0) and records:  # at least one sweep is always run
                stopped_by_time = True
                break
            n = max(n, 1)
        t0 = time.time()
        before = states
        states, rec = chunk_fn(states, chain_keys, done, n)
        rec = jax.tree.map(lambda x: np.asarray(x)[:, :n], rec)
        if not first_call:
            sweep_time = (time.time() - t0) / n
        else:
            first_call_s = (time.time() - t0, n)
        first_call = False
        t1 = time.time()
        # wall-clock seconds since the command started at the end of each sweep (interpolated in the chunk)
        rec["elapsed_s"] = np.broadcast_to(wall_before + (t0 - t_start) + (t1 - t0) * (np.arange(n) + 1) / n, (C, n))
        z_chunk = rec.pop("z")[..., :T_out]
        described = rec.pop("theta")
        theta_chunk = [np.asarray(described[name]) for name in names]
        if truth is not None:
            rec["hamming"] = _hamming_draws(z_chunk, truth, mask)
        records = {k: np.concatenate([records[k], v], 1) if k in records else v for k, v in rec.items()}
        failed_at = guards.first_failures(records)
        if (failed_at >= 0).any():  # freeze chains that went non-finite (see npbrs.inference.guards)
            records = guards.blank_failed_records(records, failed_at)
            states = guards.freeze_failed(before, states, failed_at >= 0)
        keep = [t for t in range(n) if (done + t + 1) % cfg.z_thin == 0]
        if keep:
            z_draws = np.concatenate([z_draws, z_chunk[:, keep]], 1)
            theta_draws = [np.concatenate([a, b[:, keep]], 1) for a, b in zip(theta_draws, theta_chunk)]
        done += n
        bar.update(done, records)
        if time.time() - last_ckpt >= cfg.checkpoint_every and done < cfg.sweeps:
            _save_checkpoint(ckpt_path, states, done, records, z_draws, theta_draws, wall_before + time.time() - t_start)
            last_ckpt = time.time()
    bar.close()
    wall = wall_before + time.time() - t_start
    _save_checkpoint(ckpt_path, states, done, records, z_draws, theta_draws, wall)
    if z_draws.shape[1] == 0 or done % cfg.z_thin != 0:  # the final draw too (not in the checkpoint)
        z_draws = np.concatenate([z_draws, np.asarray(states.z)[:, None, :, :T_out]], 1)
        described = jax.vmap(emission.describe)(states.theta)
        theta_draws = [np.concatenate([a, np.asarray(described[n])[:, None]], 1) for a, n in zip(theta_draws, names)]
    failed_at = guards.first_failures(records)
    healthy = np.flatnonzero(failed_at < 0)
    failures = [{"chain": int(c), "sweep": int(failed_at[c]) + 1} for c in np.flatnonzero(failed_at >= 0)]
    if not healthy.size:
        raise NumericalError(f"{out}: every chain went non-finite (NaN or inf in the log joint or the "
                             f"hyperparameters): " + ", ".join(f"chain {f['chain']} at sweep {f['sweep']}"
                                                               for f in failures))
    exact = bool(getattr(emission, "exact_update", False)) and not cfg.anneal
    if failures and exact and not cfg.drop_failed_chains:
        where = ", ".join(f"chain {f['chain']} at sweep {f['sweep']}" for f in failures)
        raise NumericalError(f"{out}: chain(s) went non-finite (NaN or inf in the log joint or the hyperparameters) "
                             f"in an exact run: {where}; to keep the healthy chains' draws, run `npbrs run --resume "
                             f"{out} --drop-failed-chains` (option drop_failed_chains; the checkpoint keeps every "
                             "chain)")
    if failures:  # the outputs hold the healthy chains only; the checkpoint keeps them all
        pick = lambda x: x[healthy]
        states = jax.tree.map(lambda x: x[jnp.asarray(healthy)], states)
        records, z_draws = {k: pick(v) for k, v in records.items()}, pick(z_draws)
        theta_draws = [pick(a) for a in theta_draws]
        cfg = dataclasses.replace(cfg, chains=int(healthy.size))
    summary = _write_outputs(out, cfg, ds, emission, data_out, sampler, states, records, z_draws, theta_draws,
                             truth, done, wall, stopped_by_time,
                             _compile_summary(compiled_before, first_call_s, sweep_time, data.mask.shape), notes)
    if failures:
        summary["failed_chains"] = failures
        summary["healthy_chains"] = [int(c) for c in healthy]
        summary["chosen_draw"]["chain"] = int(healthy[summary["chosen_draw"]["chain"]])
        note = ("chain(s) went non-finite and were frozen, their draws left out of the outputs: "
                + ", ".join(f"chain {f['chain']} at sweep {f['sweep']}" for f in failures))
        summary["warning"] = f"{summary['warning']}; {note}" if "warning" in summary else note
        _atomic_write(out / "summary.json", lambda fh: fh.write(json.dumps(summary, indent=2).encode()))
    if cfg.holdout:
        summary = _evaluate_holdout(out, cfg, emission, summary)
    return summary


def _evaluate_holdout(out: Path, cfg: RunConfig, emission, summary: dict) -> dict:
    """Score ``cfg.holdout`` with the finished run (npbrs.analysis.heldout), after every output of the run is
    written: a failure is recorded (``heldout.error``) and warned about, and the run stays complete."""
    from npbrs.analysis.heldout import evaluate_heldout, write_heldout
    from npbrs.errors import NpbrsError

    try:
        summary["heldout"] = evaluate_heldout(out, cfg.holdout, emission=emission)
        return summary
    except NpbrsError as exc:
        message = str(exc)
    except Exception as exc:  # noqa: BLE001 - the run is complete; the evaluation beside it must not undo that
        message = f"{type(exc).__name__}: {exc}"
    summary["heldout"] = {"demos": cfg.holdout, "error": message}
    note = f"held-out evaluation of {cfg.holdout} failed: {message}"
    summary["warning"] = f"{summary['warning']}; {note}" if "warning" in summary else note
    try:
        write_heldout(out, summary["heldout"])
        _atomic_write(out / "summary.json", lambda fh: fh.write(json.dumps(summary, indent=2).encode()))
    except NpbrsError:
        pass  # the warning still reaches the caller
    return summary


def _compile_summary(before, first_call, sweep_time, shape):
    """What compilation cost this run: XLA backend seconds, persistent-cache hits and misses, the padded
    (trajectory, time) shape, and the first jitted call's wall time less its sweeps at the later rate."""
    from npbrs.inference.shapes import CompileCounter

    info = CompileCounter.since(before)
    info["padded_shape"] = [int(x) for x in shape]
    if first_call is not None:
        t, n = first_call
        info["first_call_s"] = round(t, 3)
        if sweep_time is not None:
            info["compile_s"] = round(max(t - n * sweep_time, 0.0), 3)
    return info


def read_config(run_dir) -> RunConfig:
    """The RunConfig saved in ``run_dir/config.json`` (a one-line ConfigError when there is none, or it is not
    one); options that did not exist when the run was written take the values that run had."""
    out = Path(run_dir)
    try:
        raw = json.loads((out / "config.json").read_text())
    except FileNotFoundError:
        raise ConfigError(f"{out}: not a run directory (no config.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{out / 'config.json'}: unreadable run configuration ({exc})") from None
    known = {f.name for f in dataclasses.fields(RunConfig)}
    if not isinstance(raw, dict) or set(raw) - known:
        raise ConfigError(f"{out / 'config.json'}: not a run configuration (unknown keys "
                          f"{sorted(set(raw) - known) if isinstance(raw, dict) else raw!r})")
    raw.setdefault("pad_time", False)  # runs written before shape buckets existed were not padded
    raw.setdefault("init_spread", "same")  # and runs written before per-chain starts started from one
    return RunConfig(**raw)


def resume(out, progress: bool = True, sweeps: int | None = None, drop_failed_chains: bool | None = None) -> dict:
    """Continue the run in ``out`` from its checkpoint with its saved configuration (``sweeps`` and
    ``drop_failed_chains`` replace the saved values when given: a finished exact run that failed for a
    non-finite chain writes its healthy chains' outputs, without sampling again, with ``drop_failed_chains``)."""
    out = Path(out)
    cfg = read_config(out)
    if sweeps is not None:
        cfg.sweeps = sweeps
    if drop_failed_chains is not None:
        cfg.drop_failed_chains = bool(drop_failed_chains)
    return run(cfg, out, progress=progress, _resume=True)


# --- outputs ------------------------------------------------------------------------------------------
def _truth(ds, emission, data):
    if "true_skill" not in ds:
        return None
    off = emission.time_offset
    T = data.mask.shape[1]
    return np.asarray(ds["true_skill"].values)[:, off : off + T].astype(np.int64)


def _hamming_draws(z_chunk, truth, mask):
    from npbrs.analysis.metrics import hamming_distance

    C, n = z_chunk.shape[:2]
    out = np.zeros((C, n))
    for c in range(C):
        for t in range(n):
            out[c, t] = hamming_distance(z_chunk[c, t], truth, mask)
    return out


def _write_outputs(out, cfg, ds, emission, data, sampler, states, records, z_draws, theta_draws, truth,
                   done, wall, stopped_by_time, compile_info=None, notes=()):
    """Write draws.nc, z_draws.nc and segmentation.nc, then evaluate the chosen segmentation (simulated domains)
    and write summary.json. The sampled outputs are on disk before evaluation starts, and a failing evaluation
    is a warning in the summary (``evaluation_error``), never a lost run. ``notes`` are warnings to report."""
    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az

    from npbrs.analysis.metrics import (count_skills, count_switches, hamming_distance, least_squares_segmentation,
                                        z_convergence)

    mask = np.asarray(data.mask)
    N = mask.shape[0]
    posterior = {k: records[k] for k in SCALAR_FIELDS}
    posterior["log_likelihood"] = records["seq_log_lik"].sum(-1)
    if "hamming" in records:
        posterior["hamming"] = records["hamming"]
    stats = {k[5:]: records[k] for k in records if k.startswith("info_")}
    stats["elapsed_s"] = records["elapsed_s"]
    with warnings.catch_warnings():
        # a run ended by its time limit may hold fewer draws than chains, which is no naming mistake
        warnings.filterwarnings("ignore", message="Found chain dimension to be longer than draw dimension")
        dt = _draws_tree(az, posterior, stats, records, ds)
    dt.attrs["emission"] = cfg.emission
    _write_netcdf(dt, out / "draws.nc")

    names = sorted(emission.describe(jax.tree.map(lambda x: x[0], states.theta)))
    zds = xr.Dataset(
        {"z": (("chain", "zdraw", "trajectory", "time"), z_draws), "mask": (("trajectory", "time"), mask)},
        attrs={"z_thin": cfg.z_thin, "time_offset": emission.time_offset},
    )
    for name, arr in zip(names, theta_draws):
        zds[f"theta_{name}"] = (("chain", "thetadraw") + tuple(f"{name}_dim{i}" for i in range(arr.ndim - 2)), arr)
    _write_netcdf(zds, out / "z_draws.nc", engine="h5netcdf")

    # the chosen segmentation: least-squares (Dahl) draw among the second half of the thinned draws
    M = z_draws.shape[1]
    second = z_draws[:, M // 2 :]
    pool = second.reshape((-1,) + mask.shape)
    rng = np.random.default_rng(cfg.seed)
    best = least_squares_segmentation(list(pool), mask, max_steps=1500, rng=rng) if len(pool) > 1 else 0
    chain_best, draw_best = divmod(int(best), second.shape[1])
    z_best = pool[best]
    final_lj = records["log_joint"][:, -1]
    summary = {
        "sweeps": int(done),
        "wall_s": float(round(wall, 3)),
        "chains": int(cfg.chains),
        "emission": cfg.emission,
        # how the skills' parameters were updated: MAP point fits (map), MALA draws (sample) or conditional
        # draws (exact); the diagnostics leave the log joint out of a map run's verdict (npbrs.analysis.diagnostics)
        "emission_mode": ("exact" if not hasattr(emission, "mode") else
                          "sample" if getattr(emission, "exact_update", False) else "map"),
        "init_spread": cfg.init_spread,
        # the floats the chains ran in: float64 from the command line (npbrs._jaxsetup); the Python API runs in
        # the precision the caller set (JAX's default is float32)
        "precision": str(jnp.result_type(float)),
        "stopped_by_time_limit": bool(stopped_by_time),
        "log_joint": float(np.mean(final_lj)),
        "log_joint_per_chain": [float(x) for x in final_lj],
        "best_log_joint": float(np.max(records["log_joint"])),
        "n_skills": int(count_skills(z_best, mask)),
        "n_features": int(records["n_features"][chain_best, -1]),
        "switches_per_trajectory": float(np.mean(count_switches(z_best, mask))),
        "chosen_draw": {"chain": chain_best, "zdraw": int(M // 2 + draw_best)},
        "saturated_births": int(records["info_saturated"].sum()),
        "acceptance": {
            mv: float(stats[f"{mv}_accepted"].sum() / max(stats[f"{mv}_tried"].sum(), 1))
            for mv in ("flip", "birth", "death", "split", "merge", "hyper")
        },
    }
    zc = z_convergence(second, mask, z_best, rng=np.random.default_rng(cfg.seed))
    summary["z_convergence"] = {  # over the second half of the thinned draws, against the chosen segmentation
        "draws_per_chain": zc["draws"],
        "co_assignment_distance_max": float(zc["distance"].max()),
        "co_assignment_distance": [[round(float(x), 6) for x in row] for row in zc["distance"]],
        "hamming_to_consensus_per_chain": [round(float(x), 6) for x in zc["hamming"].mean(1)],
        "n_skills_per_chain": [round(float(x), 3) for x in zc["n_skills"].mean(1)],
    }
    if compile_info is not None:
        summary["compile"] = compile_info
    if getattr(emission, "demonstrations_model", None) is not None:
        summary["demonstrations_model"] = emission.demonstrations_model
    if truth is not None:
        summary["hamming"] = float(hamming_distance(z_best, truth, mask))
        summary["true_skills"] = int(count_skills(truth, mask))
        summary["true_switches_per_trajectory"] = float(np.mean(count_switches(truth, mask)))
    seg = xr.Dataset(
        {"z": (("trajectory", "time"), z_best), "mask": (("trajectory", "time"), mask)},
        attrs={"chain": chain_best, "zdraw": int(M // 2 + draw_best), "time_offset": emission.time_offset,
               "rule": "least-squares co-assignment (Dahl 2006) over the second half of the thinned draws"},
    )
    theta_best = [arr[chain_best, min(M // 2 + draw_best, arr.shape[1] - 1)] for arr in theta_draws]
    for name, arr in zip(names, theta_best):
        seg[f"theta_{name}"] = (("mode",) + tuple(f"{name}_dim{i}" for i in range(arr.ndim - 1)), arr)
    _write_netcdf(seg, out / "segmentation.nc", engine="h5netcdf")
    warnings_ = list(notes)
    if summary["saturated_births"]:
        warnings_.append(f"the truncation saturated: {summary['saturated_births']} births found all "
                         f"{cfg.num_modes} feature slots in use; rerun with a larger --num-modes")
    try:
        _extend_summary(summary, cfg, ds, emission, states, z_best, theta_best, names, mask)
    except Exception as exc:  # noqa: BLE001 - the draws are written: a failed evaluation must not lose the run
        from npbrs.errors import NpbrsError

        what = str(exc) if isinstance(exc, NpbrsError) else f"{type(exc).__name__}: {exc}"
        summary["evaluation_error"] = what
        warnings_.append(f"the evaluation of the segmentation failed, the draws and segmentation are written: {what}")
    if warnings_:
        summary["warning"] = "; ".join(warnings_)
    _atomic_write(out / "summary.json", lambda fh: fh.write(json.dumps(summary, indent=2).encode()))
    return summary


def _draws_tree(az, posterior, stats, records, ds):
    return az.from_dict(
        {
            "posterior": posterior,
            "sample_stats": stats,
            "log_likelihood": {"sequence": records["seq_log_lik"]},
            "observed_data": {"length": np.asarray(ds["length"].values)},
        },
        dims={"sequence": ["trajectory"], "length": ["trajectory"]},
    )


def _unknown_domain_ignored(cfg: RunConfig, ds):
    """(demonstrations, notes): with --mdp given, a ``domain`` attribute npbrs does not know is dropped (the
    MDP file is the model; the run then has no simulated domain to evaluate in) and a note says so."""
    from npbrs.domains import CONTINUOUS_DOMAIN_NAMES, DOMAIN_NAMES, TASK_DOMAIN_NAMES
    from npbrs.domains.demonstrations import has_simulated_domain

    known = DOMAIN_NAMES + CONTINUOUS_DOMAIN_NAMES + TASK_DOMAIN_NAMES
    if not cfg.mdp or not has_simulated_domain(ds) or str(ds.attrs["domain"]) in known:
        return ds, []
    note = (f"{cfg.demos}: the file's attribute domain = {str(ds.attrs['domain'])!r} names no domain npbrs knows; "
            f"ignored, since --mdp gives the model (no replay evaluation in a simulated domain)")
    ds = ds.copy()
    ds.attrs = {k: v for k, v in ds.attrs.items() if k not in ("domain", "domain_params")}
    return ds, [note]


def _extend_summary(summary, cfg, ds, emission, states, z_best, theta_best, names, mask):
    """Figures of simulated domains (reward of the replayed inferred skills, see npbrs.analysis.evaluate)."""
    from npbrs.domains.demonstrations import has_simulated_domain

    if not has_simulated_domain(ds) or ("state_index" not in ds and cfg.emission != "rhirl"):
        return
    from npbrs.analysis.evaluate import evaluate_segmentation

    theta = emission.restore({name: jnp.asarray(x) for name, x in zip(names, theta_best)})
    summary.update(evaluate_segmentation(ds, emission, z_best, theta, mask))


class _Progress:
    """A rich progress bar with sweeps/s, the mean log joint and the active skills."""

    def __init__(self, total, chains, enabled=True):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} sweeps"),
            TextColumn("{task.fields[rate]}"), TextColumn("log joint {task.fields[lj]}"),
            TextColumn("skills {task.fields[sk]}"), TimeElapsedColumn(), TimeRemainingColumn(),
            transient=False,
        )
        self.p.start()
        self.task = self.p.add_task(f"{chains} chain(s)", total=total, rate="", lj="-", sk="-")
        self.t0 = time.time()
        self.first = None

    def update(self, done, records):
        if not self.enabled:
            return
        fields = {}
        if records:
            fields["lj"] = f"{np.mean(records['log_joint'][:, -1]):.1f}"
            fields["sk"] = ",".join(str(int(x)) for x in records["n_skills"][:, -1])
            if self.first is None:
                self.first = (done, time.time())
            else:
                d0, t0 = self.first
                fields["rate"] = f"{(done - d0) / max(time.time() - t0, 1e-9):.1f} sweeps/s"
        self.p.update(self.task, completed=done, **fields)

    def close(self):
        if self.enabled:
            self.p.stop()
