"""Property-based tests of every loader: valid inputs round-trip; random corruptions of valid files and
arrays give InputError (or ConfigError for options) naming the file and the variable, never another
exception type."""

import re
import string
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from npbrs.domains.tabular import TabularMDP, load_mdp, save_mdp, validate_demonstrations_fit
from npbrs.errors import ConfigError, InputError
from npbrs.inference.run import RunConfig, load_config
import npbrs.io as npbrs_io
from npbrs.io import import_sequences, load_demonstrations, make_demonstrations, save_demonstrations

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])


# --- strategies ------------------------------------------------------------------------------------------
@st.composite
def demonstrations(draw):
    """A valid demonstrations Dataset, continuous or discrete, ragged, with or without labels."""
    n = draw(st.integers(1, 4))
    lengths = draw(st.lists(st.integers(1, 7), min_size=n, max_size=n))
    kind = draw(st.sampled_from(["continuous", "discrete", "both"]))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    kw = {"lengths": lengths}
    if kind in ("continuous", "both"):
        d = draw(st.integers(1, 3))
        kw["state"] = [rng.normal(size=(t, d)) * 10.0 ** rng.integers(-3, 4) for t in lengths]
    if kind in ("discrete", "both"):
        kw["state_index"] = [rng.integers(0, 9, size=t) for t in lengths]
        kw["action"] = [rng.integers(0, 4, size=t) for t in lengths]
    if draw(st.booleans()):
        kw["true_skill"] = [rng.integers(0, 3, size=t) for t in lengths]
    return make_demonstrations(**kw, attrs={"domain": "timeseries"})


@st.composite
def mdps(draw):
    s = draw(st.integers(1, 6))
    a = draw(st.integers(1, 3))
    b = draw(st.integers(1, 3))
    f = draw(st.integers(1, 4))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    prob = rng.dirichlet(np.ones(b), size=(s, a))
    return TabularMDP(rng.integers(0, s, size=(s, a, b)), prob, rng.normal(size=(s, f)))


def _assert_input_error(call, *words):
    try:
        call()
    except InputError as err:
        for w in words:
            assert w in str(err), (w, str(err))
        return str(err)
    except Exception as err:  # noqa: BLE001 - the point: nothing but InputError
        raise AssertionError(f"{type(err).__name__} instead of InputError: {err}") from err
    raise AssertionError("no error for a bad input")


# --- demonstrations ---------------------------------------------------------------------------------------
@settings(max_examples=15, **SETTINGS)
@given(ds=demonstrations())
def test_demonstrations_round_trip(tmp_path, ds):
    path = tmp_path / "d.nc"
    save_demonstrations(ds, path)
    back = load_demonstrations(path)
    xr.testing.assert_identical(ds, back)


_STEP_CORRUPTIONS = {
    "state": [np.nan, np.inf, -np.inf],
    "state_index": [-1, -7],
    "action": [-1, -3],
    "true_skill": [-1],
}


@settings(max_examples=30, **SETTINGS)
@given(ds=demonstrations(), data=st.data())
def test_corrupted_demonstration_values_name_the_variable(tmp_path, ds, data):
    names = [n for n in _STEP_CORRUPTIONS if n in ds]
    name = data.draw(st.sampled_from(names))
    lengths = ds["length"].values
    i = data.draw(st.integers(0, len(lengths) - 1))
    t = data.draw(st.integers(0, int(lengths[i]) - 1))
    value = data.draw(st.sampled_from(_STEP_CORRUPTIONS[name]))
    bad = ds.copy(deep=True)
    arr = bad[name].values
    if arr.ndim == 3:
        arr[i, t, data.draw(st.integers(0, arr.shape[2] - 1))] = value
    else:
        arr[i, t] = value
    path = tmp_path / "bad.nc"
    ds.to_netcdf(path, engine="h5netcdf")  # written without validation, as a foreign tool would
    bad.to_netcdf(path, engine="h5netcdf")
    msg = _assert_input_error(lambda: load_demonstrations(path), str(path), f"'{name}'")
    # the first bad entry is named, and it is at or before the one we planted
    found = re.search(r"trajectory (\d+), time (\d+)", msg)
    assert found and (int(found[1]), int(found[2])) <= (i, t), msg


