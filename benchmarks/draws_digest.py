"""Digests of every draw of a fixed set of short runs, to show that a refactor keeps the draws bit-identical.

    python benchmarks/draws_digest.py --out before.json                 # record
    python benchmarks/draws_digest.py --compare before.json             # run again and compare
    python benchmarks/draws_digest.py --only highway-irl --compare before.json

The runs cover every emission and the three data sets of the recorded comparison (highway, mocap6, boat):
highway with irl (2 chains), subgoal and single; mocap6 with ar (2 chains, overdispersed starts); boat with rhirl
on the true and on the learned lookahead model; and the suite's tiny AR problem with held-out evaluation. Each
variable of draws.nc (every group), z_draws.nc and segmentation.nc is hashed by its bytes, dtype and shape;
the deterministic figures of summary.json are kept as values. Timing variables are left out.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MOCAP6 = ROOT.parent / "shared" / "data" / "mocap6"

#: name -> (data set, RunConfig options)
RUNS = {
    "highway-irl": ("highway", dict(emission="irl", chains=2, sweeps=6, chunk=3, num_modes=8, seed=3)),
    "highway-subgoal": ("highway", dict(emission="subgoal", chains=1, sweeps=3, chunk=3, num_modes=6, seed=1)),
    "highway-single": ("highway", dict(emission="single", chains=1, sweeps=3, chunk=3, num_modes=6, seed=2)),
    "mocap6-ar": ("mocap6", dict(emission="ar", chains=2, sweeps=6, chunk=3, num_modes=12, seed=4)),
    "boat-rhirl": ("boat", dict(emission="rhirl", dynamics="true", chains=1, sweeps=3, chunk=3, num_modes=6,
                                seed=5)),
    "boat-rhirl-learned": ("boat", dict(emission="rhirl", dynamics="learned", chains=1, sweeps=3, chunk=3,
                                        num_modes=6, seed=6)),
    "tiny-ar-holdout": ("tiny", dict(emission="ar", chains=2, sweeps=6, chunk=3, num_modes=5, seed=7,
                                     holdout="@tiny")),
}
#: summary.json keys that are functions of the draws (no timings)
SUMMARY_KEYS = ("hamming", "n_skills", "reward_ratio", "n_switches", "heldout", "emission_mode", "chains")
SKIP = ("time", "wall", "elapsed", "seconds")
#: keys of summary.json's held-out figures that name files (a temporary directory per run), not draws
PATHS = ("demos",)


def _clean(value):
    return {k: v for k, v in value.items() if k not in PATHS} if isinstance(value, dict) else value


def _data(name: str, work: Path) -> str:
    path = work / f"{name}.nc"
    if path.exists():
        return str(path)
    if name == "highway":
        from npbrs.domains.experts import simulate_switching
        from npbrs.domains import get_domain
        from npbrs.io import save_demonstrations
        ds = simulate_switching(get_domain("highway"), 4, 60, 0.05, 0)
        save_demonstrations(ds, path)
    elif name == "boat":
        from npbrs.domains import get_domain
        from npbrs.domains.continuous import simulate_switching
        from npbrs.io import save_demonstrations
        save_demonstrations(simulate_switching(get_domain("boat"), 2, 40, 0.05, 0), path)
    elif name == "mocap6":
        from npbrs.io import load_mocap6, save_demonstrations
        save_demonstrations(load_mocap6(str(MOCAP6)), path)
    elif name == "tiny":
        sys.path.insert(0, str(ROOT / "tests"))
        import tiny
        tiny.write(path)
    return str(path)


def _hash(values) -> str:
    import numpy as np
    a = np.ascontiguousarray(np.asarray(values))
    h = hashlib.blake2b(digest_size=12)
    h.update(str(a.dtype).encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _digest_dataset(ds, prefix: str, out: dict):
    for name in sorted(ds.variables):
        if any(s in name.lower() for s in SKIP):
            continue
        out[f"{prefix}/{name}"] = _hash(ds[name].values)


def digest_run(run_dir: Path) -> dict:
    import xarray as xr
    out: dict = {}
    tree = xr.open_datatree(run_dir / "draws.nc")
    for node in tree.subtree:
        if node.has_data:
            _digest_dataset(node.to_dataset(), f"draws{node.path}", out)
    for fname in ("z_draws.nc", "segmentation.nc"):
        with xr.open_dataset(run_dir / fname) as ds:
            _digest_dataset(ds.load(), fname, out)
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        if key in summary:
            out[f"summary/{key}"] = _clean(summary[key])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", help="write the digests to this JSON file")
    p.add_argument("--compare", help="compare with the digests recorded in this JSON file")
    p.add_argument("--only", nargs="*", default=None, choices=sorted(RUNS), help="run only these")
    p.add_argument("--work", default=None, help="directory for data and runs (default: a temporary one)")
    args = p.parse_args(argv)

    from npbrs.cli import _prepare_environment
    _prepare_environment()
    from npbrs import RunConfig, run

    work = Path(args.work or tempfile.mkdtemp(prefix="npbrs-digest-"))
    work.mkdir(parents=True, exist_ok=True)
    digests: dict = {}
    for name in args.only or RUNS:
        data, options = RUNS[name]
        options = dict(options)
        if options.get("holdout") == "@tiny":
            options["holdout"] = _data("tiny", work)
        t0 = time.perf_counter()
        run_dir = work / "runs" / name
        run(RunConfig(demos=_data(data, work), **options), run_dir, overwrite=True, progress=False)
        digests[name] = digest_run(run_dir)
        print(f"{name}: {len(digests[name])} entries, {time.perf_counter() - t0:.1f} s", flush=True)

    if args.out:
        Path(args.out).write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    if args.compare:
        recorded = json.loads(Path(args.compare).read_text())
        bad = 0
        for name, entries in digests.items():
            if name not in recorded:
                print(f"{name}: not in {args.compare}")
                bad += 1
                continue
            old = {k: _clean(v) for k, v in recorded[name].items()}
            for key in sorted(set(old) | set(entries)):
                if old.get(key) != entries.get(key):
                    print(f"  DIFFERS {name} {key}: {old.get(key)} -> {entries.get(key)}")
                    bad += 1
            print(f"{name}: {'identical' if not any(True for k in set(old) | set(entries) if old.get(k) != entries.get(k)) else 'DIFFERENT'}"
                  f" ({len(entries)} entries)")
        print("all identical" if bad == 0 else f"{bad} differences")
        return 0 if bad == 0 else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
