"""The batched simulator: copy k is ``gym.make(...).reset(seed=seed + k)``, bit for bit; the VecEnv contract."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import HighwayPilot
from hwp_env.errors import ConfigError

#: One short stage (12 s, 600 frames: merge, two offsets, exit) with the default traffic.
SHORT = {"stage_speeds_kmh": (100.0,), "offset_magnitudes_m": (0.3, 0.6), "settle_s": 0.5, "ramp_run_s": 0.5,
         "lane_change_s": 1.5, "offset_ramp_s": 0.5, "offset_hold_s": 0.5, "offset_pause_s": 2.0,
         "exit_hold_s": 0.5, "exit_run_s": 0.5}
SEED = 11


def _drive_side_by_side(config, n_envs, steps, env_id=hwp_env.FOLLOWING_DRIVING_ID, noise=0.0, api="sb3",
                        bias=(0.0, 0.0)):
    """Drive ``n_envs`` single envs with the pilot (plus bias and noise) and the batch with the same actions.

    Returns the number of episode ends seen; asserts equality at every step.
    """
    singles = [gym.make(env_id, config=config) for _ in range(n_envs)]
    obs = np.array([env.reset(seed=SEED + k)[0] for k, env in enumerate(singles)])
    scenario = singles[0].unwrapped.scenario_config
    pilots = [HighwayPilot(scenario=scenario) for _ in range(n_envs)]
    batch = hwp_env.make_batched(n_envs, config=config, seed=SEED, env_id=env_id, api=api, infos="full")
    batch_obs = batch.reset() if api == "sb3" else batch.reset()[0]
    np.testing.assert_array_equal(batch_obs, obs)
    rng = np.random.default_rng(0)
    starts = np.ones(n_envs, dtype=bool)
    ends = 0
    for _ in range(steps):
        actions = np.array([pilots[k].predict(obs[k], episode_start=starts[k])[0] for k in range(n_envs)])
        actions = (actions + np.asarray(bias) + noise * rng.standard_normal(actions.shape)).astype(np.float32)
        expected = [env.step(actions[k]) for k, env in enumerate(singles)]
        if api == "sb3":
            batch.step_async(actions)
            batch_obs, rewards, dones, infos = batch.step_wait()
        else:
            batch_obs, rewards, terminated, truncated, vector_info = batch.step(actions)
            dones = terminated | truncated
        for k, (o, r, terminated_k, truncated_k, info) in enumerate(expected):
            assert rewards[k] == (np.float32(r) if api == "sb3" else r)
            assert dones[k] == (terminated_k or truncated_k)
            if api == "sb3":
                got = dict(infos[k])
                final = got.pop("terminal_observation", None)
                assert got.pop("TimeLimit.truncated") == (truncated_k and not terminated_k)
                assert got == info
            else:
                final = vector_info["final_obs"][k] if dones[k] else None
                for key, value in info.items():
                    if key != "case":
                        got = vector_info[key][k]
                        assert np.isnan(got) if value is None else got == value, key
            if terminated_k or truncated_k:
                np.testing.assert_array_equal(final, o)
                o, _ = singles[k].reset()  # no seed: the copy's generator carries on
                ends += 1
            np.testing.assert_array_equal(batch_obs[k], o)
            obs[k] = o
        starts = dones
    return ends


def test_each_copy_equals_the_single_env_over_an_episode_and_its_auto_reset():
    # Default traffic, 50 Hz actions, two copies, through the truncation of the first
    # episode and 100 steps into the second.
    steps = 100 + int(round(hwp_env.make_batched(1, config=SHORT).core.max_steps))
    assert _drive_side_by_side(SHORT, 2, steps) == 2


def test_copies_equal_the_single_env_in_reference_mode_with_collisions_and_frames_per_action():
    # Reference actions at 10 Hz (5 frames per action) and noisy driving in dense 4-lane
    # traffic: copies crash at different times and are reset inside the step.
    config = dict(SHORT, action_mode="reference", policy_frequency_hz=10, traffic_density_veh_per_km=40.0,
                  lanes_count=4)
    assert _drive_side_by_side(config, 3, 400, noise=1.5) >= 3


def test_copies_equal_the_single_env_when_the_ego_drifts_into_the_traffic_lanes():
    # Noisy steering: the ego crosses into the adjacent lanes, where it is an obstacle to
    # the traffic behind it, and collides or leaves the road.
    config = dict(SHORT, traffic_density_veh_per_km=40.0, lanes_count=4)
    assert _drive_side_by_side(config, 2, 500, noise=0.3, bias=(0.0, 0.6)) >= 2


def test_free_driving_and_the_gymnasium_vector_env_match_too():
    config = {"duration_s": 6.0}
    assert _drive_side_by_side(config, 2, 320, env_id=hwp_env.FREE_DRIVING_ID, api="gymnasium") == 2


# --------------------------------------------------------------------------- the VecEnv contract


def test_vec_env_spaces_dtypes_and_step_types():
    from stable_baselines3.common.vec_env import VecEnv

    venv = hwp_env.make_batched(4, config=SHORT, seed=0)
    single = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    assert isinstance(venv, VecEnv) and venv.num_envs == 4
    assert venv.observation_space == single.observation_space
    assert venv.action_space == single.action_space
    obs = venv.reset()
    assert obs.shape == (4, 18) and obs.dtype == np.float32
    assert all(venv.observation_space.contains(o) for o in obs)
    venv.step_async(np.stack([venv.action_space.sample() for _ in range(4)]))
    obs, rewards, dones, infos = venv.step_wait()
    assert obs.dtype == np.float32 and rewards.dtype == np.float32 and dones.dtype == bool
    assert rewards.shape == dones.shape == (4,) and isinstance(infos, list) and len(infos) == 4
    assert all(info == {"TimeLimit.truncated": False} for info in infos)


def test_seed_applies_at_the_next_reset_and_copies_differ():
    a = hwp_env.make_batched(3, config=SHORT, seed=0)
    assert a.seed(5) == [5, 6, 7]
    b = hwp_env.make_batched(3, config=SHORT, seed=5)
    traffic_a, traffic_b = a.reset() is not None and a.core.traffic.x.copy(), b.reset() is not None and b.core.traffic.x
    np.testing.assert_array_equal(traffic_a, traffic_b)
    assert not np.allclose(traffic_b[0], traffic_b[1])
    single = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT)
    single.reset(seed=6)
    np.testing.assert_array_equal(single.unwrapped._traffic.x, traffic_b[1])


def test_get_attr_set_attr_env_method_and_is_wrapped():
    venv = hwp_env.make_batched(3, config=SHORT, seed=0)
    venv.reset()
    assert venv.get_attr("render_mode") == [None, None, None]
    assert venv.get_attr("scenario_config", indices=[0])[0] == hwp_env.make_config(SHORT)
    assert len(venv.get_attr("cases")[0]) == 2
    rng = np.random.default_rng(1)
    venv.set_attr("np_random", rng, indices=2)
    assert venv.get_attr("np_random", indices=2)[0] is rng
    with pytest.raises(AttributeError, match="only 'np_random'"):
        venv.set_attr("scenario_config", None)
    info = venv.env_method("info", indices=1)[0]
    assert info["step"] == 0 and info["leader_present"] is True
    assert venv.env_method("traffic_snapshot")[0]["x_m"].shape == (venv.core.traffic.count,)
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False, False]
    assert venv.has_attr("scenario_config") and not venv.has_attr("no_such_attribute")


def test_sb3_trains_on_the_batched_simulator():
    from stable_baselines3 import PPO

    venv = hwp_env.make_batched(8, config=SHORT, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64


@pytest.mark.parametrize("kwargs, message", [
    ({"n_envs": 0}, "n_envs = 0 must be a positive integer"),
    ({"n_envs": 2, "api": "rllib"}, "api = 'rllib' must be one of"),
    ({"n_envs": 2, "env_id": "highway-v0"}, "env_id = 'highway-v0' must be one of"),
    ({"n_envs": 2, "infos": "some"}, "infos = 'some' must be one of"),
    ({"n_envs": 2, "config": {"lane_count": 3}}, "lanes_count"),
])
def test_make_batched_rejects_bad_arguments_with_one_line(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        hwp_env.make_batched(**kwargs)


def test_reset_options_are_rejected():
    venv = hwp_env.make_batched(2, config=SHORT)
    venv.set_options({"config": {"lanes_count": 4}})
    with pytest.raises(ConfigError, match="no reset options"):
        venv.reset()
