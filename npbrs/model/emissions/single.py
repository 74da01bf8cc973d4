"""The single-reward emission ("single"): one reward for all the data, i.e. unsegmented maximum-entropy IRL.

The comparator of the thesis's tables: the same Boltzmann action likelihood as :mod:`maxent_irl`, but every
mode carries the same (w, tau), fitted (``mode="map"``) or sampled by MALA (``mode="sample"``) given all
scored steps regardless of z. Whatever the sampler does to z, the likelihood is then the same, so the
segmentation carries no information; this is the point of the comparison. Between updates a proposed mode
can hold its own w (used only in that move's acceptance); every update ties all modes again, so
``exact_update`` is False in both modes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from npbrs.model.emissions.maxent_irl import IRLData, IRLParams, MaxEntIRL

__all__ = ["SingleReward"]


class SingleReward(MaxEntIRL):
    """One shared reward for every mode; the constructor takes the options of :class:`MaxEntIRL`."""

    name = "single"
    update_mode = "map"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.exact_update = False

    def sample_prior(self, key, num_modes: int) -> IRLParams:
        """One draw from p0, shared by all ``num_modes`` modes."""
        return self._broadcast(super().sample_prior(key, 1), num_modes)

    def update(self, key, theta: IRLParams, data: IRLData, z) -> IRLParams:
        """Fit (or MALA-sample) one (w, tau) to all scored steps, warm-started from mode 0; every mode gets
        it."""
        key_w, key_tau = jax.random.split(key)
        counts = self._counts(data, jnp.ones(data.mask.shape + (1,)))
        w, tau = theta.w[:1], theta.tau[:1]
        if self.mode == "map":
            w = self._fit(w, tau, counts, theta.values[:1], self.fit_steps)
        else:
            w = self._mala(key_w, w, tau, counts)
        if self.tau_prior is not None:
            tau = self._tau_step(key_tau, w, tau, counts)
        return self._broadcast(self.params(w, tau), theta.w.shape[0])

    @staticmethod
    def _broadcast(theta: IRLParams, num_modes: int) -> IRLParams:
        return jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (num_modes,) + leaf.shape[1:]), theta)
