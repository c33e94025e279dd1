"""Validation metrics: closed-form cases and the pilot against the drivers' own preferences."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import hwp_env
from controllers import HighwayPilot, comparison_algorithms, table2_profiles
from experiments.analysis.metrics import (
    preference_distance,
    preferred_lateral_path,
    run_metrics,
)
from experiments.rollout import drive_episode
from hwp_env.errors import DataFormatError
from hwp_env.logs import load_episode
from hwp_env.recording import EpisodeRecorder

SHORT = {"stage_speeds_kmh": (90.0, 120.0), "settle_s": 5.0, "offset_hold_s": 1.0,
         "offset_pause_s": 3.0, "leaderless_s": 4.0}


def record(spec, tmp_path, name):
    env = EpisodeRecorder(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), tmp_path / name)
    pilot = HighwayPilot.from_spec(spec, env.unwrapped.scenario_config)
    drive_episode(env, pilot, seed=0)
    env.close()
    return load_episode(env.written_paths[0])


def test_preferred_path_is_a_delayed_scaled_copy_with_fresh_history_per_leader():
    t = np.arange(0, 20, 0.02)
    leader = np.where((t > 2) & (t < 6), 0.4, 0.0)
    settled = (t < 9) | (t > 11)
    leader = np.where(t > 11, leader + 0.1, leader)  # the second leader drives off-centre
    data = pd.DataFrame({"time_s": t, "leader_lateral_offset_m": leader, "leader_settled": settled})
    path = preferred_lateral_path(data, 0.5, 1.0, bias_m=0.05)
    k = np.searchsorted(t, 4.0)
    assert path[k] == pytest.approx(0.05 + 0.5 * 0.4)  # 1 s after the step to 0.4 m
    assert np.isnan(path[np.searchsorted(t, 10.0)])     # no settled leader
    assert path[-1] == pytest.approx(0.05)              # the new leader's offset is its baseline


def test_pilot_p_matches_the_drivers_preference_better_than_c1_and_c2(tmp_path):
    profile = table2_profiles()[1]  # affected: alpha 0.913, tau 1.03 s
    scores = {}
    for name, spec in comparison_algorithms(profile).items():
        log = record(spec, tmp_path, name)
        m = run_metrics(log.data, log.metadata["cases"], profile.time_headway_s, profile.alpha,
                        profile.tau_s, stage_speeds_kmh=SHORT["stage_speeds_kmh"])
        assert not m.collision and m.boundary_crossing_samples == 0
        # The short config's 5 s settle leaves the 120 km/h stage short of its steady state.
        assert m.headway_error_s[0] < 0.1 and m.min_gap_m > 10.0
        assert m.peak_lateral_accel_mps2 <= 2.0 + 1e-3  # the steering law's lateral-acceleration limit
        scores[name] = m
    assert scores["P"].lateral_error_m < 0.03  # tracking error and the clip only
    assert scores["P"].lateral_error_m < scores["C1"].lateral_error_m < scores["C2"].lateral_error_m
    assert scores["P"].preference_distance < scores["C1"].preference_distance
    assert scores["C2"].peak_lateral_accel_mps2 > scores["C1"].peak_lateral_accel_mps2
    row = scores["P"].as_dict()
    assert {"headway_error_stage0_s", "headway_error_stage1_s", "preference_distance"} <= set(row)


def test_mismatch_index_is_the_documented_combination():
    assert preference_distance(0.1, 0.3, False, 0.0) == pytest.approx(2.0)
    assert preference_distance(0.0, 0.0, True, 0.5) == pytest.approx(15.0)


def test_metrics_reject_a_log_without_following():
    data = pd.DataFrame({c: [0.0, 0.0] for c in (
        "time_s", "ego_lateral_offset_m", "leader_lateral_offset_m", "time_headway_s", "gap_m",
        "ego_speed_mps", "leader_speed_mps", "ego_accel_mps2", "ego_heading_rad", "stage_index")})
    data["time_s"] = [0.0, 0.02]
    data["leader_settled"] = False
    data["collision"] = False
    data["safe_boundary_crossed"] = False
    with pytest.raises(DataFormatError, match="no following phase"):
        run_metrics(data, [], {90: 2.0}, 0.0, 0.0)
    with pytest.raises(DataFormatError, match=r"lacks column\(s\) \['gap_m'\]"):
        run_metrics(data.drop(columns="gap_m"), [], {90: 2.0}, 0.0, 0.0)
