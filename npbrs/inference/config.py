"""The options of a run: :class:`RunConfig`, read from a TOML file or from a run directory's ``config.json``.

Every option of ``npbrs run`` has a documented default here; :meth:`RunConfig.validate` refuses values that
cannot work (with the message catalogued in docs/errors.md) before anything is built or written.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field

from npbrs.errors import ConfigError
from npbrs.inference import guards, rundir
from npbrs.inference.emissions import EMISSIONS
from npbrs.inference.init import INITS, SPREADS
from npbrs.inference.state import SamplerConfig
from npbrs.model.bp_hmm import HyperPrior

__all__ = ["DEFAULT_SWEEPS", "MAX_TIMED_SWEEPS", "RunConfig", "load_config", "read_config", "sampler_config"]

#: sweeps per chain of a run given neither ``sweeps`` nor ``time_limit``
DEFAULT_SWEEPS = 200
#: the most sweeps per chain of a run given ``time_limit`` and no ``sweeps`` (it ends at its time)
MAX_TIMED_SWEEPS = 1_000_000


@dataclass
class RunConfig:
    """Every option of ``npbrs run``, with its default.

    demos : path of the demonstrations netCDF file
    emission : ar (AR Gaussian), irl (maximum-entropy IRL), subgoal, single (one reward for all data),
        rhirl (receding-horizon IRL, continuous domains)
    mdp : tabular MDP netCDF for irl/subgoal/single (default: the simulated domain's own model)
    dynamics : true (the domain's model) or learned (a model learned from the demonstrations)
    chains : number of chains, run in parallel over the CPU cores (default: one per core)
    sweeps : sweeps per chain; None (unset, the default) for 200, or with ``time_limit`` for as many as fit in the
        time, at most :data:`MAX_TIMED_SWEEPS` (see :meth:`RunConfig.sweep_limit`)
    time_limit : seconds from the command's start (compile included) after which the run ends cleanly
    seed : random seed
    num_modes : K, the truncation of the beta process
    ar_order : r of the AR emission
    split_merge, num_split_merge : split-merge proposals (conjugate emissions) and how many per sweep
    shared, num_shared : shared birth/death proposals of whole features (off by default; see
        :mod:`npbrs.inference.moves.shared`) and how many per sweep
    window_splits : split-merge with window-fitted parameters, for every emission (off by default, ``num_shared``
        proposals a sweep, in place of the conjugate split-merge; :mod:`npbrs.inference.moves.windowsplit`)
    birth_death, flips : the other feature moves
    anneal : [start, end] sweeps of linear annealing of the Hastings factors from 0 to 1, or [] for none
    z_thin : keep z (and the emission parameters) every z_thin sweeps
    chunk : sweeps per jitted call (progress and time-limit granularity)
    checkpoint_every : seconds between checkpoints (0: after every chunk)
    emission_options : extra keyword arguments of the emission (e.g. discount, tau for irl; for ar, scale of
        the prior scale S0 = scale * cov(first differences), nu and col_precision, see ARGaussian)
    hyper : Gamma(shape, rate) hyperpriors of the beta process and the transitions, replacing those of
        :class:`npbrs.model.bp_hmm.HyperPrior` that are given (alpha_shape, alpha_rate, gamma_shape, gamma_rate,
        kappa_shape, kappa_rate; default alpha ~ Ga(1, 0.2), gamma ~ Ga(1, 1), kappa ~ Ga(1, 0.02)): alpha sets
        how many skills a sequence has, kappa how sticky the skills are (docs/results/real_recordings.md)
    dynamics_options : keyword arguments of the learned model of continuous domains (num_successors,
        n_estimators, max_samples; see npbrs.domains.continuous.learned_lookahead)
    features : the reward features of demonstrations without a simulated domain or --mdp (dynamics
        learned): auto (the file's ``features`` variable, else radial basis functions for continuous states
        and one-hot for discrete ones), rbf, onehot, or a Python function "package.module:function"
        (see npbrs.domains.demonstrations)
    num_features : the number of radial basis functions of continuous demonstrations (k-means centres); 0, the
        default, for min(16, max(4, 2 state_dim))
    init : where the chains start (npbrs.inference.init): auto (the default: agglomerative for conjugate
        emissions, fitted for irl, subgoal and rhirl, unique for single), agglomerative (windows merged by
        collapsed marginal likelihood; conjugate emissions, unique for the others: the default of runs written
        before fitted starts existed), fitted (emissions with a point fit, irl, subgoal, single and rhirl:
        windows fitted by MAP IRL and merged while the held-out action log-likelihood does not fall, see
        npbrs.inference.init_fitted) or unique (sequence i in feature i)
    init_window : the window length of the agglomerative and fitted starts in steps; 0, the default, for 10 (the
        fitted start lengthens them for long data, to fit at most 128 windows)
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
    holdout : held-out demonstrations scored after the run by its evaluation stage (npbrs.analysis.heldout: heldout.json and
        ``heldout`` in summary.json); a failure there is a warning, not a failed run
    precision : float64 (default, from Python as on the command line) or float32, the floats the chains run in
        (JAX's ``jax_enable_x64`` is set to match for the duration of :func:`run` and restored after it)
    min_duration : the shortest behaviour in steps: once a sequence enters a skill it keeps it for at least this
        many steps (the last segment of a sequence may be cut short by its end); 1, the default, for no minimum.
        A prior on granularity that the data cannot overturn, so set it from what a behaviour is (e.g. a
        fraction of a second of motion capture), not to match labels (npbrs.model.durations; the filters run on
        K x min_duration expanded states: a mocap6 sweep costs 2.7 times as much at min_duration 10)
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
    sweeps: int | None = None
    time_limit: float | None = None
    seed: int = 0
    num_modes: int = 20
    ar_order: int = 1
    split_merge: bool = True
    num_split_merge: int = 2
    shared: bool = False
    window_splits: bool = False
    num_shared: int = 2
    birth_death: bool = True
    flips: bool = True
    anneal: list = field(default_factory=list)
    z_thin: int = 5
    chunk: int = 25
    checkpoint_every: float = 120.0
    emission_options: dict = field(default_factory=dict)
    hyper: dict = field(default_factory=dict)
    dynamics_options: dict = field(default_factory=dict)
    features: str = "auto"
    num_features: int = 0
    init: str = "auto"
    init_window: int = 0
    init_spread: str = "overdispersed"
    pad_time: bool = True
    discount: float | None = None
    holdout: str | None = None
    precision: str = "float64"
    drop_failed_chains: bool = False
    min_duration: int = 1

    def validate(self) -> "RunConfig":
        guards.check_config_types(self)
        if self.emission not in EMISSIONS:
            raise ConfigError(f"unknown emission {self.emission!r}; choose one of {', '.join(EMISSIONS)}")
        interval = EMISSIONS[self.emission].discount_interval
        if self.dynamics not in ("true", "learned"):
            raise ConfigError(f"--dynamics must be 'true' or 'learned', got {self.dynamics!r}")
        for name in ("chains", "sweeps", "num_modes", "ar_order", "z_thin", "chunk", "min_duration"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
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
        if self.init not in INITS:
            raise ConfigError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")
        if self.init == "fitted" and not EMISSIONS[self.emission].fits:
            raise ConfigError(f"init 'fitted' needs an emission with a point fit (irl, subgoal, single, rhirl); the "
                              f"{self.emission} emission has none: use init 'agglomerative' or 'unique'")
        if self.init_window < 0 or self.init_window == 1:
            raise ConfigError(f"init_window must be 0 (the default, 10 steps) or a window of >= 2 steps, got "
                              f"{self.init_window}")
        if self.init_spread not in SPREADS:
            raise ConfigError(f"init_spread must be one of {', '.join(SPREADS)}, got {self.init_spread!r}")
        if self.num_split_merge < 0:
            raise ConfigError(f"num_split_merge must be >= 0, got {self.num_split_merge}")
        if self.num_shared < 0:
            raise ConfigError(f"num_shared must be >= 0, got {self.num_shared}")
        if self.time_limit is not None and self.time_limit <= 0:
            raise ConfigError(f"time_limit must be positive, got {self.time_limit}")
        if self.discount is not None:
            if interval is None:
                raise ConfigError("--discount is the planner's discount of the reward emissions (irl, single, "
                                  f"subgoal, rhirl); the {self.emission} emission does not plan")
            low_ok = self.discount > 0 if interval[0] == "(" else self.discount >= 0
            high_ok = self.discount <= 1 if interval[-1] == "]" else self.discount < 1
            if not (low_ok and high_ok):
                raise ConfigError(f"--discount must be in {interval} for the {self.emission} emission, "
                                  f"got {self.discount}")
            given = self.emission_options.get("discount")
            if given is not None and given != self.discount:
                raise ConfigError(f"--discount {self.discount} and emission_options discount = {given} disagree; "
                                  "give one of them")
        unknown = sorted(set(self.hyper) - set(HyperPrior._fields))
        if unknown:
            raise ConfigError(f"hyper: unknown hyperprior(s) {', '.join(unknown)}; known: "
                              f"{', '.join(HyperPrior._fields)}")
        for key, value in self.hyper.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or value == float("inf"):
                raise ConfigError(f"hyper: {key} must be a positive finite number, got {value!r}")
        if self.precision not in ("float64", "float32"):
            raise ConfigError(f"precision must be 'float64' or 'float32', got {self.precision!r}")
        if self.anneal and (len(self.anneal) != 2 or not 0 <= self.anneal[0] < self.anneal[1]):
            raise ConfigError(f"anneal must be [start, end] with 0 <= start < end, got {self.anneal}")
        return self

    def sweep_limit(self) -> int:
        """The sweeps per chain the run does at most: ``sweeps`` when set, else :data:`MAX_TIMED_SWEEPS` with a
        time limit (the run ends at its time) and :data:`DEFAULT_SWEEPS` without one."""
        if self.sweeps is not None:
            return int(self.sweeps)
        return MAX_TIMED_SWEEPS if self.time_limit is not None else DEFAULT_SWEEPS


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


def read_config(run_dir) -> RunConfig:
    """The RunConfig saved in ``run_dir/config.json`` (a one-line ConfigError when there is none, or it is not
    one); options that did not exist when the run was written take the values that run had."""
    raw = rundir.read_config_json(run_dir)
    where = rundir.config_path(run_dir)
    known = {f.name for f in dataclasses.fields(RunConfig)}
    if not isinstance(raw, dict) or set(raw) - known:
        raise ConfigError(f"{where}: not a run configuration (unknown keys "
                          f"{sorted(set(raw) - known) if isinstance(raw, dict) else raw!r})")
    raw.setdefault("pad_time", False)  # runs written before shape buckets existed were not padded
    raw.setdefault("init_spread", "same")  # and runs written before per-chain starts started from one
    raw.setdefault("init", "agglomerative")  # and before the fitted start, reward emissions from unique
    return RunConfig(**raw)


def sampler_config(cfg: RunConfig) -> SamplerConfig:
    """The sampler's static configuration (truncation, moves, starting segmentation) of a run's options."""
    return SamplerConfig(
        num_modes=cfg.num_modes, hyper=HyperPrior(**{k: float(v) for k, v in cfg.hyper.items()}), flips=cfg.flips,
        birth_death=cfg.birth_death, shared=cfg.shared, window_splits=cfg.window_splits,
        num_shared=cfg.num_shared,
        split_merge=cfg.split_merge, num_split_merge=cfg.num_split_merge, init=cfg.init, init_window=cfg.init_window,
        min_duration=cfg.min_duration,
    )
