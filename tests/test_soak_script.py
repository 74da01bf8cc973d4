"""The soak script: its growth figures on synthetic memory traces, and a smoke run with tiny arguments."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "soak.py"


def _soak():
    spec = importlib.util.spec_from_file_location("soak", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("leak_per_sweep_mb", [0.0, 0.01])
def test_summarise_measures_the_slope(leak_per_sweep_mb):
    soak = _soak()
    elapsed = np.linspace(0.1, 100.0, 1000)  # sweep s + 1 ends at elapsed[s]
    times = np.arange(0.0, 101.0, 0.5)
    sweeps = np.searchsorted(elapsed, times, side="right")
    rss = 500.0 + leak_per_sweep_mb * sweeps
    rows, figures = soak.summarise(list(zip(times, rss)), elapsed)
    assert [r[1] for r in rows] == list(sweeps)
    assert figures["sweeps"] == 1000
    np.testing.assert_allclose(figures["slope_second_half_mb_per_1000_sweeps"], 1000 * leak_per_sweep_mb, atol=1e-9)
    first = next(s for s in sweeps if s >= 100)
    last = max(s for s in sweeps if s < 1000)
    np.testing.assert_allclose(figures["growth_10pct_to_last_mb"], leak_per_sweep_mb * (last - first), atol=1e-9)
    assert figures["peak_rss_mb"] == rss.max()


def test_rss_is_read():
    assert 10.0 < _soak().rss_mb() < 1e6


@pytest.mark.slow  # compiles the sweep in a fresh process
def test_soak_smoke(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--sweeps", "6", "--trajectories", "2", "--length", "30",
                           "--chains", "1", "--chunk", "3", "--num-modes", "4", "--sample-every", "0.2",
                           "--out", str(tmp_path / "out"), "--work", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("soak.csv", "soak.png", "soak.md"):
        assert (tmp_path / "out" / name).is_file()
    text = (tmp_path / "out" / "soak.md").read_text()
    assert "| sweeps | 6 |" in text and "peak_rss_mb" in text and "| all_log_joints_finite | True |" in text
