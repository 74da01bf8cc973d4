"""Noisy and misspecified demonstrators (npbrs simulate --epsilon, --temperature, --distractors) and the run's
planner discount (--discount)."""

import hashlib

import numpy as np
import pytest
from scipy.stats import chisquare

from npbrs.domains import domain_from_dataset, get_domain
from npbrs.domains.continuous import simulate_switching as simulate_continuous
from npbrs.domains.experts import noisy_action_probs, simulate_switching, value_iteration
from npbrs.errors import ConfigError
from npbrs.inference.run import RunConfig, build_emission

P_MIN = 1e-3  # a chi-square test fails below this p-value


def _digest(ds):
    first = "state_index" if "state_index" in ds else "state"
    return hashlib.sha256(b"".join(np.ascontiguousarray(ds[v].values).tobytes()
                                   for v in (first, "action", "true_skill"))).hexdigest()[:16]


def test_no_noise_reproduces_the_data_of_before_bit_for_bit():
    """Digests of the simulators' output before these options existed (main at 0c9b791)."""
    highway = simulate_switching(get_domain("highway"), 2, 30, 0.05, 3, epsilon=0.0, temperature=None)
    boat = simulate_continuous(get_domain("boat"), 2, 20, 0.05, 3, epsilon=0.0, distractors=0)
    assert _digest(highway) == "fbf87191260a8e00" and _digest(boat) == "d2d54cb52efda336"
    assert "epsilon" not in highway.attrs and "distractors" not in boat.attrs


def test_epsilon_one_gives_uniform_actions():
    ds = simulate_switching(get_domain("highway"), 4, 300, 0.05, 0, epsilon=1.0)
    counts = np.bincount(ds["action"].values.ravel(), minlength=3)
    assert chisquare(counts).pvalue > P_MIN
    assert ds.attrs["epsilon"] == 1.0 and ds.attrs["temperature"] == "greedy"
    boat = simulate_continuous(get_domain("boat"), 2, 60, 0.05, 0, epsilon=1.0)
    assert chisquare(np.bincount(boat["action"].values.ravel(), minlength=3)).pvalue > P_MIN


def test_epsilon_keeps_the_world_and_mixes_in_random_actions():
    domain = get_domain("highway")
    clean = simulate_switching(domain, 4, 300, 0.05, 0)
    noisy = simulate_switching(domain, 4, 300, 0.05, 0, epsilon=0.3)
    assert np.array_equal(clean["true_skill"], noisy["true_skill"])
    assert np.array_equal(clean["car_distance"], noisy["car_distance"])
    _, q = value_iteration(domain.mdp, domain.true_rewards)
    greedy = q.argmax(-1)[noisy["true_skill"].values, noisy["state_index"].values]
    off = (noisy["action"].values != greedy).mean()
    assert abs(off - 0.3 * 2 / 3) < 5 * np.sqrt(0.2 * 0.8 / off.size)  # a random action differs 2 times in 3


@pytest.mark.parametrize("temperature", [0.3, 2.0])
def test_temperature_gives_boltzmann_action_frequencies(temperature):
    """Pooled over the steps, the action counts against the sum of exp(Q/T) probabilities of the steps' own
    states and skills (Q the experts' value iteration)."""
    domain = get_domain("highway")
    ds = simulate_switching(domain, 4, 400, 0.05, 1, temperature=temperature)
    _, q = value_iteration(domain.mdp, domain.true_rewards)
    probs = noisy_action_probs(q[ds["true_skill"].values, ds["state_index"].values], 0.0, temperature)
    expected = probs.reshape(-1, 3).sum(0)
    observed = np.bincount(ds["action"].values.ravel(), minlength=3)
    assert chisquare(observed, expected).pvalue > P_MIN
    # per step: the chosen actions' probabilities are what a Boltzmann draw gives (their mean log is near the
    # expected log-probability of a draw from each step's distribution)
    chosen = np.take_along_axis(probs, ds["action"].values[..., None], -1)[..., 0]
    log_p = np.log(np.where(probs > 0, probs, 1.0))
    mean = (probs * log_p).sum(-1)
    var = (probs * log_p ** 2).sum(-1) - mean ** 2
    z = (np.log(chosen) - mean).sum() / np.sqrt(var.sum())
    assert abs(z) < 5


