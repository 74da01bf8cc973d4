"""Test set-up: CPU, float64 and the persistent compilation cache, as the command line uses them."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")  # parallel chains
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen arm rendering

import numpyro  # noqa: E402,F401  (numpyro before arviz, see docs)

from npbrs._jaxsetup import configure_jax  # noqa: E402

configure_jax(enable_x64=True)
