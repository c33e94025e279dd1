"""``hwp export-highd LOGDIR --out DIR``: simulated episodes as a recording in highD format.

highD may not be redistributed, so the naturalistic pipeline (``hwp highd``) is tested on
our own simulated driving written in exactly the highD format. :class:`TrafficRecorder`
records the adjacent traffic next to each episode log (``<stem>.traffic.parquet``,
:data:`TRAFFIC_SCHEMA`). :func:`export_highd` maps every episode log under LOGDIR, one
after another in time, onto highD's lower carriageway (the ego, each stage's leader and
the traffic, decimated to 25 Hz), writes them with
:func:`personalization.highd.write_tracks_recording` and adds ``NN_hwpSource.csv``: the
role, episode and driver of every highD id, to compare results with truth. The mapping
and the files are described in ``docs/highd.md`` ("Simulated episodes as a highD
recording").
"""


from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import pandas as pd

from hwp_env.errors import ConfigError, DataFormatError, LogFormatError
from hwp_env.io import atomic_write_text, check_output
from hwp_env.logs import Column, EpisodeLog, MetadataKey, TableLog, TableSchema, load_episode, load_table, write_table
from hwp_env.recording import EpisodeRecorder
from hwp_env.units import kmh_to_mps
from personalization.highd import recording_paths, write_tracks_recording

__all__ = [
    "HIGHD_FRAME_RATE_HZ",
    "SOURCE_SUFFIX",
    "TRAFFIC_SCHEMA",
    "ExportReport",
    "TrafficRecorder",
    "export_highd",
    "find_episode_logs",
    "load_traffic",
    "register",
    "traffic_path",
]

#: highD's frame rate [Hz]; the export decimates the logs to it.
HIGHD_FRAME_RATE_HZ = 25
#: ``NN_<SOURCE_SUFFIX>.csv``: highD id -> role and episode (not a highD file).
SOURCE_SUFFIX = "hwpSource"
#: Frames between two exported episodes.
_EPISODE_GAP_FRAMES = HIGHD_FRAME_RATE_HZ
#: Extra y above the upper carriageway and width of the median [m].
_TOP_MARGIN_M = 1.0
_MEDIAN_M = 2.0

TRAFFIC_SCHEMA = TableSchema(
    id="hwp.traffic/1",
    columns=(
        Column("step", "int32", "-", "Number of `step()` calls since `reset()` (the `step` of the episode log)."),
        Column("time_s", "float64", "s", "Simulated time since `reset()`."),
        Column("vehicle_id", "int32", "-", "Vehicle id, unique within the episode; a vehicle wrapping around the traffic window gets a new id."),
        Column("lane", "int16", "-", "Lane index counted leftwards from the ego lane (1 = the first lane to its left)."),
        Column("x_m", "float64", "m", "Longitudinal position of the centre along the road."),
        Column("lateral_position_m", "float64", "m", "Lateral position of the centre relative to the ego-lane centre (+ = left)."),
        Column("speed_mps", "float64", "m/s", "Speed."),
        Column("accel_mps2", "float64", "m/s^2", "Longitudinal acceleration."),
        Column("length_m", "float64", "m", "Body length."),
        Column("width_m", "float64", "m", "Body width."),
    ),
    metadata=(
        MetadataKey("episode_file", "string", "File name of the episode log these vehicles belong to."),
        MetadataKey("window_m", "number", "Length of the periodic traffic window [m]."),
    ),
)


def traffic_path(episode_path: str | os.PathLike[str]) -> Path:
    """Where the traffic table of an episode log lives: ``<stem>.traffic.parquet``."""
    episode_path = Path(episode_path)
    return episode_path.with_name(f"{episode_path.stem}.traffic.parquet")


def load_traffic(path: str | os.PathLike[str]) -> TableLog:
    """Read and validate a ``hwp.traffic/1`` table.

    Raises:
        LogFormatError: See :func:`hwp_env.recording.load_table`.
    """
    return load_table(path, TRAFFIC_SCHEMA)


def _find_recorder(env: gymnasium.Env) -> EpisodeRecorder | None:
    current: Any = env
    while current is not None:
        if isinstance(current, EpisodeRecorder):
            return current
        current = getattr(current, "env", None)
    return None


