"""A third-party domain end to end: skills of an ego vehicle in highway-env (the maintained Gymnasium
driving simulator), recorded with :func:`npbrs.domains.gym.record` and segmented by NPBRS.

The environment is ``highway-fast-v0`` with its own ``Kinematics`` observation (the ego vehicle and the
V - 1 nearest others, each ``presence, x, y, vx, vy``, normalised by highway-env: x by 100 m, y by the
road's 12 m, speeds by 40 m/s; the others relative to the ego, in order of distance) and its
``DiscreteMetaAction`` actions (LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER; target speeds 15, 20, 25,
30 m/s). One step is one second of driving. Three scripted skills drive the ego vehicle, each a function of
the observation alone:

- ``cruise_right``: keep to the right lane at the cruising speed 25 m/s;
- ``overtake_left``: move to the left lane and drive at 30 m/s;
- ``follow_slow``: stay in the lane and follow at 15 m/s.

Every skill keeps a headway: it brakes (SLOWER) when the car ahead in its lane is closer than about a
second, speeds up only when it is more than two seconds away, and changes lane only into a gap. The ego switches skill with probability ``--switch-prob`` per step
(sticky switching, :func:`npbrs.domains.gym.record`); an episode a crash ends is shorter. ``--vehicles`` sets
how many other vehicles share the road (highway-env's ``vehicles_count``, 8 by default). The recording is
cached in ``WORK/demos.nc`` (about 100 steps/s on a loaded core: the full one took 14 s) and
reused while the recording options are unchanged.

The demonstrations (no ``domain`` attribute, as any user's) are then segmented with the reward emission
on a model learned from them (``--emission rhirl --dynamics learned``), once with the automatic features
(radial basis functions of the standardised states, :mod:`npbrs.domains.demonstrations`), once with
:func:`gap_features` (``--features highway_showcase:gap_features``: the ego's lane and speed and the gap
ahead, the first hand-made features) and once with :func:`driving_features` (the ego's lane, speed and
lateral speed and a piecewise-linear cost of the time headway to the car ahead), and with the AR-Gaussian
emission (``ar``) as the baseline. Outputs: ``OUT/highway_env.md`` and
``.csv`` (the one-to-one Hamming distance, the many-to-one error, skills found against the true 3, wall
time of each run; for the rhirl runs the action log-likelihood of one reward per segment refitted to the true
and to the inferred segmentation, :func:`refit`; for every run what each inferred skill holds, :func:`census`) and
``OUT/highway_env.png`` (the segmentations against the truth,
:func:`_common.plot_segmentations`). ``--collect`` tabulates the runs already in ``WORK``.

The hand-made features plan one step ahead (``emission_options = {horizon = 1}``; the automatic row keeps the
learned model's depth 2): the learned forests predict the next state well and the one after it badly, and a
depth-1 planner's Q is linear in w, so its fit is a concave problem. Every run's chains start from windows of
``--init-window`` steps, by default one expected skill duration (1 / ``--switch-prob`` = 25 steps) instead of
npbrs's 10. Both were chosen by the held-out action log-likelihood of demonstrations the runs never saw, over
three seeds (docs/results/highway_env_notes.md, which also says why the skills are over-split).

Smoke test: ``python scripts/highway_showcase.py --trajectories 2 --length 20 --sweeps 2 --chains 1 --out /tmp/h
--work /tmp/h/work`` (a model is learned from at least 25 transitions).
The same recording from the command line: ``cd scripts && npbrs record highway-fast-v0 --policies
highway_showcase:SKILLS --env-kwargs '{"config": ...}' --out demos.nc`` (the module is importable from the
current directory).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

from npbrs._jaxsetup import prepare_environment

prepare_environment()  # one XLA host device per core so that chains run in parallel (before jax is imported)

import numpy as np  # noqa: E402

# The scripts' helper (_common) is imported inside the functions that run the script: npbrs record
# (--policies highway_showcase:SKILLS) and the tests import this module's skills from any folder.

__all__ = ["COLUMNS", "CONFIG", "ENV_ID", "HEADWAY_KNOTS", "LANES", "METHODS", "REFIT_STEPS", "SKILLS", "census",
           "cruise_right", "driving_features", "ego", "follow_slow", "gap_features", "main", "make_env",
           "overtake_left", "refit"]

ENV_ID = "highway-fast-v0"
LANES = 3
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)
#: highway-env's configuration of the showcase (its own Kinematics observation and discrete meta-actions)
CONFIG = {
    "observation": {"type": "Kinematics", "vehicles_count": 5, "features": ["presence", "x", "y", "vx", "vy"],
                    "features_range": {"x": [-100, 100], "y": [-12, 12], "vx": [-40, 40], "vy": [-40, 40]},
                    "absolute": False, "normalize": True, "see_behind": True},
    "action": {"type": "DiscreteMetaAction", "target_speeds": [15, 20, 25, 30]},
    "lanes_count": LANES,
    "vehicles_count": 8,
    "duration": 100,
}
#: the Kinematics columns of a vehicle (CONFIG's features)
COLUMNS = len(CONFIG["observation"]["features"])
# the Kinematics normalisation of CONFIG: x / 100 m, y / 12 m (3 lanes of 4 m), vx and vy / 40 m/s
_X, _Y, _V, _LANE_WIDTH = 100.0, 4.0 * LANES, 40.0, 4.0


def make_env(duration: int | None = None, vehicles: int | None = None):
    """The showcase's environment (``gymnasium.make(ENV_ID, config=CONFIG)``), optionally with a shorter
    ``duration`` (steps) or fewer other vehicles (for quick tests)."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    config = json.loads(json.dumps(CONFIG))
    if duration is not None:
        config["duration"] = int(duration)
    if vehicles is not None:
        config["vehicles_count"] = int(vehicles)
    return gym.make(ENV_ID, config=config)


