"""Tests of the episode recorder, the Parquet log writer and the validating loader."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hwp_env import logs
from hwp_env.errors import ConfigError, HwpError, LogFormatError
from hwp_env.logs import EPISODE_INFO_KEYS, EPISODE_SCHEMA, Column, TableSchema, load_episode, load_episodes, load_table, SCHEMAS, schema_markdown, write_table
from hwp_env.io import OutputError
from hwp_env.recording import EpisodeRecorder, record_episode_atomically

REPO = Path(__file__).resolve().parents[2]


@dataclasses.dataclass(frozen=True)
class FakeCase:
    index: int
    stage_index: int
    offset_index: int
    start_s: float
    end_s: float
    magnitude_m: float
    direction: int


@dataclasses.dataclass(frozen=True)
class FakeConfig:
    duration_steps: int = 12
    lane_width_m: float = 3.75

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class FakeEnv(gymnasium.Env):
    """Produces the info contract with values drawn from ``np_random`` (so fixed by the seed).

    The leader is absent in the first two rows (its values None), the lateral reference is
    None on odd steps, and the episode is truncated after ``duration_steps`` steps.
    """

    observation_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def __init__(self, duration_steps: int = 12, terminate_at: int | None = None, bare: bool = False) -> None:
        # bare: without the optional SCENARIO_VERSION, scenario_config and cases attributes.
        self.duration_steps = duration_steps
        self.terminate_at = terminate_at
        self.bare = bare
        if not bare:
            self.SCENARIO_VERSION = "fake/3"
            self.scenario_config = FakeConfig(duration_steps=duration_steps)
        self._step = 0

    def _info(self) -> dict[str, Any]:
        r = self.np_random
        leader = self._step >= 2
        in_case = self._step % 5 >= 3

        def leader_value(scale: float) -> float | None:
            return float(scale * r.standard_normal()) if leader else None

        return {
            "step": self._step,
            "time_s": 0.1 * self._step,
            "stage_index": self._step // 6,
            "case_index": self._step // 5 if in_case else -1,
            "offset_index": self._step % 2 if in_case else -1,
            "ego_x_m": 10.0 * self._step + float(r.random()),
            "ego_lateral_offset_m": float(r.normal(0.0, 0.2)),
            "ego_speed_mps": 25.0 + float(r.random()),
            "ego_accel_mps2": float(r.normal()),
            "ego_heading_rad": float(r.normal(0.0, 0.01)),
            "ego_steering_rad": float(r.normal(0.0, 0.01)),
            "ego_lateral_reference_m": None if self._step % 2 else float(r.normal()),
            "leader_present": leader,
            "leader_x_m": leader_value(50.0),
            "leader_lateral_offset_m": leader_value(0.5),
            "leader_lane_position_m": leader_value(0.5),
            "leader_speed_mps": leader_value(3.0),
            "leader_accel_mps2": leader_value(1.0),
            "leader_settled": bool(leader and r.random() < 0.5),
            "leader_offset_reference_m": leader_value(0.5),
            "gap_m": leader_value(30.0),
            "time_headway_s": leader_value(1.5),
            "collision": False,
            "off_road": self._step == 7,
            "safe_boundary_crossed": bool(r.random() < 0.2),
            "not_logged": "extra keys are ignored",
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._step = 0
        if not self.bare:
            self.cases = [FakeCase(0, 0, 1, 0.3, 0.5, 0.4, -1), FakeCase(1, 1, 0, 0.8, 1.0, 0.8, 1)]
        return np.zeros(3, dtype=np.float32), self._info()

    def step(self, action):
        self._step += 1
        info = self._info()
        reward = float(-abs(info["ego_lateral_offset_m"]))
        terminated = self._step == self.terminate_at
        truncated = self._step >= self.duration_steps
        return np.zeros(3, dtype=np.float32), reward, terminated, truncated, info


def actions(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(n, 2)).astype(np.float32)


def run(env: gymnasium.Env, seed: int | None, n_steps: int | None = None) -> list[dict[str, Any]]:
    """Run one episode (or ``n_steps`` steps), returning the info dicts (row 0 = reset)."""
    _, info = env.reset(seed=seed)
    infos = [info]
    for a in actions(n_steps or 10_000):
        _, _, terminated, truncated, info = env.step(a)
        infos.append(info)
        if terminated or truncated or len(infos) - 1 == n_steps:
            break
    return infos


@pytest.fixture
def episode_file(tmp_path: Path) -> Path:
    env = EpisodeRecorder(FakeEnv(), tmp_path / "logs")
    run(env, seed=3)
    env.close()
    return env.written_paths[0]


def rewrite(path: Path, table: pa.Table, metadata: dict[str, Any] | None = None) -> None:
    """Write ``table`` to ``path`` with ``metadata`` as the hwp JSON (for corrupt-file tests)."""
    if metadata is not None:
        table = table.replace_schema_metadata({b"hwp": json.dumps(metadata).encode()})
    pq.write_table(table, path)


# --------------------------------------------------------------------------- schema and docs


def test_schema_holds_info_keys_then_action_and_reward():
    assert EPISODE_SCHEMA.names == EPISODE_INFO_KEYS + ("action_0", "action_1", "reward")
    assert EPISODE_SCHEMA.id == "hwp.episode/1"


def test_docs_contain_the_generated_schema_tables():
    doc = (REPO / "docs" / "log-format.md").read_text(encoding="utf-8")
    for schema in SCHEMAS:
        assert schema_markdown(schema) in doc, (
            f"docs/log-format.md is out of date for {schema.id}; replace its generated blocks "
            "with the output of `python -m hwp_env.logs`"
        )


def test_table_schema_rejects_bad_declarations():
    with pytest.raises(ValueError, match="dtype 'float16'"):
        Column("x_m", "float16", "m", "x")
    with pytest.raises(ValueError, match="duplicate columns"):
        TableSchema("hwp.gaze/1", (Column("x", "bool", "-", "x"), Column("x", "bool", "-", "x")))


def test_second_table_schema_uses_the_same_writer_and_loader(tmp_path: Path):
    gaze = TableSchema(
        "hwp.gaze/1",
        (Column("time_s", "float64", "s", "t"), Column("on_road", "bool", "-", "f")),
    )
    df = pd.DataFrame({"on_road": [True, False], "time_s": [0.0, 0.04]})
    write_table(df, tmp_path / "gaze-0000.parquet", gaze, {"driver": "d1"})
    log = load_table(tmp_path / "gaze-0000.parquet", gaze)
    assert list(log.data.columns) == ["time_s", "on_road"]
    assert log.metadata == {"schema": "hwp.gaze/1", "driver": "d1"}
    with pytest.raises(LogFormatError, match=r"unknown schema id 'hwp\.gaze/1', expected 'hwp\.episode/1'"):
        load_episode(tmp_path / "gaze-0000.parquet")


# --------------------------------------------------------------------------- round trip


def test_round_trip_values_and_dtypes(tmp_path: Path):
    fake = FakeEnv()
    env = EpisodeRecorder(fake, tmp_path)
    infos = run(env, seed=7)
    (log,) = load_episodes(tmp_path)
    data = log.data

    assert list(data.columns) == list(EPISODE_SCHEMA.names)
    assert {c: str(t) for c, t in data.dtypes.items()} == {c.name: c.dtype for c in EPISODE_SCHEMA.columns}
    assert len(data) == len(infos) == fake.duration_steps + 1
    for key in EPISODE_INFO_KEYS:
        expected = [np.nan if info[key] is None else info[key] for info in infos]
        np.testing.assert_array_equal(data[key].to_numpy(), np.array(expected), err_msg=key)
    assert np.isnan(data.loc[0, ["action_0", "action_1", "reward"]].to_numpy(float)).all()
    np.testing.assert_array_equal(data[["action_0", "action_1"]].to_numpy()[1:], actions(len(infos) - 1))
    np.testing.assert_array_equal(
        data["reward"].to_numpy()[1:], [-abs(i["ego_lateral_offset_m"]) for i in infos[1:]]
    )


def test_metadata(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(terminate_at=5), tmp_path, name_prefix="drv", extra_metadata={"driver": "d7"})
    run(env, seed=11)
    log = load_episode(tmp_path / "drv-0000.parquet")
    assert log.metadata == {
        "schema": "hwp.episode/1",
        "scenario_version": "fake/3",
        "env_id": None,
        "seed": 11,
        "config": {"duration_steps": 12, "lane_width_m": 3.75},
        "episode_index": 0,
        "complete": True,
        "terminated": True,
        "truncated": False,
        "n_steps": 5,
        "cases": [dataclasses.asdict(c) for c in env.unwrapped.cases],
        "driver": "d7",
    }


def test_metadata_without_optional_env_attributes(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(duration_steps=3, bare=True), tmp_path)
    run(env, seed=None)
    meta = load_episode(env.written_paths[0]).metadata
    assert (meta["scenario_version"], meta["config"], meta["cases"], meta["seed"]) == ("unknown", {}, [], None)


def test_registered_env_id_and_file_numbering(tmp_path: Path):
    env_id = "recording-test/FakeRecording-v0"
    gymnasium.register(env_id, entry_point=FakeEnv, kwargs={"duration_steps": 4})
    try:
        env = EpisodeRecorder(gymnasium.make(env_id), tmp_path)
    finally:
        del gymnasium.registry[env_id]  # keep the global registry as other tests expect it
    seeds = [1, None, 2]
    for seed in seeds:
        run(env, seed=seed)
    env.close()
    assert [p.name for p in env.written_paths] == [f"episode-000{i}.parquet" for i in range(3)]
    logs = load_episodes(tmp_path)
    assert [log.metadata["env_id"] for log in logs] == [env_id] * 3
    assert [log.metadata["seed"] for log in logs] == seeds
    assert [log.metadata["episode_index"] for log in logs] == [0, 1, 2]


def test_load_episodes_sorts_numbers_naturally(tmp_path: Path, episode_file: Path):
    for index in (10000, 9999, 2):
        (tmp_path / f"episode-{index}.parquet").write_bytes(episode_file.read_bytes())
    assert [log.path.name for log in load_episodes(tmp_path)] == [
        "episode-2.parquet", "episode-9999.parquet", "episode-10000.parquet"
    ]


def test_same_seed_gives_identical_logs(tmp_path: Path):
    paths = []
    for name in ("a", "b"):
        env = EpisodeRecorder(FakeEnv(), tmp_path / name)
        run(env, seed=42)
        paths.append(env.written_paths[0])
    a, b = (load_episode(p) for p in paths)
    pd.testing.assert_frame_equal(a.data, b.data)
    assert a.metadata == b.metadata
    assert paths[0].read_bytes() == paths[1].read_bytes()

    env = EpisodeRecorder(FakeEnv(), tmp_path / "c")
    run(env, seed=43)
    assert not load_episode(env.written_paths[0]).data.equals(a.data)


# --------------------------------------------------------------------------- incomplete episodes


def test_close_mid_episode_writes_incomplete_log(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(), tmp_path)
    run(env, seed=5, n_steps=4)
    assert env.written_paths == []
    env.close()
    log = load_episode(tmp_path / "episode-0000.parquet")
    assert log.metadata["complete"] is False and log.metadata["terminated"] is False
    assert log.metadata["n_steps"] == 4 and len(log.data) == 5


def test_reset_mid_episode_writes_incomplete_log_and_starts_the_next(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(), tmp_path)
    run(env, seed=5, n_steps=4)
    run(env, seed=6)
    logs = load_episodes(tmp_path)
    assert [(log.metadata["seed"], log.metadata["complete"]) for log in logs] == [(5, False), (6, True)]


def test_episode_without_steps_is_discarded(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(), tmp_path)
    env.reset(seed=1)
    env.close()
    assert list(tmp_path.iterdir()) == []


def test_step_after_episode_end_needs_reset(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(duration_steps=2), tmp_path)
    run(env, seed=0)
    with pytest.raises(gymnasium.error.ResetNeeded, match="call reset"):
        env.step(np.zeros(2, dtype=np.float32))


# --------------------------------------------------------------------------- atomic write


def test_crash_mid_write_leaves_no_partial_or_temporary_file(tmp_path: Path, monkeypatch):
    env = EpisodeRecorder(FakeEnv(duration_steps=3), tmp_path)
    run(env, seed=1)
    first = env.written_paths[0].read_bytes()
    real_write = pq.write_table

    def crashing_write(table, where, **kwargs):
        real_write(table, where, **kwargs)
        os.truncate(where, 100)  # half-written file, then the "crash"
        raise OSError("No space left on device")

    monkeypatch.setattr(logs.pq, "write_table", crashing_write)
    with pytest.raises(OutputError, match=r"cannot write .*episode-0001.parquet: No space left on device"):
        run(env, seed=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode-0000.parquet"]
    assert env.written_paths[0].read_bytes() == first
    load_episode(env.written_paths[0])


def test_recorder_refuses_to_mix_runs(tmp_path: Path, episode_file: Path):
    with pytest.raises(ConfigError, match=r"already holds 1 log\(s\) named episode-\*\.parquet"):
        EpisodeRecorder(FakeEnv(), episode_file.parent)
    EpisodeRecorder(FakeEnv(), episode_file.parent, name_prefix="other")


# --------------------------------------------------------------------------- corrupt files


@pytest.mark.parametrize("keep", [0, 4, 100, -8])
def test_truncated_file(episode_file: Path, keep: int):
    data = episode_file.read_bytes()
    episode_file.write_bytes(data[:keep])
    with pytest.raises(LogFormatError, match=r"episode-0000\.parquet: the file is truncated or not a Parquet file"):
        load_episode(episode_file)


@pytest.mark.parametrize("column", ["step", "gap_m", "collision", "reward"])
def test_corrupted_data_page_is_detected(episode_file: Path, column: str):
    # Page checksums catch damage inside data pages, not only a truncated footer.
    chunk = pq.ParquetFile(episode_file).metadata.row_group(0).column(EPISODE_SCHEMA.names.index(column))
    data = bytearray(episode_file.read_bytes())
    start = chunk.dictionary_page_offset if chunk.has_dictionary_page else chunk.data_page_offset
    data[start + chunk.total_compressed_size - 2] ^= 0xFF  # inside the chunk's last page payload
    episode_file.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match="the file is truncated or not a Parquet file"):
        load_episode(episode_file)


def test_not_a_parquet_file(tmp_path: Path):
    path = tmp_path / "episode-0000.parquet"
    path.write_text("step,time_s\n0,0.0\n")
    with pytest.raises(LogFormatError, match="truncated or not a Parquet file; re-run the episode"):
        load_episode(path)


def test_missing_file(tmp_path: Path):
    with pytest.raises(LogFormatError, match=r"episode-0042\.parquet does not exist"):
        load_episode(tmp_path / "episode-0042.parquet")
    with pytest.raises(LogFormatError, match="log directory .* does not exist"):
        load_episodes(tmp_path / "nowhere")


def test_missing_column(episode_file: Path):
    log = load_episode(episode_file)
    rewrite(episode_file, pq.read_table(episode_file).drop_columns(["gap_m"]), log.metadata)
    match = r"missing column\(s\) \['gap_m'\] required by hwp\.episode/1; see docs/log-format\.md"
    with pytest.raises(LogFormatError, match=match):
        load_episode(episode_file)


def test_unexpected_column(episode_file: Path):
    log = load_episode(episode_file)
    table = pq.read_table(episode_file)
    rewrite(episode_file, table.append_column("bonus", pa.array(np.zeros(len(table)))), log.metadata)
    with pytest.raises(LogFormatError, match=r"unexpected column\(s\) \['bonus'\]"):
        load_episode(episode_file)


def test_wrong_dtype(episode_file: Path):
    log = load_episode(episode_file)
    table = pq.read_table(episode_file)
    i = table.schema.get_field_index("stage_index")
    table = table.set_column(i, "stage_index", table.column(i).cast(pa.float64()))
    rewrite(episode_file, table, log.metadata)
    with pytest.raises(LogFormatError, match="column 'stage_index' has dtype float64, expected int16"):
        load_episode(episode_file)


def test_nulls_in_bool_column(episode_file: Path):
    log = load_episode(episode_file)
    table = pq.read_table(episode_file)
    i = table.schema.get_field_index("collision")
    table = table.set_column(i, "collision", pa.nulls(len(table), pa.bool_()))
    rewrite(episode_file, table, log.metadata)
    with pytest.raises(LogFormatError, match=r"column 'collision' \(bool\) has missing values"):
        load_episode(episode_file)


def test_unknown_schema(episode_file: Path):
    log = load_episode(episode_file)
    rewrite(episode_file, pq.read_table(episode_file), {**log.metadata, "schema": "hwp.episode/99"})
    with pytest.raises(LogFormatError, match=r"unknown schema id 'hwp\.episode/99', expected 'hwp\.episode/1'"):
        load_episode(episode_file)


def test_missing_metadata_key(episode_file: Path):
    log = load_episode(episode_file)
    metadata = {k: v for k, v in log.metadata.items() if k not in ("seed", "cases")}
    rewrite(episode_file, pq.read_table(episode_file), metadata)
    with pytest.raises(LogFormatError, match=r"metadata lacks keys \['seed', 'cases'\]"):
        load_episode(episode_file)


def test_foreign_parquet_without_hwp_metadata(tmp_path: Path):
    path = tmp_path / "x.parquet"
    pq.write_table(pa.table({"step": [0]}), path)
    with pytest.raises(LogFormatError, match="no hwp metadata; the file was not written by hwp"):
        load_episode(path)
    pq.write_table(pa.table({"step": [0]}).replace_schema_metadata({b"hwp": b"{not json"}), path)
    with pytest.raises(LogFormatError, match="hwp metadata is not valid JSON"):
        load_episode(path)


def test_row_count_must_match_n_steps(episode_file: Path):
    log = load_episode(episode_file)
    rewrite(episode_file, pq.read_table(episode_file).slice(0, 5), log.metadata)
    with pytest.raises(LogFormatError, match=r"has 5 rows but metadata n_steps=12"):
        load_episode(episode_file)


# --------------------------------------------------------------------------- contract violations


class BadInfoEnv(FakeEnv):
    def __init__(self, **overrides: Any) -> None:
        super().__init__()
        self.overrides = overrides

    def _info(self) -> dict[str, Any]:
        info = super()._info()
        for key, value in self.overrides.items():
            if value is KeyError:
                del info[key]
            elif self._step == 2:
                info[key] = value
        return info


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"gap_m": KeyError}, r"info dict lacks key\(s\) \['gap_m'\] of hwp\.episode/1 \(row 0\)"),
        ({"leader_settled": None}, r"info key 'leader_settled' is None in row 2 but column leader_settled \(bool\) needs a bool"),
        ({"case_index": None}, r"'case_index' is None in row 2 .* needs an int \(None is not allowed; use -1\)"),
        ({"stage_index": 1.5}, r"'stage_index' is 1\.5 in row 2 .* needs an int"),
        ({"stage_index": 40_000}, r"'stage_index' is 40000 in row 2 .* needs an int in \[-32768, 32767\]"),
        ({"gap_m": "far"}, r"'gap_m' is 'far' in row 2 .* needs a number or None"),
    ],
)
def test_info_contract_violations_are_reported(tmp_path: Path, override: dict[str, Any], match: str):
    env = EpisodeRecorder(BadInfoEnv(**override), tmp_path)
    with pytest.raises(LogFormatError, match=match):
        run(env, seed=0)
    assert not any(tmp_path.iterdir())


def test_bad_recorder_arguments(tmp_path: Path):
    with pytest.raises(ConfigError, match="extra_metadata keys \\['seed'\\] are reserved"):
        EpisodeRecorder(FakeEnv(), tmp_path, extra_metadata={"seed": 1})
    with pytest.raises(ConfigError, match="extra_metadata is not JSON serialisable"):
        EpisodeRecorder(FakeEnv(), tmp_path, extra_metadata={"driver": object()})
    with pytest.raises(ConfigError, match="name_prefix '../x' is not a plain file-name prefix"):
        EpisodeRecorder(FakeEnv(), tmp_path, name_prefix="../x")

    class DiscreteEnv(FakeEnv):
        action_space = gymnasium.spaces.Discrete(3)

    with pytest.raises(ConfigError, match=re.escape("needs a Box action space of shape (2,), got Discrete(3)")):
        EpisodeRecorder(DiscreteEnv(), tmp_path)


# --------------------------------------------------------------------------- checkpoints


def test_checkpoint_writes_a_loadable_partial_log_that_the_final_write_replaces(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(duration_steps=6), tmp_path, extra_metadata={"driver": "d7"})
    env.reset(seed=3)
    assert env.checkpoint() is None  # only the reset row: nothing to write yet
    for _ in range(3):
        env.step(np.zeros(2, dtype=np.float32))
    path = env.checkpoint()
    partial = load_episode(path)
    assert (partial.metadata["complete"], partial.metadata["n_steps"], len(partial.data)) == (False, 3, 4)
    env.update_metadata({"frame_timing": {"frames": 3}})
    for _ in range(3):
        env.step(np.ones(2, dtype=np.float32))
    final = load_episode(path)
    assert (final.metadata["complete"], final.metadata["n_steps"]) == (True, 6)
    assert final.metadata["frame_timing"] == {"frames": 3}
    # The incremental conversion of checkpoints gives the same table as one conversion.
    pd.testing.assert_frame_equal(final.data.iloc[:4], partial.data)
    assert env.written_paths == [path] and env.checkpoint_count == 1


def test_checkpoint_interval_writes_during_the_episode(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(duration_steps=50), tmp_path, checkpoint_interval_s=1e-9)
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    assert load_episode(env.episode_path).metadata["n_steps"] == 1
    env.step(np.zeros(2, dtype=np.float32))
    assert load_episode(env.episode_path).metadata["n_steps"] == 2
    assert env.checkpoint_count == 2


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_checkpoint_interval_must_be_positive(tmp_path: Path, value: float):
    with pytest.raises(ConfigError, match="checkpoint_interval_s"):
        EpisodeRecorder(FakeEnv(), tmp_path, checkpoint_interval_s=value)


def test_update_metadata_refuses_reserved_keys(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(), tmp_path)
    with pytest.raises(ConfigError, match=r"keys \['complete'\] are reserved"):
        env.update_metadata({"complete": True})


def test_background_checkpoints_are_loadable_and_the_final_write_waits_for_them(tmp_path: Path):
    env = EpisodeRecorder(FakeEnv(duration_steps=40), tmp_path, checkpoint_interval_s=1e-9,
                          background_checkpoints=True)
    env.reset(seed=0)
    for _ in range(39):
        env.step(np.zeros(2, dtype=np.float32))
    assert env.checkpoint_count >= 1
    env._writer is None or env._writer.join()
    partial = load_episode(env.episode_path)
    assert partial.metadata["complete"] is False and 1 <= partial.metadata["n_steps"] <= 39
    env.step(np.zeros(2, dtype=np.float32))  # the last step: the final write joins the writer first
    final = load_episode(env.written_paths[0])
    assert (final.metadata["complete"], final.metadata["n_steps"]) == (True, 40)


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads through Linux /proc")
def test_loading_a_log_starts_no_pyarrow_threads(episode_file: Path):
    # pyarrow's global thread pools race at interpreter exit (apache/arrow#34314): a command
    # that had started them ended with SIGABRT (exit 134) about once in 100 runs.
    script = ("import os, sys; from hwp_env.logs import load_episode, read_metadata\n"
              "count = lambda: len(os.listdir('/proc/self/task'))\n"
              "before = count(); load_episode(sys.argv[1]); read_metadata(sys.argv[1]); print(count() - before)")
    done = subprocess.run([sys.executable, "-c", script, str(episode_file)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "0"


# --------------------------------------------------------------------------- atomic episode files


def test_an_atomic_recording_moves_its_companions_then_the_log_into_place(tmp_path: Path):
    target = tmp_path / "runs" / "P.parquet"
    stale = tmp_path / "runs" / ".tmp-P-killed"
    stale.mkdir(parents=True)
    with record_episode_atomically(FakeEnv(duration_steps=4), target, extra_metadata={"driver_id": "7"}) as stage:
        assert not target.exists() and stage.folder.parent == target.parent
        run(stage.recorder, seed=3)
        (stage.folder / "note.txt").write_text("x")
        stage.add(stage.folder / "note.txt", tmp_path / "runs" / "P-note.txt")
    assert sorted(p.name for p in target.parent.iterdir()) == ["P-note.txt", "P.parquet"]  # stale one gone
    log = load_episode(target)
    assert log.metadata["driver_id"] == "7" and log.metadata["seed"] == 3 and log.metadata["complete"]


def test_a_failed_atomic_recording_leaves_nothing_behind(tmp_path: Path):
    target = tmp_path / "P.parquet"
    with pytest.raises(RuntimeError, match="killed"):
        with record_episode_atomically(FakeEnv(duration_steps=4), target) as stage:
            run(stage.recorder, seed=3)
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(HwpError, match=r"P.parquet: the recorder wrote 0 episode logs instead of one"):
        with record_episode_atomically(FakeEnv(duration_steps=4), target):
            pass
    assert list(tmp_path.iterdir()) == []
