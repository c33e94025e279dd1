from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import gymnasium as gym

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.studies.manual import (
    driver_log_paths,
    manual_units,
    SCRIPT_KEYS,
    replicate_drive,
    run_manual_experiment,
    session_script,
    session_seeds,
)
from experiments.studies import manual
from experiments.studies.population import human_driver, human_model_of, make_population
from hwp_env.errors import ConfigError
from hwp_env.io import OutputError, check_output
from hwp_env.logs import GAZE_SCHEMA, load_episode, load_table

#: Short episodes: 20 s of free driving; one 90 km/h stage with two offsets and a short settle.
CONFIGS = {"free": {"duration_s": 20.0},
           "following": {"stage_speeds_kmh": [90.0], "offset_magnitudes_m": [0.3, 0.6], "settle_s": 10.0}}
POPULATION = "random:2"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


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
    with pytest.raises(ConfigError, match=r"unknown scenario in scenario_configs 'city'; valid: free, following"):
        run_manual_experiment(out, POPULATION, scenario_configs={"city": {}})
    with pytest.raises(ConfigError, match=r"unknown scenario config key 'duration'; did you mean 'duration_s'"):
        run_manual_experiment(out, POPULATION, scenario_configs={"free": {"duration": 5}})


#: SHA-256 of the gaze logs of the reference run (random:2, seed 3, CONFIGS) at a6ea20f,
#: before noise levels existed (the Eq. 5 drivers had the sizes of today's ``noise="low"``).
LOW_NOISE_LOG_SHA256 = {
    "logs/driver-0/following.gaze.parquet": "27ff2235ccfb5e643de9dd8af4b8f1df0582f48ff8749a78ad08660158874fea",
    "logs/driver-0/free.gaze.parquet": "fbc46ab83c358e4e789bf73a2f1f8993f0e0cdb2f2bac456034327b64a5774ce",
    "logs/driver-1/following.gaze.parquet": "f1d5c79120596162101330ea8f51bfc8582f707dfaf88af613919a148890adcb",
    "logs/driver-1/free.gaze.parquet": "178bcdf7679355e8e8cc4e6d10472b811362f171f89121683ec9e5b6a21da2cb",
}
#: SHA-256 of the CSV of each episode log's data table of that run at a6ea20f (the episode
#: files' metadata has gained the per-case script keys since, their tables have not).
LOW_NOISE_TABLE_SHA256 = {
    "logs/driver-0/free.parquet": "8714df9c0a9af615f0d676f3ac98593145f17e5461ab6ad22380db6da5a9751d",
    "logs/driver-0/following.parquet": "5b607fe8adac6afb904972e9e2434223f427ceb881fcf56e688593966b1ade44",
    "logs/driver-1/free.parquet": "a10547089b2a61eb4bb840f492f8d106628e9cedc1eaab6b2a6af22ff0d0e0f7",
    "logs/driver-1/following.parquet": "3a4b329f89ef304621ae91c2c29ced209f433102fc626cb9c2613cdd4ad0e217",
}