class TrafficRecorder(gymnasium.Wrapper):
    """Writes the adjacent traffic of every episode next to the episode log.

    Wrap the recorder: ``TrafficRecorder(EpisodeRecorder(env, directory))``. Each episode
    the inner recorder writes (``<stem>.parquet``) gets ``<stem>.traffic.parquet`` in
    :data:`TRAFFIC_SCHEMA`, one row per vehicle and step (the reset state is step 0).

    Raises:
        ConfigError: ``env`` has no EpisodeRecorder in its wrapper chain, or its unwrapped
            env has no adjacent traffic (``_traffic``).
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        recorder = _find_recorder(env)
        if recorder is None:
            raise ConfigError(
                "TrafficRecorder needs an EpisodeRecorder to name its files; "
                "wrap it as TrafficRecorder(EpisodeRecorder(env, directory))"
            )
        if not hasattr(env.unwrapped, "_traffic"):
            raise ConfigError(
                f"{type(env.unwrapped).__name__} has no adjacent traffic (_traffic); "
                "TrafficRecorder records the hwp scenarios only"
            )
        self._recorder = recorder
        self.written_paths: list[Path] = []
        self._clear()

    def _clear(self) -> None:
        self._chunks: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                 np.ndarray, np.ndarray]] = []
        self._window_m = 0.0
        self._length_m = 0.0
        self._width_m = 0.0

    def _snapshot(self, step: int, time_s: float) -> None:
        env = self.env.unwrapped
        traffic = env.traffic_snapshot()
        if not traffic["x_m"].size:
            return
        cfg = env.scenario_config
        self._window_m = float(cfg.traffic_window_behind_m + cfg.traffic_window_ahead_m)
        self._length_m = float(traffic["length_m"])
        self._width_m = float(traffic["width_m"])
        # The env's own ids: a vehicle that wraps around the window comes back as a new one.
        self._chunks.append((step, time_s, np.asarray(traffic["vehicle_id"], dtype=np.int64),
                             np.asarray(traffic["lane"]), np.asarray(traffic["x_m"], dtype=float),
                             np.asarray(traffic["lateral_m"], dtype=float),
                             np.asarray(traffic["speed_mps"], dtype=float),
                             np.asarray(traffic["accel_mps2"], dtype=float)))

    def _flush(self, written_before: int) -> None:
        new = self._recorder.written_paths[written_before:]
        if new and self._chunks:
            self.written_paths.append(self._write(new[-1]))
        self._clear()

    def _write(self, episode_path: Path) -> Path:
        sizes = [c[2].size for c in self._chunks]
        frame = pd.DataFrame({
            "step": np.repeat([c[0] for c in self._chunks], sizes).astype(np.int32),
            "time_s": np.repeat([c[1] for c in self._chunks], sizes).astype(np.float64),
            "vehicle_id": np.concatenate([c[2] for c in self._chunks]).astype(np.int32),
            "lane": np.concatenate([c[3] for c in self._chunks]).astype(np.int16),
            "x_m": np.concatenate([c[4] for c in self._chunks]),
            "lateral_position_m": np.concatenate([c[5] for c in self._chunks]),
            "speed_mps": np.concatenate([c[6] for c in self._chunks]),
            "accel_mps2": np.concatenate([c[7] for c in self._chunks]),
        })
        frame["length_m"] = self._length_m
        frame["width_m"] = self._width_m
        path = traffic_path(episode_path)
        return write_table(frame, path, TRAFFIC_SCHEMA,
                           {"episode_file": episode_path.name, "window_m": self._window_m})

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        before = len(self._recorder.written_paths)
        obs, info = self.env.reset(seed=seed, options=options)
        self._flush(before)  # the inner recorder may have written an unfinished episode
        self._snapshot(0, float(info["time_s"]))
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        before = len(self._recorder.written_paths)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._snapshot(int(info["step"]), float(info["time_s"]))
        if len(self._recorder.written_paths) > before:
            self._flush(before)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        before = len(self._recorder.written_paths)
        try:
            super().close()
        finally:
            self._flush(before)


# --------------------------------------------------------------------------- export


def _natural_key(path: Path) -> list[int | str]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_episode_logs(logdir: str | os.PathLike[str]) -> list[Path]:
    """Every episode log under ``logdir`` (recursively), in natural order of their paths.

    Gaze (``*.gaze.parquet``) and traffic (``*.traffic.parquet``) tables and temporary
    files of interrupted writes (``.*``) are skipped.

    Raises:
        LogFormatError: ``logdir`` is not a folder or holds no episode log.
    """
    logdir = Path(logdir)
    if not logdir.is_dir():
        raise LogFormatError(f"log folder {logdir} does not exist; pass the folder of the episode logs")
    paths = [p for p in logdir.rglob("*.parquet")
             if p.is_file() and not p.name.startswith(".")
             and not p.name.endswith((".gaze.parquet", ".traffic.parquet"))]
    if not paths:
        raise LogFormatError(
            f"{logdir} holds no episode log (*.parquet); record episodes with EpisodeRecorder "
            "(and TrafficRecorder for the adjacent traffic) first"
        )
    return sorted(paths, key=lambda p: _natural_key(p.relative_to(logdir)))


@dataclass(frozen=True)
class _Road:
    lanes_count: int
    lane_width_m: float

    @property
    def upper(self) -> np.ndarray:
        return _TOP_MARGIN_M + self.lane_width_m * np.arange(self.lanes_count + 1)

    @property
    def lower(self) -> np.ndarray:
        top = self.upper[-1] + _MEDIAN_M
        return top + self.lane_width_m * np.arange(self.lanes_count + 2)  # + the ramp lane

    @property
    def ego_lane_centre_y(self) -> float:
        return float(self.lower[self.lanes_count - 1] + 0.5 * self.lane_width_m)


def _decimation(log: EpisodeLog) -> int:
    config = log.metadata.get("config") or {}
    rate = config.get("policy_frequency_hz")
    if rate is None:
        t = log.data["time_s"].to_numpy()
        rate = round(1.0 / float(np.median(np.diff(t)))) if t.size > 1 else HIGHD_FRAME_RATE_HZ
    rate = int(rate)
    if rate % HIGHD_FRAME_RATE_HZ:
        raise DataFormatError(
            f"{log.path.name}: logged at {rate} Hz, which cannot be decimated to highD's "
            f"{HIGHD_FRAME_RATE_HZ} Hz; record at a multiple of {HIGHD_FRAME_RATE_HZ} Hz (e.g. 50 Hz)"
        )
    return rate // HIGHD_FRAME_RATE_HZ


def _vehicle_rows(frames: np.ndarray, vid: int, x_c: np.ndarray, y_lat: np.ndarray,
                  v: np.ndarray, a: np.ndarray, length: float | np.ndarray,
                  width: float | np.ndarray, road: _Road) -> dict[str, np.ndarray]:
    """One vehicle's tracks rows (:data:`~personalization.highd.TRAJECTORY_COLUMNS`)."""
    dt = 1.0 / HIGHD_FRAME_RATE_HZ
    y_c = road.ego_lane_centre_y - y_lat
    n = frames.size
    y_vel = np.gradient(y_c, dt) if n > 1 else np.zeros(n)
    y_acc = np.gradient(y_vel, dt) if n > 1 else np.zeros(n)
    length = np.broadcast_to(np.asarray(length, dtype=float), (n,))
    width = np.broadcast_to(np.asarray(width, dtype=float), (n,))
    return {
        "frame": frames, "id": np.full(n, vid, dtype=np.int64),
        "x": x_c - 0.5 * length, "y": y_c - 0.5 * width, "width": length, "height": width,
        "xVelocity": v, "yVelocity": y_vel, "xAcceleration": a, "yAcceleration": y_acc,
        "x_center_m": x_c, "y_center_m": y_c,
    }