def test_bad_noise_options():
    for kwargs, word in ((dict(epsilon=1.5), "--epsilon"), (dict(temperature=0.0), "--temperature"),
                         (dict(distractors=-1), "--distractors")):
        with pytest.raises(ConfigError, match=word):
            simulate_switching(get_domain("highway"), 1, 5, 0.1, 0, **kwargs)


def test_discrete_distractors_are_written_and_unused_by_the_true_rewards():
    domain = get_domain("highway")
    clean = simulate_switching(domain, 2, 50, 0.05, 0)
    ds = simulate_switching(domain, 2, 50, 0.05, 0, distractors=3)
    assert ds["distractor_features"].shape == (domain.num_states, 3) and ds.attrs["distractors"] == 3
    for name in ("state_index", "action", "true_skill", "reward"):
        assert np.array_equal(ds[name], clean[name])
    seen = domain_from_dataset(ds)
    assert seen.features.shape == (domain.num_states, domain.num_features + 3)
    assert np.array_equal(seen.features[:, -3:], ds["distractor_features"].values)
    assert np.all(seen.true_weights[:, -3:] == 0) and np.array_equal(seen.true_rewards, domain.true_rewards)
    emission, _ = build_emission(RunConfig(demos="x.nc", emission="irl"), ds)
    assert emission.mdp.features.shape[1] == domain.num_features + 3  # the run plans with them


def test_continuous_distractors_reach_the_lookahead_model():
    domain = get_domain("boat")
    clean = simulate_continuous(domain, 2, 20, 0.05, 0)
    ds = simulate_continuous(domain, 2, 20, 0.05, 0, distractors=2)
    dim = ds.sizes["state_dim"]
    assert ds["distractor_centre"].shape == (2, dim) and ds["distractor_scale"].shape == (dim,)
    for name in ("state", "action", "reward"):
        assert np.array_equal(ds[name], clean[name])
    seen = domain_from_dataset(ds)
    states = ds["state"].values[0]
    phi = seen.features(states)
    assert phi.shape == (20, 5) and np.array_equal(phi[:, :3], domain.features(states))
    assert np.all(seen.true_weights[:, 3:] == 0) and seen.feature_names[-1] == "distractor1"
    for dynamics in ("true", "learned"):
        emission, _ = build_emission(RunConfig(demos="x.nc", emission="rhirl", dynamics=dynamics), ds)
        assert emission.num_weights == 5


def test_discount_reaches_every_reward_emission_planner():
    ds = simulate_switching(get_domain("highway"), 1, 20, 0.05, 0)
    for name in ("irl", "single", "subgoal"):
        emission, _ = build_emission(RunConfig(demos="x.nc", emission=name, discount=0.7).validate(), ds)
        assert emission.discount == 0.7
    boat = simulate_continuous(get_domain("boat"), 1, 10, 0.05, 0)
    emission, _ = build_emission(RunConfig(demos="x.nc", emission="rhirl", discount=0.6).validate(), boat)
    assert emission.discount == 0.6
    with pytest.raises(ConfigError, match="ar emission does not plan"):
        RunConfig(demos="x.nc", emission="ar", discount=0.9).validate()
    with pytest.raises(ConfigError, match="disagree"):
        RunConfig(demos="x.nc", emission="irl", discount=0.9, emission_options={"discount": 0.8}).validate()
    with pytest.raises(ConfigError, match=r"\[0, 1\)"):
        RunConfig(demos="x.nc", emission="irl", discount=1.0).validate()
