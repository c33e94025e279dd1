"""Reward functions in closed form, and the wrappers against the metrics' definitions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import HighwayPilot, comparison_algorithms, table2_profiles
from experiments.analysis.metrics import preferred_lateral_path
from experiments.rl.rewards import (
    GenericReward,
    GenericRewardWeights,
    PersonalizedReward,
    PersonalizedRewardWeights,
    RewardTerms,
    generic_reward,
    info_arrays_of_one,
    make_reward_wrapper,
    personalized_reward,
    tent,
)
from hwp_env.config import make_config
from hwp_env.errors import ConfigError
from hwp_env.logs import load_episode
from hwp_env.recording import EpisodeRecorder

SHORT = {"stage_speeds_kmh": (90.0, 120.0), "settle_s": 5.0, "offset_hold_s": 1.0,
         "offset_pause_s": 3.0, "leaderless_s": 4.0}
DT = 0.02
CALM = dict(accel_change_mps2=0.0, lateral_accel_mps2=0.0, boundary_crossed=False, crashed=False, dt_s=DT)


def test_tent_is_one_on_target_and_zero_beyond_five_scales():
    assert tent(0.0, 0.1) == 1.0
    assert tent(0.25, 0.1) == pytest.approx(0.5)
    assert tent(-0.25, 0.1) == pytest.approx(0.5)
    assert tent(0.5, 0.1) == 0.0 and tent(3.0, 0.1) == 0.0
    assert tent(0.75, 0.1, floor=-1.0) == pytest.approx(-0.5) and tent(3.0, 0.1, floor=-1.0) == -1.0


def test_generic_reward_on_target_is_the_sum_of_the_tent_weights_times_dt():
    reward, terms = generic_reward(speed_mps=120 / 3.6, desired_speed_mps=120 / 3.6, lateral_offset_m=0.0, **CALM)
    assert reward == pytest.approx((1.0 + 0.5) * DT)
    assert terms["progress"] == 1.0 and terms["centring"] == 0.5


def test_generic_reward_terms_in_closed_form():
    w = GenericRewardWeights()
    # 5 m/s slow (tent 0.5), 0.25 m off centre (tent 0.5), a 2 m/s^2 step, 3 m/s^2 lateral (capped at 4).
    reward, terms = generic_reward(speed_mps=28.0, desired_speed_mps=33.0, lateral_offset_m=0.25,
                                   accel_change_mps2=-2.0, lateral_accel_mps2=3.0, boundary_crossed=True,
                                   crashed=True, dt_s=DT)
    # The centring tent is scaled by the progress tent.
    rate = 0.5 * w.progress_per_s + 0.5 * 0.5 * w.centring_per_s - 4.0 * w.lateral_accel_per_s - w.boundary_per_s
    assert reward == pytest.approx(rate * DT - 2.0 * w.jerk_per_mps2 - w.crash)
    assert terms["crash"] == -50.0 and terms["jerk"] == pytest.approx(-0.1)


def test_personalized_reward_rewards_the_preferred_headway_and_lateral_path():
    kwargs = dict(speed_mps=25.0, desired_speed_mps=33.3, preferred_headway_s=1.5, **CALM)
    on_target, _ = personalized_reward(targeted=True, time_headway_s=1.5, lateral_error_m=0.0, **kwargs)
    assert on_target == pytest.approx(2.0 * DT)
    # 0.75 s = 2.5 JND too long, 0.25 m = 2.5 JND off the preferred path: both tents at 0.5,
    # the lateral one scaled by the headway one.
    off, terms = personalized_reward(targeted=True, time_headway_s=2.25, lateral_error_m=0.25, **kwargs)
    assert off == pytest.approx(0.75 * DT)
    assert terms["headway"] == pytest.approx(0.5) and terms["lateral"] == pytest.approx(0.25)
    # Standing still behind a leader, perfectly placed laterally, costs the longitudinal floor.
    still, _ = personalized_reward(targeted=True, time_headway_s=500.0, lateral_error_m=0.0, **kwargs)
    assert still == pytest.approx(-1.0 * DT)


def test_personalized_safety_terms_are_hard_penalties():
    w = PersonalizedRewardWeights()
    kwargs = dict(speed_mps=25.0, desired_speed_mps=33.3, preferred_headway_s=0.8, lateral_error_m=0.0,
                  accel_change_mps2=0.0, lateral_accel_mps2=0.0, dt_s=DT)
    close, terms = personalized_reward(targeted=True, time_headway_s=0.5, boundary_crossed=False,
                                       crashed=False, **kwargs)
    assert terms["close_following"] == -w.close_following_per_s
    assert close == pytest.approx((2.0 * tent(0.5 - 0.8, 0.3) - w.close_following_per_s) * DT)
    crash, _ = personalized_reward(targeted=True, time_headway_s=0.8, boundary_crossed=True, crashed=True,
                                   **kwargs)
    assert crash == pytest.approx((2.0 - w.boundary_per_s) * DT - w.crash)


def test_personalized_reward_tracks_speed_without_a_targeted_leader():
    reward, terms = personalized_reward(targeted=False, time_headway_s=None, preferred_headway_s=1.5,
                                        speed_mps=28.3, desired_speed_mps=33.3, lateral_error_m=0.0, **CALM)
    assert terms["headway"] == pytest.approx(tent(-5.0, 2.0)) == pytest.approx(0.5)
    assert reward == pytest.approx((0.5 + 0.5 * 1.0) * DT)


def drive(env, spec):
    pilot = HighwayPilot.from_spec(spec, env.unwrapped.scenario_config)
    obs, _ = env.reset(seed=0)
    done, start, total, infos = False, True, 0.0, []
    while not done:
        action, _ = pilot.predict(obs, episode_start=start)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        infos.append(info)
        done = terminated or truncated
    env.close()
    return total, infos


def test_wrapper_preferred_path_is_the_metrics_path_and_p_earns_more_than_c2(tmp_path):
    profile = table2_profiles()[1]  # affected: alpha 0.913, tau 1.03 s
    specs = comparison_algorithms(profile)
    env = PersonalizedReward(EpisodeRecorder(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), tmp_path),
                             profile)
    total_p, infos = drive(env, specs["P"])
    log = load_episode(env.env.written_paths[0])
    expected = preferred_lateral_path(log.data, profile.alpha, profile.tau_s)[1:]
    ours = np.array([i["preferred_lateral_offset_m"] for i in infos])
    settled = np.array([i["leader_settled"] for i in infos])
    first = np.flatnonzero(settled)[0]
    first_run = slice(first, first + np.flatnonzero(~settled[first:])[0])  # the first leader's following
    np.testing.assert_allclose(ours[first_run], expected[first_run], atol=1e-12)
    terms = infos[-1]["episode_terms"]
    assert terms["crash"] == 0.0 and terms["lateral_error_m"] < 0.03 and terms["headway_error_s"] < 0.5
    total_c2, _ = drive(PersonalizedReward(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), profile),
                        specs["C2"])
    assert total_p > total_c2


def test_generic_wrapper_replaces_the_env_reward():
    env = GenericReward(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    # 90 km/h against 120 km/h: 8.3 m/s slow on the 10 m/s wide progress tent; centred, no jerk.
    assert reward == pytest.approx(1.5 * tent(25.0 - 120 / 3.6, 2.0) * DT)
    assert set(info["reward_terms"]) == {"progress", "centring", "lateral_accel", "boundary", "jerk", "crash"}


def test_reward_errors_are_one_line_config_errors():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    with pytest.raises(ConfigError, match=r"reward = 'dense' must be one of \('generic', 'personalized'\)"):
        make_reward_wrapper(env, "dense")
    with pytest.raises(ConfigError, match=r"reward 'personalized' needs a driver profile"):
        make_reward_wrapper(env, "personalized", None)
    with pytest.raises(ConfigError, match=r"GenericRewardWeights.crash = -1.0 is out of range \[0, inf\)"):
        GenericRewardWeights(crash=-1.0)
    with pytest.raises(ConfigError, match=r"needs an hwp scenario env"):
        GenericReward(gym.make("CartPole-v1"))


def test_the_wrapper_is_the_reward_terms_of_one_copy_on_the_info_dict():
    profile = table2_profiles()[1]
    batch = hwp_env.make_batched(2, config=SHORT, seed=4)
    batch.reset()
    core = batch.core
    terms = RewardTerms(2, "personalized", profile, make_config(SHORT))
    terms.reset(np.arange(2), core.info_arrays())
    env = PersonalizedReward(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), profile)
    env.reset(seed=5)
    rows = np.ones(2, dtype=bool)
    actions = np.random.default_rng(0).normal(0.0, 0.3, (400, 2, 2)).astype(np.float32)
    for t in range(400):
        core.step(actions[t], rows=rows)
        reward, _ = terms.step(core.info_arrays(), rows)
        _, single, _, _, info = env.step(actions[t, 1])
        assert single == reward[1], t  # copy 1 was seeded 5, bit for bit
        assert info["preferred_lateral_offset_m"] == terms.preferred_offset_m[1]
    arrays = info_arrays_of_one(info)
    assert terms.episode_terms(1, core.info_arrays()) == env.terms.episode_terms(0, arrays)


def test_info_arrays_of_one_give_nan_for_none_and_bool_flags():
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    _, info = env.reset(seed=0)
    info = dict(info, leader_speed_mps=None, collision=True)
    arrays = info_arrays_of_one(info)
    assert np.isnan(arrays["leader_speed_mps"]).all() and arrays["leader_speed_mps"].shape == (1,)
    assert arrays["collision"].dtype == bool and arrays["collision"][0]
    assert arrays["ego_speed_mps"][0] == info["ego_speed_mps"]


def test_reward_terms_refuse_an_unknown_reward_and_a_missing_profile():
    with pytest.raises(ConfigError, match=r"reward = 'dense' must be one of \('generic', 'personalized'\)"):
        RewardTerms(2, "dense", None, make_config(SHORT))
    with pytest.raises(ConfigError, match=r"reward 'personalized' needs a driver profile"):
        RewardTerms(2, "personalized", None, make_config(SHORT))
