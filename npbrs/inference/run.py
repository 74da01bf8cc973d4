"""The multi-chain driver: chains in parallel, jitted chunks of sweeps, the time limit, the progress bar.

:func:`run` samples the chains of a :class:`~npbrs.inference.config.RunConfig` into a run directory
(:mod:`npbrs.inference.rundir` owns its files): a jitted chunk of ``cfg.chunk`` sweeps of every chain at a
time, the per-sweep record kept on the host, a checkpoint every ``checkpoint_every`` seconds
(:mod:`npbrs.inference.checkpoint`), and at the end the outputs (:mod:`npbrs.inference.outputs`). Evaluation
(replay of the skills, held-out demonstrations) is a later stage, :mod:`npbrs.analysis.stage`;
``npbrs.run`` composes the two.

Sweep t of chain c uses the key fold_in(chain_key_c, t), so a resumed run produces exactly the draws of an
uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, NumericalError
from npbrs.inference import checkpoint, guards, programs, rundir
from npbrs.inference.ahead import compile_ahead
from npbrs.inference.checkpoint import Sampled
from npbrs.inference.config import RunConfig, load_config, read_config, sampler_config
from npbrs.inference.emissions import build_emission, demonstrations, prepare_data
from npbrs.inference.metrics import hamming_distance
from npbrs.inference.outputs import RunResults, write_outputs
from npbrs.inference.record import record_arrays, sweep_record
from npbrs.inference.sampler import BPHMMSampler

__all__ = ["RunConfig", "RunResult", "build_emission", "load_config", "prepare_data", "read_config", "resume",
           "resume_config", "run", "run_chains", "sampler_config"]


class RunResult(NamedTuple):
    """What :func:`run_chains` returns: the summary it wrote, and the emission and demonstrations (as the
    emission reads them) that the evaluation stage needs, so that it does not build them again."""

    summary: dict
    emission: object
    demonstrations: xr.Dataset


def run(cfg: RunConfig, out, overwrite: bool = False, progress: bool = True) -> dict:
    """Run the chains of ``cfg`` into directory ``out`` and return the summary of the draws (without the
    evaluation's figures: :func:`npbrs.run` adds them)."""
    return run_chains(cfg, out, overwrite=overwrite, progress=progress).summary


def resume(out, progress: bool = True, sweeps: int | None = None, drop_failed_chains: bool | None = None) -> dict:
    """Continue the run in ``out`` from its checkpoint (:func:`resume_config`); the summary of the draws."""
    return run_chains(resume_config(out, sweeps, drop_failed_chains), out, progress=progress, resume=True).summary


def resume_config(out, sweeps: int | None = None, drop_failed_chains: bool | None = None) -> RunConfig:
    """The saved configuration of the run in ``out`` (``sweeps`` and ``drop_failed_chains`` replace the saved
    values when given: a finished exact run that failed for a non-finite chain writes its healthy chains'
    outputs, without sampling again, with ``drop_failed_chains``)."""
    cfg = read_config(out)
    if sweeps is not None:
        cfg.sweeps = sweeps
    if drop_failed_chains is not None:
        cfg.drop_failed_chains = bool(drop_failed_chains)
    return cfg


def run_chains(cfg: RunConfig, out, *, overwrite: bool = False, progress: bool = True,
               resume: bool = False) -> RunResult:
    """Run (or with ``resume``, continue from its checkpoint) the chains of ``cfg`` into directory ``out``.

    The chains run in ``cfg.precision`` (float64 by default, as on the command line), whatever the calling
    process's JAX setting, which is restored afterwards."""
    t_start = time.time()
    if not isinstance(cfg, RunConfig):
        raise ConfigError(f"run() needs a RunConfig, got {type(cfg).__name__}")
    cfg.validate()
    with jax.enable_x64(cfg.precision == "float64"):
        return _run(cfg, Path(out), overwrite, progress, resume, t_start)


def _run(cfg: RunConfig, out: Path, overwrite: bool, progress: bool, resume: bool, t_start: float) -> RunResult:
    from npbrs.inference.shapes import CompileCounter

    ds, notes = demonstrations(cfg)  # before the run directory is made: a bad file leaves nothing behind
    compiled_before = CompileCounter.snapshot()
    with guards.naming(cfg.demos):  # messages about the data name the demonstrations file; a model that cannot
        emission, ds, data_out, data = prepare_data(cfg, ds)  # be built leaves no run directory behind either
    longest = int(np.asarray(data_out.mask).sum(1).max())
    if cfg.min_duration > longest:
        raise ConfigError(f"min_duration {cfg.min_duration} is longer than the longest sequence of {cfg.demos} "
                          f"({longest} scored steps): no behaviour could ever end; give at most {longest}")
    if not resume:
        rundir.create(out, overwrite)
        rundir.write_config(out, cfg)
    sampler = BPHMMSampler(emission, sampler_config(cfg))
    from_checkpoint = resume and rundir.checkpoint_path(out).exists()
    chunk_fn = _make_chunk(sampler, data, cfg.chunk, cfg.anneal, cfg.chains)
    ahead = None if from_checkpoint else compile_ahead(chunk_fn, *_initial_states(sampler, data, cfg, True), data)
    chain_keys, states = _initial_states(sampler, data, cfg, shapes_only=from_checkpoint)
    if ahead is not None:
        ahead.join()
    mask = np.asarray(data_out.mask)
    names = sorted(jax.eval_shape(lambda theta: emission.describe(jax.tree.map(lambda x: x[0], theta)), states.theta))
    if from_checkpoint:
        sampled = checkpoint.load(out, states)
    else:
        described = jax.vmap(emission.describe)(states.theta)
        sampled = Sampled(states, 0, {}, np.zeros((cfg.chains, 0) + mask.shape, np.int32),
                          [np.zeros((cfg.chains, 0) + np.shape(described[n])[1:], np.asarray(described[n]).dtype)
                           for n in names], 0.0)
    sampled, clock = _sample(cfg, out, chunk_fn, chain_keys, sampled, names, _truth(ds, emission, data_out), mask,
                             t_start, progress)
    checkpoint.save(out, sampled)
    sampled = _with_final_draw(cfg, emission, sampled, names, mask.shape[1])
    sampled, failures, healthy = _healthy_chains(cfg, emission, out, sampled)
    compile_info = _compile_summary(compiled_before, clock.first_call, clock.sweep_time, data.mask.shape)
    if ahead is not None and ahead.seconds is not None:
        compile_info["compile_ahead_s"] = round(ahead.seconds, 3)
    results = RunResults(sampled, names, mask, np.asarray(ds["length"].values), clock.stopped, compile_info,
                         tuple(notes), failures, healthy)
    if failures:
        cfg = dataclasses.replace(cfg, chains=int(healthy.size))
    return RunResult(write_outputs(out, cfg, emission, results), emission, ds)


def _initial_states(sampler: BPHMMSampler, data, cfg: RunConfig, shapes_only: bool = False):
    """(chain keys (C, 2), initial states of every chain); with ``shapes_only`` the states' shapes and dtypes
    only (a run resumed from its checkpoint, whose states come from there: its start, which the fitted start
    spends seconds of fits on, is neither computed nor compiled)."""
    C = cfg.chains
    chain_keys, init_keys = programs.shared("keys", (C,), lambda: jax.jit(lambda seed: _chain_keys(seed, C)))(
        cfg.seed)
    # one compiled program, shared with the process's later runs of an equal sampler (eagerly, the emission's
    # fits would leave a compiled scan in JAX's caches for every run of a process)
    init_all = programs.shared("init", (sampler,), lambda: jax.jit(
        jax.vmap(lambda k, d, F, z: sampler.init(k, d, F, z), in_axes=(0, None, 0, 0))))
    if shapes_only:
        (N, T), K = data.mask.shape, sampler.config.num_modes
        return chain_keys, jax.eval_shape(init_all, init_keys, data, jax.ShapeDtypeStruct((C, N, K), bool),
                                          jax.ShapeDtypeStruct((C, N, T), jnp.int32))
    # every chain's start (C, N, K) and (C, N, T), arguments of the init program (never constants in it)
    F0, z0 = sampler.initial_segmentations(data, C, cfg.seed, cfg.init_spread)
    return chain_keys, init_all(init_keys, data, np.asarray(F0, bool), np.asarray(z0, np.int32))


def _chain_keys(seed, chains: int):
    """Every chain's key (C, 2) from the run's seed, and the key of its start (one program, where eagerly each
    random function compiled one of its own)."""
    chain_keys = jax.random.split(jax.random.PRNGKey(seed), chains)
    return chain_keys, jax.vmap(lambda k: jax.random.fold_in(k, 2**31 - 1))(chain_keys)


# --- the loop -------------------------------------------------------------------------------------------
class _Clock:
    """The time limit: how many sweeps the next chunk may run, from the rate of the calls after the first
    (which includes compilation), counted from the command's start ``t_start``."""

    def __init__(self, time_limit: float | None, t_start: float):
        self.time_limit, self.t_start = time_limit, t_start
        self.sweep_time = None  # seconds per sweep, measured on calls after the first
        self.first_call = None  # (seconds, sweeps) of the first call
        self.stopped = False

    def sweeps_next(self, n: int, have_records: bool) -> int:
        """Up to ``n`` sweeps that fit in the time left (at least one sweep is always run); 0 to stop."""
        if self.time_limit is None:
            return n
        left = self.time_limit - (time.time() - self.t_start)
        n = 1 if self.sweep_time is None else min(n, int(left / max(self.sweep_time, 1e-9)))
        if (n <= 0 or left <= 0) and have_records:
            self.stopped = True
            return 0
        return max(n, 1)

    def took(self, seconds: float, n: int) -> None:
        if self.first_call is None:
            self.first_call = (seconds, n)
        else:
            self.sweep_time = seconds / n


def _sample(cfg: RunConfig, out: Path, chunk_fn, chain_keys, sampled: Sampled, names, truth, mask, t_start: float,
            progress: bool):
    """(sampled, clock): chunks of sweeps until ``cfg.sweep_limit()`` or the time limit, checkpointed on the way."""
    clock = _Clock(cfg.time_limit, t_start)
    wall_before, last_ckpt = sampled.wall, time.time()
    limit = cfg.sweep_limit()
    bar = _Progress(None if cfg.sweeps is None and cfg.time_limit is not None else limit, cfg.chains,
                    enabled=progress)
    bar.update(sampled.sweeps, sampled.records)
    while sampled.sweeps < limit:
        n = clock.sweeps_next(min(cfg.chunk, limit - sampled.sweeps), bool(sampled.records))
        if n == 0:
            break
        t0 = time.time()
        states, rec = chunk_fn(sampled.states, chain_keys, sampled.sweeps, n)
        rec = jax.tree.map(lambda x: np.asarray(x)[:, :n], rec)
        clock.took(time.time() - t0, n)
        t1 = time.time()
        # wall-clock seconds since the command started at the end of each sweep (interpolated in the chunk)
        rec["elapsed_s"] = np.broadcast_to(wall_before + (t0 - t_start) + (t1 - t0) * (np.arange(n) + 1) / n,
                                           (cfg.chains, n))
        sampled = _append(cfg, sampled, states, rec, n, names, truth, mask)
        bar.update(sampled.sweeps, sampled.records)
        if time.time() - last_ckpt >= cfg.checkpoint_every and sampled.sweeps < limit:
            checkpoint.save(out, sampled._replace(wall=wall_before + time.time() - t_start))
            last_ckpt = time.time()
    bar.close()
    return sampled._replace(wall=wall_before + time.time() - t_start), clock


def _append(cfg: RunConfig, sampled: Sampled, states, rec: dict, n: int, names, truth, mask) -> Sampled:
    """``sampled`` after a chunk of ``n`` sweeps that ended in ``states`` with records ``rec``: records
    appended, chains that went non-finite frozen (npbrs.inference.guards), every ``z_thin``-th z kept."""
    z_chunk = rec.pop("z")[..., : mask.shape[1]]
    described = rec.pop("theta")
    theta_chunk = [np.asarray(described[name]) for name in names]
    if truth is not None:
        rec["hamming"] = _hamming_draws(z_chunk, truth, mask)
    records = {k: np.concatenate([sampled.records[k], v], 1) if k in sampled.records else v for k, v in rec.items()}
    failed_at = guards.first_failures(records)
    if (failed_at >= 0).any():  # freeze chains that went non-finite (see npbrs.inference.guards)
        records = guards.blank_failed_records(records, failed_at)
        states = guards.freeze_failed(sampled.states, states, failed_at >= 0)
    z_draws, theta_draws = sampled.z_draws, sampled.theta_draws
    keep = [t for t in range(n) if (sampled.sweeps + t + 1) % cfg.z_thin == 0]
    if keep:
        z_draws = np.concatenate([z_draws, z_chunk[:, keep]], 1)
        theta_draws = [np.concatenate([a, b[:, keep]], 1) for a, b in zip(theta_draws, theta_chunk)]
    return Sampled(states, sampled.sweeps + n, records, z_draws, theta_draws, sampled.wall)


def _with_final_draw(cfg: RunConfig, emission, sampled: Sampled, names, T_out: int) -> Sampled:
    """The last state's z and parameters as a thinned draw too, unless it is one already (not checkpointed)."""
    if sampled.z_draws.shape[1] and sampled.sweeps % cfg.z_thin == 0:
        return sampled
    states = sampled.states
    z_draws = np.concatenate([sampled.z_draws, np.asarray(states.z)[:, None, :, :T_out]], 1)
    described = jax.vmap(emission.describe)(states.theta)
    theta_draws = [np.concatenate([a, np.asarray(described[n])[:, None]], 1)
                   for a, n in zip(sampled.theta_draws, names)]
    return sampled._replace(z_draws=z_draws, theta_draws=theta_draws)


def _healthy_chains(cfg: RunConfig, emission, out: Path, sampled: Sampled):
    """(sampled, failures, healthy): the draws of the chains that stayed finite, [{chain, sweep}] of those
    that did not, and the healthy chains' indices. NumericalError when every chain failed, or any did in an
    exact run without ``drop_failed_chains`` (the checkpoint keeps every chain)."""
    failed_at = guards.first_failures(sampled.records)
    healthy = np.flatnonzero(failed_at < 0)
    failures = [{"chain": int(c), "sweep": int(failed_at[c]) + 1} for c in np.flatnonzero(failed_at >= 0)]
    where = ", ".join(f"chain {f['chain']} at sweep {f['sweep']}" for f in failures)
    if not healthy.size:
        raise NumericalError(f"{out}: every chain went non-finite (NaN or inf in the log joint or the "
                             f"hyperparameters): " + where)
    exact = bool(getattr(emission, "exact_update", False)) and not cfg.anneal
    if failures and exact and not cfg.drop_failed_chains:
        raise NumericalError(f"{out}: chain(s) went non-finite (NaN or inf in the log joint or the hyperparameters) "
                             f"in an exact run: {where}; to keep the healthy chains' draws, run `npbrs run --resume "
                             f"{out} --drop-failed-chains` (option drop_failed_chains; the checkpoint keeps every "
                             "chain)")
    if failures:  # the outputs hold the healthy chains only; the checkpoint keeps them all
        def pick(x):
            return x[healthy]

        sampled = Sampled(jax.tree.map(lambda x: x[jnp.asarray(healthy)], sampled.states), sampled.sweeps,
                          {k: pick(v) for k, v in sampled.records.items()}, pick(sampled.z_draws),
                          [pick(a) for a in sampled.theta_draws], sampled.wall)
    return sampled, failures, healthy


def _truth(ds, emission, data):
    """The true skills on the emission's steps (trajectory, time), for the per-sweep Hamming distance."""
    if "true_skill" not in ds:
        return None
    off = emission.time_offset
    T = data.mask.shape[1]
    return np.asarray(ds["true_skill"].values)[:, off : off + T].astype(np.int64)


def _hamming_draws(z_chunk, truth, mask):
    C, n = z_chunk.shape[:2]
    out = np.zeros((C, n))
    for c in range(C):
        for t in range(n):
            out[c, t] = hamming_distance(z_chunk[c, t], truth, mask)
    return out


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
            leaves = jax.tree.leaves((states, keys))
            if not all(getattr(x, "sharding", None) == chain_sharding for x in leaves):
                # from the host: splitting arrays held by one device compiles a slicing program per shape
                states, keys = jax.tree.map(np.asarray, (states, keys))
            states, keys = jax.device_put((states, keys), chain_sharding)
            return jitted(states, keys, start, n, data)

    call.jitted, call.chain_sharding = jitted, chain_sharding
    return call


def _build_chunk(sampler: BPHMMSampler, chunk: int, anneal, chains: int):
    """(jitted, chain_sharding): the jitted chunk of sweeps, and the sharding of its chain arguments (None when
    the chains run on one device)."""

    def hastings(t):
        if not anneal:
            return 1.0
        a, b = anneal
        return jnp.clip((t - a) / (b - a), 0.0, 1.0)

    @jax.jit
    def step(st, key, data, h):
        # one sweep and its record, traced once: the record's shapes below and the loop's body both call it with
        # the same argument types, so JAX reuses the one trace (tracing a sweep twice was a third of the chunk's
        # tracing); the nested jit is inlined by XLA, the computation is unchanged
        st, info = sampler.sweep(key, st, data, h)
        return st, record_arrays(sweep_record(sampler, st, info, data))

    def one_chain(state, key, start, n, data):
        # the record's shapes, by abstract evaluation (nothing of it enters the compiled computation)
        _, shapes = jax.eval_shape(step, state, jax.random.fold_in(key, start), data, hastings(start))
        rec0 = jax.tree.map(lambda x: jnp.zeros((chunk,) + x.shape, x.dtype), shapes)

        def body(t, carry):
            st, rec = carry
            st, r = step(st, jax.random.fold_in(key, start + t), data, hastings(start + t))
            rec = jax.tree.map(lambda buf, v: buf.at[t].set(v), rec, r)
            return st, rec

        return jax.lax.fori_loop(0, n, body, (state, rec0))

    # chains split over the host devices (one per core, see npbrs.cli), vectorised within each device
    d = max(x for x in range(1, jax.local_device_count() + 1) if chains % x == 0)
    if chains // d == 1:
        # one chain per device: its sweep traced as it is, without vmap over a block of one (batching the
        # traced sweep was about half of the chunk's tracing)
        @functools.wraps(one_chain)  # the program's name, jit(one_chain), as the summaries and tests know it
        def batched(states, keys, start, n, data):
            state = jax.tree.map(lambda x: x[0], states)
            return jax.tree.map(lambda x: x[None], one_chain(state, keys[0], start, n, data))
    else:
        batched = jax.vmap(one_chain, in_axes=(0, 0, None, None, None))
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



class _Progress:
    """A rich progress bar with sweeps/s, the mean log joint and the active skills."""

    def __init__(self, total, chains, enabled=True):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(),
            TextColumn("{task.completed} sweeps" if total is None else "{task.completed}/{task.total} sweeps"),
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
