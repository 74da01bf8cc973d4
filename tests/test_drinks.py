"""The drink-making domain: teleoperated demonstrations, annotations and the drink tracker."""

import numpy as np
import pytest

pytest.importorskip("pinocchio", reason="the arm extra (pin) is not installed")

from npbrs.domains import domain_from_dataset  # noqa: E402
from npbrs.domains.drinks import DRINKS, DrinksDomain, DrinksParams, DrinkTracker  # noqa: E402
from npbrs.errors import ConfigError  # noqa: E402


@pytest.fixture(scope="module")
def drinks():
    return DrinksDomain()


@pytest.fixture(scope="module")
def demos(drinks):
    return drinks.simulate(seed=0)


def test_the_thesis_demonstrations_make_their_drinks(drinks, demos):
    assert list(demos["drink"].values) == ["coffee with sugar"] * 3 + ["cocoa with sugar"] * 3 + ["mocha"] * 2
    lattice = drinks.lattice_from_dataset(demos)
    for i, drink in enumerate(demos["drink"].values):
        length = int(demos["length"][i])
        path = lattice[i, : length + 1]
        assert np.array_equal(drinks.successors_lattice(path[:-1], demos["action"].values[i, :length]), path[1:])
        assert drinks.drink_made(path) == DRINKS[str(drink)]
        # the teleoperator puts every container back where it stood (the full task of Table 5.1)
        tracker = DrinkTracker(drinks).run(path)
        assert tracker.held is None and all(tracker.in_place(name) for name in ("coffee", "sugar", "cocoa"))
        labels = demos["true_skill"].values[i, :length]
        order = "".join(drinks.skill_names[k] for k in labels[np.r_[0, np.flatnonzero(np.diff(labels)) + 1]])
        moves = {"coffee": "C", "sugar": "D", "cocoa": "E"}
        expected = "".join(f"{moves[x]}FABA{moves[x]}G" for x in DRINKS[str(drink)])
        assert order == expected


def test_teleoperation_slips_are_corrected(drinks):
    """With slips the demonstrations hold keys that are taken back; without them every key is the planner's."""
    clean = DrinksDomain(DrinksParams(hesitation_prob=0.0, wrong_key_prob=0.0, overshoot_prob=0.0))
    path, actions, _ = clean.teleoperate("sugar water", np.random.default_rng(1))
    sloppy_path, sloppy, _ = drinks.teleoperate("sugar water", np.random.default_rng(1))
    undo = np.sum((sloppy[1:] ^ 1) == sloppy[:-1])
    assert len(sloppy) > len(actions) and undo > np.sum((actions[1:] ^ 1) == actions[:-1])
    assert clean.drink_made(path) == drinks.drink_made(sloppy_path) == ("sugar",)


def test_tracker_needs_the_container_over_the_pot(drinks):
    start = drinks.to_lattice(drinks.reset(np.random.default_rng(0))[0])
    grasp = drinks.run_skill(start, drinks.true_weights[drinks.skill_index("C")])
    closed = drinks.successors_lattice(grasp.lattice[-1], 15)
    tilt_only = np.eye(drinks.num_features)[drinks.feature_names.index("tilt")]
    tipped = drinks.run_skill(closed, tilt_only, max_steps=20)  # tip it over where it stands
    path = np.concatenate([grasp.lattice, closed[None], tipped.lattice[1:]])
    tracker = DrinkTracker(drinks).run(path)
    assert drinks.features_lattice(tipped.lattice[-1])[5] > drinks.params.pour_tilt
    assert tracker.held == "coffee" and tracker.poured == []


def test_drinks_dataset_rebuilds_its_domain_and_rejects_bad_parameters(drinks, demos):
    assert domain_from_dataset(demos).params == drinks.params
    with pytest.raises(ConfigError, match="unknown drink"):
        DrinksParams(demonstrations=(("tea", 1),))
    with pytest.raises(ConfigError, match="coffee, sugar, cocoa, pot"):
        DrinksParams(locations=(("pot", (0.8, 0, 0.6)),))
    with pytest.raises(ConfigError, match="at most 0.5"):
        DrinksParams(hesitation_prob=0.9)


def test_simulate_command_writes_the_drinks_demonstrations(tmp_path, capsys):
    from npbrs.cli import main
    from npbrs.io import load_demonstrations

    assert main(["simulate", "drinks", "--trajectories", "2", "--seed", "1", "--out", str(tmp_path / "d.nc")]) == 0
    ds = load_demonstrations(tmp_path / "d.nc")
    assert ds.sizes["trajectory"] == 2 and ds.attrs["domain"] == "drinks"
    assert "2 demonstrations of drinks" in capsys.readouterr().out
    assert main(["simulate", "teapot", "--out", str(tmp_path / "x.nc")]) == 2
    assert "unknown domain 'teapot'" in capsys.readouterr().err
    # --param: the domain's own parameters, written into the file (a teleoperator planning 3 steps deep)
    assert main(["simulate", "drinks", "--trajectories", "1", "--length", "30", "--param", "depth=3",
                 "--param", "hesitation_prob=0.1", "--out", str(tmp_path / "deep.nc")]) == 0
    deep = domain_from_dataset(load_demonstrations(tmp_path / "deep.nc"))
    assert deep.params.depth == 3 and deep.params.hesitation_prob == 0.1 and deep.params.discount == 0.9
    capsys.readouterr()
    for bad, message in ((["--param", "depth"], "expected NAME=VALUE"), (["--param", "nope=1"], "unknown drinks "
                         "parameter(s) nope"), (["--param", "depth=deep"], "depth must be an integer")):
        assert main(["simulate", "drinks", *bad, "--out", str(tmp_path / "y.nc")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "y.nc").exists()


def test_rhirl_plans_two_steps_deep_on_drinks_unless_told(demos):
    """The drinks domain sets the rhirl emission's default depth (16 actions: depth 3 has 16 times the nodes),
    the options still override it, and the run records the depth it planned at for the skill export."""
    from npbrs.inference.config import RunConfig
    from npbrs.inference.emissions import build_emission

    two = demos.isel(trajectory=slice(0, 1))
    assert build_emission(RunConfig(emission="rhirl"), two)[0].horizon == DrinksDomain.planning_horizon == 2
    assert build_emission(RunConfig(emission="rhirl", emission_options={"horizon": 3}), two)[0].horizon == 3