def ego(obs) -> tuple[int, float]:
    """The ego vehicle's lane (0 = left) and speed (m/s) from a Kinematics observation (V, COLUMNS)."""
    return int(np.clip(round(float(obs[0, 2]) * _Y / _LANE_WIDTH), 0, LANES - 1)), float(obs[0, 3]) * _V


def _gap(obs, lane_offset: int = 0, behind: float = 0.0) -> float:
    """Metres to the nearest vehicle in the lane ``lane_offset`` lanes to the right (negative: left) that is
    ahead of the ego or less than ``behind`` metres behind it (inf when there is none)."""
    best = np.inf
    for present, x, y, *_ in obs[1:]:
        if present > 0.5 and abs(y * _Y - _LANE_WIDTH * lane_offset) < _LANE_WIDTH / 2 and x * _X > -behind:
            best = min(best, float(x) * _X)
    return best


def _free(obs, lane_offset: int, speed: float) -> bool:
    """Whether the neighbouring lane has room to move into: nobody within 12 m behind nor a second ahead."""
    return _gap(obs, lane_offset, behind=12.0) > max(speed, 15.0)


def _speed_to(obs, speed: float, target: float) -> int:
    """Towards the target speed, with a headway: brake when the car ahead is within a second, and speed up
    only when it is more than two seconds away (between the two, keep the speed)."""
    gap = _gap(obs)
    if gap < max(speed, 12.0):
        return SLOWER
    if speed > target + 2.0:
        return SLOWER
    if speed < target - 2.0 and gap > 2.0 * max(speed, 12.0):
        return FASTER
    return IDLE


def cruise_right(obs) -> int:
    """Keep to the right lane at the cruising speed (25 m/s)."""
    lane, speed = ego(obs)
    if lane < LANES - 1 and _free(obs, 1, speed):
        return LANE_RIGHT
    return _speed_to(obs, speed, 25.0)


