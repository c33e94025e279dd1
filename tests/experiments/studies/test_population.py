from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import hwp_env  # noqa: F401
from controllers.gaze import aoi_proportions, gaze_sequence
from controllers.human import DriverPopulation, HumanDriver
from controllers.lateral_models import LATERAL_MODELS, TwoPointParams
from controllers.profiles import load_profiles, save_profiles, table2_profiles
from experiments.studies.population import (
    GAZE_GROUP_MEANS,
    LATERAL_DISTRIBUTIONS,
    LITERATURE_DISTRIBUTIONS,
    LOW_NOISE_DISTRIBUTIONS,
    NOISE_LEVELS,
    POOLED_GAZE_MEANS,
    SDLP_PER_WANDER_SD,
    UNIFORM_ALPHA,
    UNIFORM_TAU_S,
    check_noise,
    gaze_params,
    human_driver,
    human_drivers,
    human_model_of,
    human_params,
    lateral_params,
    make_population,
    noise_of,
    parse_population,
)
from hwp_env.config import make_config
from hwp_env.errors import ConfigError
from tests.controllers.test_human import drive_batched, drive_single


def test_parse() -> None:
    assert parse_population("table2") == ("table2", 16)
    assert parse_population("random:7") == ("random", 7)
    assert parse_population("null:5") == ("null", 5)
    assert parse_population("uniform:9") == ("uniform", 9)
    for bad, match in (("random", r"^unknown population 'random'; use 'table2', 'random:N', 'null:N' or "
                                  r"'uniform:N' with N a positive integer$"),
                       ("uniform", r"^unknown population 'uniform'; use 'table2', 'random:N', 'null:N' or "
                                   r"'uniform:N' with N a positive integer$"),
                       ("uniform:0", r"population 'uniform:0': N = 0 is out of range"),
                       ("null:0", r"population 'null:0': N = 0 is out of range"),
                       ("random:-1", r"unknown population 'random:-1'"),
                       ("random:0", r"population 'random:0': N = 0 is out of range \[1, 10000\]"),
                       ("Table2", r"unknown population 'Table2'")):
        with pytest.raises(ConfigError, match=match):
            parse_population(bad)
    with pytest.raises(ConfigError, match=r"seed = -1 must be a non-negative integer"):
        make_population("table2", -1)


def test_table2_is_exact_and_the_rest_is_seeded() -> None:
    population = make_population("table2", 0)
    for truth, paper in zip(population, table2_profiles(), strict=True):
        assert (truth.driver_id, truth.style, truth.alpha, truth.tau_s) == \
            (paper.driver_id, paper.style, paper.alpha, paper.tau_s)
        assert truth.time_headway_s == paper.time_headway_s
        human = human_params(truth)
        assert (human.style, human.alpha, human.tau_s) == (paper.style, paper.alpha, paper.tau_s)
        assert dict(human.time_headway_s) == dict(paper.time_headway_s)
        assert human.cruise_speed_mps <= 120.0 / 3.6
    assert make_population("table2", 0) == population
    other = make_population("table2", 1)
    assert [p.time_headway_s for p in other] == [p.time_headway_s for p in population]
    assert [human_params(p).lane_bias_m for p in other] != [human_params(p).lane_bias_m for p in population]


def test_random_population_distributions() -> None:
    population = make_population("random:400", 3)
    affected = [p for p in population if p.style == "affected"]
    assert 0.42 <= len(affected) / len(population) <= 0.58
    assert all(0.3 <= p.alpha <= 1.0 and 0.5 <= p.tau_s <= 1.5 for p in affected)
    assert all(p.alpha == 0.0 and p.tau_s == 0.0 for p in population if p.style == "unaffected")
    headways = np.array([[p.time_headway_s[b] for b in (90, 100, 110, 120)] for p in population])
    assert headways.min() >= 0.8 and headways.max() <= 4.5
    assert np.all(headways[:, 3] - headways[:, 0] > -0.6)  # non-decreasing up to noise
    assert np.mean(np.diff(headways, axis=1) >= -0.05) > 0.75
    # Driver i does not depend on the population size.
    small = make_population("random:3", 3)
    assert [human_params(p) for p in small] == [human_params(p) for p in population[:3]]
    assert [gaze_params(p) for p in small] == [gaze_params(p) for p in population[:3]]


