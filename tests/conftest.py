"""Test set-up: CPU, float64 and the persistent compilation cache, as the command line uses them."""

from npbrs._jaxsetup import configure_jax, prepare_environment

# Two host devices (parallel chains) and LLVM without its optimisation passes: the suite's problems are tiny,
# so compiling dominates it, and optimisation level 0 compiles the run driver's sweep about three times
# faster (a 2-chain AR run: 273 s to 79 s of backend compile on a loaded machine) and runs the same HLO;
# only rounding differs (log joints agree to 1e-13). Users' runs compile at npbrs's level 2
# (npbrs._jaxsetup.OPTIMIZATION_LEVEL), under which long sweeps run about three times faster
# (benchmarks/compile.py). MUJOCO_GL=egl: offscreen arm rendering.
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


# --- scheduling (``pytest -n 2 --dist loadgroup``, the Makefile's test targets) -----------------------------
# Most of the suite's time is compiling, and a compiled program is shared only inside one process (or through
# the persistent cache, by a process that starts after it was written). Every test module is one xdist group,
# run whole by one worker as with ``--dist loadfile``, except the modules of SHARED_GROUPS, which run together
# in one worker in the order listed, so that the first compiles the program and the later ones reuse it; a test
# of another module may join a group with ``@pytest.mark.xdist_group("name")``. The groups are handed out
# heaviest first (HEAVY_FIRST, from the per-test timings in docs/results/test_suite.md; the rest in collection
# order after them), so the last group a worker starts is a short one and the two workers end together.

#: groups of modules that share compiled programs
SHARED_GROUPS = {
    # the highway irl run of 3 x 40 steps, 2 chains, K = 6: the report's runs, the domain-attribute run of
    # test_run and (slow) the table 3.1 script's irl runs (a subprocess, which reads it from the persistent cache)
    "highway_irl": ("test_report.py", "test_scripts_ch3.py"),
}

#: groups in the order they are handed out (the heaviest first)
# test_run first: it compiles the tiny AR program (tests/tiny.py) at its start, and test_faults, test_cli,
# test_heldout and test_starts, handed out later, fetch it from the persistent cache
HEAVY_FIRST = ("test_run.py", "highway_irl", "test_model_consistency.py", "test_faults.py", "test_geweke.py",
               "test_kernel.py", "test_recovery.py", "test_heldout.py", "test_irl.py", "test_input_properties.py",
               "test_errors_doc.py", "test_numerics.py", "test_irl_segmentation.py", "test_sweep.py", "test_cli.py",
               "test_own_demonstrations.py", "test_shapes.py")


def _group_of_module(basename: str) -> str:
    for group, modules in SHARED_GROUPS.items():
        if basename in modules:
            return group
    return basename


def pytest_collection_modifyitems(config, items):
    import os

    rank = {group: r for r, group in enumerate(HEAVY_FIRST)}
    groups = []
    for item in items:
        marker = item.get_closest_marker("xdist_group")
        if marker is None:
            group = _group_of_module(os.path.basename(str(item.path)))
            item.add_marker(pytest.mark.xdist_group(group))
        else:
            group = marker.args[0] if marker.args else marker.kwargs.get("name", "default")
        groups.append(group)
    order = sorted(range(len(items)), key=lambda i: (rank.get(groups[i], len(rank)), i))
    items[:] = [items[i] for i in order]