_STRUCTURAL = [
    ("length", lambda ds: ds.drop_vars("length")),
    ("length", lambda ds: ds.assign(length=ds["length"] * 0)),
    ("length", lambda ds: ds.assign(length=ds["length"] + ds.sizes["time"])),
    ("length", lambda ds: ds.assign(length=ds["length"].astype(float))),
    ("state", lambda ds: ds.drop_vars([v for v in ("state", "state_index") if v in ds])),
    ("trajectory", lambda ds: ds.isel(trajectory=slice(0, 0))),
    ("time", lambda ds: ds.isel(time=slice(0, 0))),
    ("dims", lambda ds: ds.transpose("time", "trajectory", ...)),
]


@settings(max_examples=20, **SETTINGS)
@given(ds=demonstrations(), which=st.integers(0, len(_STRUCTURAL) - 1))
def test_structural_corruptions_are_named(tmp_path, ds, which):
    word, corrupt = _STRUCTURAL[which]
    bad = corrupt(ds)
    assume(not (word == "dims" and bad["length"].dims == ds["length"].dims and ds.sizes["time"] == 1
                and ds.sizes["trajectory"] == 1 and "state" not in ds))
    path = tmp_path / "bad.nc"
    bad.to_netcdf(path, engine="h5netcdf")
    msg = _assert_input_error(lambda: load_demonstrations(path), str(path))
    assert word in msg or (word == "dims" and "expected" in msg), msg


@st.composite
def _byte_corruption(draw):
    kind = draw(st.sampled_from(["truncate", "overwrite", "zero"]))
    fraction = draw(st.floats(0.0, 0.999))
    width = draw(st.integers(1, 64))
    return kind, fraction, width, draw(st.binary(min_size=64, max_size=64))


@pytest.fixture(scope="module")
def valid_file(tmp_path_factory):
    rng = np.random.default_rng(0)
    ds = make_demonstrations(state=[rng.normal(size=(20, 2)), rng.normal(size=(15, 2))],
                             true_skill=[rng.integers(0, 3, 20), rng.integers(0, 3, 15)])
    path = tmp_path_factory.mktemp("valid") / "ok.nc"
    save_demonstrations(ds, path)
    return path.read_bytes()


@settings(max_examples=12, **SETTINGS)
@given(case=_byte_corruption())
def test_corrupted_netcdf_bytes_give_input_error_or_valid_data(tmp_path, valid_file, monkeypatch, case):
    monkeypatch.setattr(npbrs_io, "READ_TIMEOUT", 2.0)  # some corruptions make HDF5 loop forever
    kind, fraction, width, junk = case
    at = int(fraction * len(valid_file))
    if kind == "truncate":
        data = valid_file[:at]
    else:
        fill = junk[:width] if kind == "overwrite" else bytes(width)
        data = valid_file[:at] + fill + valid_file[at + width:]
    path = tmp_path / "corrupt.nc"
    path.write_bytes(data)
    try:
        ds = load_demonstrations(path)
    except InputError as err:
        assert str(path) in str(err)
    except Exception as err:  # noqa: BLE001
        raise AssertionError(f"{type(err).__name__}: {err}") from err
    else:  # the corruption hit padding or values that are still valid: the result passed validation
        assert "length" in ds


def test_a_file_that_sends_hdf5_into_an_endless_loop_is_reported(monkeypatch):
    """Found by the test above: overwritten bytes in an attribute record of this file make the HDF5 library
    spin forever when the attribute is read; the loader reports it instead of hanging."""
    monkeypatch.setattr(npbrs_io, "READ_TIMEOUT", 2.0)
    path = Path(__file__).parent / "data" / "hanging_attribute.nc"
    _assert_input_error(lambda: load_demonstrations(path), str(path), "did not finish within 2 s")


# --- tabular MDPs -----------------------------------------------------------------------------------------
@settings(max_examples=15, **SETTINGS)
@given(mdp=mdps())
def test_mdp_round_trip(tmp_path, mdp):
    path = tmp_path / "m.nc"
    save_mdp(mdp, path)
    back = load_mdp(path)
    for a, b in zip(mdp, back):
        np.testing.assert_array_equal(a, b)


