"""Smoke training (PPO and SAC x control and reference), reload, resume, and the train/eval input path."""

from __future__ import annotations

import json
from dataclasses import asdict, fields

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import table2_profiles
from experiments.cli import main
from experiments.rl.envs import AgentFeatures, DecisionWrapper, make_agent_env
from experiments.rl.policy import RLPolicy
from experiments.rl.train import TrainArgs, read_learning_curve, train
from hwp_env.config import make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS

SHORT = {"stage_speeds_kmh": (90.0, 120.0), "settle_s": 5.0, "offset_hold_s": 1.0,
         "offset_pause_s": 3.0, "leaderless_s": 4.0}
#: Tiny networks and rollouts: every smoke run trains exactly 256 agent steps.
TINY = dict(timesteps=256, n_steps=64, batch_size=64, n_epochs=1, net_arch=(16,), learning_starts=64,
            sac_batch_size=32, buffer_size=1000, scenario=SHORT, progress_bar=False, checkpoint_every=128)


def rollout_actions(policy, config, seed=0, steps=120):
    env = gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=config.to_dict())
    obs, _ = env.reset(seed=seed)
    actions = []
    for k in range(steps):
        action, _ = policy.predict(obs, episode_start=k == 0)
        actions.append(action)
        obs, *_ = env.step(action)
    return np.array(actions)


@pytest.mark.parametrize("action_mode", ["control", "reference"])
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_smoke_training_saves_everything_and_reloads_with_identical_actions(tmp_path, algo, action_mode):
    args = TrainArgs(out=str(tmp_path / "run"), algo=algo, action_mode=action_mode, **TINY)
    result = train(args)
    out = tmp_path / "run"
    assert result.timesteps == 256
    for name in ("model.zip", "vecnormalize.pkl", "hyperparameters.json", "scenario_config.json",
                 "profile.json", "progress.csv", "training_summary.json", "checkpoints/latest.json"):
        assert (out / name).is_file(), name
    params = json.loads((out / "hyperparameters.json").read_text())
    assert {f.name for f in fields(TrainArgs)} <= set(params)
    assert params["algo_kwargs"]["gamma"] == 0.99 and params["reward_weights"]["crash"] == 100.0
    config = make_config(SHORT, action_mode=action_mode)
    assert json.loads((out / "scenario_config.json").read_text()) == config.to_dict()
    live = RLPolicy(result.model, result.model.get_vec_normalize_env(), config, decision_hz=10, history_len=20)
    loaded = RLPolicy.load(out)
    assert loaded.scenario == config and loaded.profile.driver_id == "1"
    expected = rollout_actions(live, config)
    np.testing.assert_array_equal(rollout_actions(loaded, config), expected)
    assert np.all(expected[1:5] == expected[0])  # the action is held between decisions


def test_resume_continues_from_the_latest_checkpoint(tmp_path):
    out = tmp_path / "run"
    first = train(TrainArgs(out=str(out), algo="sac", **dict(TINY, timesteps=128)))
    assert first.timesteps == 128
    with pytest.raises(ConfigError, match=r"already holds a run; use --resume"):
        train(TrainArgs(out=str(out), algo="sac", **TINY))
    with pytest.raises(ConfigError, match=r"--resume: reward = 'generic' differs from the run's 'personalized'"):
        train(TrainArgs(out=str(out), algo="sac", reward="generic", resume=True, **TINY))
    resumed = train(TrainArgs(out=str(out), algo="sac", resume=True, **TINY))
    assert resumed.timesteps == 256 and resumed.steps_this_run == 128
    assert resumed.model.replay_buffer.size() == 256  # the buffer came back with the checkpoint
    curve = read_learning_curve(out)  # both parts of the run's log
    assert (out / "progress-part1.csv").is_file()
    assert curve["time/total_timesteps"].max() >= 128
    assert json.loads((out / "checkpoints" / "latest.json").read_text())["timesteps"] == 256


