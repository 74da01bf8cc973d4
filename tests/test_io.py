"""Demonstrations files: validation, netCDF round trips, atomic writes, text import and mocap6."""

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import given, settings
from hypothesis import strategies as st

from npbrs.errors import InputError
from npbrs.io import (
    atomic_write,
    import_sequences,
    load_demonstrations,
    load_mocap6,
    make_demonstrations,
    save_demonstrations,
    validate_demonstrations,
)

MOCAP6 = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap6"


def _continuous() -> xr.Dataset:
    rng = np.random.default_rng(0)
    return make_demonstrations(
        state=[rng.normal(size=(5, 2)), rng.normal(size=(3, 2))],
        true_skill=[np.array([0, 0, 1, 1, 2]), np.array([2, 2, 0])],
        attrs={"domain": "boat", "horizon": 3},
    )


def _discrete() -> xr.Dataset:
    return make_demonstrations(
        state_index=[np.array([0, 1, 2, 3]), np.array([4, 5])],
        action=[np.array([1, 0, 1, 1]), np.array([0, 0])],
        attrs={"domain": "highway"},
    )


def _files_in(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# make_demonstrations -------------------------------------------------------------------------------------


def test_make_pads_ragged_trajectories():
    ds = _continuous()
    assert ds.sizes == {"trajectory": 2, "time": 5, "state_dim": 2}
    np.testing.assert_array_equal(ds["length"].values, [5, 3])
    np.testing.assert_array_equal(ds["state"].values[1, 3:], 0.0)
    np.testing.assert_array_equal(ds["true_skill"].values[1], [2, 2, 0, -1, -1])
    assert ds["state"].dtype == np.float64 and ds["true_skill"].dtype == np.int64
    assert ds.attrs == {"domain": "boat", "horizon": 3}


def test_make_with_lengths_uses_prefix_of_padded_arrays():
    padded = np.arange(12).reshape(2, 6)
    ds = make_demonstrations(state_index=padded, action=padded, lengths=[4, 2])
    assert ds.sizes["time"] == 4
    np.testing.assert_array_equal(ds["action"].values, [[0, 1, 2, 3], [6, 7, -1, -1]])


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({}, ["state", "state_index"]),
        ({"state": []}, ["no trajectories"]),
        ({"state_index": [np.array([0, 1])], "action": [np.array([0])]}, ["trajectory 0", "2", "1"]),
        ({"state_index": [np.array([0]), np.array([1])], "action": [np.array([0])]}, ["numbers of trajectories"]),
        ({"state_index": [np.array([0, 1])], "action": [np.array([0.5, 1.0])]}, ["'action'", "float64"]),
        ({"state": [np.zeros(3)]}, ["'state'", "1 dims", "expected 2"]),
        ({"state": [np.zeros((3, 2)), np.zeros((3, 1))]}, ["'state'", "widths"]),
        ({"state": [np.zeros((3, 1))], "lengths": [4]}, ["'state'", "fewer than its length 4"]),
        ({"state": [np.zeros((3, 1))], "lengths": [0]}, ["'length'", "0"]),
        ({"state_index": [np.array([0, 1])]}, ["'action'"]),
    ],
)
def test_make_rejects_bad_input(kwargs, words):
    with pytest.raises(InputError) as info:
        make_demonstrations(**kwargs)
    for word in words:
        assert word in str(info.value)


# validate_demonstrations --------------------------------------------------------------------------------


def test_valid_datasets_pass():
    validate_demonstrations(_continuous())
    validate_demonstrations(_discrete())


def test_padding_beyond_length_is_not_checked():
    ds = _continuous()
    ds["state"].values[1, 4, 0] = np.nan
    ds["true_skill"].values[1, 4] = -7
    validate_demonstrations(ds)


def _broken(change) -> xr.Dataset:
    ds = _discrete().copy(deep=True)
    change(ds)
    return ds


def _set(name, index, value):
    def change(ds):
        ds[name].values[index] = value

    return change