_MDP_CORRUPTIONS = ["next_state_high", "next_state_negative", "prob_scaled", "prob_negative", "prob_nan",
                    "features_nan", "features_inf", "features_rows", "drop_prob", "float_next_state"]


@settings(max_examples=30, **SETTINGS)
@given(mdp=mdps(), which=st.sampled_from(_MDP_CORRUPTIONS), data=st.data())
def test_corrupted_mdp_files_name_the_variable(tmp_path, mdp, which, data):
    next_state, prob, features = (np.array(x) for x in mdp)
    s, a, b = next_state.shape
    idx = (data.draw(st.integers(0, s - 1)), data.draw(st.integers(0, a - 1)), data.draw(st.integers(0, b - 1)))
    variable = {"next": "next_state", "float": "next_state", "drop": "prob"}.get(which.split("_")[0],
                                                                               which.split("_")[0])
    if which == "next_state_high":
        next_state[idx] = s + data.draw(st.integers(0, 5))
    elif which == "next_state_negative":
        next_state[idx] = -1
    elif which == "prob_scaled":
        prob[idx[:2]] *= data.draw(st.sampled_from([0.5, 1.01, 2.0, 0.0]))
    elif which == "prob_negative":
        assume(b > 1)
        prob[idx] = -0.5
    elif which == "prob_nan":
        prob[idx] = np.nan
    elif which == "features_nan":
        features[idx[0], 0] = np.nan
    elif which == "features_inf":
        features[idx[0], 0] = -np.inf
    elif which == "features_rows":
        features = np.concatenate([features, features[:1]])
    elif which == "float_next_state":
        next_state = next_state + 0.5
    dims = {"next_state": ("state", "action", "branch"), "prob": ("state", "action", "branch"),
            "features": ("feature_state" if which == "features_rows" else "state", "feature")}
    arrays = {"next_state": next_state, "prob": prob, "features": features}
    if which == "drop_prob":
        del arrays["prob"]
    path = tmp_path / "bad_mdp.nc"
    xr.Dataset({k: (dims[k], v) for k, v in arrays.items()}).to_netcdf(path, engine="h5netcdf")
    _assert_input_error(lambda: load_mdp(path), str(path), variable)


@settings(max_examples=20, **SETTINGS)
@given(mdp=mdps(), data=st.data())
def test_demonstrations_outside_the_mdp_are_named(mdp, data):
    s, a = mdp.next_state.shape[:2]
    n, t = 2, 4
    state = np.zeros((n, t), np.int64)
    action = np.zeros((n, t), np.int64)
    name = data.draw(st.sampled_from(["state_index", "action"]))
    i, k = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, t - 1))
    (state if name == "state_index" else action)[i, k] = (s if name == "state_index" else a) + data.draw(
        st.integers(0, 3))
    ds = make_demonstrations(state_index=list(state), action=list(action))
    _assert_input_error(lambda: validate_demonstrations_fit(ds, mdp, source="demos.nc"), "demos.nc",
                        f"'{name}'", f"({i}, {k})", "outside the")


# --- imported text sequences ---------------------------------------------------------------------------
_GARBAGE = st.sampled_from(["abc", "nan", "inf", "-inf", "1.0.0", "0x1g", "--1", "1e", "NaN", "∞", "1,,2"])


