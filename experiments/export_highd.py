"""``hwp export-highd LOGDIR --out DIR``: simulated episodes as a recording in highD format.

highD may not be redistributed, so the naturalistic pipeline (``hwp highd``) is tested on
our own simulated driving written in exactly the highD format
(:mod:`personalization.highd`, ``docs/highd.md``).

**Adjacent traffic.** The episode log (``hwp.episode/1``) holds the ego and the leader
only. :class:`TrafficRecorder` wraps an :class:`~hwp_env.recording.EpisodeRecorder` and
writes, next to each episode log, ``<episode stem>.traffic.parquet`` in
:data:`TRAFFIC_SCHEMA` (``hwp.traffic/1``): every adjacent-traffic vehicle at every step.
A vehicle that wraps around the env's periodic traffic window (its x jumps by the window
length) is a new vehicle with a new id, as a drone would see it.

**Export** (:func:`export_highd`): every episode log under LOGDIR (recursively; gaze and
traffic tables are recognised by name) becomes part of ONE recording, the episodes one
after another in time (1 s apart). Per episode the ego, each stage's leader (a new id per
stage: on the on-ramp, merging, in the ego lane, leaving) and, when its traffic table is
there, the adjacent traffic become highD vehicles. The 50 Hz logs are decimated to
highD's 25 Hz. The road frame maps onto highD's lower carriageway (drivingDirection 2,
towards increasing x; the upper carriageway is drawn but empty):

    x_center = x along the road [m]
    y_center = y(ego-lane centre) - lateral position (+ left)      (highD y points down)

The lanes are the ``lanes_count`` main lanes (the ego lane is the lowest, rightmost one)
plus the on/off-ramp lane below it; ``laneId``, ``precedingId`` and the other neighbour
ids, ``dhw``/``thw``/``ttc`` and ``tracksMeta`` are computed from the positions
(:func:`personalization.highd.track_relations`). With this mapping the highD loader's
lateral offset (+ left) equals the log's ``ego_lateral_offset_m`` and
``leader_lateral_offset_m`` (to the 2 decimals of the CSV).

Besides the three highD files the folder gets ``NN_hwpSource.csv`` (not a highD file):
per highD id its role (``ego``, ``leader``, ``traffic``), episode file and index, stage
and the episode's ``driver_id`` metadata if any, so results can be compared with truth.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import pandas as pd

from hwp_env.errors import ConfigError, DataFormatError, LogFormatError
from hwp_env.recording import (
    Column,
    EpisodeLog,
    EpisodeRecorder,
    MetadataKey,
    TableLog,
    TableSchema,
    load_episode,
    load_table,
    write_table,
)
from personalization.highd import (
    format_lane_markings,
    lane_ids,
    recording_paths,
    track_relations,
    tracks_meta_from_tracks,
    write_recording,
)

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
        self._ids: np.ndarray | None = None
        self._last_x: np.ndarray | None = None
        self._next_id = 0
        self._window_m = 0.0
        self._length_m = 0.0
        self._width_m = 0.0

    def _snapshot(self, step: int, time_s: float) -> None:
        traffic = self.env.unwrapped._traffic
        if traffic is None or not traffic.count:
            return
        x = np.array(traffic.x, dtype=float)
        if self._ids is None or self._ids.shape != x.shape:
            self._ids = np.arange(x.size, dtype=np.int64) + self._next_id
            self._next_id += x.size
        else:
            # A wrap moves a vehicle by a whole window length within one step.
            wrapped = np.abs(x - self._last_x) > 0.5 * traffic.window_m
            if wrapped.any():
                k = int(wrapped.sum())
                self._ids = self._ids.copy()
                self._ids[wrapped] = np.arange(k) + self._next_id
                self._next_id += k
        self._last_x = x
        self._window_m = float(traffic.window_m)
        self._length_m = float(traffic.length_m)
        self._width_m = float(traffic.width_m)
        self._chunks.append((step, time_s, self._ids, np.asarray(traffic.lane).copy(), x,
                             np.array(traffic.y, dtype=float), np.array(traffic.v, dtype=float),
                             np.array(traffic.accel, dtype=float)))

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
        "x_center": x_c, "y_center": y_c,
    }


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
        LogFormatError: A log is malformed (see :func:`hwp_env.recording.load_episode`).
        DataFormatError: The episodes differ in lane count or width, a log's rate is not a
            multiple of 25 Hz, or a traffic table is missing with ``require_traffic``.
    """
    paths = find_episode_logs(logdir)
    logdir = Path(logdir)
    road: _Road | None = None
    columns: list[dict[str, np.ndarray]] = []
    sources: list[dict[str, Any]] = []
    without: list[str] = []
    speed_limit = -1.0
    next_id, frame0 = 1, 1
    for index, path in enumerate(paths):
        log = load_episode(path)
        config = log.metadata.get("config") or {}
        here = _Road(int(config.get("lanes_count", 3)), float(config.get("lane_width_m", 3.75)))
        if road is None:
            road = here
            if "speed_limit_kmh" in config:
                speed_limit = float(config["speed_limit_kmh"]) / 3.6
        elif here != road:
            raise DataFormatError(
                f"{path.name}: {here.lanes_count} lanes of {here.lane_width_m} m, but the first "
                f"episode has {road.lanes_count} of {road.lane_width_m} m; one recording is one "
                "road, so export these episodes into separate recordings"
            )
        step_k = _decimation(log)
        data = log.data
        keep = (data["step"].to_numpy() % step_k) == 0
        d = data[keep]
        frames = frame0 + d["step"].to_numpy() // step_k
        length = float(config.get("vehicle_length_m", 5.0))
        rel = str(path.relative_to(logdir))
        driver = str(log.metadata.get("driver_id", ""))
        base = {"episode_file": rel, "episode_index": index, "driver_id": driver}

        heading = d["ego_heading_rad"].to_numpy()
        columns.append(_vehicle_rows(
            frames, next_id, d["ego_x_m"].to_numpy(), d["ego_lateral_offset_m"].to_numpy(),
            d["ego_speed_mps"].to_numpy() * np.cos(heading), d["ego_accel_mps2"].to_numpy(),
            length, float(config.get("ego_width_m", 2.1)), road))
        sources.append({"id": next_id, "role": "ego", "stage_index": -1, **base})
        ego_id = next_id
        next_id += 1

        present = d["leader_present"].to_numpy(bool)
        stage = d["stage_index"].to_numpy()
        starts = present & ~np.r_[False, present[:-1] & (stage[1:] == stage[:-1])]
        block = np.cumsum(starts)
        for b in np.unique(block[present]):
            rows = np.flatnonzero(present & (block == b))
            if rows.size < 2:
                continue
            s = d.iloc[rows]
            columns.append(_vehicle_rows(
                frames[rows], next_id, s["leader_x_m"].to_numpy(),
                s["leader_lane_position_m"].to_numpy(), s["leader_speed_mps"].to_numpy(),
                s["leader_accel_mps2"].to_numpy(), length,
                float(config.get("leader_width_m", 1.9)), road))
            sources.append({"id": next_id, "role": "leader", "stage_index": int(stage[rows[0]]),
                            "ego_id": ego_id, **base})
            next_id += 1

        tpath = traffic_path(path)
        if tpath.is_file():
            traffic = load_traffic(tpath).data
            traffic = traffic[(traffic["step"].to_numpy() % step_k) == 0]
            traffic = traffic.sort_values(["vehicle_id", "step"], kind="stable")
            vids = traffic["vehicle_id"].to_numpy()
            cut = np.flatnonzero(np.r_[True, vids[1:] != vids[:-1], True])
            for a, b in zip(cut[:-1], cut[1:]):
                if b - a < 2:
                    continue
                t = traffic.iloc[a:b]
                columns.append(_vehicle_rows(
                    frame0 + t["step"].to_numpy() // step_k, next_id, t["x_m"].to_numpy(),
                    t["lateral_position_m"].to_numpy(), t["speed_mps"].to_numpy(),
                    t["accel_mps2"].to_numpy(), t["length_m"].to_numpy(), t["width_m"].to_numpy(),
                    road))
                sources.append({"id": next_id, "role": "traffic", "stage_index": -1, **base})
                next_id += 1
        elif require_traffic:
            raise DataFormatError(
                f"{path.name}: no traffic table {tpath.name}; record the episode with "
                "TrafficRecorder(EpisodeRecorder(env, ...)) or drop --require-traffic"
            )
        else:
            without.append(rel)
        frame0 = int(frames.max()) + 1 + _EPISODE_GAP_FRAMES

    assert road is not None
    tracks = pd.DataFrame({k: np.concatenate([c[k] for c in columns]) for k in columns[0]})
    tracks = tracks.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    upper, lower = road.upper, road.lower
    tracks["laneId"] = lane_ids(tracks["y_center"].to_numpy(), upper, lower)
    relations = track_relations(
        tracks["frame"].to_numpy(), tracks["id"].to_numpy(), tracks["x_center"].to_numpy(),
        tracks["width"].to_numpy(), np.abs(tracks["xVelocity"].to_numpy()),
        tracks["laneId"].to_numpy(), np.full(len(tracks), 2), upper, lower)
    for name, values in relations.items():
        tracks[name] = values
    x_lo, x_hi = float(tracks["x"].min()), float((tracks["x"] + tracks["width"]).max())
    tracks["frontSightDistance"] = x_hi - tracks["x_center"]
    tracks["backSightDistance"] = tracks["x_center"] - x_lo
    tracks_meta = tracks_meta_from_tracks(tracks, {})
    n_frames = int(tracks["frame"].max())
    meta = {
        "id": int(str(recording)), "frameRate": HIGHD_FRAME_RATE_HZ, "locationId": 0,
        "speedLimit": round(speed_limit, 2), "month": "sim", "weekDay": "sim",
        "startTime": "00:00", "duration": n_frames / HIGHD_FRAME_RATE_HZ,
        "totalDrivenDistance": float(tracks_meta["traveledDistance"].sum()),
        "totalDrivenTime": float(tracks_meta["numFrames"].sum()) / HIGHD_FRAME_RATE_HZ,
        "numVehicles": int(len(tracks_meta)), "numCars": int((tracks_meta["class"] == "Car").sum()),
        "numTrucks": int((tracks_meta["class"] == "Truck").sum()),
        "upperLaneMarkings": format_lane_markings(upper),
        "lowerLaneMarkings": format_lane_markings(lower),
    }
    written = dict(write_recording(out, recording, tracks, tracks_meta, meta))
    source = pd.DataFrame(sources, columns=["id", "role", "episode_file", "episode_index",
                                            "stage_index", "driver_id", "ego_id"])
    source["ego_id"] = source["ego_id"].fillna(0).astype(np.int64)
    label = recording_paths(out, recording)["tracks"].name.split("_")[0]
    written["source"] = Path(out) / f"{label}_{SOURCE_SUFFIX}.csv"
    source.to_csv(written["source"], index=False)
    return ExportReport(written, len(paths), int(len(tracks_meta)), int(len(tracks)), tuple(without))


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
