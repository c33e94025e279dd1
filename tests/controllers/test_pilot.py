"""HighwayPilot: closed-form speed control, the predict protocol, and the 16 Table 2 drivers in the env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import HighwayPilot, LateralBehaviour, PilotSpec, comparison_algorithms, table2_profiles
from controllers.idm import PILOT_DESIRED_SPEED_MPS, IDMParams
from hwp_env.units import KMH
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS, OBSERVATION_FIELDS
from hwp_env.scenario import steady_following_window

BANDS = (90, 100, 110, 120)


def acceleration(pilot: HighwayPilot, obs: np.ndarray) -> float:
    """The pilot's acceleration command for one observation (a batch of one)."""
    return float(pilot.accelerations(obs[None])[0])


def observation(**values: float) -> np.ndarray:
    obs = np.zeros(len(OBSERVATION_FIELDS), np.float32)
    obs[OBS.leader_gap_m] = 300.0
    for name, value in values.items():
        obs[getattr(OBS, name)] = value
    return obs


# --------------------------------------------------------------------------- closed form


def test_free_road_acceleration_is_the_idm_free_term_capped_by_the_cruise_speed():
    pilot = HighwayPilot()
    params = IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS)
    v = 30.0
    expected = params.max_accel_mps2 * (1.0 - (v / PILOT_DESIRED_SPEED_MPS) ** 4)
    assert acceleration(pilot, observation(ego_speed_mps=v)) == pytest.approx(expected, rel=1e-6)
    # Above the 130 km/h set speed the cruise term brakes.
    v = 38.0
    assert acceleration(pilot, observation(ego_speed_mps=v)) == pytest.approx(0.5 * (130 * KMH - v), rel=1e-5)


@pytest.mark.parametrize("band", BANDS)
def test_realised_mode_is_in_equilibrium_at_the_personal_headway(band):
    headways = {90: 1.2, 100: 1.9, 110: 2.6, 120: 3.3}
    v = band * KMH
    obs = observation(ego_speed_mps=v, leader_present=1.0, leader_settled=1.0,
                      leader_gap_m=v * headways[band], leader_relative_speed_mps=0.0)
    realised = HighwayPilot(time_headway_s=headways)
    assert acceleration(realised, obs) == pytest.approx(0.0, abs=1e-4)
    literal = HighwayPilot(time_headway_s=headways, headway_mode="literal")
    assert acceleration(literal, obs) < -0.05  # T = T_p wants a longer gap than T_p


def test_merging_leader_is_targeted_only_once_it_overlaps_the_ego_lane():
    pilot = HighwayPilot()
    base = dict(ego_speed_mps=25.0, leader_present=1.0, leader_gap_m=10.0, leader_relative_speed_mps=0.0)
    on_ramp = acceleration(pilot, observation(**base, leader_lane_position_m=-3.75))
    crossing = acceleration(pilot, observation(**base, leader_lane_position_m=-1.5))
    assert on_ramp > 0.0 and crossing < -1.0


# --------------------------------------------------------------------------- protocol


def test_predict_follows_the_stable_baselines3_protocol():
    pilot = HighwayPilot()
    action, state = pilot.predict(observation(ego_speed_mps=25.0), episode_start=True)
    assert action.shape == (2,) and action.dtype == np.float32 and state is None
    batch = np.stack([observation(ego_speed_mps=20.0), observation(ego_speed_mps=35.0)])
    actions, _ = pilot.predict(batch, episode_start=np.array([True, True]))
    assert actions.shape == (2, 2) and actions[0, 0] > actions[1, 0]
    with pytest.raises(ValueError, match=r"observation must have shape \(18,\) or \(n_envs, 18\)"):
        pilot.predict(np.zeros(5))


def test_episode_start_gives_a_fresh_lateral_history():
    pilot = HighwayPilot(LateralBehaviour.following(1.0, 0.0))
    obs = observation(ego_speed_mps=25.0, leader_present=1.0, leader_settled=1.0)
    pilot.predict(obs, episode_start=True)
    obs[OBS.leader_lateral_offset_m] = 0.3
    pilot.predict(obs)
    assert pilot.lateral_reference_m[0] == pytest.approx(0.3)
    pilot.predict(obs, episode_start=True)  # new episode: the leader's current offset is the baseline
    assert pilot.lateral_reference_m[0] == pytest.approx(0.0)


SHORT = {"stage_speeds_kmh": (100.0,), "offset_magnitudes_m": (0.3, 0.6), "settle_s": 0.5, "ramp_run_s": 0.5,
         "lane_change_s": 1.5, "offset_ramp_s": 0.5, "offset_hold_s": 0.5, "offset_pause_s": 2.0,
         "exit_hold_s": 0.5, "exit_run_s": 0.5}


@pytest.mark.parametrize("action_mode, headway_mode", [("control", "realised"), ("control", "literal"),
                                                       ("reference", "realised")])