def overtake_left(obs) -> int:
    """Overtake on the left: move to the left lane and drive fast (30 m/s)."""
    lane, speed = ego(obs)
    if lane > 0 and _free(obs, -1, speed):
        return LANE_LEFT
    return _speed_to(obs, speed, 30.0)


def follow_slow(obs) -> int:
    """Follow slowly: stay in the lane at 15 m/s, keeping a headway to the car ahead."""
    _, speed = ego(obs)
    return _speed_to(obs, speed, 15.0)


#: the labelled skills, in the order of ``true_skill``
SKILLS = {"cruise_right": cruise_right, "overtake_left": overtake_left, "follow_slow": follow_slow}


def gap_features(states):
    """The first driving features, from flattened Kinematics states (..., V * COLUMNS) -> (..., 8): the lane and
    speed bumps of :func:`driving_features` and exp(-g / 20 m), g the gap to the nearest vehicle ahead in the
    ego's lane (``--features highway_showcase:gap_features``; kept as the table's reference row)."""
    states = np.asarray(states, dtype=np.float64)
    obs = states.reshape(states.shape[:-1] + (-1, COLUMNS))
    phi = driving_features(states)[..., :7]
    others = obs[..., 1:, :]
    ahead = (others[..., 0] > 0.5) & (np.abs(others[..., 2] * _Y) < _LANE_WIDTH / 2) & (others[..., 1] > 0)
    gap = np.min(np.where(ahead, others[..., 1] * _X, np.inf), axis=-1)
    return np.concatenate([phi, np.exp(-gap / 20.0)[..., None]], axis=-1)


#: the time headways (s) of the hinges of :func:`driving_features`
HEADWAY_KNOTS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


def driving_features(states):
    """Reward features a driver would name, from flattened Kinematics states (..., V * COLUMNS) -> (..., 13).

    phi = (exp(-(l - j)^2 / (2 * 0.35^2)) for the lanes j = 0, 1, 2, where l = y / 4 m is the ego's lateral
    position in lanes; exp(-(v - c)^2 / (2 * 2.5^2)) for the speeds c = 15, 20, 25, 30 m/s; the lateral speed
    1 - exp(-vy^2 / (2 * (1 m/s)^2)) (how much the ego is changing lane); and max(0, c - h) / c for the time
    headways c = 1, 1.5, 2, 2.5, 3 s (:data:`HEADWAY_KNOTS`), h = g / v the seconds to the nearest vehicle
    ahead in the ego's lane at its speed (g metres; no vehicle: no headway cost)). The hinges are a
    piecewise-linear basis of the headway cost, so that a reward can say how much closing in costs at each
    headway (a driver's "two-second rule" is one such cost). For ``npbrs run --features
    highway_showcase:driving_features``."""
    states = np.asarray(states, dtype=np.float64)
    obs = states.reshape(states.shape[:-1] + (-1, COLUMNS))
    lane = obs[..., 0, 2] * _Y / _LANE_WIDTH
    speed = obs[..., 0, 3] * _V
    lateral = obs[..., 0, 4] * _V
    others = obs[..., 1:, :]
    ahead = (others[..., 0] > 0.5) & (np.abs(others[..., 2] * _Y) < _LANE_WIDTH / 2) & (others[..., 1] > 0)
    gap = np.min(np.where(ahead, others[..., 1] * _X, np.inf), axis=-1)
    headway = gap / np.maximum(speed, 1.0)
    lanes = np.exp(-((lane[..., None] - np.arange(LANES)) ** 2) / (2 * 0.35**2))
    speeds = np.exp(-((speed[..., None] - np.array([15.0, 20.0, 25.0, 30.0])) ** 2) / (2 * 2.5**2))
    knots = np.array(HEADWAY_KNOTS)
    hinges = np.maximum(0.0, knots - np.where(np.isfinite(headway), headway, knots[-1])[..., None]) / knots
    return np.concatenate([lanes, speeds, (1.0 - np.exp(-lateral**2 / 2.0))[..., None], hinges], axis=-1)


