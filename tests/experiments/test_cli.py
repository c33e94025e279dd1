"""The ``hwp`` command line: dispatch, error handling, and the commands of the scenario issue."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.bench import bench_env
from experiments.cli import main
from hwp_env.recording import load_episode


def test_reproduce_writes_log_figure_and_report(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path / "out"), "--seed", "1"]) == 0
    out = tmp_path / "out"
    log = load_episode(out / "logs" / "episode-0000.parquet")
    assert log.metadata["complete"] and log.metadata["seed"] == 1
    assert not log.data["collision"].any()
    assert (out / "trajectory.png").stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "collisions: 0" in report
    rows = [line.split("|") for line in report.splitlines() if line.startswith("| 3 | 120 |")]
    assert len(rows) == 1 and float(rows[0][3]) == pytest.approx(1.8, abs=0.05)  # default headway
    # A rerun replaces the results instead of failing on the existing logs.
    assert main(["reproduce", "--out", str(out), "--seed", "2"]) == 0
    assert load_episode(out / "logs" / "episode-0000.parquet").metadata["seed"] == 2
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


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
    assert main(["render", "--out", str(tmp_path / "missing" / "a.gif")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bench_env_prints_both_settings_and_their_ratio():
    lines = []
    results = bench_env(rounds=1, seconds=0.05, out=lines.append)
    assert set(results) == {"default", "sparse"}
    assert results["sparse"]["vehicles"] == 4 and results["default"]["vehicles"] == 22
    assert all(r["ratio"] == pytest.approx(r["hwp_steps_per_s"] / r["stock_steps_per_s"]) for r in results.values())
    assert len(lines) == 2 and "ratio" in lines[0]