def test_resume_without_a_checkpoint_and_bad_arguments_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"algo = 'dqn' must be one of \('ppo', 'sac'\)"):
        train(TrainArgs(out=str(tmp_path), algo="dqn"))
    with pytest.raises(ConfigError, match=r"batch_size = 100 must divide n_steps \* n_envs = 64"):
        train(TrainArgs(out=str(tmp_path), **dict(TINY, batch_size=100)))
    (tmp_path / "hyperparameters.json").write_text(json.dumps(asdict(TrainArgs(out="x", **TINY))))
    with pytest.raises(ConfigError, match=r"--resume: no checkpoint in"):
        train(TrainArgs(out=str(tmp_path), resume=True, **TINY))
    with pytest.raises(ConfigError, match=r"decision_hz = 7 must be a positive integer dividing"):
        make_agent_env(SHORT, reward="generic", profile=None, decision_hz=7, history_len=0)
    with pytest.raises(ConfigError, match=r"vec_env = 'dummy': dagger rolls out on the batched simulator only; "
                                          r"drop --vec-env or pass --vec-env batched"):
        train(TrainArgs.for_method("dagger", str(tmp_path), demos="d", vec_env="dummy"))
    with pytest.raises(ConfigError, match=r"n_envs = 0 is out of range \[1, inf\)"):
        train(TrainArgs.for_method("dagger", str(tmp_path), demos="d", n_envs=0))


def test_agent_features_shift_the_settled_leader_offset_history():
    features = AgentFeatures(3)
    obs = np.zeros(18, dtype=np.float32)
    obs[OBS.leader_present] = obs[OBS.leader_settled] = 1.0
    obs[OBS.leader_gap_m], obs[OBS.ego_speed_mps] = 50.0, 25.0
    inputs = []
    for offset in (0.1, 0.2, 0.3):
        obs[OBS.leader_lateral_offset_m] = offset
        inputs.append(features(obs))
    features.record_action(np.array([2.0, -0.5]))
    assert inputs[0][18] == pytest.approx(2.0)  # the time headway, 50 m at 25 m/s
    np.testing.assert_allclose(inputs[2][19:22], [0.2, 0.1, 0.0], atol=1e-7)
    np.testing.assert_allclose(features(obs)[-2:], [1.0, -0.5])  # the clipped previous action
    assert features.space.shape == (24,)


class _Scripted:
    """A stand-in model: a fixed function of the agent's input (observation_space unchecked)."""

    def predict(self, inputs, deterministic=True):
        return np.tanh(inputs[:, [OBS.leader_gap_m, OBS.ego_lateral_offset_m]] * [0.01, 3.0]
                       + inputs[:, 19:20] - 0.1), None


def test_training_wrapper_and_evaluation_policy_see_the_same_inputs_and_apply_the_same_actions():
    profile = table2_profiles()[1]
    config = make_config(SHORT, action_mode="reference")
    env = make_agent_env(config, reward="personalized", profile=profile, decision_hz=10, history_len=20)
    assert isinstance(env, DecisionWrapper)
    model = _Scripted()
    inputs, _ = env.reset(seed=3)
    train_path = []
    for _ in range(40):
        action, _ = model.predict(inputs[None])
        train_path.append(action[0])
        inputs, *_ = env.step(action[0])
    policy = RLPolicy(model, None, config, decision_hz=10, history_len=20)
    eval_path = rollout_actions(policy, config, seed=3, steps=200)[::5]
    np.testing.assert_allclose(eval_path, np.array(train_path, dtype=np.float32), atol=1e-7)


def test_cli_registers_train(capsys):
    assert main(["train", "--method", "dqn", "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hwp train: error: argument --method: invalid choice: 'dqn'")


@pytest.mark.parametrize("algo, hint", [("ppo", "--method ppo"), ("sac", "--method sac"),
                                        ("dqn", "--method with one of bc, dagger, ppo, sac, residual-ppo")])
def test_the_old_algo_selector_is_refused_naming_its_replacement(tmp_path, capsys, algo, hint):
    assert main(["train", "--algo", algo, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hwp train: error: --algo was replaced by --method; use {hint}"]
    assert not (tmp_path / "run").exists()
