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
    assert main(["render", "--out", str(tmp_path / "missing" / "a.gif")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bench_env_prints_both_settings_and_their_ratio():
    lines = []
    results = bench_env(rounds=1, seconds=0.05, out=lines.append)
    assert set(results) == {"default", "sparse"}
    assert results["sparse"]["vehicles"] == 4 and results["default"]["vehicles"] == 22
    assert all(r["ratio"] == pytest.approx(r["hwp_steps_per_s"] / r["stock_steps_per_s"]) for r in results.values())
    assert len(lines) == 2 and "ratio" in lines[0]
