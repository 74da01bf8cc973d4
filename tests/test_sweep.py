"""npbrs sweep on a local Ray: variants x seeds, gathered run directories that npbrs compare reads,
bad variants files refused, a failing run reported without stopping the others."""

import json

import pytest

from npbrs.errors import ConfigError
from npbrs.analysis.grid import load_variants

ray = pytest.importorskip("ray", reason="npbrs sweep needs the optional Ray extra (pip install 'npbrs[ray]')")


@pytest.fixture(scope="module")
def demos(tiny_ar_demos):
    from pathlib import Path

    return Path(tiny_ar_demos)  # the suite's shared run shape (tests/tiny.py)


def _write(path, text):
    path.write_text(text)
    return path


def test_variants_file_refusals(tmp_path):
    with pytest.raises(ConfigError, match="no variants"):
        load_variants(_write(tmp_path / "a.toml", "[base]\nsweeps = 3\n"))
    with pytest.raises(ConfigError, match=r"\[variants.x\] has unknown option\(s\) colour"):
        load_variants(_write(tmp_path / "b.toml", "[variants.x]\ncolour = 1\n"))
    with pytest.raises(ConfigError, match="'seed' come from the command line"):
        load_variants(_write(tmp_path / "c.toml", "[base]\nseed = 3\n[variants.x]\nsweeps = 2\n"))
    with pytest.raises(ConfigError, match="variant name"):
        load_variants(_write(tmp_path / "d.toml", '[variants."a b"]\nsweeps = 2\n'))
    base, variants = load_variants(_write(tmp_path / "e.toml", "[base]\nsweeps = 2\n[variants.x]\nnum_modes = 3\n"))
    assert base == {"sweeps": 2} and variants == {"x": {"num_modes": 3}}


# slow (``make test-slow``, which .ci/run runs after the default suite): a smoke test of Ray's path, about 30 s of
# Ray's start and its workers' tracing; the sweep's options and refusals are default tests (test_cli.py and
# test_variants_file_refusals above)
@pytest.mark.slow
def test_sweep_on_local_ray_gathers_runs_for_compare(demos, tmp_path, capsys):
    from npbrs.analysis.compare import compare_runs
    from npbrs.cli import main

    grid = _write(tmp_path / "grid.toml", """
[base]
emission = "ar"
sweeps = 3
chains = 2
chunk = 3

[variants.k5]
num_modes = 5

[variants.broken]
mdp = "/nonexistent/mdp.nc"
emission = "irl"
""")
    out = tmp_path / "runs"
    rc = main(["sweep", str(demos), "--variants", str(grid), "--seed", "0", "--seed", "1", "--out", str(out),
               "--num-cpus", "2"])
    text = capsys.readouterr()
    assert rc == 2  # the broken variant fails, the others still run
    assert "2 run(s) failed: broken_s0, broken_s1" in text.err
    index = json.loads((out / "sweep.json").read_text())
    assert sorted(index["runs"]) == ["broken_s0", "broken_s1", "k5_s0", "k5_s1"]
    # the error names the user's file, not the task's private copy
    assert index["runs"]["broken_s0"]["error"].startswith(f"{demos}: the irl emission needs discrete")
    for name in ("k5_s0", "k5_s1"):
        run_dir = out / name
        for f in ("config.json", "draws.nc", "summary.json", "segmentation.nc"):
            assert (run_dir / f).exists(), (name, f)
        cfg = json.loads((run_dir / "config.json").read_text())
        assert cfg["demos"] == str(demos.resolve())
        assert cfg["seed"] == int(name[-1]) and cfg["num_modes"] == int(name[1])
        assert index["runs"][name]["summary"]["sweeps"] == 3
    # different seeds give different chains
    lj = [json.loads((out / f"k5_s{s}" / "summary.json").read_text())["log_joint"] for s in (0, 1)]
    assert lj[0] != lj[1]
    table, _ = compare_runs([out / "k5_s0", out / "k5_s1"])
    assert list(table.columns)[-2:] == ["k5_s0", "k5_s1"]  # one column per gathered run, named by its directory
    for name in ("k5_s0", "k5_s1"):
        summary = json.loads((out / name / "summary.json").read_text())
        assert table.loc["Hamming distance", name] == pytest.approx(summary["hamming"])