def _float_action_with_nan(ds):
    action = ds["action"].values.astype(float)
    action[1, 1] = np.nan
    ds["action"] = (("trajectory", "time"), action)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda ds: ds.__delitem__("length"), ["missing", "'length'"]),
        (lambda ds: ds.__delitem__("action"), ["missing", "'action'"]),
        (lambda ds: ds.__delitem__("state_index"), ["missing", "'state' or 'state_index'"]),
        (lambda ds: ds.__setitem__("action", ds["action"].T), ["'action'", "dims", "('time', 'trajectory')"]),
        (lambda ds: ds.__setitem__("state", (("trajectory", "time"), np.zeros((2, 4)))), ["'state'", "dims"]),
        (lambda ds: ds.__setitem__("state", (("trajectory", "time", "state_dim"), np.zeros((2, 4, 1), int))),
         ["'state'", "dtype int64", "float"]),
        (lambda ds: ds.__setitem__("length", ds["length"].astype(float)), ["'length'", "dtype float64"]),
        (_set("length", 1, 0), ["'length'", "is 0", "trajectory 1"]),
        (_set("length", 0, 5), ["'length'", "is 5", "trajectory 0", "<= 4"]),
        (_set("action", (1, 1), -1), ["'action'", "negative", "trajectory 1, time 1"]),
        (_set("state_index", (0, 3), -2), ["'state_index'", "negative", "trajectory 0, time 3"]),
        (_float_action_with_nan, ["'action'", "NaN at trajectory 1, time 1"]),
        (lambda ds: ds.attrs.__setitem__("domain", 3), ["attribute 'domain'", "string"]),
        (lambda ds: ds.__setitem__("true_skill", (("trajectory", "time"), np.array([[0, 1, -1, 0], [0, 0, 5, 5]]))),
         ["'true_skill'", "negative", "trajectory 0, time 2"]),
    ],
)
def test_validate_names_source_variable_and_position(change, words):
    with pytest.raises(InputError) as info:
        validate_demonstrations(_broken(change), source="demos.nc")
    message = str(info.value)
    assert message.startswith("demos.nc: ")
    for word in words:
        assert word in message


@pytest.mark.parametrize(("value", "word"), [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "-inf")])
def test_validate_reports_first_non_finite_state(value, word):
    ds = _continuous()
    ds["state"].values[1, 2, 1] = value
    ds["state"].values[1, 1, 0] = value
    with pytest.raises(InputError, match=f"demos.nc: variable 'state' has {word} at trajectory 1, time 1, state_dim 0"):
        validate_demonstrations(ds, source="demos.nc")


def test_validate_rejects_empty_and_non_dataset():
    empty = xr.Dataset(
        {
            "length": (("trajectory",), np.zeros(0, int)),
            "state": (("trajectory", "time", "state_dim"), np.zeros((0, 3, 1))),
        }
    )
    with pytest.raises(InputError, match="x.nc: no trajectories"):
        validate_demonstrations(empty, source="x.nc")
    with pytest.raises(InputError, match="x.nc: expected an xarray.Dataset"):
        validate_demonstrations({"state": 1}, source="x.nc")


# netCDF round trips and atomic writes -------------------------------------------------------------------


@pytest.mark.parametrize("build", [_continuous, _discrete])
def test_round_trip(tmp_path, build):
    ds = build()
    path = tmp_path / "demos.nc"
    save_demonstrations(ds, path)
    loaded = load_demonstrations(path)
    xr.testing.assert_identical(loaded, ds)
    assert _files_in(tmp_path) == ["demos.nc"]
    save_demonstrations(loaded, str(path))
    xr.testing.assert_identical(load_demonstrations(str(path)), ds)


def test_save_overwrites_and_leaves_old_file_on_failure(tmp_path):
    path = tmp_path / "demos.nc"
    save_demonstrations(_continuous(), path)
    save_demonstrations(_discrete(), path)
    xr.testing.assert_identical(load_demonstrations(path), _discrete())
    before = path.read_bytes()
    bad = _discrete()
    bad["action"].values[0, 0] = -3
    with pytest.raises(InputError, match=f"{path}: variable 'action'"):
        save_demonstrations(bad, path)
    assert path.read_bytes() == before
    assert _files_in(tmp_path) == ["demos.nc"]


def test_save_invalid_writes_nothing(tmp_path):
    bad = _continuous()
    bad["length"].values[0] = 9
    with pytest.raises(InputError, match="'length'"):
        save_demonstrations(bad, tmp_path / "demos.nc")
    assert _files_in(tmp_path) == []


def test_save_unwritable_directory(tmp_path):
    missing_dir = tmp_path / "no" / "such"
    with pytest.raises(InputError, match=f"{missing_dir / 'demos.nc'}: cannot write to directory"):
        save_demonstrations(_continuous(), missing_dir / "demos.nc")
    not_a_dir = tmp_path / "plain"
    not_a_dir.write_text("x")
    with pytest.raises(InputError, match="cannot write to directory"):
        save_demonstrations(_continuous(), not_a_dir / "demos.nc")


