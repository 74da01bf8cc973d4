"""The skill library: export from a run directory, the file format, options, and command counts."""

import json

import numpy as np
import pytest
import xarray as xr

pytest.importorskip("pinocchio", reason="the arm extra (pin) is not installed")

from npbrs.analysis import skills  # noqa: E402
from npbrs.analysis.drink_commands import commands_to_make  # noqa: E402
from npbrs.analysis.skills import SkillOption, export_skills, library_from_weights, load_library  # noqa: E402
from npbrs.cli import main  # noqa: E402
from npbrs.domains.arm import ArmDomain  # noqa: E402
from npbrs.domains.drinks import DrinksDomain  # noqa: E402
from npbrs.errors import ConfigError, InputError  # noqa: E402
from npbrs.io import save_demonstrations  # noqa: E402


@pytest.fixture(scope="module")
def drinks():
    return DrinksDomain()


def _fake_run(tmp_path, arm, demos, z, w):
    """A run directory as `npbrs run` writes it, holding a given segmentation and weights."""
    save_demonstrations(demos, tmp_path / "demos.nc")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"demos": str(tmp_path / "demos.nc"), "emission": "rhirl",
                                                 "emission_options": {"horizon": 2, "discount": 0.9}}))
    mask = np.arange(demos.sizes["time"]) < demos["length"].values[:, None]
    seg = xr.Dataset({"z": (("trajectory", "time"), np.where(mask, z, 0)), "mask": (("trajectory", "time"), mask),
                      "theta_w": (("mode", "w_dim0"), w), "theta_tau": (("mode",), np.ones(len(w)))},
                     attrs={"time_offset": 0})
    seg.to_netcdf(run / "segmentation.nc", engine="h5netcdf")
    return run


def test_export_writes_the_used_skills_with_labels_and_reads_back(tmp_path):
    arm = ArmDomain()
    demos = arm.simulate(2, seed=0)
    truth = demos["true_skill"].values
    # modes 7.. stand for the true skills, shuffled; mode 0 is never used
    relabel = np.array([9, 7, 12, 8, 10])
    z = np.where(truth >= 0, relabel[np.maximum(truth, 0)], 0)
    w = np.zeros((13, arm.num_features))
    w[relabel] = arm.true_weights
    run = _fake_run(tmp_path, arm, demos, z, w)
    path = export_skills(run, tmp_path / "lib")
    library = load_library(tmp_path / "lib")
    assert path == tmp_path / "lib" / "skills.json"
    labels = [s["label"] for s in library["skills"]]
    assert labels == [arm.skill_names[k] for k in dict.fromkeys(truth[0][truth[0] >= 0])]
    assert [s["mode"] for s in library["skills"]] == [int(relabel[arm.skill_index(x)]) for x in labels]
    np.testing.assert_array_equal(library.weights, arm.true_weights[[arm.skill_index(x) for x in labels]])
    assert sum(s["steps"] for s in library["skills"]) == int(demos["length"].sum())
    assert library["planner"]["depth"] == 2 and library["features"] == list(arm.feature_names)
    assert main(["skills", "export", str(run), "--out", str(tmp_path / "cli")]) == 0
    assert load_library(tmp_path / "cli" / "skills.json")["skills"] == library["skills"]


def test_export_plans_at_the_depth_the_run_recorded(tmp_path, drinks):
    """A run without a horizon option planned at its model's depth (the drinks domain's 2), which its summary
    records; runs written before that fall back to the options and then to the emission's default 3."""
    demos = drinks.simulate(1, seed=0)
    z = np.maximum(demos["true_skill"].values, 0)
    run = _fake_run(tmp_path, drinks, demos, z, drinks.true_weights)
    (run / "config.json").write_text(json.dumps({"demos": str(tmp_path / "demos.nc"), "emission": "rhirl"}))
    assert export_skills(run, tmp_path / "old")
    assert load_library(tmp_path / "old")["planner"]["depth"] == 3
    (run / "summary.json").write_text(json.dumps({"planner": {"horizon": 2, "discount": 0.95}}))
    export_skills(run, tmp_path / "new")
    assert load_library(tmp_path / "new")["planner"]["depth"] == 2
    assert load_library(tmp_path / "new")["planner"]["discount"] == 0.95


