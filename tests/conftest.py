"""Test set-up: CPU, float64 and the persistent compilation cache, as the command line uses them."""

from npbrs._jaxsetup import configure_jax, prepare_environment

# Two host devices (parallel chains) and LLVM without its optimisation passes: the suite's problems are tiny,
# so compiling dominates it, and optimisation level 0 compiles the run driver's sweep about three times
# faster (a 2-chain AR run: 273 s to 79 s of backend compile on a loaded machine) and runs the same HLO;
# only rounding differs (log joints agree to 1e-13). Users' runs keep XLA's default level, under which long
# sweeps run faster (benchmarks/compile.py). MUJOCO_GL=egl: offscreen arm rendering.
prepare_environment(devices=2, optimization_level=0, mujoco_gl="egl")

import numpyro  # noqa: E402,F401  (numpyro before arviz, see docs)

configure_jax(enable_x64=True)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_ar_demos(tmp_path_factory):
    """The path of the suite's shared tiny AR demonstrations (tests/tiny.py): runs with ``tiny.RUN`` share one
    compiled program."""
    import tiny

    return tiny.write(tmp_path_factory.mktemp("tiny") / "ar.nc")
