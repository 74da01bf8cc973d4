"""docs/errors.md is current: every bad input of the catalogue (tests/error_catalog.py) ends in a user error
with exactly the message the document shows, and none prints a Python traceback."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from error_catalog import CASES, DOC, render, run_case


REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("cases")
    return [(case, *run_case(case, root / f"case{n:02d}")) for n, case in enumerate(CASES)]


def test_every_case_is_a_user_error_naming_its_file(results):
    for case, kind, message in results:
        assert kind in ("InputError", "ConfigError", "stderr, exit status 2"), (case, kind)
        assert message and "Traceback" not in message, (case, message)
        if case.area in ("demonstrations file", "tabular MDP file", "imported text sequence", "TOML config",
                         "demonstrations on an MDP") and "missing" not in case.bad:
            assert "DIR/" in message, (case.bad, message)  # the file is named


def test_the_document_is_current(results):
    rendered = render(results)
    assert DOC.read_text() == rendered, "docs/errors.md is stale: run `python tests/error_catalog.py`"


def test_the_command_line_prints_no_traceback_for_bad_files(tmp_path):
    """In a fresh process (as users run it): a corrupt file and a bad option, one line each, status 2."""
    bad = tmp_path / "demos.nc"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 40)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for args, words in (
        (["run", str(bad), "--out", str(tmp_path / "r")], ["demos.nc", "not a readable netCDF file"]),
        (["import", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "x.nc")], ["nope.txt", "no such file"]),
    ):
        proc = subprocess.run([sys.executable, "-m", "npbrs.cli", *args], capture_output=True, text=True,
                              env=env, timeout=180)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
        assert proc.stderr.startswith("npbrs: error: ")
        for w in words:
            assert w in proc.stderr
