"""Smoke tests of the chapter 3 scripts (tables 3.1, 3.2 and figures 3.4, 3.7) with tiny arguments.

Every emission runs once across the four scripts (irl and ar in table 3.1, single in table 3.2, subgoal in
figure 3.7's own run), and figure 3.4 draws table 3.1's runs. All of them are marked slow and run with ``make
test-slow`` (which ``.ci/run`` runs after the default suite): table 3.1 with its LDS (AR) comparator compiles a
highway AR program of its own (about 20 s on 2 cores) and the script takes about 30 s in all, the quadcopter
scripts (table 3.2, figure 3.7) about 3 minutes of compilation. Table 3.1 with NPBRS alone and figure 3.4 from
its runs were default tests until 2026-12-24; the slow test below checks everything they checked (it is the
same table with one more method) and the default suite's time needed their half minute.
"""

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"
TINY = ["--trajectories", "2", "--length", "30", "--sweeps", "2", "--chains", "1", "--num-modes", "5"]
# table 3.1's runs have the shape and options of tests/test_report.py's highway irl runs (the xdist group
# "highway_irl" of tests/conftest.py): where the default suite ran first with the same cache folder, as in
# .ci/run, the script's irl runs fetch that program from the persistent compilation cache
REPORT_SHAPE = ["--trajectories", "3", "--length", "40", "--sweeps", "2", "--chains", "2", "--num-modes", "6"]


def run_script(name, *args, timeout=240):
    proc = subprocess.run([sys.executable, str(SCRIPTS / name), *args], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def _table_3_1(tmp, methods):
    # held-out demonstrations of the training length: their evaluation reuses the compiled programs
    out = run_script("table_3_1.py", "--runs", "2", "--comparator-runs", "1", *REPORT_SHAPE, "--methods", methods,
                     "--heldout-trajectories", "2", "--out", str(tmp / "out"), "--work", str(tmp / "work"))
    return tmp, out


def _check_table_3_1(tmp, stdout):
    table = (tmp / "out" / "table_3_1.md").read_text()
    assert table in stdout
    for row in ("| Expert | 2 |", "| NPBRS | 2 |", "37832", "| LDS (AR) | 1 |"):
        assert row in table
    # the calibration rows of both runs' demonstrations (npbrs.analysis.calibration), after the table
    calibration = table[table.index("## Calibration"):]
    assert "| experts | 1.000 ± 0.000 |" in calibration  # the greedy experts along the true segmentation
    for row in ("| merged collide+right |", "| merged collide+left |", "| merged right+left |", "| one skill |",
                "| shift -5 |", "| shift +5 |"):
        assert row in calibration
    with open(tmp / "out" / "table_3_1.csv") as fh:
        rows = list(csv.DictReader(fh))
    want = [("0", "irl"), ("0", "ar"), ("1", "irl")]
    assert [(row["run"], row["method"]) for row in rows] == want
    assert all(float(row["expert_reward_per_trajectory"]) != 0 for row in rows)
    # held-out columns (npbrs.analysis.heldout) from demonstrations of seed 1000 + r: finite for NPBRS; the
    # ar emission on the highway's discrete demonstrations cannot be scored, which the table says
    header = next(line for line in table.splitlines() if line.startswith("|  | Runs |"))
    for name in ("held-out action log-lik/step", "held-out action accuracy", "held-out Hamming",
                 "held-out change-point F1"):
        assert name in header
        irl = [float(row[name]) for row in rows if row["method"] == "irl"]
        assert len(irl) == 2 and all(math.isfinite(x) for x in irl)
        assert [row[name] for row in rows if row["method"] == "ar"] == [""]
    for row in (row for row in rows if row["method"] == "irl"):  # log-probabilities of discrete actions
        assert float(row["held-out action log-lik/step"]) <= 0 and 0 <= float(row["held-out action accuracy"]) <= 1
        assert float(row["held-out uniform log-lik/step"]) == -math.log(3)  # the highway's 3 actions
    assert "Held-out columns (npbrs.analysis.heldout)" in table and "seed 1000 + r" in table
    assert "not supported" in next(row["held-out error"] for row in rows if row["method"] == "ar")
    assert "Held-out evaluation failed for some runs" in table
    assert (tmp / "work" / "r1" / "heldout.nc").exists()


@pytest.mark.slow
def test_table_3_1_with_its_ar_comparator_and_figure_3_4(tmp_path):
    tmp, stdout = _table_3_1(tmp_path, "irl,ar")
    _check_table_3_1(tmp, stdout)
    run_script("figure_3_4.py", "--from-runs", str(tmp / "work" / "r0"), "--methods", "irl,ar", "--show", "2",
               "--out", str(tmp / "fig"))
    assert (tmp / "fig" / "figure_3_4.png").stat().st_size > 0


@pytest.mark.slow
def test_table_3_2(tmp_path):
    run_script("table_3_2.py", "--runs", "1", *TINY, "--methods", "single", "--option", "single:tau=2",
               "--out", str(tmp_path), "--work", str(tmp_path / "work"))
    table = (tmp_path / "table_3_2.md").read_text()
    assert "| Single-reward IRL |" in table and "| 139 |" in table and '"tau": 2' in table
    assert "## Calibration" in table and "| experts | 1.000 |" in table and "| shift +5 |" in table


@pytest.mark.slow
def test_figure_3_7_with_its_own_run(tmp_path):
    run_script("figure_3_7.py", *TINY, "--methods", "subgoal", "--show", "1", "--out", str(tmp_path),
               "--work", str(tmp_path / "work"))
    assert (tmp_path / "figure_3_7.png").stat().st_size > 0
    assert (tmp_path / "work" / "subgoal" / "summary.json").exists()
