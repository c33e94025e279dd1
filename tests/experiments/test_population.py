from __future__ import annotations

import numpy as np
import pytest

from controllers.gaze import aoi_proportions, gaze_sequence
from controllers.profiles import load_profiles, save_profiles, table2_profiles
from experiments.population import (
    GAZE_GROUP_MEANS,
    gaze_params,
    human_params,
    make_population,
    parse_population,
)
from hwp_env.errors import ConfigError


def test_parse() -> None:
    assert parse_population("table2") == ("table2", 16)
    assert parse_population("random:7") == ("random", 7)
    for bad, match in (("random", r"unknown population 'random'; use 'table2' or 'random:N'"),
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
        assert set(profile.extra["truth"]) == {"population", "driver_index", "human", "gaze"}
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