@dataclass
class _Vehicles:
    """The highD vehicles collected so far: their rows and where each came from."""

    road: _Road
    columns: list[dict[str, np.ndarray]] = field(default_factory=list)
    sources: list[dict[str, Any]] = field(default_factory=list)
    next_id: int = 1

    def add(self, source: dict[str, Any], frames: np.ndarray, x_c: np.ndarray, y_lat: np.ndarray,
            v: np.ndarray, a: np.ndarray, length: float | np.ndarray, width: float | np.ndarray) -> int:
        """Adds one vehicle (``source``: its row of ``NN_hwpSource.csv``); returns its id."""
        vid = self.next_id
        self.columns.append(_vehicle_rows(frames, vid, x_c, y_lat, v, a, length, width, self.road))
        self.sources.append({"id": vid, **source})
        self.next_id += 1
        return vid

    def tracks(self) -> pd.DataFrame:
        return pd.DataFrame({k: np.concatenate([c[k] for c in self.columns]) for k in self.columns[0]})


@dataclass(frozen=True)
class ExportReport:
    """What :func:`export_highd` wrote.

    Attributes:
        paths: The highD files (``tracks``, ``tracks_meta``, ``recording_meta``) and
            ``source`` (``NN_hwpSource.csv``).
        n_episodes: Episodes exported.
        n_vehicles: highD vehicles.
        n_rows: Rows of ``NN_tracks.csv``.
        episodes_without_traffic: Episode files exported without adjacent traffic.
    """

    paths: Mapping[str, Path]
    n_episodes: int
    n_vehicles: int
    n_rows: int
    episodes_without_traffic: tuple[str, ...]


