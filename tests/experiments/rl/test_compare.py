"""The comparison: a smoke model and the pilots through one evaluation function."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers import HighwayPilot, comparison_algorithms, table2_profiles
from experiments.cli import main
from experiments.rl.compare import compare, evaluate_policy_on_driver
from experiments.analysis.metrics import run_metrics
from experiments.rl.policy import RLPolicy
from experiments.rl.train import TrainArgs, train
from hwp_env.config import make_config
from hwp_env.errors import ConfigError
from hwp_env.logs import load_episode
from hwp_env.recording import EpisodeRecorder

SHORT = {"stage_speeds_kmh": (90.0, 120.0), "settle_s": 5.0, "offset_hold_s": 1.0,
         "offset_pause_s": 3.0, "leaderless_s": 4.0}


@pytest.fixture(scope="module")
def smoke_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl") / "ppo-smoke"
    train(TrainArgs(out=str(out), algo="ppo", timesteps=256, n_steps=64, batch_size=64, n_epochs=1,
                    net_arch=(16,), scenario=SHORT, progress_bar=False))
    return out


def test_pilot_metrics_through_the_shared_function_equal_a_hand_recorded_run(tmp_path):
    profile = table2_profiles()[1]
    config = make_config(SHORT)
    pilot = HighwayPilot.from_spec(comparison_algorithms(profile)["P"], config)
    (shared,) = evaluate_policy_on_driver(pilot, profile, config, [0])
    env = EpisodeRecorder(gym.make(hwp_env.FOLLOWING_DRIVING_ID, config=SHORT), tmp_path)
    obs, _ = env.reset(seed=0)
    done, start = False, True
    while not done:
        action, _ = pilot.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    env.close()
    log = load_episode(env.written_paths[0])
    by_hand = run_metrics(log.data, log.metadata["cases"], profile.time_headway_s, profile.alpha, profile.tau_s,
                          stage_speeds_kmh=SHORT["stage_speeds_kmh"])
    np.testing.assert_equal(shared.as_dict(), by_hand.as_dict())


def test_model_and_pilots_are_compared_on_identical_seeds_through_one_function(smoke_model, tmp_path):
    report = compare([smoke_model], episodes=1, seed=0, out=tmp_path / "cmp")
    assert [(r["driver"], r["policy"]) for r in report.summary] == [
        ("1", "P"), ("1", "C1"), ("1", "C2"), ("1", "ppo-smoke")]
    for path in (report.table_path, report.figure_path, report.trajectory_path, tmp_path / "cmp/comparison.json"):
        assert path.is_file()
    assert "| 1 | ppo-smoke | 1 |" in report.markdown
    # The model's row is the shared evaluation function on the reloaded model, which is deterministic.
    policy = RLPolicy.load(smoke_model)
    config = make_config(SHORT, action_mode="reference")
    runs = [evaluate_policy_on_driver(policy, table2_profiles()[1], config, [0])[0] for _ in range(2)]
    np.testing.assert_equal(runs[0].as_dict(), runs[1].as_dict())
    row = report.summary[3]
    assert row["preference_distance"] == pytest.approx(runs[0].preference_distance, nan_ok=True)
    p = report.summary[0]
    assert p["collisions"] == 0 and p["lateral_error_m"] < 0.03  # P drives the driver's preference
    assert json.loads((tmp_path / "cmp/comparison.json").read_text())["seeds"] == [0]


def test_a_policy_must_act_in_the_scenarios_action_mode(smoke_model):
    policy = RLPolicy.load(smoke_model)
    with pytest.raises(ConfigError, match=r"needs action_mode = 'reference' but the scenario has 'control'"):
        evaluate_policy_on_driver(policy, table2_profiles()[1], make_config(SHORT), [0], name="m")


def test_compare_errors_and_cli(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"nothing to compare: pass --models DIR... or --drivers ID..."):
        compare([], out=tmp_path)
    with pytest.raises(ConfigError, match=r"unknown driver_id '99'"):
        compare([], drivers=["99"], out=tmp_path, scenario=SHORT)
    code = main(["compare", "--drivers", "0", "--episodes", "1", "--out", str(tmp_path / "cli"),
                 "--scenario", json.dumps(SHORT)])
    assert code == 0
    assert "| 0 | P | 1 | 0 |" in capsys.readouterr().out
    assert np.isfinite(json.loads((tmp_path / "cli/comparison.json").read_text())["rows"][0]["preference_distance"])
