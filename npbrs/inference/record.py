r"""The per-sweep record: one definition of what a chain records after every sweep, for every driver.

The run driver stores it for every sweep as flat arrays (:func:`record_arrays`; its checkpoints, the draws'
DataTree and its guards read them by these names), the NumPyro adapter (:mod:`npbrs.inference.kernel`)
collects its scalar part, and the Geweke test (:mod:`npbrs.inference.geweke`) sums its counts. All of it is
computed from (state, info, data) by :func:`sweep_record`:

- label-invariant quantities of the state: the log joint with the auxiliary variables integrated out
  (:meth:`BPHMMSampler.log_joint`), the per-sequence log-likelihoods with z summed out (pointwise terms for
  LOO), the active features, the used modes and the hyperparameters;
- the sweep's acceptance counts, flattened from the nested :class:`SweepInfo` (:class:`SweepCounts`);
- the draws a run keeps: z and the emission's description of theta.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:  # the module itself imports nothing heavy: guards reads its field names
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.inference.state import BPHMMState, SweepInfo

__all__ = [
    "SweepCounts",
    "SweepRecord",
    "sweep_counts",
    "sweep_record",
    "record_arrays",
    "kernel_stats",
    "COUNT_FIELDS",
    "MOVES",
    "RECORD_FIELDS",
    "SCALAR_FIELDS",
    "FINITE_FIELDS",
    "INFO_PREFIX",
    "LABEL_INVARIANT",
    "THETA_DEPENDENT",
]


class SweepCounts(NamedTuple):
    """The acceptance counts of one sweep (or their sums over sweeps), flat: acceptance rate = accepted / tried.

    flip_* : shared-feature flips (every (i, k) pair is tried once)
    birth_*, death_* : reversible-jump births and deaths of unique features (one try per sequence)
    split_*, merge_* : split-merge proposals
    hyper_accepted : accepted random-walk steps on the hyperparameters (log alpha; log gamma and log kappa)
      out of ``hyper_tried``
    saturated : births refused because every one of the K slots was in use (raise K if non-zero)
    """

    flip_accepted: Any
    flip_tried: Any
    birth_accepted: Any
    birth_tried: Any
    death_accepted: Any
    death_tried: Any
    shared_birth_accepted: Any
    shared_birth_tried: Any
    shared_death_accepted: Any
    shared_death_tried: Any
    split_accepted: Any
    split_tried: Any
    merge_accepted: Any
    merge_tried: Any
    hyper_accepted: Any
    hyper_tried: Any
    saturated: Any


def sweep_counts(info: SweepInfo) -> SweepCounts:
    """The flat counts of a sweep's nested :class:`SweepInfo`."""
    bd, sm = info.birth_death, info.split_merge
    return SweepCounts(
        flip_accepted=info.flip.accepted, flip_tried=info.flip.tried,
        birth_accepted=bd.birth_accepted, birth_tried=bd.birth_tried,
        death_accepted=bd.death_accepted, death_tried=bd.death_tried,
        shared_birth_accepted=info.shared.birth_accepted, shared_birth_tried=info.shared.birth_tried,
        shared_death_accepted=info.shared.death_accepted, shared_death_tried=info.shared.death_tried,
        split_accepted=sm.split_accepted, split_tried=sm.split_tried,
        merge_accepted=sm.merge_accepted, merge_tried=sm.merge_tried,
        hyper_accepted=info.hyper.accepted + info.omega_alpha.accepted,
        hyper_tried=info.hyper.tried + info.omega_alpha.tried,
        saturated=bd.saturated,
    )


class SweepRecord(NamedTuple):
    """What a chain records after one sweep.

    log_joint : (), log p(X, z, F, eta, theta, omega, alpha, gamma, kappa) less the prior terms of the auxiliary
        variables (:meth:`BPHMMSampler.log_joint`)
    seq_log_lik : (N,), log p(x_i | F_i, eta_i, theta) with z summed out
    n_features : (), slots owned by at least one sequence
    n_skills : (), modes that hold at least one scored step
    alpha, gamma, kappa : (), the hyperparameters
    counts : :class:`SweepCounts`, the sweep's acceptance counts
    z : (N, T), the modes
    theta : the emission's description of theta (``emission.describe``)
    """

    log_joint: Any
    seq_log_lik: Any
    n_features: Any
    n_skills: Any
    alpha: Any
    gamma: Any
    kappa: Any
    counts: SweepCounts
    z: Any
    theta: Any


#: the acceptance counts, flat
COUNT_FIELDS = SweepCounts._fields
#: the moves whose ``<move>_accepted`` / ``<move>_tried`` counts a run records, in the sweep's order
MOVES = tuple(name[: -len("_accepted")] for name in COUNT_FIELDS if name.endswith("_accepted"))
#: the record's fields
RECORD_FIELDS = SweepRecord._fields
#: the scalar label-invariant quantities of a sweep (the draws' posterior group, with the summed log-likelihood)
SCALAR_FIELDS = ("log_joint", "n_features", "n_skills", "alpha", "gamma", "kappa")
#: the label-invariant quantities of a run's posterior group whose convergence diagnostics judge: the scalars
#: above, the summed log-likelihood and, where the demonstrations have true skills, the Hamming distance
LABEL_INVARIANT = ("log_joint", "log_likelihood", "n_skills", "n_features", "alpha", "gamma", "kappa", "hamming")
#: the label-invariant quantities that MAP point fits of the skills' parameters keep moving after z is stable (the
#: convergence verdict of map-mode runs leaves them out, npbrs.analysis.diagnostics)
THETA_DEPENDENT = ("log_joint", "log_likelihood")
#: the records that must stay finite in a healthy chain
FINITE_FIELDS = ("log_joint", "seq_log_lik", "alpha", "gamma", "kappa")
#: the prefix of the counts' names in a run's flat records (``info_flip_accepted``, ...)
INFO_PREFIX = "info_"


def sweep_record(sampler: BPHMMSampler, state: BPHMMState, info: SweepInfo, data) -> SweepRecord:
    """The record of the state after a sweep and of the sweep's info (jittable)."""
    return SweepRecord(
        log_joint=sampler.log_joint(state, data),
        seq_log_lik=sampler.sequence_log_likelihoods(state, data),
        n_features=sampler.active_features(state),
        n_skills=sampler.used_modes(state, data),
        alpha=state.alpha, gamma=state.gamma, kappa=state.kappa,
        counts=sweep_counts(info),
        z=state.z,
        theta=sampler.emission.describe(state.theta),
    )


def record_arrays(record: SweepRecord) -> dict:
    """The record as a run stores it: a flat dict of its fields, the counts named ``info_<count>``."""
    out = record._asdict()
    counts = out.pop("counts")
    z, theta = out.pop("z"), out.pop("theta")
    out.update({f"{INFO_PREFIX}{k}": v for k, v in counts._asdict().items()})
    out.update(z=z, theta=theta)
    return out


def kernel_stats(record: SweepRecord) -> dict:
    """The scalar part of the record, as the NumPyro adapter collects it: the label-invariant quantities, the
    total log-likelihood ``log_likelihood`` (the sum of ``seq_log_lik``) and the counts under their own names."""
    out = {k: getattr(record, k) for k in SCALAR_FIELDS}
    out["log_likelihood"] = record.seq_log_lik.sum()
    out.update(record.counts._asdict())
    return out