#: run name -> (bar label, RunConfig options)
METHODS = {"rhirl": ("rhirl + learned dynamics (automatic features)", {"emission": "rhirl", "dynamics": "learned"}),
           "rhirl_gap": ("rhirl + learned dynamics (lane, speed and gap features, depth 1)",
                         {"emission": "rhirl", "dynamics": "learned", "features": "highway_showcase:gap_features",
                          "emission_options": {"horizon": 1}}),
           "rhirl_driving": ("rhirl + learned dynamics (driving features, depth 1)",
                             {"emission": "rhirl", "dynamics": "learned",
                              "features": "highway_showcase:driving_features", "emission_options": {"horizon": 1}}),
           "ar": ("ar (baseline)", {"emission": "ar"})}


def parse_args(argv) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    from _common import RESULTS, add_run_arguments

    parser = argparse.ArgumentParser(description="Record highway-env skills and segment them with NPBRS.")
    parser.add_argument("--trajectories", type=int, default=16, help="episodes to record")
    parser.add_argument("--length", type=int, default=100, help="most steps per episode (one step = 1 s)")
    parser.add_argument("--switch-prob", type=float, default=0.04, help="skill switch chance per step")
    parser.add_argument("--seed", type=int, default=0, help="seed of the recording and the runs")
    parser.add_argument("--vehicles", type=int, default=CONFIG["vehicles_count"],
                        help="other vehicles on the road (highway-env's vehicles_count; fewer: lighter traffic)")
    add_run_arguments(parser, sweeps=300, chains=2, num_modes=12, time_limit=400.0)
    parser.add_argument("--methods", default="rhirl,rhirl_gap,rhirl_driving,ar",
                        help=f"comma-separated among {', '.join(METHODS)}")
    parser.add_argument("--show", type=int, default=4, help="trajectories drawn")
    parser.add_argument("--init-window", type=int, default=None,
                        help="window of the chains' start in steps (RunConfig.init_window); default: the expected "
                             "skill duration 1 / --switch-prob (at most --length), 0 for npbrs's own 10")
    parser.add_argument("--min-duration", type=int, default=1,
                        help="the runs' shortest skill in steps (RunConfig.min_duration; one step = 1 s)")
    parser.add_argument("--collect", action="store_true",
                        help="run nothing: tabulate and draw the methods' runs already in WORK")
    parser.add_argument("--out", type=Path, default=RESULTS, help="directory of the results")
    parser.add_argument("--work", type=Path, default=Path("runs") / "highway_env",
                        help="directory of the cached recording and the run directories")
    args = parser.parse_args(argv)
    if args.init_window is None:  # one window per expected skill (module docstring)
        window = min(round(1.0 / args.switch_prob), args.length) if args.switch_prob > 0 else 0
        args.init_window = window if window >= 2 else 0
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(args.methods) - set(METHODS))
    if unknown or not args.methods:
        parser.error(f"--methods: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(METHODS)}")
    return args


def recording(args):
    """The demonstrations: ``WORK/demos.nc`` when it was recorded with the same options, else a new recording."""
    from npbrs.domains.gym import record
    from npbrs.errors import InputError
    from npbrs.io import load_demonstrations, save_demonstrations

    config = {**CONFIG, "vehicles_count": args.vehicles}
    key = json.dumps({"trajectories": args.trajectories, "length": args.length, "switch_prob": args.switch_prob,
                      "seed": args.seed, "config": config, "skills": list(SKILLS)}, sort_keys=True)
    path = args.work / "demos.nc"
    if path.exists():
        try:
            demos = load_demonstrations(path)
        except InputError:
            demos = None
        if demos is not None and demos.attrs.get("showcase") == key:
            print(f"reusing the recording {path}")
            return demos, float(demos.attrs["record_wall_s"])
    args.work.mkdir(parents=True, exist_ok=True)
    env = make_env(duration=args.length, vehicles=args.vehicles)
    start = time.perf_counter()
    demos = record(env, SKILLS, args.trajectories, args.length, args.switch_prob, args.seed)
    wall = time.perf_counter() - start
    env.close()
    demos.attrs.update(showcase=key, record_wall_s=wall, env_kwargs=json.dumps({"config": config}, sort_keys=True))
    save_demonstrations(demos, path)
    print(f"recorded {path}: {int(demos['length'].sum())} steps in {wall:.1f} s "
          f"({int(demos['terminated'].sum())} of {args.trajectories} episodes ended by a crash)")
    return demos, wall


