"""Smoke tests of the chapter 4 scripts (model accuracy, Figures 4.2 and 4.4; true against learned model,
Tables 4.1 and 4.2 with Figures 4.3 and 4.5; the boat's Table 4.3 with Figure 4.7) with tiny arguments. The
table scripts compile the irl sweep twice (about 2 to 5 minutes on 2 loaded cores, far more on the
quadcopter) and the quadcopter's accuracy figure plans its experts on 11,664 states: those are marked slow."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"
TINY = ["--trajectories", "2", "--length", "30", "--sweeps", "2", "--chains", "1", "--num-modes", "5"]


#: the held-out figures every table gains (npbrs.analysis.heldout), for the action-observing emissions
HELDOUT = ("held-out action log-lik/step", "held-out action accuracy", "held-out Hamming", "held-out change-point F1")


def assert_heldout(table: str, rows: list[dict]) -> None:
    """The table's held-out columns and note are there and every run has finite held-out figures."""
    assert "Held-out columns (npbrs.analysis.heldout)" in table
    for name in HELDOUT:
        assert name in table
        assert rows and all(math.isfinite(float(row[name])) for row in rows), name
    assert all(float(row["held-out action log-lik/step"]) <= 0 for row in rows)


def run_script(name, *args, timeout=1800):
    proc = subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


@pytest.mark.parametrize("script, policies", [
    ("figure_4_2.py", {"collide", "right", "left", "mixed"}),
    pytest.param("figure_4_4.py", {"hoop", "top", "bottom", "mixed"}, marks=pytest.mark.slow),
])
def test_accuracy_figures(tmp_path, script, policies):
    stdout = run_script(script, "--repeats", "1", "--trajectories", "2", "--length", "30", "--samples", "10,40",
                        "--trees", "3", "--out", str(tmp_path))
    name = script.removesuffix(".py")
    assert (tmp_path / f"{name}.png").stat().st_size > 0
    assert (tmp_path / f"{name}.md").read_text() in stdout
    with open(tmp_path / f"{name}.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {row["policy"] for row in rows} == policies
    assert sorted({int(row["samples"]) for row in rows}) == [10, 40]
    for row in rows:
        for key in ("state_overlap", "variable_overlap", "state_agreement", "variable_agreement"):
            assert 0.0 <= float(row[key]) <= 1.0
    if name == "figure_4_4":
        assert "h_4_overlap" not in rows[0]  # the newest hoop is drawn afresh: excluded


@pytest.mark.slow
def test_table_4_1_and_figure_4_3(tmp_path):
    stdout = run_script("table_4_1.py", "--runs", "1", *TINY, "--show", "1", "--out", str(tmp_path / "out"),
                        "--work", str(tmp_path / "work"), "--heldout-trajectories", "2")
    table = (tmp_path / "out" / "table_4_1.md").read_text()
    assert table in stdout
    for row in ("| Expert |", "| True model |", "| Learned model |", "35418", "37554"):
        assert row in table
    calibration = table[table.index("## Calibration"):]  # the calibration rows of the run's demonstrations
    for row in ("| experts | 1.000 |", "| merged collide+right |", "| one skill |", "| shift -5 |", "| shift +5 |"):
        assert row in calibration
    with open(tmp_path / "out" / "table_4_1.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [row["dynamics"] for row in rows] == ["true", "learned"]
    assert_heldout(table, rows)  # one held-out file of the training shape, scored by both models
    assert (tmp_path / "out" / "figure_4_3.png").stat().st_size > 0
    assert (tmp_path / "work" / "r0" / "learned" / "summary.json").exists()


@pytest.mark.slow
def test_table_4_2(tmp_path):
    run_script("table_4_2.py", "--runs", "1", *TINY, "--show", "1", "--out", str(tmp_path), "--work",
               str(tmp_path / "work"))
    table = (tmp_path / "table_4_2.md").read_text()
    assert "| Learned model |" in table and "| 78235 | 0.947 | 7.13 | 6.1 |" in table
    assert "## Calibration" in table and "| experts | 1.000 |" in table and "| one skill |" in table
    assert (tmp_path / "figure_4_5.png").stat().st_size > 0


@pytest.mark.slow
def test_table_4_3_runs_in_float64_and_collects(tmp_path):
    """The boat table: one tiny run with the true model, in float64 as the command line runs (it once ran in
    JAX's float32 default), then --collect rebuilds the table and Figure 4.7 from the run's record."""
    work, out = tmp_path / "work", tmp_path / "out"
    run_script("table_4_3.py", "--runs", "1", "--trajectories", "2", "--length", "30", "--sweeps", "2",
               "--dynamics", "true", "--heldout-trajectories", "2", "--work", str(work), "--out", str(out))
    import json

    assert json.loads((work / "r0" / "true" / "summary.json").read_text())["precision"] == "float64"
    assert (work / "r0" / "calibration.json").exists()  # kept for --collect
    (out / "table_4_3.md").unlink()
    (out / "figure_4_7.png").unlink()
    run_script("table_4_3.py", "--collect", "--dynamics", "true", "--work", str(work), "--out", str(out))
    table = (out / "table_4_3.md").read_text()
    assert "| True model |" in table and "| 17724 | 0.876 | 14.2 | 12 |" in table
    calibration = table[table.index("## Calibration"):]  # read back from the run's calibration.json
    for row in ("| experts | 1.000 |", "| one skill |", "| shift -5 |", "| shift +5 |"):
        assert row in calibration
    assert (out / "figure_4_7.png").stat().st_size > 0
    with open(out / "table_4_3.csv") as fh:  # the held-out figures come back from the run's record.json
        assert_heldout(table, list(csv.DictReader(fh)))
