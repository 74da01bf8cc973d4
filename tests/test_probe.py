"""The netCDF probe (npbrs.io.probe): both ways of reading a file in a child process with a time limit report a
file that makes HDF5 loop, pass a good file, and leave no process behind; the reader process restarts after a
file it had to be killed for."""

import os
from pathlib import Path

import numpy as np
import pytest

import npbrs.io as npbrs_io
from npbrs.errors import InputError
from npbrs.io import load_demonstrations, make_demonstrations, probe, save_demonstrations

HANGING = Path(__file__).parent / "data" / "hanging_attribute.nc"


@pytest.fixture
def good_file(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "ok.nc"
    save_demonstrations(make_demonstrations(state=[rng.normal(size=(6, 2))]), path)
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return not Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


@pytest.mark.parametrize("how", [probe.fork_probe, probe.server_probe])
def test_both_probes_pass_a_good_file_and_stop_a_hanging_one(good_file, how):
    assert how(good_file, 30.0) is True
    assert how(HANGING, 1.0) is False
    assert how(good_file, 30.0) is True  # after a kill, the next file is read again


def test_the_reader_is_killed_with_its_child_and_restarted(good_file):
    assert probe.server_probe(good_file, 30.0)
    first = probe._READER._proc.pid
    assert probe.server_probe(HANGING, 1.0) is False
    assert probe._READER._proc is None and not _alive(first)
    assert probe.server_probe(good_file, 30.0)
    assert probe._READER._proc.pid != first
    probe._READER.close()
    assert probe._READER._proc is None


def test_a_relative_path_is_the_callers_file_after_a_change_of_directory(good_file, monkeypatch):
    """The reader started in another directory: a relative path still names the caller's file (the hanging one
    must time out, not be missed as a file the reader cannot find, which would end at once)."""
    assert probe.server_probe(good_file, 30.0)  # the reader runs, started from this directory
    monkeypatch.chdir(HANGING.parent)
    assert probe.server_probe(HANGING.name, 1.0) is False


def test_the_readers_start_is_not_timed(good_file):
    """A fresh reader's start (a Python importing xarray, 0.4-0.7 s here) does not count against the limit."""
    probe._READER.close()
    assert probe.server_probe(good_file, 0.3) is True


def test_a_large_process_loads_through_the_reader(good_file, monkeypatch):
    """Above SERVER_ABOVE resident bytes the loaders go through the reader: a good file loads, the hanging one is
    an InputError naming it."""
    monkeypatch.setattr(probe, "SERVER_ABOVE", 0)
    monkeypatch.setattr(npbrs_io, "READ_TIMEOUT", 2.0)
    calls = []
    monkeypatch.setattr(probe, "fork_probe", lambda *a: calls.append(a) or True)
    assert int(load_demonstrations(good_file)["length"][0]) == 6
    with pytest.raises(InputError, match=r"hanging_attribute.nc.*did not finish within 2 s"):
        load_demonstrations(HANGING)
    assert calls == []  # no fork of this process


def test_without_a_reader_the_probe_forks(good_file, monkeypatch):
    """Where no reader process can be started (no interpreter at sys.executable), the probe forks this process,
    and does not try to start one again."""
    reader = probe._Reader()
    monkeypatch.setattr(probe, "_READER", reader)
    monkeypatch.setattr(probe.sys, "executable", str(good_file.parent / "no-python"))
    assert probe.server_probe(good_file, 30.0) is True
    assert probe.server_probe(HANGING, 1.0) is False  # by the fork
    assert reader._unavailable and reader._proc is None
