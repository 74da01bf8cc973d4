"""HMM message passing, re-exported from :mod:`npbrs.model.messages`, where it now lives.

The forward filter, marginal likelihood and FFBS are pieces of the model's joint density (the BP-AR-HMM of
:mod:`npbrs.model.bp_hmm` builds its transition rows with :func:`feature_transitions`), so they belong to the
model layer; the names stay importable from here for the samplers and for users.
"""

from npbrs.model.messages import (  # noqa: F401 - re-exported
    backward_sample,
    feature_transitions,
    ffbs,
    forward_backward,
    forward_filter,
    log_marginal,
    mask_log_likelihoods,
    path_log_joint,
)

__all__ = ["forward_filter", "forward_backward", "log_marginal", "backward_sample", "ffbs", "path_log_joint",
           "mask_log_likelihoods", "feature_transitions"]
