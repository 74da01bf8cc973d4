"""The emission registry: every emission of the command line, with the capabilities its class declares."""

import pytest

from npbrs.errors import ConfigError
from npbrs.inference.emissions import EMISSIONS, emission_class


def test_the_registry_lists_the_command_lines_emissions_in_its_order():
    assert list(EMISSIONS) == ["ar", "irl", "subgoal", "single", "rhirl"]
    for name, cls in EMISSIONS.items():
        assert cls.name == name and emission_class(name) is cls
    with pytest.raises(ConfigError, match="unknown emission 'lds'; choose one of ar, irl, subgoal, single, rhirl"):
        emission_class("lds")


def test_capabilities_are_class_attributes():
    table = {name: (cls.observes, cls.reads, cls.discount_interval, cls.update_mode, cls.policy)
             for name, cls in EMISSIONS.items()}
    assert table == {
        "ar": ("states", "state", None, "exact", "empirical"),
        "irl": ("actions", "state_index", "[0, 1)", "option", "boltzmann"),
        "subgoal": ("actions", "state_index", "[0, 1)", "exact", "subgoal"),
        "single": ("actions", "state_index", "[0, 1)", "map", "boltzmann"),
        "rhirl": ("actions", "state", "(0, 1]", "option", "planner"),
    }


def test_the_top_level_api_is_imported_lazily():
    import subprocess
    import sys

    code = ("import sys, npbrs; assert 'jax' not in sys.modules, 'import npbrs pulled in jax'; "
            "from npbrs import RunConfig, resume, run; import npbrs.analysis.stage as stage; "
            "assert run is stage.run and resume is stage.resume and RunConfig().emission == 'ar'")
    subprocess.run([sys.executable, "-c", code], check=True)