def test_truth_round_trips_through_the_profiles_format(tmp_path) -> None:
    population = make_population("random:3", 5)
    save_profiles(population, tmp_path / "truth.json")
    loaded = load_profiles(tmp_path / "truth.json")
    assert loaded == population
    for profile in loaded:
        assert human_params(profile) == human_params(population[int(profile.driver_id)])
        assert gaze_params(profile) == gaze_params(population[int(profile.driver_id)])
        assert set(profile.extra["truth"]) == {"population", "driver_index", "noise", "human", "gaze"}
        assert noise_of(profile) == profile.extra["truth"]["noise"] == "literature"
    with pytest.raises(ConfigError, match=r"driver '0' has no extra\['truth'\]"):
        human_params(table2_profiles()[0])


def test_gaze_group_means_match_the_paper() -> None:
    population = make_population("table2", 0)
    durations = {"following": 488.0, "free": 180.0}
    for style, means in GAZE_GROUP_MEANS.items():
        group = [p for p in population if p.style == style]
        assert len(group) == 8
        for scenario, target in means.items():
            configured = np.mean([gaze_params(p).proportions(scenario) for p in group], axis=0)
            np.testing.assert_allclose(configured, target, atol=1e-5)
            realised = np.mean([aoi_proportions(gaze_sequence(gaze_params(p), scenario, durations[scenario],
                                                              np.random.default_rng(i))[1])
                                for i, p in enumerate(group)], axis=0)
            np.testing.assert_allclose(realised, target, atol=0.03)
    # Affected drivers look at the leader more and at the panel less (section 3.3.1).
    front = {s: np.mean([gaze_params(p).following_proportions[1] for p in population if p.style == s])
             for s in GAZE_GROUP_MEANS}
    assert front["affected"] - front["unaffected"] == pytest.approx(0.106, abs=1e-4)
    for p in population:  # more lane-marker time without a leader (Fig. 4), on average
        assert gaze_params(p).free_proportions[2] > gaze_params(p).following_proportions[2] - 0.05


# -- populations of the models that are not Eq. 5, and null:N ------------------------------------

NON_EQ5 = ("two-point", "intermittent", "nonlinear", "mixed")


def _front_share_gap(profiles, groups) -> float:
    """Difference of the mean following front share between two groups of drivers."""
    front = [gaze_params(p).following_proportions[1] for p in profiles]
    a = [f for f, g in zip(front, groups) if g]
    b = [f for f, g in zip(front, groups) if not g]
    return abs(np.mean(a) - np.mean(b))


@pytest.mark.parametrize("model", ["eq5", "two-point"])
def test_null_population_has_no_responders_and_one_gaze_distribution(model) -> None:
    null = make_population("null:400", 3, model)
    random = make_population("random:400", 3, model)
    assert all(p.style == "unaffected" and p.alpha == 0.0 and p.tau_s == 0.0 for p in null)
    if model != "eq5":
        assert not any(p.extra["truth"]["responds"] for p in null)
        assert all(lateral_params(p).leader_weight == 0.0 for p in null)
    # Driver i is random:N's driver i with the response switched off ...
    assert [p.time_headway_s for p in null] == [p.time_headway_s for p in random]
    # ... and its gaze does not tell who would have responded.
    would_respond = [p.style == "affected" for p in random]
    assert _front_share_gap(null, would_respond) < 0.01
    configured = np.mean([gaze_params(p).following_proportions for p in null], axis=0)
    np.testing.assert_allclose(configured, POOLED_GAZE_MEANS["following"], atol=0.005)
    if model == "eq5":  # the paper-analog population does draw gaze by style
        assert _front_share_gap(random, would_respond) > 0.08


