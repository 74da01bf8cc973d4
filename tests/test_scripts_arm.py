"""Smoke tests of the arm and drinks scripts with tiny arguments (slow: make test-slow)."""

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

pytest.importorskip("pinocchio", reason="the arm extra (pin) is not installed")

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def _load(name):
    if str(SCRIPTS) not in sys.path:  # the scripts import their helper (_common) from their folder
        sys.path.insert(0, str(SCRIPTS))
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_table_5_1_smoke(tmp_path):
    # the calibration replays of the 8 drinks demonstrations take minutes; tests/test_calibration.py checks them
    assert _load("table_5_1").main(["--annotated", "--drinks", "sugar water", "--no-calibration",
                                    "--out", str(tmp_path)]) == 0
    text = (tmp_path / "table_5_1_annotated.md").read_text()
    # the full task (6 commands: D F B, then back to the sugar's place and open) beside the pour-only count (3)
    assert "| sugar water | 6 | 171 | 3 |" in text and "D F B A D G" in text


@pytest.mark.slow
def test_arm_pictures_smoke(tmp_path):
    from npbrs.domains.render import rendering_available

    if rendering_available() is not None:
        pytest.skip(rendering_available())
    assert _load("arm_pictures").main(["--domain", "arm", "--max-steps", "4", "--width", "64", "--height", "48",
                                      "--out", str(tmp_path)]) == 0
    assert (tmp_path / "arm_demo.mp4").stat().st_size > 0 and (tmp_path / "arm_skills.png").exists()


@pytest.mark.slow
def test_table_4_4_smoke(tmp_path):
    assert _load("table_4_4").main(["--runs", "1", "--trajectories", "2", "--sweeps", "2", "--heldout-trajectories",
                                    "2", "--work", str(tmp_path / "work"), "--out", str(tmp_path)]) == 0
    rows = (tmp_path / "table_4_4.csv").read_text().splitlines()
    assert len(rows) == 3 and (tmp_path / "figure_4_9.png").exists()
    # held-out rows: 2 arm demonstrations from other starts (seed 1000), scored by both models
    with open(tmp_path / "table_4_4.csv") as fh:
        records = list(csv.DictReader(fh))
    table = (tmp_path / "table_4_4.md").read_text()
    for name in ("held-out action log-lik/step", "held-out action accuracy", "held-out Hamming",
                 "held-out change-point F1"):
        assert f"| {name[0].upper()}{name[1:]} |" in table
        assert all(math.isfinite(float(rec[name])) for rec in records), name
    assert json.loads((tmp_path / "work" / "r0" / "true" / "summary.json").read_text())["emission"] == "rhirl"
