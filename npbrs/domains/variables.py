"""The factored state variables of the discrete domains, in the form of thesis chapter 4 (4.3.1).

A learned transition model (:mod:`npbrs.model.dynamics`) predicts every state variable separately, so it
needs each tabular state written as a vector of variables. The chapter 4 forms add the collision flag to
the chapter 3 state:

- highway: ``lane`` (the agent's position, 0 = left verge .. L + 1 = right verge), ``d_0`` .. ``d_{L-1}``
  (the discretised distance to the car ahead in each lane, left to right) and ``collision`` (the agent's
  lane has a car level with it, d = 0);
- quadcopter: ``position`` (``row * cols + col`` in the slice, as the thesis's single variable p),
  ``h_1`` .. ``h_n`` (the hoop configurations of the current and the next n - 1 slices) and ``collision``
  (the position is inside hoop h_1).

The tabular index is a mixed-radix number of the *index* variables (the position and the exogenous ones,
:class:`FactoredDomain`'s ``s = p * E + e``); the collision flag is a function of them, predicted by a
learned model like any other variable but not needed to name a successor. Each domain writes its own
(:meth:`FactoredDomain.state_variables`), so that the model layer's :func:`npbrs.model.dynamics.learned_mdp`
asks the domain for them. ``random`` marks the variables
whose next value the environment draws afresh with no dependence on the state (the quadcopter's newest hoop
h_n), which the thesis excludes from model accuracy (4.3.1).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from npbrs.domains.factored import FactoredDomain

__all__ = ["StateVariables", "state_variables"]


class StateVariables(NamedTuple):
    """A discrete domain's states as vectors of variables.

    Attributes
    ----------
    values : int array (S, V)
        ``values[s]``, the variables of tabular state s.
    names : tuple of V str
    radix : int array (I,)
        The number of values of each index variable (the first I variables, most significant first):
        ``s = ravel_multi_index(values[s, :I], radix)``.
    random : bool array (V,)
        Variables drawn afresh by the environment (excluded from model accuracy).
    """

    values: np.ndarray
    names: tuple[str, ...]
    radix: np.ndarray
    random: np.ndarray

    @property
    def num_index(self) -> int:
        """I, the variables that name a state."""
        return int(self.radix.size)

    @classmethod
    def of(cls, values, names, radix, random) -> "StateVariables":
        """The state variables with canonical dtypes (int64 values, read-only, and radix)."""
        values = np.asarray(values).astype(np.int64)
        values.flags.writeable = False
        return cls(values, tuple(names), np.asarray(radix).astype(np.int64), np.asarray(random, dtype=bool))

    def encode(self, index_values) -> np.ndarray:
        """The tabular state of index-variable vectors (..., I); values outside their range are clipped."""
        index_values = np.asarray(index_values, dtype=np.int64)
        clipped = np.clip(index_values, 0, self.radix - 1)
        return np.ravel_multi_index(tuple(np.moveaxis(clipped, -1, 0)), tuple(int(r) for r in self.radix))


def state_variables(domain: FactoredDomain, position: str = "cell") -> StateVariables:
    """The chapter 4 state variables of a highway or quadcopter domain (module docstring), which each domain
    defines itself (:meth:`FactoredDomain.state_variables`).

    ``position`` (quadcopter only): ``"cell"`` writes the position as the thesis's single variable
    p = row * cols + col; ``"row_col"`` as two variables ``row`` and ``col``, whose walls a relative model
    gets right by clipping alone.
    """
    return domain.state_variables(position)
