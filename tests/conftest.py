"""Test set-up: CPU, float64 and the persistent compilation cache, as the command line uses them."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_force_host_platform_device_count" not in _flags:
    _flags += " --xla_force_host_platform_device_count=2"  # parallel chains
if "xla_backend_optimization_level" not in _flags:
    # the suite's problems are tiny, so compiling dominates it: LLVM without its optimisation passes compiles
    # the run driver's sweep about three times faster (a 2-chain AR run: 273 s to 79 s of backend compile on a
    # loaded machine) and runs the same HLO; only rounding differs (log joints agree to 1e-13). Users' runs
    # keep XLA's default level, under which long sweeps run faster (benchmarks/compile.py).
    _flags += " --xla_backend_optimization_level=0"
os.environ["XLA_FLAGS"] = _flags.strip()
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen arm rendering

import numpyro  # noqa: E402,F401  (numpyro before arviz, see docs)

from npbrs._jaxsetup import configure_jax  # noqa: E402

configure_jax(enable_x64=True)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_ar_demos(tmp_path_factory):
    """The path of the suite's shared tiny AR demonstrations (tests/tiny.py): runs with ``tiny.RUN`` share one
    compiled program."""
    import tiny

    return tiny.write(tmp_path_factory.mktemp("tiny") / "ar.nc")