def segment(args, demos) -> dict:
    """Run every method on the cached recording (or, with ``--collect``, read the runs already in WORK);
    {method: (z (N, T), {mode: true skill holding > 50% of its steps, or None}, summary)}."""
    import xarray as xr

    from npbrs.analysis.evaluate import dataset_segmentation
    from npbrs.analysis.metrics import majority_labels
    from npbrs import RunConfig, run

    truth = demos["true_skill"].values
    mask = np.arange(demos.sizes["time"])[None, :] < demos["length"].values[:, None]
    result = {}
    for method in args.methods:
        if not args.collect:
            cfg = RunConfig(demos=str(args.work / "demos.nc"), chains=args.chains, sweeps=args.sweeps,
                            time_limit=args.time_limit, seed=args.seed, num_modes=args.num_modes,
                            init_window=args.init_window, min_duration=args.min_duration, **METHODS[method][1])
            run(cfg, args.work / method, overwrite=True, progress=False)
        summary = json.loads((args.work / method / "summary.json").read_text())
        with xr.open_dataset(args.work / method / "segmentation.nc", engine="h5netcdf") as seg:
            z = dataset_segmentation(seg["z"].values, int(seg.attrs["time_offset"]), demos.sizes["time"])
        labels = majority_labels(z, truth, mask)
        result[method] = (z, {int(k): None if v is None else int(v) for k, v in labels.items()}, summary)
        print(f"{method}: Hamming {summary['hamming']:.3f}, {summary['n_skills']} skills, {summary['wall_s']:.0f} s")
    return result


#: Adam steps of the refits of :func:`refit` (the sampler's fits are warm-started, 15 steps per sweep)
REFIT_STEPS = 2000


def refit(args, method: str, segmentations: dict) -> dict:
    """How well one reward per segment label explains the actions: for each segmentation (name -> z (N, T),
    labels any integers, padded steps ignored) the rhirl emission of ``method`` refits one reward per label
    (MAP, :data:`REFIT_STEPS` Adam steps from w = 0, the emission's :meth:`fit`) and scores the actions
    under it; {name: (log-likelihood per scored step, fraction of steps whose action is the most probable)}.

    Under the true segmentation this is the best the reward family does with a reward per true skill; a
    segmentation that splits the skills scores higher, and by how much says what the split buys."""
    from npbrs import RunConfig
    from npbrs.inference.emissions import build_emission, demonstrations

    options = dict(METHODS[method][1])
    options["emission_options"] = {**options.get("emission_options", {}), "propose_steps": REFIT_STEPS}
    cfg = RunConfig(demos=str(args.work / "demos.nc"), seed=args.seed, **options)
    ds, _ = demonstrations(cfg)
    emission, planned = build_emission(cfg, ds)
    data = emission.prepare(planned)
    mask = np.asarray(data.mask)
    out = {}
    for name, z in segmentations.items():
        labels, index = np.unique(np.where(mask, z, z[mask][0]), return_inverse=True)
        index = index.reshape(z.shape)
        theta = emission.fit(data, index, len(labels))
        log_pi = np.asarray(emission.log_policy(theta, data))  # (A, N, T, K)
        own = np.take_along_axis(log_pi, index[None, :, :, None], axis=3)[..., 0]
        chosen = np.take_along_axis(own, np.asarray(data.action)[None], axis=0)[0]
        correct = own.argmax(axis=0) == np.asarray(data.action)
        out[name] = (float(chosen[mask].mean()), float(correct[mask].mean()))
    return out


