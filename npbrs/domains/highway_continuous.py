"""The highway of thesis 4.3.1 with continuous distances, discretised for learning and skill discovery.

In chapter 4 the distances ``d_i`` to the car ahead in each lane are continuous: every step the
environment decreases ``d_i`` by the lane's relative speed ``v_i``, and when it falls below 0 (the car is
passed) a new car appears at a distance drawn uniformly from [spawn_min, D); a collision is a car closer
than 1 in the agent's lane. The learner and the skills see only the discretised distance ``floor(d_i)``
in {0, ..., D-1}, the state of :class:`~npbrs.domains.highway.HighwayDomain` (whose parameters this domain
shares: ``closing_prob[i]`` is the speed v_i in distance units per step).

So the demonstrations (:meth:`ContinuousHighwayDomain.sample_exogenous`) come from the continuous process,
and the discretised process is not exactly Markov. The domain's tabular model, which the experts are
planned on and the "true model" of the experiments, is the discretised chain for a car whose position
within its distance bin is uniform::

    bin k >= 1:  k - 1 with probability v_i, else k
    bin 0:       a new car in a bin drawn uniformly from spawn_min..D-1 with probability v_i, else 0

(it differs from the chapter 3 highway only in that a car at bin 0 may stay level for another step).
The Gymnasium-style environment of the parent steps that tabular chain.

The chain is an approximation, biased towards staying: the continuous paths renew at every respawn, and a
path from d_0 takes floor(d_0 / v) + 1 steps and leaves floor(d_0) + 1 bins, so the long-run chance of leaving
a bin is E[floor(d_0) + 1] / E[floor(d_0 / v) + 1], 0.633 for v = 0.6 and 0.820 for v = 0.8 at the default
parameters (+0.033 and +0.020 over the chain's v; exact for v = 1). Learned models of these demonstrations
(chapter 4) see the paths' rate.
"""

from __future__ import annotations

import numpy as np

from npbrs.domains.highway import HighwayDomain, HighwayParams

__all__ = ["ContinuousHighwayDomain"]


def _binned_lane_kernel(params: HighwayParams, lane: int) -> tuple[np.ndarray, np.ndarray]:
    """One lane's discretised distance chain (module docstring) as successors (D, W) and probabilities."""
    num_d, speed = params.num_distances, params.closing_prob[lane]
    spawn = np.arange(params.spawn_min, num_d)
    width = spawn.size + 1
    succ = np.repeat(np.arange(num_d)[:, None], width, axis=1)  # padding: the distance itself, probability 0
    prob = np.zeros((num_d, width))
    succ[0, : spawn.size] = spawn
    prob[0, : spawn.size] = speed / spawn.size
    succ[0, spawn.size] = 0
    prob[0, spawn.size] = 1.0 - speed
    succ[1:, 0] = np.arange(num_d - 1)
    prob[1:, 0] = speed
    prob[1:, 1] = 1.0 - speed
    return succ, prob


class ContinuousHighwayDomain(HighwayDomain):
    """The highway with continuous distances discretised (module docstring), for given
    :class:`~npbrs.domains.highway.HighwayParams` (None: the defaults)."""

    name = "highway_continuous"
    lane_kernel = staticmethod(_binned_lane_kernel)

    def sample_exogenous(self, rng: np.random.Generator, num_trajectories: int, num_steps: int) -> np.ndarray:
        """Discretised exogenous paths (N, num_steps) of the continuous process: d_i(0) ~ U[spawn_min, D),
        d_i(t + 1) = d_i(t) - v_i, redrawn from U[spawn_min, D) when it falls below 0; the state holds
        floor(d_i)."""
        p = self.params
        speed = np.asarray(p.closing_prob)
        distance = rng.uniform(p.spawn_min, p.num_distances, size=(num_trajectories, p.num_lanes))
        binned = np.empty((num_trajectories, num_steps, p.num_lanes), dtype=np.int64)
        for t in range(num_steps):
            binned[:, t] = np.minimum(np.floor(distance), p.num_distances - 1)
            distance = distance - speed
            passed = distance < 0
            distance = np.where(passed, rng.uniform(p.spawn_min, p.num_distances, size=distance.shape), distance)
        return self._exogenous_index(binned)