@settings(max_examples=30, **SETTINGS)
@given(rows=st.integers(1, 6), cols=st.integers(1, 4), data=st.data())
def test_corrupted_sequence_files_name_the_file_and_line(tmp_path, rows, cols, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    values = rng.normal(size=(rows, cols))
    lines = [" ".join(repr(float(v)) for v in row) for row in values]
    r = data.draw(st.integers(0, rows - 1))
    kind = data.draw(st.sampled_from(["garbage", "drop_cell", "extra_cell"]))
    cells = lines[r].split(" ")
    if kind == "garbage":
        cells[data.draw(st.integers(0, cols - 1))] = data.draw(_GARBAGE)
    elif kind == "drop_cell":
        assume(cols > 1 and rows > 1)
        cells.pop()
    else:
        assume(rows > 1)
        cells.append("1.5")
    lines[r] = " ".join(cells)
    path = tmp_path / "seq.txt"
    path.write_text("\n".join(lines) + "\n")
    msg = _assert_input_error(lambda: import_sequences([path]), str(path), "line")
    # the line named is the corrupted one, or for a ragged first row the first row it disagrees with
    line = int(re.search(r"line (\d+)", msg)[1])
    assert line == r + 1 or (kind != "garbage" and r == 0 and line == 2), msg


@settings(max_examples=30, **SETTINGS)
@given(text=st.text(alphabet=string.printable + "é∞\x00", max_size=80))
def test_arbitrary_text_gives_input_error_or_a_finite_table(tmp_path, text):
    path = tmp_path / "any.txt"
    path.write_text(text)
    try:
        ds = import_sequences([path])
    except InputError as err:
        assert str(path) in str(err)
    except Exception as err:  # noqa: BLE001
        raise AssertionError(f"{type(err).__name__}: {err}") from err
    else:
        assert np.isfinite(ds["state"].values).all()


# --- TOML configs -----------------------------------------------------------------------------------------
_BAD_VALUES = {
    "chains": ['"2"', "2.5", "true", "0", "-1", "[2]"],
    "sweeps": ['"many"', "0", "1e3", "false"],
    "num_modes": ["1", '"20"', "3.0"],
    "seed": ['"zero"', "1.5"],
    "time_limit": ["-5", '"10"', "0", "nan", "inf"],
    "checkpoint_every": ["-1", '"often"', "nan"],
    "emission": ['"lds"', "3", '""'],
    "dynamics": ['"guessed"', "1"],
    "init": ['"random"', "false"],
    "split_merge": ['"yes"', "1"],
    "anneal": ["[5]", "[10, 5]", '["a", "b"]', "5", "[-1, 3]"],
    "emission_options": ['"tau=2"', "[1]"],
    "z_thin": ["0", '"5"'],
    "chunk": ["0", "2.5"],
    "num_split_merge": ["-1", '"2"'],
    "demos": ["3", "[1]"],
    "mdp": ["3"],
    "colour": ['"red"'],
}


@settings(max_examples=40, **SETTINGS)
@given(key=st.sampled_from(sorted(_BAD_VALUES)), data=st.data())
def test_bad_toml_options_give_config_error_naming_the_option(tmp_path, key, data):
    value = data.draw(st.sampled_from(_BAD_VALUES[key]))
    path = tmp_path / "run.toml"
    path.write_text(f"{key} = {value}\n")
    try:
        load_config(path).validate()
    except ConfigError as err:
        assert key in str(err), str(err)
    except Exception as err:  # noqa: BLE001
        raise AssertionError(f"{type(err).__name__} for {key} = {value}: {err}") from err
    else:
        raise AssertionError(f"{key} = {value} accepted")


@settings(max_examples=20, **SETTINGS)
@given(chains=st.integers(1, 8), sweeps=st.integers(1, 10**6), seed=st.integers(0, 2**31 - 1),
       num_modes=st.integers(2, 60), split_merge=st.booleans(), tau=st.floats(0.01, 100.0))
def test_valid_toml_configs_round_trip(tmp_path, chains, sweeps, seed, num_modes, split_merge, tau):
    path = tmp_path / "run.toml"
    path.write_text(f'demos = "d.nc"\nchains = {chains}\nsweeps = {sweeps}\nseed = {seed}\n'
                    f"num_modes = {num_modes}\nsplit_merge = {str(split_merge).lower()}\n"
                    f"[emission_options]\ntau = {tau!r}\n")
    cfg = load_config(path).validate()
    assert cfg == RunConfig(demos="d.nc", chains=chains, sweeps=sweeps, seed=seed, num_modes=num_modes,
                            split_merge=split_merge, emission_options={"tau": tau})


def test_unreadable_toml_is_a_config_error(tmp_path):
    path = tmp_path / "run.toml"
    path.write_bytes(b"\xff\xfe chains = 2")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="config file"):
        load_config(tmp_path)  # a directory