@pytest.mark.parametrize("model", NON_EQ5)
def test_non_eq5_populations(model) -> None:
    population = make_population("random:300", 1, model)
    eq5 = make_population("random:300", 1)
    assert [(p.style, p.time_headway_s) for p in population] == [(p.style, p.time_headway_s) for p in eq5]
    models = []
    for profile in population:
        truth = profile.extra["truth"]
        assert set(truth) == {"population", "driver_index", "noise", "human_model", "responds", "human", "lateral",
                              "gaze"}
        assert truth["responds"] == (profile.style == "affected")
        lateral = lateral_params(profile)
        assert lateral.responds == truth["responds"] and lateral.model == truth["human_model"] == \
            human_model_of(profile)
        assert (profile.alpha, profile.tau_s) == (pytest.approx(lateral.nominal_alpha_tau) if lateral.responds
                                                  else (0.0, 0.0))
        human = human_params(profile)
        assert (human.style, human.alpha, human.tau_s) == ("unaffected", 0.0, 0.0)  # Eq. 5 response off
        models.append(truth["human_model"])
    if model == "mixed":
        shares = [models.count(m) / len(models) for m in NON_EQ5[:3]]
        assert min(shares) > 0.25
        # A mixed driver is the same person as in the population of its model.
        for m in NON_EQ5[:3]:
            single = make_population("random:300", 1, m)
            i = models.index(m)
            assert lateral_params(population[i]) == lateral_params(single[i])
            assert human_params(population[i]) == human_params(single[i])
    else:
        assert set(models) == {model}
    # One gaze distribution for responders and the others.
    assert _front_share_gap(population, [p.style == "affected" for p in population]) < 0.015
    # Imperfections at literature sizes: Treiber's HDM errors, Verster and Roth's SDLP.
    humans = [human_params(p) for p in population]
    assert np.mean([h.gap_estimation_error for h in humans]) == pytest.approx(0.1, abs=0.005)
    assert np.mean([h.relative_speed_error_per_s for h in humans]) == pytest.approx(0.01, abs=0.0005)
    target_sdlp = [h.wander_sd_m * SDLP_PER_WANDER_SD[m] for h, m in zip(humans, models)]
    assert np.mean(target_sdlp) == pytest.approx(0.18, abs=0.005)
    assert np.std(target_sdlp) == pytest.approx(0.035, abs=0.005)


def test_lateral_parameters_follow_their_distributions() -> None:
    for model, table in LATERAL_DISTRIBUTIONS.items():
        responders = [lateral_params(p) for p in make_population("random:200", 2, model) if p.style == "affected"]
        values = {f: np.array([getattr(r, f) for r in responders]) for f in responders[0].to_dict() if f != "model"}
        for name, (kind, low, high) in table.items():
            if name in values:
                assert kind == "uniform"
                assert low - 1e-3 <= values[name].min() and values[name].max() <= high + 1e-3
                assert values[name].mean() == pytest.approx(0.5 * (low + high), abs=0.1 * (high - low))
        if model == "two-point":
            scale = values["k_far"] / TwoPointParams().k_far
            np.testing.assert_allclose(values["k_near"] / TwoPointParams().k_near, scale, rtol=1e-4)
            assert 0.8 - 1e-4 <= scale.min() and scale.max() <= 1.25 + 1e-4
        if model == "nonlinear":
            ratio = values["gain_left"] / values["gain_right"]
            assert 0.5 - 0.01 <= ratio.min() and ratio.max() <= 1.0 + 0.01