def test_copy_k_of_a_population_pilot_is_driver_ks_pilot_on_a_batch_of_one(action_mode, headway_mode):
    # Six copies of the batched simulator through an episode and into the next (auto-reset):
    # the pilot built from six drivers' specs (P, C1, C2 of three Table 2 drivers) on the
    # whole batch and each driver's own pilot on its copy alone give bit-for-bit the same actions.
    n, config = 6, {**SHORT, "action_mode": action_mode}
    profiles = table2_profiles()
    specs = [comparison_algorithms(profiles[i])[name] for i, name in ((0, "P"), (1, "P"), (1, "C1"), (2, "C2"),
                                                                      (5, "C2"), (7, "P"))]
    venv = hwp_env.make_batched(n, config=config, seed=3)
    batch_pilot = HighwayPilot.from_specs(specs, config, headway_mode=headway_mode)
    singles = [HighwayPilot.from_spec(spec, config, headway_mode=headway_mode) for spec in specs]
    obs, starts, resets = venv.reset(), np.ones(n, dtype=bool), 0
    for _ in range(venv.core.max_steps + 60):
        actions, _ = batch_pilot.predict(obs, episode_start=starts)
        expected = np.stack([p.predict(o, episode_start=s)[0] for p, o, s in zip(singles, obs, starts)])
        np.testing.assert_array_equal(actions, expected)
        assert batch_pilot.lateral_reference_m == tuple(p.lateral_reference_m[0] for p in singles)
        obs, _, starts, _ = venv.step(actions)
        resets += int(starts.sum())
    assert resets >= n


def test_a_shared_pilot_on_a_batch_equals_one_pilot_per_env():
    config = {**SHORT, "action_mode": "control"}
    lateral = LateralBehaviour.following(0.8, 0.5)
    venv = hwp_env.make_batched(3, config=config, seed=5)
    shared, singles = HighwayPilot(lateral, scenario=config), [HighwayPilot(lateral, scenario=config)
                                                               for _ in range(3)]
    obs, starts = venv.reset(), np.ones(3, dtype=bool)
    for _ in range(400):
        actions, _ = shared.predict(obs, episode_start=starts)
        np.testing.assert_array_equal(actions, [p.predict(o, episode_start=s)[0]
                                                for p, o, s in zip(singles, obs, starts)])
        obs, _, starts, _ = venv.step(actions)


def test_a_population_pilot_refuses_a_batch_of_another_size():
    specs = [comparison_algorithms(p)["P"] for p in table2_profiles()[:3]]
    pilot = HighwayPilot.from_specs(specs)
    assert pilot.copies == 3 and pilot.lateral is None and HighwayPilot().copies is None
    message = r"^this pilot was built from 3 specs and drives batches of 3 observations, got 2$"
    with pytest.raises(ConfigError, match=message):
        pilot.predict(np.zeros((2, len(OBSERVATION_FIELDS)), np.float32))
    with pytest.raises(ConfigError, match=r"^this pilot was built from 3 specs .* got 1$"):
        pilot.predict(observation(ego_speed_mps=25.0))
    with pytest.raises(ConfigError, match=r"^this pilot was built from 3 specs .* got 4$"):
        pilot.accelerations(np.zeros((4, len(OBSERVATION_FIELDS)), np.float32))
    with pytest.raises(ConfigError, match=r"^from_specs needs at least one PilotSpec$"):
        HighwayPilot.from_specs([])
    with pytest.raises(ConfigError, match=r"^specs\[1\] = 'P' must be a PilotSpec$"):
        HighwayPilot.from_specs([specs[0], "P"])
    # Copies may have their own bands: copy 1 acts as that spec's pilot alone.
    other_bands = PilotSpec("P", LateralBehaviour.typical(), {90: 1.0, 100: 1.2})
    batch = np.stack([observation(ego_speed_mps=25.0, leader_present=1.0, leader_gap_m=30.0)] * 2)
    mixed = HighwayPilot.from_specs([specs[0], other_bands]).predict(batch)[0]
    np.testing.assert_array_equal(mixed[1], HighwayPilot.from_spec(other_bands).predict(batch[1])[0])


def test_a_batch_of_a_new_size_starts_fresh():
    pilot = HighwayPilot(LateralBehaviour.following(1.0, 0.0))
    obs = observation(ego_speed_mps=25.0, leader_present=1.0, leader_settled=1.0)
    batch = np.repeat(obs[None], 5, axis=0)
    pilot.predict(batch)
    batch[:, OBS.leader_lateral_offset_m] = 0.3
    pilot.predict(batch)
    assert pilot.lateral_reference_m == pytest.approx((0.3,) * 5)
    pilot.predict(batch, episode_start=np.array([False, True, False, False, False]))
    assert pilot.lateral_reference_m == pytest.approx((0.3, 0.0, 0.3, 0.3, 0.3))
    pilot.predict(batch[:2])  # two envs: fresh histories
    assert pilot.lateral_reference_m == pytest.approx((0.0, 0.0))
    pilot.predict(batch)  # back to five: fresh again
    assert pilot.lateral_reference_m == pytest.approx((0.0,) * 5)
    pilot.reset()
    assert pilot.lateral_reference_m == ()


