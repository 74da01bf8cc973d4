"""Pictures of the arm domains, rendered offscreen with MuJoCo (MUJOCO_GL=egl): one frame per skill of a
demonstration (as the thesis's Figure 5.4) and an mp4 of the demonstration, its motion simulated by MuJoCo's
position actuators between successive lattice states.

Writes ``OUT/{arm,drinks}_skills.png`` and ``OUT/{arm,drinks}_demo.mp4``. The arm's demonstration is the
chapter 4 task (pick up A and B in turn, bring each to C and back); the drinks demonstration is the first
teleoperated one (coffee with sugar), its frames labelled with the annotations.

With ``--run RUN_DIR`` it draws instead the skills a run inferred for demonstration 0 (the panels titled with
the inferred modes and their majority labels): ``OUT/{domain}_inferred_skills.png``.

Smoke test: ``python scripts/arm_pictures.py --domain arm --max-steps 5 --width 64 --height 48 --out /tmp/p``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = ["main"]


def inferred_strip(run_dir: Path, out: Path, *, trajectory: int = 0, max_steps: int | None = None) -> list:
    """The frames of each skill that a run inferred (its chosen segmentation) for one demonstration, titled
    with the skill library's names and labels: ``OUT/{domain}_inferred_skills.png``."""
    import json

    import xarray as xr

    from npbrs.analysis.metrics import majority_labels
    from npbrs.domains import domain_from_dataset
    from npbrs.domains.render import skill_strip
    from npbrs.io import load_demonstrations

    from npbrs.analysis.skills import run_demonstrations

    ds = load_demonstrations(run_demonstrations(run_dir, json.loads((run_dir / "config.json").read_text())))
    domain = domain_from_dataset(ds)
    with xr.open_dataset(run_dir / "segmentation.nc", engine="h5netcdf") as opened:
        seg = opened.load()
    z, mask = seg["z"].values, seg["mask"].values.astype(bool)
    labels = majority_labels(z, ds["true_skill"].values[:, : z.shape[1]], mask)
    length = int(ds["length"][trajectory]) if max_steps is None else min(int(ds["length"][trajectory]), max_steps)
    names = {int(k): f"mode {k} ({'-' if v is None else domain.skill_names[v]})" for k, v in labels.items()}
    return skill_strip(domain, domain.lattice_from_dataset(ds)[trajectory, : length + 1], z[trajectory, :length],
                       out / f"{domain.name}_inferred_skills.png", names=names, columns=5,
                       title=f"{domain.name}: the state at the end of each inferred skill of demonstration "
                             f"{trajectory} (mode (majority label))")


def pictures(name: str, out: Path, *, seed: int, width: int, height: int, max_steps: int | None,
             fps: int) -> dict:
    from npbrs.domains import get_domain
    from npbrs.domains.render import ArmRenderer, skill_strip, write_mp4

    domain = get_domain(name)
    ds = domain.simulate(1, seed=seed)
    length = int(ds["length"][0]) if max_steps is None else min(int(ds["length"][0]), max_steps)
    lattice = domain.lattice_from_dataset(ds)[0, : length + 1]
    skills = ds["true_skill"].values[0, :length]
    names = [f"{k} ({v})" for k, v in (p.split("=") for p in ds.attrs["skill_meaning"].split(","))] \
        if "skill_meaning" in ds.attrs else None
    start = time.perf_counter()
    segments = skill_strip(domain, lattice, skills, out / f"{name}_skills.png", names=names, columns=5,
                           title=f"{name}: the state at the end of each skill of demonstration 0")
    renderer = ArmRenderer(domain, width=width, height=height)
    try:
        frames = write_mp4((f for _, f in renderer.render_path(lattice, substeps=40, frames_per_step=2)),
                           out / f"{name}_demo.mp4", fps=fps)
    finally:
        renderer.close()
    return {"domain": name, "steps": length, "segments": len(segments), "frames": frames,
            "seconds": round(time.perf_counter() - start, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domain", choices=("arm", "drinks", "both"), default="both")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "docs" / "results")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--max-steps", type=int, default=None, help="cut the demonstration after this many steps")
    parser.add_argument("--fps", type=int, default=20)
    parser.add_argument("--run", type=Path, default=None,
                        help="also draw the skills this run inferred (its chosen segmentation), then stop")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.run is not None:
        print(inferred_strip(args.run, args.out, max_steps=args.max_steps))
        return 0
    for name in (("arm", "drinks") if args.domain == "both" else (args.domain,)):
        print(pictures(name, args.out, seed=args.seed, width=args.width, height=args.height,
                       max_steps=args.max_steps, fps=args.fps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
