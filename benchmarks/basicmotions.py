"""BasicMotions benchmark (real smart-watch recordings, ``ar`` emission) beside a Gaussian HMM told the truth.

Data: sktime 1.3.0's BasicMotions (``pip install 'npbrs[real]'``; the .ts files inside the sktime wheel, read
by :mod:`npbrs.io.tsfile` without importing sktime or downloading anything): a smart watch's 3-d accelerometer
and 3-d gyroscope at 10 Hz, 80 recordings of 10 s (100 steps), 20 each of standing, running, walking and
badminton, split by the archive into 40 TRAIN and 40 TEST recordings. Training demonstrations: 8 sequences
of 4 TRAIN recordings, each sequence the 4 activities in a random order (seed 0,
:func:`npbrs.io.tsfile.concatenate_recordings`), 3200 steps with ``true_skill`` the activity. Held-out
demonstrations: 4 sequences of 4 TEST recordings (seed 1), recordings the runs never see.

Each npbrs row is ``npbrs run --emission ar`` through the Python API (one chain, ``--time-limit`` seconds,
compile included) with the held-out file as ``holdout``; the baseline is hmmlearn's GaussianHMM (full
covariances) told the true number of behaviours (4; the best of ``--hmm-restarts`` EM fits by training
log-likelihood, Viterbi states). Both report one-to-one (Hungarian) and many-to-one Hamming
(npbrs.analysis.metrics) and the number of behaviours used, in-sample and held out, on the steps t >= 1 (the
AR(1) emission's scored steps). ``--mocap6 DIR`` adds the HMM on mocap6 (12 behaviours, in-sample).

    python benchmarks/basicmotions.py --seeds 1 2 --time-limit 120          # docs/results/basicmotions.{md,csv}
    python benchmarks/basicmotions.py --grid --seeds 1 --time-limit 120     # docs/results/basicmotions_grid.{md,csv}

``--grid``: the granularity settings (docs/results/real_recordings.md) one at a time, each scored on the
held-out sequences, the setting chosen by held-out log density per step (npbrs.analysis.granularity; the
standardised setting's density is put back on the recorded scale by its Jacobian), its Hamming beside.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the granularity grid of ``--grid``: name -> RunConfig changes (``standardise`` is handled here)
GRID = {
    "default": {},
    "standardised": {"standardise": True},
    "AR(2)": {"ar_order": 2},
    "kappa~Ga(1,0.002)": {"hyper": {"kappa_rate": 0.002}},
    "kappa~Ga(1,0.2)": {"hyper": {"kappa_rate": 0.2}},
    "alpha~Ga(1,1)": {"hyper": {"alpha_rate": 1.0}},
    "S0 scale 2": {"emission_options": {"scale": 2.0}},
    "S0 scale 8": {"emission_options": {"scale": 8.0}},
    "kappa~Ga(1,0.002), S0 scale 8": {"hyper": {"kappa_rate": 0.002}, "emission_options": {"scale": 8.0}},
    "kappa~Ga(1,0.002), standardised": {"hyper": {"kappa_rate": 0.002}, "standardise": True},
    "min duration 5": {"min_duration": 5},
    "min duration 10": {"min_duration": 10},
}


def data_files(runs: Path, standardise: bool) -> tuple[Path, Path, float]:
    """(training file, held-out file, log-density offset per step back to the recorded scale)."""
    import numpy as np

    from npbrs.io import save_demonstrations
    from npbrs.io.tsfile import basicmotions

    tag = "_std" if standardise else ""
    train = basicmotions("TRAIN", n_sequences=8, per_sequence=4, seed=0, standardise=standardise)
    scaling = (np.array(train.attrs["channel_mean"].split(","), float),
               np.array(train.attrs["channel_std"].split(","), float))
    # held-out data standardised with the training recordings' means and deviations
    held = basicmotions("TEST", n_sequences=4, per_sequence=4, seed=1, standardise=scaling if standardise else False)
    train_path, held_path = runs / f"train{tag}.nc", runs / f"heldout{tag}.nc"
    save_demonstrations(train, train_path)
    save_demonstrations(held, held_path)
    offset = -float(np.log(np.array(train.attrs["channel_std"].split(","), float)).sum())
    return train_path, held_path, offset


def hmm_baseline(train, held, n_states: int, seed: int, restarts: int = 5, offset: int = 1) -> dict:
    """A GaussianHMM (full covariances) with ``n_states`` states fitted by EM to ``train`` (the best of
    ``restarts`` seeds by training log-likelihood); Viterbi states scored on the steps t >= offset."""
    import numpy as np

    try:
        from hmmlearn.hmm import GaussianHMM
    except ImportError as err:  # pragma: no cover - the optional extra
        raise SystemExit("the HMM baseline needs hmmlearn: pip install 'npbrs[real]'") from err
    from npbrs.analysis.metrics import count_skills, count_switches, hamming_distance, hamming_many_to_one

    def stacked(ds):
        lengths = ds["length"].values.astype(int)
        X = np.concatenate([ds["state"].values[i, :n] for i, n in enumerate(lengths)])
        return X, lengths

    def decode(model, ds):
        X, lengths = stacked(ds)
        z = np.full(ds["true_skill"].shape, -1, np.int64)
        states = model.predict(X, lengths)
        starts = np.concatenate([[0], np.cumsum(lengths)])
        for i, n in enumerate(lengths):
            z[i, :n] = states[starts[i] : starts[i + 1]]
        steps = np.arange(z.shape[1])[None, :]
        mask = (steps < lengths[:, None]) & (steps >= offset)
        truth = ds["true_skill"].values.astype(np.int64)
        return {"hamming": hamming_distance(z, truth, mask), "hamming_many_to_one": hamming_many_to_one(z, truth, mask),
                "skills": count_skills(z, mask), "true_skills": count_skills(truth, mask),
                "switches": float(count_switches(z, mask).mean()),
                "true_switches": float(count_switches(truth, mask).mean())}

    X, lengths = stacked(train)
    best, best_ll = None, -np.inf
    t0 = time.perf_counter()
    for r in range(restarts):
        model = GaussianHMM(n_components=n_states, covariance_type="full", n_iter=200, tol=1e-4,
                            random_state=seed * 1000 + r, min_covar=1e-4)
        model.fit(X, lengths)
        ll = model.score(X, lengths)
        if ll > best_ll:
            best, best_ll = model, ll
    row = {"method": f"Gaussian HMM, {n_states} states (told)", "seed": seed, "wall_s": time.perf_counter() - t0}
    own = decode(best, train)
    row.update(hamming=own["hamming"], hamming_many_to_one=own["hamming_many_to_one"], n_skills=own["skills"],
               true_skills=own["true_skills"], switches=own["switches"], true_switches=own["true_switches"])
    if held is not None:
        Xh, lh = stacked(held)
        out = decode(best, held)
        row.update(heldout_log_density=float(best.score(Xh, lh) / Xh.shape[0]), heldout_hamming=out["hamming"],
                   heldout_hamming_many_to_one=out["hamming_many_to_one"], heldout_skills_used=out["skills"])
    return row


def npbrs_row(summary: dict, name: str, seed: int, offset: float = 0.0) -> dict:
    held = summary.get("heldout", {})
    row = {"method": f"npbrs ar, {name}", "seed": seed, "wall_s": summary["wall_s"], "sweeps": summary["sweeps"],
           "hamming": summary["hamming"], "hamming_many_to_one": summary["hamming_many_to_one"],
           "n_skills": summary["n_skills"], "true_skills": summary["true_skills"],
           "switches": summary["switches_per_trajectory"], "true_switches": summary["true_switches_per_trajectory"]}
    if "state_log_density_per_step" in held:
        row.update(heldout_log_density=held["state_log_density_per_step"] + offset, heldout_hamming=held["hamming"],
                   heldout_hamming_many_to_one=held["hamming_many_to_one"], heldout_skills_used=held["skills_used"])
    elif held:
        row["heldout_error"] = held.get("error", "?")
    return row


COLS = ["method", "seed", "sweeps", "wall_s", "hamming", "hamming_many_to_one", "n_skills", "true_skills", "switches",
        "true_switches",
        "heldout_log_density", "heldout_hamming", "heldout_hamming_many_to_one", "heldout_skills_used", "chosen"]


def table(rows) -> str:
    cols = [c for c in COLS if any(c in r for r in rows)]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.3f}" if isinstance(v, float) else ("**yes**" if v is True else
                                                                 ("" if v is False else str(v))))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(out: Path, stem: str, title: str, text: str, rows) -> None:
    out.mkdir(parents=True, exist_ok=True)
    machine = (f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end, "
               f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    body = f"# {title}\n\nMachine: {machine}. {text}\n\n{table(rows)}\n"
    (out / f"{stem}.md").write_text(body)
    cols = [c for c in COLS if any(c in r for r in rows)]
    with open(out / f"{stem}.csv", "w") as fh:
        fh.write(",".join(cols) + "\n")
        for r in rows:
            fh.write(",".join(str(r.get(c, "")) for c in cols) + "\n")
    print(body, flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--time-limit", type=float, default=120.0)
    p.add_argument("--sweeps", type=int, default=None,
                   help="at most this many sweeps per run as well (settings that compile anew then get as many "
                        "sweeps as those that load the compiled sweep from the cache, with a longer --time-limit)")
    p.add_argument("--grid", action="store_true", help="the granularity grid (module docstring)")
    p.add_argument("--settings", nargs="*", default=None,
                   help="with --grid, run these settings of GRID only (none: only rewrite the table from the runs)")
    p.add_argument("--hmm-only", action="store_true", help="only the HMM rows (seconds)")
    p.add_argument("--hmm-restarts", type=int, default=5)
    p.add_argument("--from-grid", action="store_true",
                   help="the npbrs rows from the default setting's --grid runs under --runs (no new npbrs run)")
    p.add_argument("--mocap6", default=None, help="mocap6 folder: add the HMM on mocap6 (12 states)")
    p.add_argument("--out", default=str(ROOT / "docs" / "results"))
    p.add_argument("--runs", default="/tmp/npbrs-basicmotions-runs")
    p.add_argument("--tag", default="")
    args = p.parse_args(argv)

    from npbrs._jaxsetup import configure_jax, prepare_environment

    prepare_environment()
    configure_jax()
    from npbrs import RunConfig, run
    from npbrs.analysis.granularity import choose_by_heldout, run_grid
    from npbrs.io import load_demonstrations

    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    train_path, held_path, _ = data_files(runs, standardise=False)
    train, held = load_demonstrations(train_path), load_demonstrations(held_path)
    out = Path(args.out)
    tag = f"_{args.tag}" if args.tag else ""
    data_text = ("Training: 8 sequences of 4 BasicMotions TRAIN recordings (seed 0), 3200 steps, 6 channels as "
                 "recorded; held out: 4 sequences of 4 TEST recordings (seed 1). Hamming on steps t >= 1; "
                 "heldout_log_density: the held-out posterior-predictive log density per step of the states as "
                 "recorded (npbrs: npbrs.analysis.heldout; HMM: its forward log-likelihood per step).")
    if args.grid:
        base = RunConfig(demos=str(train_path), emission="ar", chains=1, sweeps=args.sweeps, time_limit=args.time_limit,
                         holdout=str(held_path))
        names = list(GRID) if args.settings is None else args.settings  # --settings with none: only the table
        for seed in args.seeds:
            settings, offsets = {}, {}
            for name in names:
                changes = dict(GRID[name])
                if changes.pop("standardise", False):
                    std_train, std_held, offsets[name] = data_files(runs, standardise=True)
                    changes.update(demos=str(std_train), holdout=str(std_held))
                settings[name] = {"seed": seed, **changes}
            if settings:
                run_grid(base, settings, runs / f"grid_s{seed}", offsets=offsets)
            # the table: every setting of GRID run so far for this seed (also by earlier calls), chosen among all
            rows = []
            for name in GRID:
                path = runs / f"grid_s{seed}" / name / "summary.json"
                if path.exists():
                    offset = data_files(runs, standardise=True)[2] if GRID[name].get("standardise") else 0.0
                    rows.append(npbrs_row(json.loads(path.read_text()), name, seed, offset))
            chosen = choose_by_heldout(rows)
            for i, row in enumerate(rows):
                row["chosen"] = i == chosen
                print(json.dumps(row), flush=True)
            limit = f"at most {args.time_limit:g} s" + (f" and {args.sweeps} sweeps" if args.sweeps else "")
            write(out, f"basicmotions_grid{tag}_s{seed}", "BasicMotions: granularity settings of the ar emission, "
                  "chosen by held-out log density", data_text + f" One chain, {limit} per setting "
                  "(compile included; see the sweeps column). chosen: the largest held-out log density per step "
                  "(npbrs.analysis.granularity.choose_by_heldout); the labels do not enter the choice.", rows)
        return 0

    rows = []
    for seed in args.seeds:
        rows.append(hmm_baseline(train, held, 4, seed, args.hmm_restarts))
        print(json.dumps(rows[-1]), flush=True)
    if args.from_grid:
        for seed in args.seeds:  # the default setting's runs of --grid, instead of running again
            path = runs / f"grid_s{seed}" / "default" / "summary.json"
            if path.exists():
                rows.append(npbrs_row(json.loads(path.read_text()), "default", seed))
    elif not args.hmm_only:
        for seed in args.seeds:
            cfg = RunConfig(demos=str(train_path), emission="ar", chains=1, sweeps=None, seed=seed,
                            time_limit=args.time_limit, holdout=str(held_path))
            summary = run(cfg, runs / f"ar_s{seed}", overwrite=True, progress=False)
            rows.append(npbrs_row(summary, "default", seed))
            print(json.dumps(rows[-1]), flush=True)
    if args.mocap6:
        from npbrs.io import load_mocap6

        mocap = load_mocap6(args.mocap6)
        for seed in args.seeds:
            row = hmm_baseline(mocap, None, 12, seed, args.hmm_restarts)
            row["method"] = "mocap6: " + row["method"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    write(out, f"basicmotions{tag}", "BasicMotions: npbrs ar against a Gaussian HMM told the number of behaviours",
          data_text + (" npbrs: the default setting's --grid run (its sweeps and wall time in the row)."
                       if args.from_grid else f" npbrs: one chain, {args.time_limit:g} s (compile included), default settings."), rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