def test_atomic_write_replaces_the_file_whole_or_not_at_all(tmp_path):
    target = tmp_path / "blob.bin"
    atomic_write(target, lambda fh: fh.write(b"old"))
    atomic_write(target, lambda fh: fh.write(b"new contents"))
    assert target.read_bytes() == b"new contents"

    def failing(fh):
        fh.write(b"partial")
        raise RuntimeError("the writer failed")

    with pytest.raises(RuntimeError, match="the writer failed"):
        atomic_write(target, failing)
    assert target.read_bytes() == b"new contents" and _files_in(tmp_path) == ["blob.bin"]
    with pytest.raises(InputError, match=f"{tmp_path / 'no' / 'blob.bin'}: cannot write to directory"):
        atomic_write(tmp_path / "no" / "blob.bin", lambda fh: fh.write(b"x"))


def test_save_unstorable_attribute_leaves_no_temp_file(tmp_path):
    ds = _continuous()
    ds.attrs["params"] = {"a": 1}
    with pytest.raises(InputError, match="could not write"):
        save_demonstrations(ds, tmp_path / "demos.nc")
    assert _files_in(tmp_path) == []


def test_load_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(InputError, match=f"{tmp_path / 'absent.nc'}: no such file"):
        load_demonstrations(tmp_path / "absent.nc")
    good = tmp_path / "good.nc"
    save_demonstrations(_continuous(), good)
    data = good.read_bytes()
    truncated = tmp_path / "truncated.nc"
    truncated.write_bytes(data[: len(data) // 2])
    text = tmp_path / "text.nc"
    text.write_text("state,length\n1,2\n")
    for path in (truncated, text, tmp_path):
        with pytest.raises(InputError, match="not a readable netCDF file") as info:
            load_demonstrations(path)
        assert str(info.value).startswith(f"{path}: ")


def test_load_validates_contents(tmp_path):
    path = tmp_path / "raw.nc"
    ds = _continuous()
    ds["state"].values[0, 2, 1] = np.nan
    ds.to_netcdf(path, engine="h5netcdf")
    with pytest.raises(InputError, match=f"{path}: variable 'state' has NaN at trajectory 0, time 2, state_dim 1"):
        load_demonstrations(path)


# import_sequences ----------------------------------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_import_mixed_separators_comments_and_labels(tmp_path):
    a = _write(tmp_path / "walk.txt", "# header\n1 2,3\n\n4,\t5 , 6,\n  7 8 9  \n")
    b = _write(tmp_path / "run.csv", "1.5,2.5,3.5,\n-1e3,0,+2\n")
    labels = _write(tmp_path / "labels.txt", "3 3,4\n\n# second\n7,7\n")
    out = tmp_path / "demos.nc"
    ds = import_sequences([a, b], labels_file=labels, out=out)
    np.testing.assert_array_equal(ds["length"].values, [3, 2])
    np.testing.assert_array_equal(ds["state"].values[0], [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(ds["state"].values[1, :2], [[1.5, 2.5, 3.5], [-1000, 0, 2]])
    np.testing.assert_array_equal(ds["true_skill"].values, [[3, 3, 4], [7, 7, -1]])
    assert ds.attrs == {"domain": "timeseries", "sequence_names": "walk,run", "labels_file": str(labels)}
    xr.testing.assert_identical(load_demonstrations(out), ds)


def test_import_without_labels(tmp_path):
    ds = import_sequences([_write(tmp_path / "s.txt", "1\n2\n")])
    assert "true_skill" not in ds and "labels_file" not in ds.attrs
    assert ds.sizes == {"trajectory": 1, "time": 2, "state_dim": 1}


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("1 2\n3 x\n", ["line 2, column 2", "'x' is not a number"]),
        ("1 2\n3 4 5\n", ["line 2 has 3 columns", "first data row has 2"]),
        ("# only\n\n", ["empty file"]),
        ("", ["empty file"]),
        ("1 2\n3 nan\n", ["line 2, column 2", "'nan' is not finite"]),
        ("1 2\n-inf 4\n", ["line 2, column 1", "'-inf' is not finite"]),
        ("1,,2\n", ["line 1", "empty cell"]),
    ],
)
def test_import_rejects_bad_sequence_file(tmp_path, text, words):
    path = _write(tmp_path / "seq.txt", text)
    out = tmp_path / "demos.nc"
    with pytest.raises(InputError) as info:
        import_sequences([path], out=out)
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    for word in words:
        assert word in message
    assert not out.exists()


def test_import_rejects_files_of_different_widths(tmp_path):
    a = _write(tmp_path / "a.txt", "1 2\n3 4\n")
    b = _write(tmp_path / "b.txt", "1 2 3\n")
    with pytest.raises(InputError) as info:
        import_sequences([a, b])
    message = str(info.value)
    assert str(a) in message and str(b) in message and "3 columns" in message and "has 2" in message


def test_import_rejects_missing_and_binary_files(tmp_path):
    with pytest.raises(InputError, match="absent.txt: no such file"):
        import_sequences([tmp_path / "absent.txt"])
    binary = tmp_path / "bin.dat"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(InputError, match="bin.dat: not a UTF-8 text file"):
        import_sequences([binary])
    with pytest.raises(InputError, match="no sequence files"):
        import_sequences([])


@pytest.mark.parametrize(
    ("labels", "words"),
    [
        ("1 1 1\n", ["1 label lines", "2 sequence files"]),
        ("1 1 1\n2 2\n3\n", ["3 label lines", "2 sequence files"]),
        ("1 1\n2 2\n", ["line 1 has 2 labels", "a.txt has 3 rows"]),
        ("1 1 1\n2 2.5\n", ["line 2, label 2", "'2.5' is not an integer"]),
        ("1 1 a\n2 2\n", ["line 1, label 3", "'a' is not an integer"]),
        ("1 -1 1\n2 2\n", ["line 1, label 2", "'-1' is negative"]),
    ],
)
def test_import_rejects_bad_labels(tmp_path, labels, words):
    a = _write(tmp_path / "a.txt", "1\n2\n3\n")
    b = _write(tmp_path / "b.txt", "4\n5\n")
    labels_file = _write(tmp_path / "z.txt", labels)
    out = tmp_path / "demos.nc"
    with pytest.raises(InputError) as info:
        import_sequences([a, b], labels_file=labels_file, out=out)
    message = str(info.value)
    assert message.startswith(f"{labels_file}: ")
    for word in words:
        assert word in message
    assert not out.exists()


def test_import_accepts_integral_float_labels(tmp_path):
    a = _write(tmp_path / "a.txt", "1\n2\n")
    ds = import_sequences([a], labels_file=_write(tmp_path / "z.txt", "2.0, 3e0\n"))
    np.testing.assert_array_equal(ds["true_skill"].values, [[2, 3]])


_SEPARATORS = st.sampled_from([" ", "\t", ",", ", ", " ,", "  ", " , ", "\t,\t"])
_FINITE = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def _table_and_text(draw):
    rows = draw(st.integers(1, 8))
    cols = draw(st.integers(1, 5))
    values = [[draw(_FINITE) for _ in range(cols)] for _ in range(rows)]
    lines = []
    for row in values:
        if draw(st.booleans()):
            lines.append(draw(st.sampled_from(["", "   ", "# a comment, 1 2", "\t# x"])))
        cells = [repr(v) for v in row]
        text = cells[0] + "".join(draw(_SEPARATORS) + c for c in cells[1:])
        lead = draw(st.sampled_from(["", " ", "\t"]))
        trail = draw(st.sampled_from(["", " ", ",", ", ", "\t", " ,"]))
        lines.append(lead + text + trail)
    newline = draw(st.sampled_from(["\n", "\r\n"]))
    return np.array(values), newline.join(lines) + draw(st.sampled_from(["", newline]))


@settings(max_examples=60, deadline=None)
@given(_table_and_text())
def test_text_parser_reads_back_written_matrices_exactly(tmp_path_factory, case):
    values, text = case
    path = tmp_path_factory.mktemp("parse") / "seq.txt"
    path.write_text(text, newline="")
    ds = import_sequences([path])
    parsed = ds["state"].values[0]
    assert parsed.shape == values.shape
    np.testing.assert_array_equal(parsed, values)
    assert np.array_equal(np.signbit(parsed), np.signbit(values))


# mocap6 ----------------------------------------------------------------------------------------------


@pytest.mark.skipif(not MOCAP6.is_dir(), reason=f"mocap6 data folder not found at {MOCAP6} (shared/ beside the repo)")
def test_load_mocap6():
    ds = load_mocap6(MOCAP6)
    np.testing.assert_array_equal(ds["length"].values, [383, 206, 252, 447, 388, 388])
    assert ds.sizes["state_dim"] == 12
    assert ds.attrs["sequence_names"] == "13_29,13_30,13_31,14_06,14_14,14_20"
    skill_names = ds.attrs["skill_names"].split(",")
    assert len(skill_names) == 12 and skill_names[0] == "JumpJack" and skill_names[-1] == "ToeTouch2"
    in_length = np.arange(ds.sizes["time"])[None, :] < ds["length"].values[:, None]
    labels = ds["true_skill"].values[in_length]
    assert labels.min() == 1 and labels.max() == 12
    assert np.all(ds["true_skill"].values[~in_length] == -1)
    np.testing.assert_allclose(ds["state"].values[0, 0, :2], [-1.699916, -0.151459])


def test_load_mocap6_missing_folder(tmp_path):
    with pytest.raises(InputError, match="SeqNames.txt: no such file"):
        load_mocap6(tmp_path)