def test_table2_with_another_model_keeps_table2_styles_and_headways() -> None:
    population = make_population("table2", 0, "mixed")
    for truth, paper in zip(population, table2_profiles(), strict=True):
        assert (truth.driver_id, truth.style, truth.time_headway_s) == \
            (paper.driver_id, paper.style, paper.time_headway_s)
        assert truth.extra["truth"]["responds"] == (paper.style == "affected")
    # No re-centring on the paper's group means: the gaze is drawn from one distribution.
    front = {s: np.mean([gaze_params(p).following_proportions[1] for p in population if p.style == s])
             for s in GAZE_GROUP_MEANS}
    assert abs(front["affected"] - front["unaffected"]) < 0.05


def test_human_driver_builds_the_model_of_the_truth() -> None:
    config = make_config()
    rng = np.random.default_rng(0)
    assert type(human_driver(make_population("random:1", 0)[0], config, rng)) is HumanDriver
    gaze = gaze_sequence(gaze_params(make_population("random:1", 0)[0]), "following", 10.0, rng)
    for model in NON_EQ5[:3]:
        profile = make_population("random:1", 0, model)[0]
        driver = human_driver(profile, config, rng, gaze=gaze)
        assert type(driver) is LATERAL_MODELS[model][1] and driver.lateral == lateral_params(profile)
        assert driver.params == human_params(profile)
    with pytest.raises(ConfigError, match=r"driver '0' is an intermittent driver: pass its gaze"):
        human_driver(make_population("random:1", 0, "intermittent")[0], config, rng)
    with pytest.raises(ConfigError, match=r"unknown human model 'eq6'; use one of eq5, two-point, intermittent, "
                                          r"nonlinear, mixed"):
        make_population("table2", 0, "eq6")


@pytest.mark.parametrize("model", ["eq5", *NON_EQ5[:3]])
def test_realised_free_driving_sdlp_is_in_the_literature_range(model) -> None:
    # Verster and Roth (2011): about 0.18 m for healthy drivers; the population's target
    # is N(0.18, 0.035) m. Three drivers per model on the experiment's 180 s free drive
    # (one episode's SDLP scatters by about 15 % around the driver's long-run value).
    sdlp = []
    for profile in make_population("random:3", 0, model):
        env = gym.make("hwp/FreeDriving-v0")
        cfg = env.unwrapped.scenario_config
        gaze = gaze_sequence(gaze_params(profile), "free", env.unwrapped.episode_duration_s,
                             np.random.default_rng(1))
        driver = human_driver(profile, cfg, np.random.default_rng(int(profile.driver_id)), gaze=gaze)
        obs, info = env.reset(seed=int(profile.driver_id))
        y, done, start = [], False, True
        while not done:
            action, _ = driver.predict(obs, episode_start=start)
            start = False
            obs, _, terminated, truncated, info = env.step(action)
            y.append(info["ego_lateral_offset_m"])
            done = terminated or truncated
        sdlp.append(float(np.std(y[500:])))
        target = human_params(profile).wander_sd_m * SDLP_PER_WANDER_SD[model]
        assert 0.5 <= sdlp[-1] / target <= 1.5
    assert all(0.08 <= s <= 0.30 for s in sdlp)
    assert np.mean(sdlp) == pytest.approx(0.18, abs=0.05)