def census(demos, z, labels) -> str:
    """What each inferred skill holds: its steps by true skill (A, B, C in the order of :data:`SKILLS`), the
    ego's median speed, its steps by lane (left/middle/right) and its most frequent action; one line per
    skill of at least 1% of the steps, largest first."""
    from _common import mode_names

    mask = np.arange(demos.sizes["time"])[None, :] < demos["length"].values[:, None]
    truth, action = demos["true_skill"].values, demos["action"].values
    obs = demos["state"].values.reshape(demos["state"].shape[:2] + (-1, COLUMNS))
    lane = np.clip(np.round(obs[..., 0, 2] * _Y / _LANE_WIDTH), 0, LANES - 1).astype(int)
    speed = obs[..., 0, 3] * _V
    names = mode_names(labels, np.where(mask, z, -1))
    action_names = str(demos.attrs.get("action_names", "")).split(",")
    parts = []
    for mode in sorted(labels, key=lambda m: -int((mask & (z == m)).sum())):
        steps = mask & (z == mode)
        if steps.sum() < 0.01 * mask.sum():
            continue
        held = ", ".join(f"{chr(ord('A') + k)} {int((truth[steps] == k).sum())}" for k in range(len(SKILLS)))
        top = int(np.bincount(action[steps], minlength=len(action_names)).argmax())
        lanes = "/".join(str(int((lane[steps] == j).sum())) for j in range(LANES))
        parts.append(f"{names[mode][0]}: {int(steps.sum())} steps ({held}), {np.median(speed[steps]):.0f} m/s, "
                     f"lanes {lanes}, {100 * np.mean(action[steps] == top):.0f}% {action_names[top]}")
    return "; ".join(parts)


