"""npbrs: Nonparametric Bayesian Reward Segmentation on JAX and NumPyro.

Discovers the skills hidden in unstructured demonstrations: how many there are, which one was active at
every time step, and a reward (hence a policy) for each, with a Beta-Process Autoregressive HMM whose
emissions are Boltzmann policies of inverse-RL rewards.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