def test_human_drivers_copy_k_is_human_driver_k_alone_in_a_mixed_population() -> None:
    # Every family in one batch: three non-Eq. 5 drivers (mixed) and two Eq. 5 drivers.
    config = {"stage_speeds_kmh": [90.0], "settle_s": 10.0}
    profiles = make_population("random:3", 2, "mixed") + make_population("random:2", 2)
    assert {human_model_of(p) for p in profiles} >= {"eq5", "intermittent"}
    cfg = make_config(config)
    gazes = [gaze_sequence(gaze_params(p), "following", 200.0, np.random.default_rng(k))
             for k, p in enumerate(profiles)]
    policy = human_drivers(profiles, cfg, [np.random.default_rng(50 + k) for k in range(5)], gazes)
    assert isinstance(policy, DriverPopulation)
    copies = drive_batched(policy, 5, 40, config)
    for k, profile in enumerate(profiles):
        alone = human_driver(profile, cfg, np.random.default_rng(50 + k), gaze=gazes[k])
        np.testing.assert_array_equal(copies[k], drive_single(alone, 40 + k, config))
        assert policy.trial_log(k) == alone.trial_log()
    assert any(policy.trial_log(k) for k in (3, 4))
    one_family = human_drivers(profiles[3:], cfg, [np.random.default_rng(0)] * 2)
    assert type(one_family) is HumanDriver and one_family.n_drivers == 2
    with pytest.raises(ConfigError, match=r"human_drivers needs one generator and one gaze \(or None\) per "
                                          r"profile: got 5 profiles, 1 generators, 5 gazes"):
        human_drivers(profiles, cfg, [np.random.default_rng(0)], gazes)


# -- noise levels -------------------------------------------------------------------------------