def _road(log: EpisodeLog) -> _Road:
    config = log.metadata.get("config") or {}
    return _Road(int(config.get("lanes_count", 3)), float(config.get("lane_width_m", 3.75)))


def _check_same_road(path: Path, here: _Road, first: _Road) -> None:
    if here != first:
        raise DataFormatError(
            f"{path.name}: {here.lanes_count} lanes of {here.lane_width_m} m, but the first "
            f"episode has {first.lanes_count} of {first.lane_width_m} m; one recording is one "
            "road, so export these episodes into separate recordings"
        )


def _add_ego_and_leaders(vehicles: _Vehicles, log: EpisodeLog, d: pd.DataFrame, frames: np.ndarray,
                         source: dict[str, Any]) -> None:
    """The ego, and each stage's leader as a new vehicle (on the ramp, merging, leaving)."""
    config = log.metadata.get("config") or {}
    length = float(config.get("vehicle_length_m", 5.0))
    heading = d["ego_heading_rad"].to_numpy()
    ego_id = vehicles.add(
        {"role": "ego", "stage_index": -1, **source}, frames, d["ego_x_m"].to_numpy(),
        d["ego_lateral_offset_m"].to_numpy(), d["ego_speed_mps"].to_numpy() * np.cos(heading),
        d["ego_accel_mps2"].to_numpy(), length, float(config.get("ego_width_m", 2.1)))
    present = d["leader_present"].to_numpy(bool)
    stage = d["stage_index"].to_numpy()
    starts = present & ~np.r_[False, present[:-1] & (stage[1:] == stage[:-1])]
    block = np.cumsum(starts)
    for b in np.unique(block[present]):
        rows = np.flatnonzero(present & (block == b))
        if rows.size < 2:
            continue
        s = d.iloc[rows]
        vehicles.add(
            {"role": "leader", "stage_index": int(stage[rows[0]]), "ego_id": ego_id, **source},
            frames[rows], s["leader_x_m"].to_numpy(), s["leader_lane_position_m"].to_numpy(),
            s["leader_speed_mps"].to_numpy(), s["leader_accel_mps2"].to_numpy(), length,
            float(config.get("leader_width_m", 1.9)))


def _add_traffic(vehicles: _Vehicles, tpath: Path, step_k: int, frame0: int,
                 source: dict[str, Any]) -> None:
    """Every adjacent-traffic vehicle of the traffic table seen for 2 frames or more."""
    traffic = load_traffic(tpath).data
    traffic = traffic[(traffic["step"].to_numpy() % step_k) == 0]
    traffic = traffic.sort_values(["vehicle_id", "step"], kind="stable")
    vids = traffic["vehicle_id"].to_numpy()
    cut = np.flatnonzero(np.r_[True, vids[1:] != vids[:-1], True])
    for a, b in zip(cut[:-1], cut[1:]):
        if b - a < 2:
            continue
        t = traffic.iloc[a:b]
        vehicles.add(
            {"role": "traffic", "stage_index": -1, **source}, frame0 + t["step"].to_numpy() // step_k,
            t["x_m"].to_numpy(), t["lateral_position_m"].to_numpy(), t["speed_mps"].to_numpy(),
            t["accel_mps2"].to_numpy(), t["length_m"].to_numpy(), t["width_m"].to_numpy())


def _add_episode(vehicles: _Vehicles, log: EpisodeLog, source: dict[str, Any], frame0: int,
                 require_traffic: bool) -> tuple[int, bool]:
    """One episode's vehicles from ``frame0`` on, decimated to 25 Hz.

    Returns:
        (the frame after the episode's last, whether its traffic table was there).
    """
    step_k = _decimation(log)
    d = log.data[(log.data["step"].to_numpy() % step_k) == 0]
    frames = frame0 + d["step"].to_numpy() // step_k
    _add_ego_and_leaders(vehicles, log, d, frames, source)
    tpath = traffic_path(log.path)
    if tpath.is_file():
        _add_traffic(vehicles, tpath, step_k, frame0, source)
    elif require_traffic:
        raise DataFormatError(
            f"{log.path.name}: no traffic table {tpath.name}; record the episode with "
            "TrafficRecorder(EpisodeRecorder(env, ...)) or drop --require-traffic"
        )
    return int(frames.max()) + 1, tpath.is_file()


