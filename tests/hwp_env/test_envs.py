"""The hwp scenarios: Gymnasium contract, determinism, leader script, traffic, errors."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import HighwayPilot
from hwp_env.units import KMH
from hwp_env.config import ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import OBSERVATION_FIELDS
from hwp_env.logs import EPISODE_INFO_KEYS
from hwp_env.recording import EpisodeRecorder

ENV_IDS = (hwp_env.FOLLOWING_DRIVING_ID, hwp_env.FREE_DRIVING_ID)

# A short FollowingDriving: two stages, three offsets, short phases (about 100 s).
SHORT = {
    "stage_speeds_kmh": (90.0, 120.0),
    "offset_magnitudes_m": (0.2, 0.4, 0.6),
    "settle_s": 5.0,
    "offset_hold_s": 1.0,
    "offset_pause_s": 3.0,
    "leaderless_s": 4.0,
}


def drive(env: gym.Env, policy=None, seed: int = 0, max_steps: int | None = None):
    """Run one episode; return the list of info dicts (reset info first) and the last flags."""
    policy = policy or HighwayPilot(scenario=env.unwrapped.scenario_config)
    obs, info = env.reset(seed=seed)
    infos, start = [info], True
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = policy.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs)
        infos.append(info)
        if max_steps is not None and len(infos) > max_steps:
            break
    return infos, terminated, truncated


def column(infos, key):
    return np.array([np.nan if i[key] is None else i[key] for i in infos], dtype=float)


# --------------------------------------------------------------------------- contract


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env_has_no_warnings(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, config=SHORT if env_id == hwp_env.FOLLOWING_DRIVING_ID else {}).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_check_env_has_no_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


def test_registration_is_idempotent_and_namespaced():
    hwp_env.register_envs()
    assert gym.spec(hwp_env.FOLLOWING_DRIVING_ID).namespace == "hwp"
    assert gym.spec(hwp_env.FREE_DRIVING_ID).name == "FreeDriving"


def test_spaces_match_the_documented_layout():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    assert env.observation_space.shape == (len(OBSERVATION_FIELDS),)
    assert env.observation_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    doc = type(env.unwrapped).__doc__
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards",
                    "## Starting State", "## Episode End", "## Arguments", "## Version History"):
        assert section in doc
    for f in OBSERVATION_FIELDS:
        assert f"| {f.name} |" in doc


def test_info_holds_every_logged_key_with_plain_values():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    _, info = env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert set(EPISODE_INFO_KEYS) <= set(info)
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    for key in EPISODE_INFO_KEYS:
        assert info[key] is None or isinstance(info[key], (bool, int, float)), key


# --------------------------------------------------------------------------- determinism


def rollout(seed: int, steps: int = 600):
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-0.2, 0.2, size=2).astype(np.float32))
        out.append(obs)
    return np.array(out), env.unwrapped._traffic.x.copy()


def test_same_seed_gives_identical_rollouts_and_different_seeds_different_traffic():
    a, traffic_a = rollout(7)
    b, traffic_b = rollout(7)
    c, traffic_c = rollout(8)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(traffic_a, traffic_b)
    assert not np.allclose(traffic_a, traffic_c)


def test_same_seed_gives_byte_identical_logs(tmp_path):
    files = []
    for run in ("a", "b"):
        env = EpisodeRecorder(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), tmp_path / run)
        drive(env, seed=3)
        env.close()
        files.append((tmp_path / run / "episode-0000.parquet").read_bytes())
    assert files[0] == files[1]


# --------------------------------------------------------------------------- scenario


@pytest.fixture(scope="module")
def short_episode():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    infos, terminated, truncated = drive(env, seed=1)
    return env.unwrapped, infos, terminated, truncated


def test_short_episode_ends_by_truncation_at_the_end_of_the_script(short_episode):
    env, infos, terminated, truncated = short_episode
    assert truncated and not terminated
    assert infos[-1]["time_s"] == pytest.approx(env.script.duration_s)
    assert not any(i["collision"] or i["off_road"] or i["safe_boundary_crossed"] for i in infos)


def test_cases_are_labelled_in_grid_order(short_episode):
    env, infos, _, _ = short_episode
    cases = env.cases
    assert [(c.stage_index, c.offset_index) for c in cases] == [(k, j) for k in range(2) for j in range(3)]
    assert [c.direction for c in cases] == [1, -1, 1] * 2  # each stage starts to the left
    assert all(c.end_s - c.start_s == pytest.approx(2 * 2.0 + 1.0 + 3.0) for c in cases)
    case_index = column(infos, "case_index")
    t = column(infos, "time_s")
    for c in cases:
        inside = (t > c.start_s + 1e-9) & (t < c.end_s - 1e-9)
        assert np.all(case_index[inside] == c.index)


def test_leader_offsets_have_the_configured_magnitude_direction_and_tracking(short_episode):
    env, infos, _, _ = short_episode
    t = column(infos, "time_s")
    offset = column(infos, "leader_lateral_offset_m")
    reference = column(infos, "leader_offset_reference_m")
    for c in env.cases:
        inside = (t >= c.start_s) & (t <= c.end_s)
        peak = offset[inside][np.argmax(np.abs(offset[inside]))]
        assert peak == pytest.approx(c.direction * c.magnitude_m, abs=0.03)
        assert np.max(np.abs(offset[inside] - reference[inside])) < 0.05


@pytest.mark.parametrize("speed_kmh", [90.0, 120.0])
def test_leader_tracks_a_large_offset_within_5_cm_at_every_stage_speed(speed_kmh):
    config = dict(SHORT, stage_speeds_kmh=(speed_kmh,), offset_magnitudes_m=(0.9,), offset_ramp_s=1.5)
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config)
    infos, _, _ = drive(env)
    t = column(infos, "time_s")
    case = env.unwrapped.cases[0]
    inside = (t >= case.start_s) & (t <= case.end_s)
    error = column(infos, "leader_lateral_offset_m") - column(infos, "leader_offset_reference_m")
    assert np.max(np.abs(error[inside])) < 0.05


def test_leader_merges_settles_and_exits_at_the_stage_speeds(short_episode):
    env, infos, _, _ = short_episode
    width = env.scenario_config.lane_width_m
    t = column(infos, "time_s")
    lane_position = column(infos, "leader_lane_position_m")
    settled = column(infos, "leader_settled") > 0.5
    speed = column(infos, "leader_speed_mps")
    for stage in env.script.stages:
        in_stage = (t >= stage.start_s) & (t < stage.removal_s)
        assert np.all(np.isfinite(lane_position[in_stage])), "leader present for the whole stage"
        assert np.nanmax(np.abs(speed[in_stage] - stage.speed_kmh * KMH)) < 1e-6
        on_ramp = in_stage & (t < stage.merge_start_s)
        assert np.allclose(lane_position[on_ramp], -width, atol=0.01)
        in_lane = (t > stage.merge_end_s) & (t < stage.exit_start_s)
        assert np.all(settled[in_lane]) and not np.any(settled[on_ramp])
        leaving = (t > stage.exit_end_s) & (t < stage.removal_s)
        assert np.allclose(lane_position[leaving], -width, atol=0.06)
        assert not np.any(settled[leaving])
    between = (t > env.script.stages[0].removal_s + 0.1) & (t < env.script.stages[1].start_s - 0.1)
    assert between.any() and not np.any(column(infos, "leader_present")[between] > 0.5)


def test_adjacent_traffic_keeps_its_lanes_density_and_gaps():
    config = dict(SHORT, traffic_density_veh_per_km=40.0, lanes_count=4)
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config)
    obs, _ = env.reset(seed=5)
    traffic = env.unwrapped._traffic
    cfg = env.unwrapped.scenario_config
    expected = round(40.0 * (cfg.traffic_window_behind_m + cfg.traffic_window_ahead_m) / 1000.0)
    pilot = HighwayPilot(scenario=cfg)
    for step in range(3000):
        action, _ = pilot.predict(obs, episode_start=step == 0)
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
        assert np.min(np.abs(traffic.y)) >= cfg.lane_width_m  # never in the ego lane
        ego_x = info["ego_x_m"]
        for lane in (1, 2, 3):
            x = np.sort(traffic.x[traffic.lane == lane])
            assert x.size == expected
            assert np.all((x >= ego_x - cfg.traffic_window_behind_m) & (x < ego_x + cfg.traffic_window_ahead_m))
            assert np.all(np.diff(x) > cfg.vehicle_length_m)  # no overlap in a lane


def test_full_following_episode_with_lane_centring_pilot_is_collision_free():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    infos, terminated, truncated = drive(env, seed=0)
    assert truncated and not terminated
    assert len(env.unwrapped.cases) == 20
    assert not any(i["collision"] for i in infos)
    seen = {i["case_index"] for i in infos} - {-1}
    assert seen == set(range(20))


def test_free_driving_has_no_leader_and_truncates_after_its_duration():
    env = gym.make(hwp_env.FREE_DRIVING_ID, config={"duration_s": 12.0})
    infos, terminated, truncated = drive(env)
    assert truncated and not terminated and len(infos) == 12 * 50 + 1
    assert not any(i["leader_present"] for i in infos)
    assert env.unwrapped.cases == ()


def test_lower_policy_frequency_repeats_the_action_over_frames():
    env = gym.make(hwp_env.FREE_DRIVING_ID, config={"duration_s": 2.0, "policy_frequency_hz": 10})
    infos, _, truncated = drive(env)
    assert truncated and len(infos) == 21 and infos[-1]["step"] == 100


def test_reference_action_mode_tracks_the_commanded_offset():
    env = gym.make(hwp_env.FREE_DRIVING_ID, config={"duration_s": 12.0, "action_mode": "reference"})
    obs, _ = env.reset(seed=0)
    errors, offsets = [], []
    for k in range(600):
        t = k * 0.02
        target = 0.5 * (1 - np.cos(np.pi * min(t / 3.0, 1.0))) * 0.6  # 0 -> 0.6 m in 3 s
        obs, _, _, _, info = env.step(np.array([0.0, target / 1.0], np.float32))
        offsets.append(info["ego_lateral_offset_m"])
        errors.append(info["ego_lateral_offset_m"] - info["ego_lateral_reference_m"])
    assert np.max(np.abs(errors)) < 0.05
    assert offsets[-1] == pytest.approx(0.6, abs=0.01)
    assert max(offsets) < 0.6 + 0.03  # no overshoot


def test_steering_into_the_edge_terminates_off_road():
    env = gym.make(hwp_env.FREE_DRIVING_ID)
    env.reset(seed=0)
    for _ in range(2000):
        _, reward, terminated, _, info = env.step(np.array([0.0, -0.3], np.float32))
        if terminated:
            break
    assert terminated and info["off_road"] and reward == -10.0


def test_ego_driving_into_the_leader_terminates_with_a_collision():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    env.reset(seed=0)
    for _ in range(3000):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["collision"] and info["gap_m"] <= 0.0


def test_rgb_array_rendering_is_headless_and_not_blank():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    leader_pixels = np.all(frame == np.array([255, 120, 0], np.uint8), axis=-1).sum()
    ego_pixels = np.all(frame == np.array([50, 200, 0], np.uint8), axis=-1).sum()
    assert leader_pixels > 50 and ego_pixels > 50
    env.close()


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("config, message", [
    ({"lane_count": 3}, r"unknown scenario config key 'lane_count'; did you mean 'lanes_count'\?"),
    ({"lanes_count": 5}, r"lanes_count = 5 is out of range \[2, 4\]"),
    ({"lane_width_m": 2.5}, r"lane_width_m = 2.5 is out of range \[3, 4.5\] m"),
    ({"lane_width_m": float("nan")}, r"lane_width_m = nan must be finite"),
    ({"policy_frequency_hz": 15}, r"policy_frequency_hz = 15 must divide simulation_frequency_hz = 50"),
    ({"offset_pause_s": 1.0}, r"offset_pause_s = 1.0 is out of range \[2, 60\] s \(the case window"),
    ({"offset_magnitudes_m": (0.2, 1.2)}, r"offset_magnitudes_m\[1\] = 1.2 is out of range"),
    ({"action_mode": "steer"}, r"action_mode = 'steer' must be one of \('control', 'reference'\)"),
    ({"stage_speeds_kmh": ()}, r"stage_speeds_kmh = \(\) must list at least one stage speed"),
    ({"stage_speeds_kmh": "fast"}, r"stage_speeds_kmh = 'fast' must be a sequence of numbers"),
    ({"offset_magnitudes_m": (0.2, "x")}, r"offset_magnitudes_m = \(0.2, 'x'\) must be a sequence of numbers"),
    ({"lanes_count": 3.0}, r"lanes_count = 3.0 must be an integer"),
    ({"traffic_speed_range_kmh": (120, 90)}, r"traffic_speed_range_kmh = \(120.0, 90.0\) must be \(min, max\)"),
])
def test_bad_configs_raise_config_errors_naming_the_field(config, message):
    with pytest.raises(ConfigError, match=message):
        gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config)


def test_bad_reset_options_and_actions_are_rejected():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID)
    with pytest.raises(ConfigError, match="unknown reset option 'seed2'"):
        env.reset(options={"seed2": 1})
    with pytest.raises(ConfigError, match="did you mean 'lanes_count'"):
        env.reset(options={"config": {"lanes_cont": 3}})
    env.reset(options={"config": {"lanes_count": 2}})
    assert env.unwrapped.scenario_config.lanes_count == 2
    with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan, 0.0], np.float32))


def test_make_config_accepts_instances_and_keyword_overrides():
    config = make_config(ScenarioConfig(lanes_count=2), lane_width_m=3.5)
    assert (config.lanes_count, config.lane_width_m) == (2, 3.5)
    assert make_config(config.to_dict()) == config


def test_traffic_snapshot_gives_new_ids_to_vehicles_that_wrap():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    env.reset(seed=2)
    previous = env.unwrapped.traffic_snapshot()
    assert set(previous) == {"vehicle_id", "x_m", "lateral_m", "speed_mps", "accel_mps2", "lane",
                             "length_m", "width_m"}
    assert len(set(previous["vehicle_id"].tolist())) == previous["x_m"].size
    window = 650.0
    wraps = 0
    for _ in range(1500):  # 30 s: slower traffic falls out of the window behind the ego
        env.step(np.zeros(2, np.float32))
        now = env.unwrapped.traffic_snapshot()
        before = {int(i): (x, lane) for i, x, lane in zip(previous["vehicle_id"], previous["x_m"], previous["lane"])}
        after = {int(i): (x, lane) for i, x, lane in zip(now["vehicle_id"], now["x_m"], now["lane"])}
        for i in before.keys() & after.keys():  # a vehicle keeps its id (and lane) while it drives on
            assert abs(after[i][0] - before[i][0]) < 1.0 and after[i][1] == before[i][1]
        # One that left the window comes back at its other end, in its lane, with a new id.
        new = sorted((after[i][1], after[i][0]) for i in after.keys() - before.keys())
        gone = sorted((before[i][1], before[i][0]) for i in before.keys() - after.keys())
        assert len(new) == len(gone)
        for (lane_new, x_new), (lane_gone, x_gone) in zip(new, gone):
            assert lane_new == lane_gone and abs(abs(x_new - x_gone) - window) < 1.0
        wraps += len(new)
        for lane in (1, 2):  # columns stay in x order within each lane
            assert np.all(np.diff(now["x_m"][now["lane"] == lane]) >= 0.0)
        previous = now
    assert wraps > 0 and previous["vehicle_id"].max() == previous["x_m"].size + wraps - 1


@pytest.mark.parametrize("env_id", [hwp_env.FOLLOWING_DRIVING_ID, hwp_env.FREE_DRIVING_ID])
def test_the_unwrapped_env_refuses_to_step_before_the_first_reset(env_id):
    env = gym.make(env_id).unwrapped  # no OrderEnforcing wrapper
    for call in (lambda: env.step(np.zeros(2, dtype=np.float32)), env.scene, env.traffic_snapshot):
        with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before"):
            call()
    env.reset(seed=3)
    first = env.step(np.zeros(2, dtype=np.float32))[0]
    again = gym.make(env_id).unwrapped
    again.reset(seed=3)
    assert again.step(np.zeros(2, dtype=np.float32))[0].tobytes() == first.tobytes()
