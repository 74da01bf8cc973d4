"""npbrs: Nonparametric Bayesian Reward Segmentation on JAX and NumPyro.

Discovers the skills hidden in unstructured demonstrations: how many there are, which one was active at
every time step, and a reward (hence a policy) for each, with a Beta-Process Autoregressive HMM whose
emissions are Boltzmann policies of inverse-RL rewards.

From Python, ``from npbrs import RunConfig, run, resume``: :func:`run` samples the chains into a run
directory and evaluates the run (:mod:`npbrs.analysis.stage`), as ``npbrs run`` does. They are imported on
first use, so that ``import npbrs`` stays light.
"""

__version__ = "0.1.0"
__all__ = ["RunConfig", "__version__", "resume", "run"]

_LAZY = {"RunConfig": "npbrs.inference.config", "run": "npbrs.analysis.stage", "resume": "npbrs.analysis.stage"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'npbrs' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
