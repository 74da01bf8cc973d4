r"""The moves of one BP-AR-HMM sweep. Each is a pure function ``(key, state, ...) -> (state, info)`` given a
static spec, with an Info NamedTuple of its own (:mod:`npbrs.inference.state`).

Targets (X: data, everything else as in :mod:`npbrs.model.bp_hmm`), one module per family:

- :func:`flip_features` (:mod:`.flips`): f_ik | omega, eta, theta, X with z summed out (Metropolis-Hastings
  flip, every (i, k), vectorised over sequences since the f_ik are independent given omega);
- :func:`birth_death` (:mod:`.births`): reversible jump on the features unique to one sequence, omega and z
  integrated out, data-driven parameters for births;
- :func:`shared_birth_death` (:mod:`.shared`): reversible jump on whole features shared by any set of
  sequences, parameters held fixed (opt-in, ``SamplerConfig.shared``);
- :func:`update_z` (:mod:`.conditionals`): z_i | F, eta, theta, X by blocked forward-filter backward-sample;
- :func:`split_merge` (:mod:`.splitmerge`): (F, z) | X with theta, eta and omega integrated out (conjugate
  emissions only);
- :func:`update_theta`, :func:`update_eta`, :func:`update_omega_alpha`, :func:`update_gamma_kappa`
  (:mod:`.conditionals`): the remaining conditionals, whose draws given arrays are the ``sample_*`` functions;
- :mod:`.marginals`: the marginal likelihoods these target.

Every move that integrates a variable out is followed, within the sweep, by a draw of that variable from its
full conditional before anything conditions on it, which keeps the partially collapsed sweep exact.
``hastings`` in [0, 1] scales the log proposal ratios of the reversible-jump and split-merge moves
(annealing; 1 is the exact sampler).

A private term of a move (a mutation test replaces one, tests/geweke_mutations.py) is looked up in the module
that defines it, so a patch goes there (e.g. ``npbrs.inference.moves.births._birth_death_log_hastings``).
"""

from npbrs.inference.moves.births import BirthDeathInfo, birth_death
from npbrs.inference.moves.conditionals import (
    EtaInfo,
    HyperInfo,
    OmegaAlphaInfo,
    ThetaInfo,
    ZInfo,
    sample_eta,
    sample_gamma_kappa,
    sample_omega_alpha,
    sample_z,
    update_eta,
    update_gamma_kappa,
    update_omega_alpha,
    update_theta,
    update_z,
)
from npbrs.inference.moves.flips import FlipInfo, flip_features
from npbrs.inference.moves.marginals import collapsed_log_joint, sequence_log_marginals
from npbrs.inference.moves.shared import SharedInfo, shared_birth_death
from npbrs.inference.moves.splitmerge import SplitMergeInfo, split_merge

__all__ = [
    "FlipInfo",
    "BirthDeathInfo",
    "ZInfo",
    "SharedInfo",
    "SplitMergeInfo",
    "ThetaInfo",
    "EtaInfo",
    "OmegaAlphaInfo",
    "HyperInfo",
    "sequence_log_marginals",
    "collapsed_log_joint",
    "flip_features",
    "birth_death",
    "shared_birth_death",
    "sample_z",
    "update_z",
    "split_merge",
    "update_theta",
    "sample_eta",
    "update_eta",
    "sample_omega_alpha",
    "update_omega_alpha",
    "sample_gamma_kappa",
    "update_gamma_kappa",
]