def test_noise_level_is_in_the_truth_and_the_manifest(reference, tmp_path, capsys) -> None:
    manifest = json.loads((reference / "manifest.json").read_text())
    assert manifest["run"]["noise"] == "literature"
    assert {p.extra["truth"]["noise"] for p in load_profiles(reference / "truth.json")} == {"literature"}
    low = tmp_path / "low"
    run_manual_experiment(low, POPULATION, seed=3, noise="low", progress=False, scenario_configs=CONFIGS)
    assert json.loads((low / "manifest.json").read_text())["run"]["noise"] == "low"
    assert load_profiles(low / "truth.json") == make_population(POPULATION, 3, noise="low")
    # --noise low drives the Eq. 5 drivers exactly as before the option existed.
    snapshot = _snapshot(low)
    assert {name: hashlib.sha256(snapshot[name]).hexdigest() for name in LOW_NOISE_LOG_SHA256} == LOW_NOISE_LOG_SHA256
    tables = {name: hashlib.sha256(load_episode(low / name).data.to_csv(index=False).encode()).hexdigest()
              for name in LOW_NOISE_TABLE_SHA256}
    assert tables == LOW_NOISE_TABLE_SHA256
    assert _snapshot(reference)["logs/driver-0/free.parquet"] != snapshot["logs/driver-0/free.parquet"]
    # A rerun into the same folder at another level is refused as changed inputs.
    with pytest.raises(ConfigError, match=r"truth.json holds another population; rerun with the same --population, "
                                          r"--seed, --human-model and --noise to resume"):
        run_manual_experiment(low, POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    with pytest.raises(ConfigError, match=r"^unknown noise level 'none'; use one of literature, low$"):
        run_manual_experiment(tmp_path / "x", POPULATION, noise="none")
    assert main(["manual", "--noise", "none", "--out", str(tmp_path / "y")]) == 2
    assert "argument --noise: invalid choice: 'none'" in capsys.readouterr().err


def test_cli(tmp_path, capsys) -> None:
    assert main(["manual", "--population", "random:x", "--out", str(tmp_path / "x")]) == 2
    assert "hwp manual: error: unknown population 'random:x'" in capsys.readouterr().err
    out = tmp_path / "cli"
    assert main(["manual", "--population", "random:1", "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert "1 driver, 2 episodes run, 0 already complete" in capsys.readouterr().out
    assert main(["manual", "--population", "random:1", "--seed", "1", "--out", str(out), "--no-progress"]) == 0
    assert "0 episodes run, 2 already complete" in capsys.readouterr().out
    assert len(load_episode(driver_log_paths(out, "0")["following"]).metadata["cases"]) == 20


# -- human models, sessions, replicate_drive -------------------------------------------------

def _frames_equal(a, b) -> bool:
    return a.data.equals(b.data)


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sessions")
    report = run_manual_experiment(out, POPULATION, seed=3, human_model="mixed", sessions=2, progress=False,
                                   scenario_configs=CONFIGS)
    assert report.ok and set(report.sessions) == {"a", "b"}
    assert all(len(r.run.executed) == 4 for r in report.sessions.values())
    return out


def _following_logs(folder: Path, driver_id: str):
    return load_episode(driver_log_paths(folder, driver_id)["following"])


def test_sessions_share_truth_with_independent_seeds(sessions) -> None:
    a, b = sessions / "session-a", sessions / "session-b"
    assert not (sessions / "truth.json").exists()
    assert (a / "truth.json").read_bytes() == (b / "truth.json").read_bytes()
    truth = load_profiles(a / "truth.json")
    assert truth == make_population(POPULATION, 3, "mixed")
    for name, folder in (("a", a), ("b", b)):
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["run"]["session"] == name and manifest["run"]["sessions"] == 2
        assert manifest["run"]["human_model"] == "mixed"
    for profile in truth:
        for scenario in ("free", "following"):
            logs = [load_episode(driver_log_paths(folder, profile.driver_id)[scenario]) for folder in (a, b)]
            gazes = [load_table(driver_log_paths(folder, profile.driver_id)[f"{scenario}_gaze"], GAZE_SCHEMA)
                     for folder in (a, b)]
            assert logs[0].metadata["seed"] != logs[1].metadata["seed"]
            for log, gaze, name in zip(logs, gazes, "ab"):
                assert log.metadata["session"] == gaze.metadata["session"] == name
                assert log.metadata["human_model"] == gaze.metadata["human_model"] == human_model_of(profile)
            # Different traffic, wander, perception noise and gaze.
            assert not np.array_equal(logs[0].data.ego_lateral_offset_m[:500], logs[1].data.ego_lateral_offset_m[:500])
            assert not np.array_equal(gazes[0].data.aoi, gazes[1].data.aoi)
        free = [load_episode(driver_log_paths(folder, profile.driver_id)["free"]) for folder in (a, b)]
        assert free[0].metadata["config"] == free[1].metadata["config"]


def test_session_b_drives_its_own_leader_script(sessions) -> None:
    a, b = sessions / "session-a", sessions / "session-b"
    script = session_script(CONFIGS["following"], 3, 1)
    assert script == session_script(CONFIGS["following"], 3, 1) != session_script(CONFIGS["following"], 4, 1)
    assert script != session_script(CONFIGS["following"], 3, 2)
    assert set(script) == set(SCRIPT_KEYS) and len(script["offset_signs"]) == 2
    assert json.loads((b / "manifest.json").read_text())["run"]["leader_script"] == script
    assert not {"leader_script", "same_script"} & set(json.loads((a / "manifest.json").read_text())["run"])
    for profile in load_profiles(a / "truth.json"):
        logs = [_following_logs(folder, profile.driver_id) for folder in (a, b)]
        config_a, config_b = (log.metadata["config"] for log in logs)
        assert {k for k in config_a if config_a[k] != config_b[k]} == set(SCRIPT_KEYS)
        assert {k: config_b[k] for k in SCRIPT_KEYS} == script
        assert config_a["offset_signs"] == config_a["offset_holds_s"] == []
        assert [c["hold_s"] for c in logs[0].metadata["cases"]] == [3.0, 3.0]
        assert [(c["magnitude_m"], c["direction"], c["hold_s"]) for c in logs[1].metadata["cases"]] == \
            list(zip(script["offset_magnitudes_m"], script["offset_signs"], script["offset_holds_s"]))
        # The leader moves otherwise: each case's plateau at sign * magnitude for hold_s.
        data = logs[1].data
        for case in logs[1].metadata["cases"]:
            t = data.time_s.to_numpy()
            plateau = (t > case["start_s"] + 2.0 + 0.05) & (t < case["start_s"] + 2.0 + case["hold_s"] - 0.05)
            np.testing.assert_allclose(data.leader_offset_reference_m[plateau], case["direction"] * case["magnitude_m"],
                                       atol=1e-6)
        n = min(len(log.data) for log in logs)
        assert not np.array_equal(logs[0].data.leader_offset_reference_m[:n], data.leader_offset_reference_m[:n])


@pytest.fixture(scope="module")
def same_script(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("same-script")
    report = run_manual_experiment(out, POPULATION, seed=3, human_model="mixed", sessions=2, same_script=True,
                                   progress=False, scenario_configs=CONFIGS)
    assert report.ok
    return out


def test_same_script_drives_every_session_on_session_a_s_script(sessions, same_script) -> None:
    a, b = same_script / "session-a", same_script / "session-b"
    for folder in (a, b):
        run = json.loads((folder / "manifest.json").read_text())["run"]
        assert run["same_script"] is True and "leader_script" not in run
    # Session a is the same drive with or without --same-script; only its manifest differs.
    assert _tables(a) == _tables(sessions / "session-a")
    for profile in load_profiles(a / "truth.json"):
        logs = [_following_logs(folder, profile.driver_id) for folder in (a, b)]
        assert logs[0].metadata["config"] == logs[1].metadata["config"]
        assert logs[0].metadata["cases"] == logs[1].metadata["cases"]
        assert logs[0].metadata["seed"] != logs[1].metadata["seed"]
        n = min(len(log.data) for log in logs)
        np.testing.assert_array_equal(logs[0].data.leader_offset_reference_m[:n],
                                      logs[1].data.leader_offset_reference_m[:n])
        # Session b's drive (seeds, noise) is the drawn-script run's, on the other script.
        drawn = _following_logs(sessions / "session-b", profile.driver_id)
        assert drawn.metadata["seed"] == logs[1].metadata["seed"]


def test_a_rerun_with_or_without_same_script_is_refused(sessions, same_script, tmp_path) -> None:
    for folder, flag in ((sessions, True), (same_script, False)):
        out = tmp_path / folder.name
        shutil.copytree(folder, out)
        was, now = ("unset", "True") if flag else ("True", "unset")
        with pytest.raises(ConfigError, match=rf"session-a holds another run \(manifest.json: same_script {was} "
                                              rf"there, {now} now\)"):
            run_manual_experiment(out, POPULATION, seed=3, human_model="mixed", sessions=2, same_script=flag,
                                  progress=False, scenario_configs=CONFIGS)
        assert _snapshot(out) == _snapshot(folder)
    with pytest.raises(ConfigError, match=r"same_script = 1 must be True or False"):
        run_manual_experiment(tmp_path / "x", POPULATION, sessions=2, same_script=1)
    with pytest.raises(ConfigError, match=r"session = 0 must be an integer in \[1, 25\] \(session a keeps the run's "
                                          r"script\)"):
        session_script({}, 3, 0)


def test_sessions_are_the_same_bytes_with_two_workers_and_resume(sessions, tmp_path) -> None:
    run_manual_experiment(tmp_path / "parallel", POPULATION, seed=3, human_model="mixed", sessions=2, workers=2,
                          progress=False, scenario_configs=CONFIGS)
    assert _snapshot(tmp_path / "parallel") == _snapshot(sessions)
    out = tmp_path / "killed"
    shutil.copytree(sessions, out)
    driver_log_paths(out / "session-b", "1")["following"].write_bytes(b"truncated")
    report = run_manual_experiment(out, POPULATION, seed=3, human_model="mixed", sessions=2, progress=False,
                                   scenario_configs=CONFIGS)
    assert report.sessions["a"].run.executed == [] and report.sessions["b"].run.executed == ["1/following/human/3"]
    assert _snapshot(out) == _snapshot(sessions)


def test_session_a_drives_on_the_single_session_seeds(sessions, tmp_path) -> None:
    run_manual_experiment(tmp_path / "single", POPULATION, seed=3, human_model="mixed", progress=False,
                          scenario_configs=CONFIGS)
    for scenario in ("free", "following"):
        single = load_episode(driver_log_paths(tmp_path / "single", "0")[scenario])
        a = load_episode(driver_log_paths(sessions / "session-a", "0")[scenario])
        assert single.metadata["seed"] == a.metadata["seed"] and _frames_equal(single, a)
        assert "session" not in single.metadata and single.metadata["human_model"] == a.metadata["human_model"]


def test_the_default_run_writes_no_model_or_session_keys(reference) -> None:
    for scenario in ("free", "following"):
        paths = driver_log_paths(reference, "0")
        assert set(load_episode(paths[scenario]).metadata) >= {"driver_id", "scenario"}
        assert not {"human_model", "session"} & set(load_episode(paths[scenario]).metadata)
        assert not {"human_model", "session"} & set(load_table(paths[f"{scenario}_gaze"], GAZE_SCHEMA).metadata)
    assert "human_model" not in json.loads((reference / "manifest.json").read_text())["run"]


def test_the_logged_gaze_is_what_drove_an_intermittent_driver(tmp_path) -> None:
    out = tmp_path / "intermittent"
    run_manual_experiment(out, "random:2", seed=0, human_model="intermittent", progress=False,
                          scenario_configs=CONFIGS)
    profile = next(p for p in load_profiles(out / "truth.json") if p.style == "affected")
    paths = driver_log_paths(out, profile.driver_id)
    episode = load_episode(paths["following"])
    gaze = load_table(paths["following_gaze"], GAZE_SCHEMA)
    unit = next(u for u in manual_units(load_profiles(out / "truth.json"), 0)
                if u.driver_id == profile.driver_id and u.scenario == "following")
    _, driver_seq, _ = session_seeds(unit)
    logged = (gaze.data.time_s.to_numpy(), gaze.data.aoi.to_numpy())
    staring = (logged[0], np.full(logged[1].shape, 1, dtype=np.int16))  # always on the front AOI
    actions = {}
    for name, samples in (("logged", logged), ("staring", staring)):
        env = gym.make("hwp/FollowingDriving-v0", config=episode.metadata["config"])
        driver = human_driver(profile, env.unwrapped.scenario_config, np.random.default_rng(driver_seq),
                              gaze=samples)
        obs, _ = env.reset(seed=episode.metadata["seed"])
        steering = []
        for k in range(len(episode.data) - 1):
            action, _ = driver.predict(obs, episode_start=k == 0)
            steering.append(action[1])
            obs, *_ = env.step(action)
        actions[name] = np.array(steering, dtype=np.float32)
    np.testing.assert_array_equal(actions["logged"], episode.data.action_1.to_numpy()[1:])
    assert not np.array_equal(actions["staring"], actions["logged"])


def test_replicate_drive_reproduces_the_scenario_with_new_noise(sessions, tmp_path) -> None:
    profile = load_profiles(sessions / "session-a" / "truth.json")[1]
    original = load_episode(driver_log_paths(sessions / "session-a", profile.driver_id)["following"])
    path = replicate_drive(profile, original.metadata["config"], original.metadata["seed"], 99,
                           tmp_path / "replica" / "following.parquet")
    replica = load_episode(path)
    gaze = load_table(tmp_path / "replica" / "following.gaze.parquet", GAZE_SCHEMA)
    assert sorted(p.name for p in path.parent.iterdir()) == ["following.gaze.parquet", "following.parquet"]
    assert replica.metadata["seed"] == original.metadata["seed"] and replica.metadata["complete"]
    assert replica.metadata["session"] == "replicate" and replica.metadata["noise_seed"] == 99
    assert replica.metadata["human_model"] == human_model_of(profile)
    assert gaze.metadata["episode_file"] == "following.parquet"
    for column in ("time_s", "leader_lateral_offset_m", "leader_offset_reference_m", "leader_settled",
                   "leader_speed_mps", "stage_index", "case_index"):
        np.testing.assert_array_equal(replica.data[column], original.data[column], err_msg=column)
    assert replica.metadata["cases"] == original.metadata["cases"]
    assert not np.array_equal(replica.data.ego_lateral_offset_m, original.data.ego_lateral_offset_m)
    again = replicate_drive(profile, original.metadata["config"], original.metadata["seed"], 99,
                            tmp_path / "again.parquet")
    assert _frames_equal(load_episode(again), replica)
    with pytest.raises(ConfigError, match=r"noise_seed = -1 must be a non-negative integer"):
        replicate_drive(profile, {}, 0, -1, tmp_path / "x.parquet")
    with pytest.raises(ConfigError, match=r"scenario = 'city' is not one of \('free', 'following'\)"):
        replicate_drive(profile, {}, 0, 1, tmp_path / "x.parquet", scenario="city")


def test_session_and_model_errors(reference, sessions, tmp_path, capsys) -> None:
    with pytest.raises(ConfigError, match=r"holds a multi-session run \(session-a, session-b\); rerun with the "
                                          r"same --sessions"):
        run_manual_experiment(sessions, POPULATION, seed=3, human_model="mixed", progress=False,
                              scenario_configs=CONFIGS)
    three = tmp_path / "three"
    shutil.copytree(sessions, three)
    (three / "session-c").mkdir()
    with pytest.raises(ConfigError, match=r"holds more sessions \(session-a, session-b, session-c\) than "
                                          r"--sessions 2"):
        run_manual_experiment(three, POPULATION, seed=3, human_model="mixed", sessions=2, progress=False,
                              scenario_configs=CONFIGS)
    with pytest.raises(ConfigError, match=r"holds a single-session run \(truth.json, manifest.json, logs\)"):
        run_manual_experiment(reference, POPULATION, seed=3, sessions=2, progress=False, scenario_configs=CONFIGS)
    with pytest.raises(ConfigError, match=r"truth.json holds another population; rerun with the same --population, "
                                          r"--seed, --human-model and --noise"):
        run_manual_experiment(reference, POPULATION, seed=3, human_model="nonlinear", progress=False,
                              scenario_configs=CONFIGS)
    with pytest.raises(ConfigError, match=r"sessions = 0 must be an integer in \[1, 26\]"):
        run_manual_experiment(tmp_path / "x", POPULATION, sessions=0)
    with pytest.raises(ConfigError, match=r"unknown human model 'eq6'"):
        run_manual_experiment(tmp_path / "x", POPULATION, human_model="eq6")
    assert main(["manual", "--human-model", "eq6", "--out", str(tmp_path / "y")]) == 2
    assert "argument --human-model: invalid choice: 'eq6'" in capsys.readouterr().err
    assert main(["manual", "--sessions", "0", "--out", str(tmp_path / "y")]) == 2
    assert "argument --sessions: 0 must be >= 1" in capsys.readouterr().err



def test_cli_with_a_model_and_sessions(tmp_path, capsys) -> None:
    out = tmp_path / "cli-sessions"
    args = ["manual", "--population", "null:1", "--human-model", "two-point", "--sessions", "2", "--seed", "1",
            "--out", str(out), "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "session a: 1 driver, 2 episodes run" in printed and "session b: 1 driver, 2 episodes run" in printed
    truth = load_profiles(out / "session-b" / "truth.json")
    assert truth == make_population("null:1", 1, "two-point") and truth[0].style == "unaffected"
    following_b = load_episode(driver_log_paths(out / "session-b", "0")["following"])
    assert following_b.metadata["session"] == "b"
    assert {k: following_b.metadata["config"][k] for k in SCRIPT_KEYS} == session_script({}, 1, 1)
    assert main(["manual", "--population", "random:x", "--sessions", "2", "--same-script", "--out",
                 str(tmp_path / "x")]) == 2
    assert "hwp manual: error: unknown population 'random:x'" in capsys.readouterr().err


def _tables(folder: Path) -> dict[str, bytes]:
    return {k: v for k, v in _snapshot(folder).items() if k.endswith(".parquet")}


def test_logs_do_not_depend_on_the_chunk_size(reference, tmp_path) -> None:
    run_manual_experiment(tmp_path / "one", POPULATION, seed=3, progress=False, scenario_configs=CONFIGS,
                          chunk_size=1)
    assert _tables(tmp_path / "one") == _tables(reference)
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert manifest["chunk_size"] == 1
    assert json.loads((reference / "manifest.json").read_text())["units"] == manifest["units"]


def test_a_batched_log_is_the_single_env_drive_of_the_same_seeds(reference, tmp_path) -> None:
    """Copy k of the batch is what driving that driver alone in gymnasium.make writes."""
    from experiments.rollout import drive_episode
    from experiments.studies.population import gaze_params
    from controllers.gaze import gaze_sequence
    from hwp_env.recording import EpisodeRecorder

    profile = make_population(POPULATION, 3)[1]
    unit = next(u for u in manual_units([make_population(POPULATION, 3)[0], profile], 3)
                if u.driver_id == profile.driver_id and u.scenario == "following")
    env_seq, driver_seq, gaze_seq = session_seeds(unit)
    env = EpisodeRecorder(gym.make("hwp/FollowingDriving-v0", config=CONFIGS["following"]), tmp_path)
    cfg = env.unwrapped.scenario_config
    steps = int(round(env.unwrapped.episode_duration_s / cfg.policy_dt_s))
    gaze = gaze_sequence(gaze_params(profile), "following", steps * cfg.simulation_dt_s * cfg.frames_per_action,
                         np.random.default_rng(gaze_seq))
    driver = human_driver(profile, cfg, np.random.default_rng(driver_seq), gaze=gaze)
    drive_episode(env, driver, seed=int(env_seq.generate_state(1)[0]))
    env.close()
    alone = load_episode(env.written_paths[0])
    batched = load_episode(driver_log_paths(reference, profile.driver_id)["following"])
    assert alone.data.equals(batched.data)
    assert {k: v for k, v in alone.metadata.items() if k not in ("driver_id", "scenario")} == \
        {k: v for k, v in batched.metadata.items() if k not in ("driver_id", "scenario")}


def test_a_run_killed_before_its_truth_file_resumes(tmp_path, monkeypatch) -> None:
    """truth.json comes after the manifest, so a kill between them leaves a folder hwp manual
    recognises as its own (by the manifest); the rerun writes the truth and drives nothing again."""
    out = tmp_path / "m"

    def killed(profiles, path, **kwargs):
        assert (path.parent / "manifest.json").is_file()  # the manifest is there first
        raise KeyboardInterrupt

    monkeypatch.setattr(manual, "save_profiles", killed)
    with pytest.raises(KeyboardInterrupt):
        run_manual_experiment(out, POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    monkeypatch.undo()
    assert not (out / "truth.json").exists()
    assert check_output(out, kind="folder", resumable=manual.OWN_MANIFESTS) == out
    report = run_manual_experiment(out, POPULATION, seed=3, progress=False, scenario_configs=CONFIGS)
    assert report.run.executed == [] and len(report.run.skipped) == 4
    assert load_profiles(out / "truth.json") == make_population(POPULATION, 3)
    # Killed before the first manifest (a multi-session run's lock in an empty session-a/): nothing to refuse.
    early = tmp_path / "early"
    (early / "session-a").mkdir(parents=True)
    (early / "session-a" / ".hwp.lock").write_text("1\n")
    assert check_output(early, kind="folder", resumable=manual.OWN_MANIFESTS) == early
    # A truth.json alone (what an older hwp killed there left) names no run: refused, in one line.
    older = tmp_path / "older"
    older.mkdir()
    (older / "truth.json").write_text("{}")
    with pytest.raises(OutputError, match=r"holds files and no hwp\.manifest/1 manifest\.json of a 'manual' run or "
                                          r"hwp\.manifest/1 session-a/manifest\.json of a 'manual' run \(e\.g\. "
                                          r"truth\.json\); choose a new or empty folder$"):
        check_output(older, kind="folder", resumable=manual.OWN_MANIFESTS)
