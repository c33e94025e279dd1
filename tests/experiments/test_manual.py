from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.manual import driver_log_paths, run_manual_experiment
from experiments.population import make_population
from hwp_env.errors import ConfigError
from hwp_env.recording import GAZE_SCHEMA, load_episode, load_table

#: Short episodes: 20 s of free driving; one 90 km/h stage with two offsets and a short settle.
CONFIGS = {"free": {"duration_s": 20.0},
           "following": {"stage_speeds_kmh": [90.0], "offset_magnitudes_m": [0.3, 0.6], "settle_s": 10.0}}
POPULATION = "random:2"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    report = run_manual_experiment(out, POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    assert report.run.ok and len(report.run.executed) == 4
    return out


def test_output_folder_layout_and_formats(reference) -> None:
    truth = load_profiles(reference / "truth.json")
    assert truth == make_population(POPULATION, 3)
    manifest = json.loads((reference / "manifest.json").read_text())
    assert [u["status"] for u in manifest["units"]] == ["complete"] * 4
    assert manifest["run"]["population"] == POPULATION and manifest["run"]["seed"] == 3
    for profile in truth:
        paths = driver_log_paths(reference, profile.driver_id)
        assert sorted(p.name for p in paths["free"].parent.iterdir()) == \
            ["following.gaze.parquet", "following.parquet", "free.gaze.parquet", "free.parquet"]
        for scenario in ("free", "following"):
            episode = load_episode(paths[scenario])
            assert episode.metadata["complete"] and episode.metadata["driver_id"] == profile.driver_id
            assert episode.metadata["scenario"] == scenario
            np.testing.assert_allclose(np.diff(episode.data.time_s), 0.02)
            gaze = load_table(paths[f"{scenario}_gaze"], GAZE_SCHEMA)
            assert gaze.metadata["episode_file"] == f"{scenario}.parquet"
            assert gaze.metadata["sample_rate_hz"] == 25.0 and gaze.metadata["driver_id"] == profile.driver_id
            np.testing.assert_allclose(np.diff(gaze.data.time_s), 0.04)
            assert gaze.data.time_s.iloc[-1] == pytest.approx(episode.data.time_s.iloc[-1], abs=0.04)
        assert len(load_episode(paths["free"]).data) == 1001


def test_same_seed_same_bytes_serial_and_parallel(reference, tmp_path) -> None:
    run_manual_experiment(tmp_path / "again", POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    assert _snapshot(tmp_path / "again") == _snapshot(reference)
    run_manual_experiment(tmp_path / "parallel", POPULATION, seed=3, workers=2, progress=False,
                          scenario_configs=CONFIGS)
    assert _snapshot(tmp_path / "parallel") == _snapshot(reference)
    run_manual_experiment(tmp_path / "other", POPULATION, seed=4, progress=False, scenario_configs=CONFIGS)
    assert _snapshot(tmp_path / "other")["logs/driver-0/free.parquet"] != \
        _snapshot(reference)["logs/driver-0/free.parquet"]


def test_resume_after_a_kill_gives_the_uninterrupted_files(reference, tmp_path) -> None:
    out = tmp_path / "killed"
    shutil.copytree(reference, out)
    paths0, paths1 = driver_log_paths(out, "0"), driver_log_paths(out, "1")
    # What a kill can leave behind: a damaged log, a unit with one of its two files, a unit
    # whose files were renamed into place just before the manifest update, a temp folder.
    paths0["following"].write_bytes(paths0["following"].read_bytes()[:5000])
    paths1["free_gaze"].unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["units"][3]["status"] = "pending"
    (out / "manifest.json").write_text(json.dumps(manifest))
    stale = paths1["following"].parent / ".tmp-following-12345"
    stale.mkdir()
    (stale / "following-0000.parquet").write_bytes(b"partial")
    report = run_manual_experiment(out, POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    assert report.run.executed == ["0/following/human/3", "1/free/human/3", "1/following/human/3"]
    assert report.run.skipped == ["0/free/human/3"]
    assert _snapshot(out) == _snapshot(reference)


def test_another_run_into_the_same_folder_is_refused(reference, tmp_path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    with pytest.raises(ConfigError, match=r"truth.json holds another population; rerun with the same"):
        run_manual_experiment(out, "random:3", seed=3, progress=False, scenario_configs=CONFIGS)
    with pytest.raises(ConfigError, match=r"holds another run"):
        run_manual_experiment(out, POPULATION, seed=3, progress=False, scenario_configs={"free": {"duration_s": 5}})
    with pytest.raises(ConfigError, match=r"scenario_configs key 'city' is not a scenario"):
        run_manual_experiment(out, POPULATION, scenario_configs={"city": {}})
    with pytest.raises(ConfigError, match=r"unknown scenario config key 'duration'; did you mean 'duration_s'"):
        run_manual_experiment(out, POPULATION, scenario_configs={"free": {"duration": 5}})


def test_cli(tmp_path, capsys) -> None:
    assert main(["manual", "--population", "random:x", "--out", str(tmp_path / "x")]) == 2
    assert "hwp manual: error: unknown population 'random:x'" in capsys.readouterr().err
    out = tmp_path / "cli"
    assert main(["manual", "--population", "random:1", "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert "1 drivers, 2 episodes run, 0 already complete" in capsys.readouterr().out
    assert main(["manual", "--population", "random:1", "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert "0 episodes run, 2 already complete" in capsys.readouterr().out
    assert len(load_episode(driver_log_paths(out, "0")["following"]).metadata["cases"]) == 20