def _sha256_without_noise(profiles) -> str:
    entries = [p.to_json_dict() for p in profiles]
    for entry in entries:
        entry["extra"]["truth"].pop("noise")
    return hashlib.sha256(json.dumps(entries, sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize(("spec", "seed", "digest"), [
    ("table2", 0, "411c56a16e121c40ccb35f73a65e148f08d6bc0d3b620c6b76a47f8d10884d0c"),
    ("random:16", 0, "c621cbed6857cf63d51f066be53f8aa0da98fb9e07be11679cf922dba97ae205"),
    ("null:16", 3, "57d3e797e06cc2ce74fd1e4664929c643131060e045d6ab999674800e1281881"),
])
def test_low_noise_eq5_population_is_the_former_eq5_population(spec, seed, digest) -> None:
    # The digests of make_population(spec, seed) recorded at a6ea20f, before noise levels existed.
    low = make_population(spec, seed, "eq5", noise="low")
    assert _sha256_without_noise(low) == digest
    assert {noise_of(p) for p in low} == {"low"}
    assert _sha256_without_noise(make_population(spec, seed)) != digest  # the default is literature


@pytest.mark.parametrize("model", ["eq5", *NON_EQ5])
def test_noise_levels_give_every_model_the_same_sizes(model) -> None:
    literature = make_population("random:300", 1, model)
    low = make_population("random:300", 1, model, noise="low")
    eq5_low = make_population("random:300", 1, "eq5", noise="low")
    models = [human_model_of(p) for p in literature]
    h_lit, h_low = [human_params(p) for p in literature], [human_params(p) for p in low]
    # Literature: Treiber's HDM errors and Verster and Roth's SDLP, Eq. 5 included.
    assert np.mean([h.gap_estimation_error for h in h_lit]) == pytest.approx(0.1, abs=0.005)
    assert np.mean([h.relative_speed_error_per_s for h in h_lit]) == pytest.approx(0.01, abs=0.0005)
    target = np.array([h.wander_sd_m * SDLP_PER_WANDER_SD[m] for h, m in zip(h_lit, models)])
    assert target.mean() == pytest.approx(0.18, abs=0.005) and target.std() == pytest.approx(0.035, abs=0.005)
    # Low: the former Eq. 5 draws, the wander scaled to the Eq. 5 driver's SDLP.
    for h, h_eq5, m in zip(h_low, (human_params(p) for p in eq5_low), models):
        assert (h.gap_estimation_error, h.relative_speed_error_per_s) == \
            (h_eq5.gap_estimation_error, h_eq5.relative_speed_error_per_s)
        assert h.wander_sd_m * SDLP_PER_WANDER_SD[m] == pytest.approx(h_eq5.wander_sd_m * SDLP_PER_WANDER_SD["eq5"],
                                                                     abs=1e-6)
    for name, (_, low_bound, high_bound) in LOW_NOISE_DISTRIBUTIONS.items():
        if name != "wander_sd_m":
            values = [getattr(h, name) for h in h_low]
            assert low_bound - 1e-6 <= min(values) and max(values) <= high_bound + 1e-6
    # Everything else of driver i is the same at both levels.
    same = ("cruise_speed_mps", "reaction_time_s", "max_accel_mps2", "lane_bias_m", "wander_correlation_s")
    assert [[getattr(h, f) for f in same] for h in h_lit] == [[getattr(h, f) for f in same] for h in h_low]
    assert [(p.style, p.alpha, p.tau_s, p.time_headway_s) for p in literature] == \
        [(p.style, p.alpha, p.tau_s, p.time_headway_s) for p in low]
    assert [gaze_params(p) for p in literature] == [gaze_params(p) for p in low]
    assert [lateral_params(p) for p in literature] == [lateral_params(p) for p in low]
    # A driver's literature draws are the same under every model (one stream of their own).
    if model != "eq5":
        eq5_lit = [human_params(p) for p in make_population("random:300", 1)]
        assert [h.gap_estimation_error for h in h_lit] == [h.gap_estimation_error for h in eq5_lit]


def test_unknown_noise_level_and_legacy_truth() -> None:
    assert NOISE_LEVELS == ("literature", "low") and set(LITERATURE_DISTRIBUTIONS) >= {"sdlp_m"}
    assert check_noise("low") == "low"
    with pytest.raises(ConfigError, match=r"^unknown noise level 'high'; use one of literature, low$"):
        make_population("table2", 0, noise="high")
    # A truth written before the level was recorded: Eq. 5 drivers had the low sizes, the others literature.
    for model, level in (("eq5", "low"), ("two-point", "literature")):
        profile = make_population("random:1", 0, model)[0]
        truth = {k: v for k, v in profile.extra["truth"].items() if k != "noise"}
        assert noise_of(replace(profile, extra={"truth": truth})) == level


# -- uniform:N ----------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["eq5", "two-point", "mixed"])
def test_uniform_population_shares_one_lateral_response(model) -> None:
    uniform = make_population("uniform:40", 4, model)
    random = make_population("random:40", 4, model)
    assert all(p.style == "affected" for p in uniform)
    # Headways, imperfections and gaze are random:N's driver i's and differ between drivers ...
    assert [p.time_headway_s for p in uniform] == [p.time_headway_s for p in random]
    assert len({p.time_headway_s[90] for p in uniform}) > 30
    humans = [human_params(p) for p in uniform]
    assert len({h.lane_bias_m for h in humans}) == 40 and len({h.gap_estimation_error for h in humans}) == 40
    assert [h.reaction_time_s for h in humans] == [human_params(p).reaction_time_s for p in random]
    # ... but nobody's gaze tells who would have responded in random:N.
    assert _front_share_gap(uniform, [p.style == "affected" for p in random]) < 0.02
    # ... and the lateral model and response are one for all.
    if model == "eq5":
        assert (UNIFORM_ALPHA, UNIFORM_TAU_S) == (0.65, 1.0)
        assert {(p.alpha, p.tau_s, h.style, h.alpha, h.tau_s) for p, h in zip(uniform, humans)} == \
            {(0.65, 1.0, "affected", 0.65, 1.0)}
    else:
        first = make_population("random:1", 4, human_model_of(uniform[0]))[0]
        laterals = {lateral_params(p) for p in uniform}
        assert len({human_model_of(p) for p in uniform}) == 1 and len(laterals) == 1
        (lateral,) = laterals
        assert lateral.responds and lateral.model == human_model_of(first)
        assert {(p.alpha, p.tau_s) for p in uniform} == {tuple(round(v, 6) for v in lateral.nominal_alpha_tau)}
        if first.style == "affected":  # driver 0 of random:N responds: the same parameters
            assert lateral == lateral_params(first)
