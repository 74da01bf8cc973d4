"""Per-chain (overdispersed) starts and the convergence of z across chains: label-invariant distances between
chains' segmentations, and verdicts that use what is valid for the run's mode (a map run's log joint is not)."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import tiny
import xarray as xr

from npbrs.analysis.diagnostics import Run, diagnose
from npbrs.analysis.metrics import co_assignment, co_assignment_distance, z_convergence

N, T = 3, 30


def _segmentation(cuts, labels):
    """(N, T) z: every sequence cut at ``cuts`` into pieces labelled ``labels``."""
    z = np.zeros((N, T), np.int64)
    edges = [0, *cuts, T]
    for i in range(N):
        for a, b, k in zip(edges, edges[1:], labels):
            z[i, a:b] = (k + i) % 3
    return z


def _run(z_draws, emission="ar", mode=None, log_joint=None, seed=0):
    """An in-memory run: z_draws (C, S, N, T) every 5 sweeps, label-invariant quantities agreeing across chains
    (or ``log_joint`` (C, 5 S) given)."""
    import arviz as az

    rng = np.random.default_rng(seed)
    C, S = z_draws.shape[:2]
    draws = 5 * S
    posterior = {"alpha": rng.gamma(5.0, 1.0, (C, draws)),
                 "log_joint": rng.normal(size=(C, draws)) if log_joint is None else log_joint}
    mask = np.ones((N, T), bool)
    zds = xr.Dataset({"z": (("chain", "zdraw", "trajectory", "time"), z_draws),
                      "mask": (("trajectory", "time"), mask)}, attrs={"z_thin": 5})
    seg = xr.Dataset({"z": (("trajectory", "time"), _segmentation([15], [0, 1])),
                      "mask": (("trajectory", "time"), mask)})
    config = {"emission": emission, "emission_options": {} if mode is None else {"mode": mode}}
    return Run(Path("synthetic"), az.from_dict({"posterior": posterior}), config, {}, zds, seg)


def _chains(same: bool, C=2, S=200, seed=1):
    """C chains of S draws around a two-piece segmentation; with ``same`` False the last chain sits around a
    three-piece one. Each draw moves one random step to another skill (so chains are not constant)."""
    rng = np.random.default_rng(seed)
    a, b = _segmentation([15], [0, 1]), _segmentation([8, 22], [0, 2, 1])
    out = np.zeros((C, S, N, T), np.int64)
    for c in range(C):
        base = b if (not same and c == C - 1) else a
        for s in range(S):
            z = base.copy()
            i, t = rng.integers(N), rng.integers(T)
            z[i, t] = (z[i, t] + 1) % 3
            out[c, s] = z
    return out


def test_co_assignment_distance_is_one_minus_rand_index():
    rng = np.random.default_rng(0)
    mask = np.ones((N, T), bool)
    x, y = rng.integers(0, 3, (N, T)), rng.integers(0, 4, (N, T))
    fx, fy = x[mask], y[mask]
    pairs = [(u, v) for u in range(fx.size) for v in range(u + 1, fx.size)]
    rand = np.mean([(fx[u] == fx[v]) == (fy[u] == fy[v]) for u, v in pairs])
    d = co_assignment_distance(co_assignment([x], mask), co_assignment([y], mask))
    assert d == pytest.approx(1.0 - rand, abs=1e-12)
    # relabelling a segmentation changes nothing
    assert co_assignment_distance(co_assignment([x], mask), co_assignment([(x + 1) % 3], mask)) == 0.0
    zc = z_convergence(np.stack([[x], [(x + 2) % 3], [y]]), mask, x)
    assert zc["distance"][0, 1] == 0.0 and zc["distance"][0, 2] == pytest.approx(d, rel=1e-6)
    assert zc["hamming"][:2].max() == 0.0 and zc["hamming"][2, 0] > 0.3 and zc["n_skills"][:, 0].tolist() == [3, 3, 4]


def test_identical_chains_agree_on_z_and_different_ones_do_not():
    good = diagnose(_run(_chains(same=True)))
    assert good.z.max_distance < 0.02 and good.z.ok is True and good.ok is True, good.verdict
    assert good.verdict == "chains agree" and "z_co_assignment" in good.verdict_uses
    assert {q.name for q in good.quantities} >= {"hamming_to_consensus", "log_joint"}

    bad = diagnose(_run(_chains(same=False)))
    assert bad.z.max_distance > 0.1 and bad.z.status == "disagree" and bad.ok is False
    assert "z (co-assignment distance" in bad.verdict and "hamming_to_consensus" in bad.verdict
    assert bad.z.hamming[1] > 0.2 > bad.z.hamming[0]  # the odd chain is far from the consensus


def test_map_runs_are_judged_on_z_not_on_the_rising_log_joint():
    # z identical across chains, the log joint still climbing differently in each chain (MAP fits sharpening)
    climbing = np.stack([np.linspace(0, 4500, 400), np.linspace(0, 4500, 400) + 300]) + \
        np.random.default_rng(2).normal(size=(2, 400))
    z = _chains(same=True)
    as_map = diagnose(_run(z, emission="irl", mode="map", log_joint=climbing))
    assert as_map.mode == "map" and "log_joint" not in as_map.verdict_uses and as_map.ok is True, as_map.verdict
    assert next(q for q in as_map.quantities if q.name == "log_joint").disagrees  # reported, not judged
    as_sample = diagnose(_run(z, emission="irl", mode="sample", log_joint=climbing))
    assert as_sample.mode == "sample" and as_sample.ok is False and "log_joint" in as_sample.verdict
    assert diagnose(_run(z, emission="irl", log_joint=climbing)).mode == "map"  # irl's default mode

    from npbrs.analysis.report import mode_sentence

    assert mode_sentence(as_map).startswith("Parameter updates in mode map") and "z_co_assignment" in \
        mode_sentence(as_map)
    # z stuck in different places in a map run is red however the log joint looks
    stuck = np.stack([np.repeat(_segmentation([15], [0, 1])[None], 20, 0),
                      np.repeat(_segmentation([8, 22], [0, 2, 1])[None], 20, 0)])
    red = diagnose(_run(stuck, emission="irl", mode="map"))
    assert red.ok is False and "hamming_to_consensus (stuck at a different value in each chain)" in red.verdict


@pytest.fixture(scope="module")
def tiny_problem(tiny_ar_demos):
    from npbrs.inference.run import RunConfig, prepare_data, sampler_config
    from npbrs.inference.sampler import BPHMMSampler
    from npbrs.io import load_demonstrations

    cfg = RunConfig(demos=tiny_ar_demos, **tiny.RUN)
    emission, _, _, data = prepare_data(cfg, load_demonstrations(tiny_ar_demos))
    return BPHMMSampler(emission, sampler_config(cfg)), data


def test_every_chain_starts_apart_and_chain_0_where_it_always_did(tiny_problem):
    from npbrs.inference.init import chain_segmentations, unique_segmentation

    sampler, data = tiny_problem
    mask = np.asarray(data.mask)
    K = sampler.config.num_modes
    F0, z0 = sampler.initial_segmentation(data)
    F, z = sampler.initial_segmentations(data, 4, seed=3)
    assert F.shape == (4,) + F0.shape and z.shape == (4,) + z0.shape
    assert np.array_equal(F[0], F0) and np.array_equal(z[0], z0)
    for c in range(4):  # every start is a valid state: F owns exactly the modes z uses, a slot stays free
        for i in range(mask.shape[0]):
            assert set(np.flatnonzero(F[c, i])) == set(np.unique(z[c, i][mask[i]]).tolist())
        assert F[c].any(0).sum() <= K - 1
    zc = z_convergence(z[:, None], mask, z0)
    D = zc["distance"]  # label-invariant: a relabelled copy of a start is the same start
    assert (D[0, 1:] > 0.1).all() and len({round(x, 9) for x in D[0]}) >= 3, D  # apart from chain 0 and each other
    again = sampler.initial_segmentations(data, 4, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip((F, z), again))  # drawn from the seed
    Fs, zs = sampler.initial_segmentations(data, 3, seed=3, spread="same")
    assert all(np.array_equal(zs[c], z0) and np.array_equal(Fs[c], F0) for c in range(3))
    # the unique start of non-conjugate emissions is merged and split at random
    Fu, zu = chain_segmentations(sampler.emission, data, K, 3, seed=0, base="unique")
    assert np.array_equal(zu[0], unique_segmentation(mask, K)[1])
    assert not np.array_equal(zu[1], zu[0]) and not np.array_equal(zu[2], zu[1])


def test_chain_0_of_a_run_is_the_same_under_both_spreads(tiny_ar_demos, tmp_path):
    """Chain 0 keeps its start and its key, so its draws (and a one-chain run's) do not depend on init_spread."""
    import json

    from npbrs.inference.run import RunConfig, run

    post = {}
    for spread in ("same", "overdispersed"):
        out = tmp_path / spread
        run(RunConfig(demos=tiny_ar_demos, **tiny.RUN, sweeps=6, seed=3, z_thin=2, init_spread=spread), out,
            progress=False)
        tree = xr.open_datatree(out / "draws.nc", engine="h5netcdf")
        post[spread] = {k: np.asarray(v.values) for k, v in tree["posterior"].data_vars.items()}
        summary = json.loads((out / "summary.json").read_text())
        assert summary["init_spread"] == spread and summary["emission_mode"] == "exact"
        zc = summary["z_convergence"]
        assert len(zc["hamming_to_consensus_per_chain"]) == 2 and zc["co_assignment_distance"][0][0] == 0.0
    for k in ("log_joint", "n_skills", "alpha", "kappa"):
        assert np.array_equal(post["same"][k][0], post["overdispersed"][k][0]), k
    assert not np.array_equal(post["same"]["log_joint"][1], post["overdispersed"]["log_joint"][1])


@pytest.mark.parametrize("value", ['"random"', "3", "false"])
def test_a_bad_init_spread_is_a_config_error_naming_it(tmp_path, value):
    from npbrs.errors import ConfigError
    from npbrs.inference.run import load_config

    path = tmp_path / "run.toml"
    path.write_text(f"init_spread = {value}\n")
    with pytest.raises(ConfigError, match="init_spread"):
        load_config(path)


# --- the fitted start of the reward emissions (npbrs.inference.init_fitted) -----------------------------------
def _reward_emission(name):
    """(emission, data, true z) of a small problem for each reward emission: 4 x 60 steps of two goal skills on a
    4 x 4 gridworld (irl, subgoal, single), 2 x 60 random steps of the 1-d toy lookahead model (rhirl)."""
    from goal_gridworld import demonstrations

    from npbrs.domains.tabular import gridworld
    from npbrs.inference.emissions import EMISSIONS

    if name == "rhirl":
        from test_rhirl import ToyModel, toy_dataset

        model = ToyModel(num_actions=3, num_successors=2)
        ds = toy_dataset(model, num_traj=2, length=60)
        emission = EMISSIONS["rhirl"](model, horizon=2, propose_steps=10)
        return emission, emission.prepare(ds), None
    ds = demonstrations(np.random.default_rng(0), 4, [0, 15], N=4, T=60, switch=0.05)
    cls = EMISSIONS[name]
    emission = cls.from_dataset(gridworld(4), ds, **({} if name == "subgoal" else {"propose_steps": 10}))
    return emission, emission.prepare(ds), ds["true_skill"].values


@pytest.mark.parametrize("name", ["irl", "subgoal", "single", "rhirl"])
def test_the_fitted_start_is_a_valid_start_for_every_reward_emission(name):
    from npbrs.inference.init import chain_segmentations
    from npbrs.inference.metrics import hamming_distance

    emission, data, truth = _reward_emission(name)
    mask = np.asarray(data.mask)
    K = 6
    F, z = chain_segmentations(emission, data, K, 3, seed=1, base="fitted", window=8)
    assert F.shape == (3, mask.shape[0], K) and z.shape == (3,) + mask.shape and z.dtype == np.int32
    for c in range(3):  # F owns exactly the modes z uses, a slot stays free for births
        for i in range(mask.shape[0]):
            assert set(np.flatnonzero(F[c, i])) == set(np.unique(z[c, i][mask[i]]).tolist())
        assert 1 <= F[c].any(0).sum() <= K - 1 and z[c].min() >= 0 and z[c].max() < K
    assert not np.array_equal(z[1], z[0]) and not np.array_equal(z[2], z[1])  # the chains' starts differ
    again = chain_segmentations(emission, data, K, 3, seed=1, base="fitted", window=8)
    assert all(np.array_equal(a, b) for a, b in zip((F, z), again))  # drawn from the seed
    other = chain_segmentations(emission, data, K, 3, seed=2, base="fitted", window=8)
    assert np.array_equal(other[1][0], z[0]) and not np.array_equal(other[1][1], z[1])  # chain 0: no draw
    if name in ("irl", "subgoal"):  # two goal skills: the start already finds them
        assert hamming_distance(z[0], truth, mask) <= 0.15


def test_the_starts_each_emission_gets_by_default():
    from npbrs.inference.emissions import EMISSIONS
    from npbrs.inference.init import start_of

    got = {name: start_of("auto", cls) for name, cls in EMISSIONS.items()}
    assert got == {"ar": "agglomerative", "irl": "fitted", "subgoal": "fitted", "single": "unique",
                   "rhirl": "fitted"}
    # the value every run before the fitted start recorded keeps its meaning: the reward emissions from unique
    assert {name: start_of("agglomerative", cls) for name, cls in EMISSIONS.items()} == {
        "ar": "agglomerative", "irl": "unique", "subgoal": "unique", "single": "unique", "rhirl": "unique"}


def test_a_run_written_before_the_fitted_start_resumes_from_its_own_start(tmp_path):
    from npbrs.inference import rundir
    from npbrs.inference.config import RunConfig, read_config

    old = dataclasses.asdict(RunConfig(demos="demos.nc", emission="irl"))
    for key in ("init", "init_window", "sweeps"):
        del old[key]
    (tmp_path / "config.json").write_text(json.dumps(old))
    cfg = read_config(tmp_path)
    assert cfg.init == "agglomerative" and cfg.init_window == 0 and rundir.config_path(tmp_path).exists()


@pytest.mark.parametrize("toml, option", [('init = "fitted"\nemission = "ar"', "init 'fitted'"),
                                          ('init = "kmeans"', "init must be one of"),
                                          ('emission = "irl"\ninit_window = 1', "init_window"),
                                          ("init_window = -3", "init_window"),
                                          ("init_window = 2.5", "init_window")])
def test_bad_start_options_are_config_errors_naming_them(tmp_path, toml, option):
    from npbrs.errors import ConfigError
    from npbrs.inference.run import load_config

    path = tmp_path / "run.toml"
    path.write_text(toml + "\n")
    with pytest.raises(ConfigError, match=option):
        load_config(path)