def test_a_leader_above_the_idm_desired_speed_fails_for_one_env_or_a_batch():
    params = IDMParams(desired_speed_mps=30.0)
    with pytest.raises(ConfigError, match=r"^idm_params.desired_speed_mps = 30 m/s must exceed the scenario's "
                                          r"fastest stage, 33.3 m/s \(120 km/h\): no IDM equilibrium"):
        HighwayPilot(idm_params=params, cruise_speed_mps=25.0)
    # A scenario whose stages stay below v0 builds; a leader faster than its stages still fails.
    pilot = HighwayPilot(idm_params=params, cruise_speed_mps=25.0, scenario={"stage_speeds_kmh": (80.0, 100.0)})
    obs = observation(ego_speed_mps=30.0, leader_present=1.0, leader_relative_speed_mps=2.0, leader_gap_m=60.0)
    message = r"^speed_mps = 32.0 is out of range \(0, 30.0\) m/s: no IDM equilibrium exists"
    with pytest.raises(ConfigError, match=message):
        pilot.predict(obs)
    with pytest.raises(ConfigError, match=message):
        pilot.predict(np.repeat(obs[None], 4, axis=0))


def test_bad_pilot_settings_raise_config_errors():
    with pytest.raises(ConfigError, match="headway_mode = 'paper' must be one of"):
        HighwayPilot(headway_mode="paper")
    with pytest.raises(ConfigError, match="cruise_speed_mps = 50 is out of range"):
        HighwayPilot(cruise_speed_mps=50)
    with pytest.raises(ConfigError, match="did you mean 'lane_width_m'"):
        HighwayPilot(scenario={"lane_widht_m": 3.5})


# --------------------------------------------------------------------------- in the env


def run_pilot(spec, config=None, seed=0):
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config or {})
    pilot = HighwayPilot.from_spec(spec, env.unwrapped.scenario_config)
    obs, info = env.reset(seed=seed)
    rows, start, done = [], True, False
    while not done:
        action, _ = pilot.predict(obs, episode_start=start)
        start = False
        reference = pilot.lateral_reference_m[0]
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        rows.append((info["time_s"], info["case_index"], info["time_headway_s"] or np.nan,
                     info["ego_lateral_offset_m"], reference, info["collision"],
                     info["safe_boundary_crossed"], info["off_road"]))
    return env.unwrapped, np.array(rows, dtype=float), truncated


def check_safe_and_tracking(env, rows, truncated):
    t, case, _, y, reference, collision, crossed, off_road = rows.T
    assert truncated and not collision.any() and not crossed.any() and not off_road.any()
    assert np.max(np.abs(y - reference)) <= 0.05
    for c in env.cases:
        inside = case == c.index
        overshoot = np.max(np.abs(y[inside])) - np.max(np.abs(reference[inside]))
        assert overshoot <= 0.03, f"case {c.index}: overshoot {overshoot:.3f} m"


@pytest.fixture(scope="module")
def personalised_runs():
    """Every Table 2 driver's P over a full default FollowingDriving episode."""
    return {p.driver_id: (p, *run_pilot(comparison_algorithms(p)["P"], seed=int(p.driver_id)))
            for p in table2_profiles()}


@pytest.mark.parametrize("driver_id", [str(i) for i in range(16)])
def test_table2_pilot_keeps_the_personal_headway_safely(personalised_runs, driver_id):
    profile, env, rows, truncated = personalised_runs[driver_id]
    check_safe_and_tracking(env, rows, truncated)
    t, headway = rows[:, 0], rows[:, 2]
    for k, band in enumerate(BANDS):
        # Steady state: the last two case windows of the stage (the IDM needs ~40 s to
        # settle after the merge, which the 40 s settle phase provides).
        start, end = steady_following_window(env.cases, k)
        assert (start, end) == (env.cases[5 * k + 3].start_s, env.cases[5 * k + 4].end_s)
        steady = (t >= start) & (t <= end)
        assert np.nanmean(headway[steady]) == pytest.approx(profile.time_headway_s[band], abs=0.1)


SHORT = {"stage_speeds_kmh": (90.0, 120.0), "settle_s": 5.0, "offset_hold_s": 1.0,
         "offset_pause_s": 3.0, "leaderless_s": 4.0}


@pytest.mark.parametrize("algorithm", ["C1", "C2"])
@pytest.mark.parametrize("driver_id", [str(i) for i in range(16)])
def test_table2_comparison_algorithms_are_safe_and_tracked(driver_id, algorithm):
    profile = table2_profiles()[int(driver_id)]
    check_safe_and_tracking(*run_pilot(comparison_algorithms(profile)[algorithm], SHORT))


@pytest.mark.parametrize("algorithm", ["P", "C1", "C2"])
@pytest.mark.parametrize("driver_id", ["0", "1"])
def test_reference_action_mode_is_safe_and_tracked(driver_id, algorithm):
    profile = table2_profiles()[int(driver_id)]
    config = dict(SHORT, action_mode="reference")
    check_safe_and_tracking(*run_pilot(comparison_algorithms(profile)[algorithm], config))
