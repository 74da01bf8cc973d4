"""A noisy continuous 2-D point mass with three goal-reaching skills: users' own demonstrations, no domain.

Not a registered domain: it stands for data from a robot or a simulator npbrs did not write, and the files it
writes carry ``state``, ``action``, ``length`` and ``true_skill`` only (no ``domain`` attribute), so
``npbrs run FILE --emission rhirl --dynamics learned`` must learn the dynamics and the reward features from
the demonstrations themselves. Used by tests/test_own_demonstrations.py (tiny) and benchmarks/pointmass.py.

The world: a point s = (x, y) in the unit square; 5 actions, stay, up, down, left, right, moving it by
``step`` (0.05) plus Gaussian noise of standard deviation ``noise`` (0.01) per coordinate, clipped to the
square. Skill k steers to its goal g_k (``GOALS``): the expert takes the action whose noiseless successor is
nearest g_k (stay when already nearest), and a uniformly random action with probability ``random_prob``
(0.1). The skill sequence is sticky: z_0 uniform, then z_t = z_{t-1} with probability 1 - ``switch_prob``,
else a uniformly drawn other skill. Start states are uniform in the square.

Run as a script to write a file::

    python tests/pointmass.py --trajectories 16 --length 200 --seed 0 --out pointmass.nc
"""

from __future__ import annotations

import argparse

import numpy as np
import xarray as xr

__all__ = ["ACTIONS", "GOALS", "goal_distances", "simulate"]

#: the goals of the three skills
GOALS = np.array([[0.15, 0.15], [0.85, 0.2], [0.5, 0.85]])
#: the moves of the actions stay, up, down, left, right
ACTIONS = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])


def simulate(trajectories: int = 16, length: int = 200, *, switch_prob: float = 0.02, random_prob: float = 0.1,
             noise: float = 0.01, step: float = 0.05, seed: int = 0, ragged: bool = False) -> xr.Dataset:
    """Demonstrations of the point mass (module docstring).

    Parameters
    ----------
    trajectories, length : int
        N trajectories of T steps (with ``ragged``, lengths uniform in [3T/4, T], padded to T).
    switch_prob, random_prob, noise, step : float
    seed : int

    Returns
    -------
    xarray.Dataset
        ``state`` (trajectory, time, state_dim = x, y) float, ``action`` int, ``true_skill`` int, ``length``;
        no attributes.
    """
    from npbrs.io import make_demonstrations

    rng = np.random.default_rng(seed)
    num_skills, num_actions = len(GOALS), len(ACTIONS)
    states, actions, skills = [], [], []
    lengths = rng.integers(3 * length // 4, length + 1, size=trajectories) if ragged else \
        np.full(trajectories, length)
    for n in range(trajectories):
        steps = int(lengths[n])
        s = rng.uniform(0.0, 1.0, size=2)
        z = int(rng.integers(num_skills))
        xs, acts, zs = np.empty((steps, 2)), np.empty(steps, np.int64), np.empty(steps, np.int64)
        for t in range(steps):
            if t and rng.random() < switch_prob:
                z = int((z + rng.integers(1, num_skills)) % num_skills)
            best = np.linalg.norm(s + step * ACTIONS - GOALS[z], axis=1)
            a = int(np.argmin(best)) if rng.random() >= random_prob else int(rng.integers(num_actions))
            xs[t], acts[t], zs[t] = s, a, z
            s = np.clip(s + step * ACTIONS[a] + noise * rng.normal(size=2), 0.0, 1.0)
        states.append(xs)
        actions.append(acts)
        skills.append(zs)
    ds = make_demonstrations(state=states, action=actions, true_skill=skills)
    return ds.assign_coords(state_dim=["x", "y"])


def goal_distances(states):
    """Reward features of a user's own: the distance of each point (m, 2) to each goal, (m, 3)."""
    states = np.asarray(states, dtype=np.float64)
    if states.shape[-1] != 2:
        raise ValueError(f"point-mass states have 2 coordinates (x, y), got {states.shape[-1]}")
    return np.linalg.norm(states[..., None, :] - GOALS, axis=-1)


def _main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=16)
    parser.add_argument("--length", type=int, default=200)
    parser.add_argument("--switch-prob", type=float, default=0.02)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    from npbrs.io import save_demonstrations

    ds = simulate(args.trajectories, args.length, switch_prob=args.switch_prob, seed=args.seed)
    save_demonstrations(ds, args.out)
    print(f"wrote {args.out}: {args.trajectories} x {args.length} steps of the point mass")


if __name__ == "__main__":
    _main()
