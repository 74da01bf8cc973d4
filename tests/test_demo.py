"""`npbrs demo`, the README's first command, end to end (slow: it compiles the irl sweep of the demo's shape)."""

import json

import pytest

from npbrs.cli import main


@pytest.mark.slow
def test_demo_simulates_runs_and_reports(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--sweeps", "6", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[0].startswith("simulating 6 highway demonstrations of 150 steps")
    assert printed.rstrip().endswith(f"the demo's report is {out / 'report.html'}: open it in a browser")
    summary = json.loads((out / "run" / "summary.json").read_text())
    assert summary["sweeps"] == 6 and summary["emission"] == "irl" and summary["emission_mode"] == "map"
    assert 0.0 <= summary["hamming"] < 0.5 and summary["n_skills"] >= 2  # 6 sweeps find more than one skill
    html = (out / "report.html").read_text()
    assert "<img" in html and "Convergence" in html and (out / "demos.nc").stat().st_size > 0
