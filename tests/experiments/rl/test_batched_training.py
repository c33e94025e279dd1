"""The batched training env: copy k equals make_agent_env reset with seed + k, frame for frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hwp_env
from controllers import table2_profiles
from experiments.rl.batched import BatchedAgentVecEnv
from experiments.rl.envs import make_agent_env, make_features
from hwp_env.config import make_config
from hwp_env.errors import ConfigError

#: One short stage (12 s: merge, two offsets, exit), reference actions, the default traffic.
SHORT = {"stage_speeds_kmh": (100.0,), "offset_magnitudes_m": (0.3, 0.6), "settle_s": 0.5, "ramp_run_s": 0.5,
         "lane_change_s": 1.5, "offset_ramp_s": 0.5, "offset_hold_s": 0.5, "offset_pause_s": 2.0,
         "exit_hold_s": 0.5, "exit_run_s": 0.5, "action_mode": "reference"}
PROFILE = next(p for p in table2_profiles() if p.driver_id == "1")
SEED = 5


def _actions(n: int, steps: int) -> np.ndarray:
    """Noisy actions; copy 0 accelerates hard from decision 20 on, so it hits its leader."""
    actions = np.random.default_rng(0).normal(0.0, 0.4, (steps, n, 2)).astype(np.float32)
    actions[20:, 0, 0] = 1.0
    actions[::7, 1] *= 4.0  # out-of-range actions are clipped the same way in both
    return actions


@pytest.mark.parametrize(("inputs", "reward", "residual"), [
    ("informed", "personalized", None), ("blind", "generic", None), ("informed", "personalized", (0.2, 0.3)),
])
def test_each_copy_equals_make_agent_env_with_its_auto_reset(inputs, reward, residual):
    n, steps = 4, 150  # 60 decisions an episode: two auto-resets each, a crash in copy 0; C1 on arrays
    kwargs = dict(reward=reward, profile=PROFILE, decision_hz=5, history_len=10, inputs=inputs,
                  residual_bound=residual)
    batched = BatchedAgentVecEnv(SHORT, n_envs=n, seed=SEED, **kwargs)
    obs = batched.reset()
    singles = [make_agent_env(SHORT, **kwargs) for _ in range(n)]
    single_obs = [env.reset(seed=SEED + k)[0] for k, env in enumerate(singles)]
    actions = _actions(n, steps)
    ends = {"terminated": 0, "truncated": 0}
    for t in range(steps):
        for k in range(n):
            np.testing.assert_array_equal(obs[k], single_obs[k], err_msg=f"copy {k}, decision {t}")
        batched.step_async(actions[t])
        obs, rewards, dones, infos = batched.step_wait()
        for k, env in enumerate(singles):
            o, r, term, trunc, info = env.step(actions[t, k])
            assert rewards[k] == np.float32(r), (k, t)
            assert dones[k] == (term or trunc), (k, t)
            if term or trunc:
                ends["terminated" if term else "truncated"] += 1
                np.testing.assert_array_equal(infos[k]["terminal_observation"], o)
                assert infos[k]["TimeLimit.truncated"] == (trunc and not term)
                for key, value in info["episode_terms"].items():
                    assert infos[k]["episode_terms"][key] == pytest.approx(value, rel=1e-12, nan_ok=True), key
                o, _ = env.reset()
            single_obs[k] = o
    assert (batched.base is None) == (residual is None) and (residual is None or batched.base._array_state is not None)
    # C1 under a bounded residual keeps its distance: only the free policies crash copy 0
    assert ends["truncated"] >= 4 and (ends["terminated"] >= 1) == (residual is None), ends


def test_staggered_copies_cut_their_first_episode_at_k_over_n():
    n = 4
    env = BatchedAgentVecEnv(SHORT, n_envs=n, seed=0, reward="personalized", profile=PROFILE, decision_hz=5,
                             history_len=10, inputs="informed", stagger=True)
    env.reset()
    length = env.decisions_per_episode
    first_end = {}
    for t in range(2 * length):
        env.step_async(np.zeros((n, 2), dtype=np.float32))
        _, _, dones, infos = env.step_wait()
        for k in np.flatnonzero(dones):
            first_end.setdefault(int(k), t + 1)
            assert infos[k]["TimeLimit.truncated"] is True
    assert first_end == {k: math.floor(length * (k + 1) / n + 0.5) for k in range(n)}


def test_bad_arguments_get_the_agent_envs_one_line_errors():
    with pytest.raises(ConfigError, match="inputs 'informed' need a driver profile"):
        BatchedAgentVecEnv(SHORT, n_envs=2, seed=0, reward="generic", profile=None, decision_hz=5,
                           history_len=0, inputs="informed")
    with pytest.raises(ConfigError, match=r"decision_hz = 7 must be a positive integer dividing"):
        BatchedAgentVecEnv(SHORT, n_envs=2, seed=0, reward="generic", profile=None, decision_hz=7, history_len=0)
    with pytest.raises(ConfigError, match="reward 'personalized' needs a driver profile"):
        BatchedAgentVecEnv(SHORT, n_envs=2, seed=0, reward="personalized", profile=None, decision_hz=5,
                           history_len=0)


def test_features_of_n_copies_step_only_the_given_rows_and_copy_k_equals_a_batch_of_one():
    config = make_config(SHORT)
    batch = hwp_env.make_batched(3, config=config, seed=SEED)
    batch.reset()
    core = batch.core
    many = make_features("informed", 4, PROFILE, config, n=3)
    one = many.copies(1)
    assert type(one) is type(many) and (one.n, one.size) == (1, many.size)
    many.reset()
    rows = np.array([True, False, True])
    for t in range(120):
        obs, *_ = core.step(np.zeros((3, 2), dtype=np.float32))
        if t % 5:
            many.frame(obs, rows)
            one.frame(obs[2])
        else:
            x = many.decide(obs, np.array([0, 2]))
            np.testing.assert_array_equal(x[1], one(obs[2]), err_msg=f"frame {t}")
            assert one.record_action(np.array([2.0, -0.5], np.float32)).shape == (2,)
            many.record_action(np.tile([2.0, -0.5], (3, 1)))
    np.testing.assert_array_equal(many.decide(obs, np.array([1]))[0, 19:25], [0, 0, 0, 0, 1, -0.5])  # no history yet
