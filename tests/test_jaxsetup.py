"""The process-wide XLA settings of npbrs's own processes (npbrs._jaxsetup): host devices and the backend
optimisation level, with a user's XLA_FLAGS winning."""

import os
import subprocess
import sys

import pytest

from npbrs._jaxsetup import OPTIMIZATION_LEVEL, prepare_environment, xla_flags


def test_npbrs_processes_compile_at_level_2_unless_xla_flags_name_a_level(monkeypatch):
    assert OPTIMIZATION_LEVEL == 2
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    prepare_environment(devices=3)
    assert os.environ["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=3",
                                               "--xla_backend_optimization_level=2"]
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=0")
    prepare_environment(devices=None)
    assert os.environ["XLA_FLAGS"] == "--xla_backend_optimization_level=0"
    monkeypatch.delenv("XLA_FLAGS")
    prepare_environment(devices=None, optimization_level=None)  # XLA's own default
    assert "XLA_FLAGS" not in os.environ or "optimization_level" not in os.environ["XLA_FLAGS"]


def test_xla_flags_adds_only_what_the_flags_lack():
    assert xla_flags("--a=1", devices=2) == "--a=1 --xla_force_host_platform_device_count=2"
    assert xla_flags("--xla_force_host_platform_device_count=4", devices=2) == \
        "--xla_force_host_platform_device_count=4"
    assert xla_flags("--xla_force_host_platform_device_count=4", devices=2, replace_devices=True) == \
        "--xla_force_host_platform_device_count=2"
    assert xla_flags("", optimization_level=1) == "--xla_backend_optimization_level=1"


def test_the_command_line_sets_its_level_before_jax_starts():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    code = ("import os; from npbrs.cli import _prepare_environment; _prepare_environment(); "
            "print(os.environ['XLA_FLAGS'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert f"--xla_backend_optimization_level={OPTIMIZATION_LEVEL}" in out.stdout.split()


_POOL_PROBE = """
import os
from npbrs._jaxsetup import configure_jax, prepare_environment
prepare_environment(devices={devices})
cpus = os.sched_getaffinity(0)
configure_jax(cache_dir={cache!r})
import jax
jax.jit(lambda x: x.sum())(jax.numpy.ones(1000)).block_until_ready()
tasks = os.listdir("/proc/self/task")
names = [open(f"/proc/self/task/{{t}}/comm").read().strip() for t in tasks]
print(names.count("tf_XLAEigen"), all(os.sched_getaffinity(int(t)) == cpus for t in tasks), len(cpus))
"""


def _pool(devices, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", _POOL_PROBE.format(devices=devices, cache=str(tmp_path))],
                         env=env, capture_output=True, text=True, check=True)
    pool, restored, cpus = out.stdout.split()
    return int(pool), restored == "True", int(cpus)


def test_a_process_with_fewer_devices_than_cpus_gets_one_intra_op_thread_per_device(tmp_path):
    if not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs Linux and two CPUs")
    pool, restored, cpus = _pool(1, tmp_path)
    assert pool == 1  # XLA alone would start one per CPU
    assert restored  # and every thread may still run on every CPU
    devices = min(cpus, 4)  # a device per CPU (XLA's own pool), or fewer on a large machine
    pool, restored, _ = _pool(devices, tmp_path)
    assert pool == devices and restored