def test_bad_libraries_are_input_errors(tmp_path, drinks):
    library = library_from_weights(drinks, drinks.true_weights, drinks.skill_names)
    good = dict(library)
    cases = {
        "not an npbrs skill library": {**good, "format": "other"},
        "version 9": {**good, "version": 9},
        "6 finite weights": {**good, "skills": [{"name": "x", "weights": [1.0, 2.0]}]},
        "are not the drinks domain's": {**good, "features": ["a"] * 6},
    }
    for message, raw in cases.items():
        (tmp_path / "skills.json").write_text(json.dumps(raw))
        with pytest.raises(InputError, match=message):
            load_library(tmp_path)
    with pytest.raises(InputError, match="no such skill library"):
        load_library(tmp_path / "missing")
    with pytest.raises(InputError, match="not a finished run directory"):
        export_skills(tmp_path, tmp_path / "out")


def test_an_option_runs_to_its_goal_and_terminates_there(drinks):
    option = SkillOption(drinks, drinks.true_weights[drinks.skill_index("D")], name="D")
    start = np.zeros(8, dtype=np.int64)
    run = option.run(start)
    assert run.reason == "goal" and len(run) > 3
    assert option.run(start) is run  # memoised
    assert option.terminates(run.lattice[-1:])[0] and not option.terminates(run.lattice[:1])[0]
    np.testing.assert_array_equal(option.policy(run.lattice[:-1]), run.actions)
    assert np.linalg.norm(drinks.tool(run.lattice[-1]) - drinks.locations[1]) < drinks.params.grasp_radius


def test_commands_to_make_sugar_water(drinks):
    library = library_from_weights(drinks, drinks.true_weights, drinks.skill_names)
    made = commands_to_make(library, "sugar water", task="pour")
    assert skills.commands_to_make is commands_to_make  # still importable from the skill library's module
    assert made["made"] and made["with_skills"] <= 5 and made["primitive_actions"] > 20
    # replaying the commands makes the drink
    assert _replay(drinks, library, made["commands"]).poured == ["sugar"]
    # negative control: without a skill that moves the arm, nothing gets made
    gripper_only = library_from_weights(drinks, drinks.true_weights[5:], ["F", "G"])
    assert not commands_to_make(gripper_only, "sugar water", max_depth=3)["made"]


def _replay(drinks, library, commands):
    """The tracker after replaying command names from home with the hand open."""
    from npbrs.domains.drinks import DrinkTracker

    current, tracker = np.zeros(8, dtype=np.int64), DrinkTracker(drinks)
    for name in commands:
        if name in library.names:
            path = library.option(library.names.index(name)).run(current).lattice
        else:
            path = np.stack([current, drinks.successors_lattice(current, drinks.action_names.index(name))])
        tracker.run(path)
        current = path[-1]
    return tracker


def test_the_full_task_puts_the_container_back_and_the_pour_count_does_not(drinks):
    library = library_from_weights(drinks, drinks.true_weights, drinks.skill_names)
    full = commands_to_make(library, "sugar water", task="full")
    pour = commands_to_make(library, "sugar water", task="pour")
    assert full["made"] and pour["made"] and full["task"] == "full"
    assert pour["commands"] == ["D", "F", "B"]  # the earlier count, unchanged
    assert full["commands"][:3] == pour["commands"] and full["with_skills"] > pour["with_skills"]
    assert full["commands"][-1] == "G" and full["primitive_actions"] > pour["primitive_actions"]
    done = _replay(drinks, library, full["commands"])
    assert done.poured == ["sugar"] and done.held is None and done.in_place("sugar")
    # negative control: the pour-only commands leave the sugar in the hand, away from its place
    left = _replay(drinks, library, pour["commands"])
    assert left.poured == ["sugar"] and not left.in_place("sugar")
    with pytest.raises(ConfigError, match="unknown task 'tidy'"):
        commands_to_make(library, "sugar water", task="tidy")
