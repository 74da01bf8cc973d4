"""run -> report -> compare through the command line on a tiny highway problem, the report in a real browser,
and the diagnostics' verdicts on synthetic chains."""

import base64
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from npbrs.cli import main

CHROMIUM = "/usr/bin/chromium"
FIGURES = ("trace", "rank", "segmentation", "co_assignment", "skills", "acceptance")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two irl runs (seeds 0 and 1, same shapes: the second compiles from the cache) on 3 x 40 steps; 13 sweeps
    of 2 chains are the fewest whose 26 draws PSIS-LOO accepts (with --burn-in 0)."""
    root = tmp_path_factory.mktemp("report")
    demos = root / "demos.nc"
    assert main(["simulate", "highway", "--trajectories", "3", "--length", "40", "--seed", "0",
                 "--out", str(demos)]) == 0
    for name, seed in (("irl_a", 0), ("irl_b", 1)):
        assert main(["run", str(demos), "--emission", "irl", "--chains", "2", "--sweeps", "13", "--seed", str(seed),
                     "--num-modes", "6", "--out", str(root / name), "--quiet"]) == 0
    return root


@pytest.fixture(scope="module")
def report_html(runs):
    assert main(["report", str(runs / "irl_a")]) == 0
    return runs / "irl_a" / "report" / "report.html"


def test_report_is_self_contained_with_figures(report_html, capsys):
    html = report_html.read_text()
    embedded = re.findall(r'<img alt="([a-z_]+)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert [name for name, _ in embedded] == list(FIGURES)  # every figure of an irl run, in order, once
    images = [img for _, img in embedded]
    assert all(base64.b64decode(img)[:8] == b"\x89PNG\r\n\x1a\n" for img in images)
    assert not re.search(r'(src|href)="(https?:)?//', html), "the report must load nothing from outside"
    for name in FIGURES:
        assert (report_html.parent / f"{name}.png").stat().st_size > 1000
    for word in ("Convergence", "R-hat", "log_joint", "n_skills", "burn-in", "Acceptance"):
        assert word in html


def test_report_command_prints_diagnostics(runs, capsys):
    out = runs / "elsewhere.html"
    assert main(["report", str(runs / "irl_b"), "--out", str(out), "--burn-in", "2"]) == 0
    printed = capsys.readouterr().out
    assert out.is_file() and "burn-in 2" in printed and "log_joint" in printed and str(out) in printed


def test_report_renders_in_headless_chromium(report_html, tmp_path):
    if not shutil.which(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is absent (the Makefile's test target installs Debian's chromium)")
    import matplotlib.image as mpimg

    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1200,3000",
                    report_html.as_uri()], check=True, capture_output=True, timeout=90)
    assert shot.is_file()
    pixels = (mpimg.imread(shot)[..., :3] * 255).round().astype(np.int64)
    colors = np.unique(pixels.reshape(-1, 3) // 8, axis=0)
    assert len(colors) > 50, f"the screenshot is nearly blank ({len(colors)} colours)"
    # the chains' colours (matplotlib's tab:blue and tab:orange) come only from the embedded plots
    for rgb in ((31, 119, 180), (255, 127, 14)):
        assert (np.abs(pixels - rgb).max(-1) < 12).sum() > 200, f"no plot colour {rgb} on the page"


def test_compare_command_writes_table_and_loo(runs, capsys):
    out = runs / "cmp" / "table.md"
    assert main(["compare", str(runs / "irl_a"), str(runs / "irl_b"), "--out", str(out), "--burn-in", "0"]) == 0
    md = out.read_text()
    for text in ("Reward per trajectory", "Skill switches per trajectory", "Skills found", "Hamming distance",
                 "Wall time (s)", "PSIS-LOO", "Caveats", "sequences", "z summed out"):
        assert text in md
    import pandas as pd

    table = pd.read_csv(out.with_suffix(".csv"), index_col=0)
    assert list(table.columns) == ["Expert", "irl_a", "irl_b"]
    loo = pd.read_csv(out.with_suffix(".loo.csv"), index_col=0)
    assert list(loo.index) == ["irl_a", "irl_b"] and (loo["sequences"] == 3).all() and (loo["draws"] == 26).all()
    assert np.isfinite(loo["elpd_loo"]).all() and "az.compare" in md
    assert "Reward per trajectory" in capsys.readouterr().out


def test_compare_says_when_too_few_draws_for_loo(runs):
    from npbrs.analysis.compare import compare_runs

    table, loo = compare_runs([runs / "irl_a", runs / "irl_b"])  # default burn-in: 7 of 13 sweeps kept
    assert loo.compared is None and loo.per_run["elpd_loo"].isna().all()
    assert any(c.startswith("Too few kept draws for PSIS-LOO") for c in loo.caveats)
    assert table.loc["Emission", "irl_a"] == "irl" and table.loc["Sweeps x chains", "irl_b"] == "13 x 2"


def test_compare_refuses_other_demonstrations(runs, capsys):
    other = runs / "other.nc"
    assert main(["simulate", "highway", "--trajectories", "3", "--length", "40", "--seed", "5",
                 "--out", str(other)]) == 0
    moved = runs / "irl_moved"
    shutil.copytree(runs / "irl_b", moved)
    config = json.loads((moved / "config.json").read_text())
    config["demos"] = str(other)
    (moved / "config.json").write_text(json.dumps(config))
    capsys.readouterr()
    assert main(["compare", str(runs / "irl_a"), str(moved)]) == 2
    err = capsys.readouterr().err
    assert "different demonstrations" in err and len(err.strip().splitlines()) == 1


def test_report_of_a_missing_run_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no such run directory" in capsys.readouterr().err


def _tree(values):
    import arviz as az

    return az.from_dict({"posterior": {"log_joint": np.asarray(values, dtype=float)}})


def test_verdicts_on_synthetic_chains():
    from npbrs.analysis.diagnostics import diagnose

    rng = np.random.default_rng(0)
    agree = diagnose(_tree(rng.normal(size=(4, 1000))), burn_in=0)
    assert agree.verdict == "chains agree" and agree.ok is True
    q = agree.quantities[0]
    assert q.rhat < 1.01 and q.ess_bulk > 1000 and q.ess_tail > 500 and 0 < q.mcse_mean < 0.05

    shifted = rng.normal(size=(2, 400)) + np.array([[0.0], [3.0]])
    bad = diagnose(_tree(shifted))
    assert bad.ok is False and bad.verdict.startswith("chains disagree on log_joint (R-hat ")
    assert bad.verdict.endswith("run longer or more chains") and bad.burn_in == 200

    one = diagnose(_tree(rng.normal(size=(1, 400))))
    assert one.ok is None and one.verdict.startswith("only one chain: R-hat not available")

    stuck = diagnose(_tree(np.repeat([[3.0], [4.0]], 50, axis=1)))
    assert stuck.quantities[0].status == "disagree" and "each chain stuck" in stuck.quantities[0].verdict
    assert stuck.verdict.startswith("chains disagree on log_joint (stuck at a different value in each chain)")
    same = diagnose(_tree(np.full((2, 50), 7.0)))
    assert same.ok is True and same.quantities[0].verdict == "constant at 7 in every chain"