def _write_source(out: str | os.PathLike[str], recording: str | int, sources: list[dict[str, Any]]) -> Path:
    """``NN_hwpSource.csv``: per highD id its role, episode, stage and driver."""
    source = pd.DataFrame(sources, columns=["id", "role", "episode_file", "episode_index",
                                            "stage_index", "driver_id", "ego_id"])
    source["ego_id"] = source["ego_id"].fillna(0).astype(np.int64)
    label = recording_paths(out, recording)["tracks"].name.split("_")[0]
    return atomic_write_text(Path(out) / f"{label}_{SOURCE_SUFFIX}.csv", source.to_csv(index=False))


def export_highd(
    logdir: str | os.PathLike[str], out: str | os.PathLike[str], recording: str | int = "01",
    *, require_traffic: bool = False,
) -> ExportReport:
    """Write the episode logs under ``logdir`` as highD recording ``recording`` in ``out``.

    Args:
        logdir: Folder of episode logs (searched recursively).
        out: Output folder (created).
        recording: Recording number (the ``NN`` of the file names).
        require_traffic: Fail when an episode has no traffic table (default: export the
            ego and leader only and list the episode in the report).

    Raises:
        LogFormatError: A log is malformed (see :func:`hwp_env.logs.load_episode`).
        DataFormatError: The episodes differ in lane count or width, a log's rate is not a
            multiple of 25 Hz, or a traffic table is missing with ``require_traffic``.
    """
    paths = find_episode_logs(logdir)
    # Not inside (or around) the logs; an existing folder may hold other recordings (NN_ files).
    check_output(out, inputs=[logdir], kind="folder", force=True)
    logdir = Path(logdir)
    vehicles: _Vehicles | None = None
    without: list[str] = []
    speed_limit, frame0 = -1.0, 1
    for index, path in enumerate(paths):
        log = load_episode(path)
        if vehicles is None:
            vehicles = _Vehicles(_road(log))
            config = log.metadata.get("config") or {}
            if "speed_limit_kmh" in config:
                speed_limit = kmh_to_mps(float(config["speed_limit_kmh"]))
        _check_same_road(path, _road(log), vehicles.road)
        rel = str(path.relative_to(logdir))
        source = {"episode_file": rel, "episode_index": index,
                  "driver_id": str(log.metadata.get("driver_id", ""))}
        end, with_traffic = _add_episode(vehicles, log, source, frame0, require_traffic)
        if not with_traffic:
            without.append(rel)
        frame0 = end + _EPISODE_GAP_FRAMES

    assert vehicles is not None  # find_episode_logs found at least one log
    road = vehicles.road
    # One direction, so the recorded section is the tracks' extent (the default).
    written = dict(write_tracks_recording(
        out, recording, vehicles.tracks(), upper=road.upper, lower=road.lower,
        frame_rate_hz=HIGHD_FRAME_RATE_HZ, speed_limit_mps=speed_limit))
    written["source"] = _write_source(out, recording, vehicles.sources)
    n_vehicles = len(vehicles.sources)
    n_rows = sum(len(c["frame"]) for c in vehicles.columns)
    return ExportReport(written, len(paths), n_vehicles, n_rows, tuple(without))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export-highd", help="write simulated episode logs as a recording in highD format")
    parser.add_argument("logdir", help="folder of episode logs (searched recursively)")
    parser.add_argument("--out", required=True, help="output folder for NN_tracks.csv etc.")
    parser.add_argument("--recording", default="01", help="recording number NN (default 01)")
    parser.add_argument("--require-traffic", action="store_true",
                        help="fail when an episode has no adjacent-traffic table")

    def run(args: argparse.Namespace) -> int:
        report = export_highd(args.logdir, args.out, args.recording,
                              require_traffic=args.require_traffic)
        print(f"wrote {report.paths['tracks'].parent}: {report.n_episodes} episode(s), "
              f"{report.n_vehicles} vehicles, {report.n_rows} track rows")
        if report.episodes_without_traffic:
            print(f"note: {len(report.episodes_without_traffic)} episode(s) without a traffic "
                  f"table (ego and leader only), e.g. {report.episodes_without_traffic[0]}")
        return 0

    parser.set_defaults(func=run)