def write_results(args, demos, record_wall: float, result: dict) -> list[Path]:
    """The table (Markdown and CSV) and the figure."""
    import datetime
    import platform

    from _common import plot_segmentations

    from npbrs.analysis.metrics import hamming_many_to_one

    args.out.mkdir(parents=True, exist_ok=True)
    truth = demos["true_skill"].values
    mask = np.arange(demos.sizes["time"])[None, :] < demos["length"].values[:, None]
    rows = []
    for method, (z, labels, summary) in result.items():
        # many-to-one: every inferred skill read as the true skill holding more than half of its steps (none:
        # an error), npbrs.analysis.metrics.hamming_many_to_one with the thesis's threshold
        error = hamming_many_to_one(z, truth, mask, threshold=0.5)
        merged = np.where(mask, z, -1)  # every inferred skill replaced by its majority true skill (none: kept)
        for mode, label in labels.items():
            merged[mask & (z == mode)] = mode if label is None else int(z.max()) + 1 + label
        fits = refit(args, method, {"truth": truth, "inferred": z, "merged": merged}) \
            if METHODS[method][1]["emission"] == "rhirl" else {}
        rows.append({"method": METHODS[method][0], "hamming": round(float(summary["hamming"]), 4),
                     "many_to_one_error": round(float(error), 4),
                     "skills_found": int(summary["n_skills"]), "true_skills": int(summary["true_skills"]),
                     "sweeps": int(summary["sweeps"]), "chains": int(summary.get("chains", args.chains)),
                     "wall_s": round(float(summary["wall_s"]), 1),
                     **{f"refit_{name}_{what}": round(fit[i], 4) for name, fit in fits.items()
                        for i, what in enumerate(("log_lik", "accuracy"))}})
    csv_path = args.out / "highway_env.csv"
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(max(rows, key=len)))
        writer.writeheader()
        writer.writerows(rows)
    lengths = demos["length"].values
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        "# highway-env showcase: skills of a scripted ego vehicle",
        "",
        f"`python scripts/highway_showcase.py --trajectories {args.trajectories} --length {args.length} "
        f"--switch-prob {args.switch_prob} --seed {args.seed} --sweeps {args.sweeps} --chains {args.chains} "
        f"--num-modes {args.num_modes} --init-window {args.init_window}"
        + ("" if args.min_duration == 1 else f" --min-duration {args.min_duration}")
        + ("" if args.time_limit is None else f" --time-limit {args.time_limit:g}")
        + f"` ({datetime.date.today().isoformat()}, {platform.machine()}, "
        f"{os.cpu_count()} cores, load {load:.1f} at the end).",
        "",
        f"Recording: {ENV_ID} (highway-env), Kinematics observations of {CONFIG['observation']['vehicles_count']} "
        f"vehicles ({demos.sizes['state_dim']} state variables), 5 discrete meta-actions, skills "
        f"{', '.join(SKILLS)}; {len(lengths)} episodes of {int(lengths.min())}-{int(lengths.max())} steps "
        f"({int(lengths.sum())} in all; {int(demos['terminated'].sum())} ended by a crash), recorded in "
        f"{record_wall:.0f} s.",
        "",
        "| method | Hamming | many-to-one error | skills found | true skills | sweeps x chains | wall s | "
        "refit: true segmentation | refit: inferred | refit: inferred, merged by majority |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def fit_cell(row, name):
        if f"refit_{name}_log_lik" not in row:
            return "—"
        return f"{row[f'refit_{name}_log_lik']:.3f} ({100 * row[f'refit_{name}_accuracy']:.0f}%)"

    for row in rows:
        lines.append(f"| {row['method']} | {row['hamming']:.3f} | {row['many_to_one_error']:.3f} | "
                     f"{row['skills_found']} | {row['true_skills']} | {row['sweeps']} x {row['chains']} | "
                     f"{row['wall_s']:.0f} | {fit_cell(row, 'truth')} | {fit_cell(row, 'inferred')} | "
                     f"{fit_cell(row, 'merged')} |")
    lines += ["", "Hamming: one-to-one Hungarian alignment of the inferred skills to the true ones, unmatched skills' "
              "steps counting as errors (summary.json's `hamming`). Many-to-one error: every inferred skill read "
              "as the true skill holding more than half of its steps (none: an error), so a true skill split "
              "into several inferred ones costs nothing. Wall time includes compilation. Refit: the action "
              "log-likelihood per step (and the share of steps whose action is the most probable) of one reward per "
              "segment, refitted to the true segmentation and to the inferred one by the method's emission "
              f"(`refit` of scripts/highway_showcase.py, {REFIT_STEPS} Adam steps): what a reward per true skill "
              "can explain, and what the inferred segmentation's extra skills buy; merged by majority: the inferred "
              "segmentation with the skills that share a majority true skill made one (its many-to-one reading).", "",
              "Target (issue 16): Hamming <= 0.2 with the number of skills within one of the truth. Why the skills "
              "are over-split, and the experiments behind the features and the settings: highway_env_notes.md.", "",
              "What the inferred skills hold (true skills "
              + ", ".join(f"{chr(ord('A') + k)} = {name}" for k, name in enumerate(SKILLS)) + "; the figure's names):",
              ""]
    lines += [f"- {METHODS[method][0]}: {census(demos, z, labels)}" for method, (z, labels, _) in result.items()]
    lines.append("")
    md_path = args.out / "highway_env.md"
    md_path.write_text("\n".join(lines))
    png_path = args.out / "highway_env.png"
    plot_segmentations(demos, {m: (z, labels) for m, (z, labels, _) in result.items()}, args.show,
                       "highway-env: segmentations of the scripted ego vehicle", png_path,
                       labels={m: METHODS[m][0] for m in result})
    print("\n".join(lines))
    return [md_path, csv_path, png_path]


def main(argv=None) -> int:
    """Record (or reuse) the demonstrations, segment them with every method and write the results."""
    from _common import start_jax

    args = parse_args(argv)
    start_jax()
    demos, wall = recording(args)
    result = segment(args, demos)
    for path in write_results(args, demos, wall, result):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
