"""The ``hwp`` command line: dispatch, error handling, and the commands of the scenario issue."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.bench import bench_env
from experiments.cli import main


def test_render_writes_a_gif_with_the_leader_highlighted(tmp_path):
    import imageio.v2 as imageio

    path = tmp_path / "episode.gif"
    assert main(["render", "--out", str(path), "--start-s", "4", "--seconds", "1", "--fps", "5"]) == 0
    frames = imageio.mimread(path)
    assert len(frames) == 5
    frame = np.asarray(frames[0])[..., :3]
    orange = (np.abs(frame.astype(int) - [255, 120, 0]).sum(axis=-1) < 30).sum()
    assert orange > 30


def test_user_errors_print_one_line_and_exit_2(tmp_path, capsys):
    assert main(["render", "--out", str(tmp_path / "episode.png")]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"hwp render: error: --out {tmp_path / 'episode.png'} must end in .gif"]
    # A missing folder is created, as by every other command.
    assert main(["render", "--out", str(tmp_path / "missing" / "a.gif"), "--start-s", "1", "--seconds", "0.4"]) == 0
    assert (tmp_path / "missing" / "a.gif").is_file()


def test_bench_env_pairs_each_env_with_its_own_rate_and_takes_medians(monkeypatch):
    """A fake clock per env (no timing): hwp rounds 900, 1000, 1100 steps/s, stock 9, 10, 30."""
    import experiments.bench as bench

    rates = {"hwp": iter([900.0, 1000.0, 1100.0] * 2), "stock": iter([9.0, 10.0, 30.0] * 2)}

    def fake(env, action, seconds, seed):
        return next(rates["hwp" if env.unwrapped.spec.id.startswith("hwp/") else "stock"])

    monkeypatch.setattr(bench, "steps_per_second", fake)
    lines = []
    results = bench_env(rounds=3, seconds=0.01, out=lines.append)
    assert set(results) == {"default", "sparse"}
    assert results["sparse"]["vehicles"] == 4 and results["default"]["vehicles"] == 22
    for r in results.values():
        assert (r["hwp_steps_per_s"], r["stock_steps_per_s"], r["ratio"]) == (1000.0, 10.0, 100.0)
    assert len(lines) == 2 and "ratio  100.0" in lines[0]


def test_bench_batched_reports_single_and_batched_frames_side_by_side(monkeypatch):
    """Fake clocks (no timing): single 1000, 2000, 1000 frames/s; N copies N * 500 per round."""
    import experiments.bench as bench

    single = iter([1000.0, 2000.0, 1000.0])
    monkeypatch.setattr(bench, "steps_per_second", lambda env, action, seconds, seed: next(single))
    monkeypatch.setattr(bench, "batched_frames_per_second", lambda venv, action, seconds: venv.num_envs * 500.0)
    lines = []
    results = bench.bench_batched((1, 4), rounds=3, seconds=0.01, config={"stage_speeds_kmh": (90.0,)},
                                  out=lines.append)
    assert results["single_frames_per_s"] == 1000.0
    assert results["batched"][4] == {"frames_per_s": 2000.0, "ratio": 2.0}  # median of 2, 1, 2
    assert results["batched"][1]["ratio"] == 0.5
    assert lines[-1].split() == ["N", "=", "4", "2000", "2.0"]


def test_bench_training_pairs_each_row_with_its_own_baseline_round(monkeypatch):
    """Fake rates (no timing): per-env rows 100, 200, 100 per round; batched rows n * 50, residual n * 10."""
    import experiments.bench as bench

    rounds = {}

    def fake(venv, seconds):
        residual = getattr(venv, "base", None) is not None or "ResidualAction" in repr(getattr(venv, "envs", [""])[0])
        if venv.__class__.__name__ == "DummyVecEnv":
            rounds[residual] = rounds.get(residual, 0) + 1
            return [100.0, 200.0, 100.0][rounds[residual] - 1]
        return venv.num_envs * (10.0 if residual else 50.0)

    monkeypatch.setattr(bench, "_decisions_per_second", fake)
    monkeypatch.setattr(bench, "TRAINING_ENVS", (("per-env", "dummy", 2, False), ("batched", "batched", 4, False),
                                                  ("x", "batched", 2, False), ("y", "batched", 2, False),
                                                  ("residual per-env", "dummy", 2, True),
                                                  ("residual batched", "batched", 4, True)))
    lines = []
    results = bench.bench_training(rounds=3, seconds=0.01, out=lines.append)
    assert results["per-env"] == {"decisions_per_s": 100.0, "ratio": 1.0}
    assert results["batched"] == {"decisions_per_s": 200.0, "ratio": 2.0}  # median of 2, 1, 2
    assert results["residual batched"] == {"decisions_per_s": 40.0, "ratio": 0.4}  # median of 0.4, 0.2, 0.4
    assert lines[-1].split() == ["residual", "batched", "40", "0.4"]


def test_batched_frames_per_second_counts_every_copy_and_frame():
    import hwp_env
    from experiments.bench import batched_frames_per_second

    venv = hwp_env.make_batched(3, config={"stage_speeds_kmh": (90.0,), "policy_frequency_hz": 10})
    assert batched_frames_per_second(venv, np.zeros(2, np.float32), 0.05) > 0
    assert venv.core.steps[0] % 5 == 0 and venv.core.steps[0] >= 50  # 10 steps of 5 frames at least
