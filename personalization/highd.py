"""highD-format recordings: reading, validating and writing the three CSV files.

A recording ``NN`` is ``NN_tracks.csv`` (one row per vehicle and frame),
``NN_tracksMeta.csv`` (one row per vehicle) and ``NN_recordingMeta.csv`` (one row), with
the official columns (:data:`TRACKS_COLUMNS`, :data:`TRACKS_META_COLUMNS`,
:data:`RECORDING_META_COLUMNS`). :func:`load_recording` reads and validates one into a
:class:`HighDRecording`, with each row's offset from its lane centre, + to the driver's
left (:func:`lateral_offsets`). :func:`write_tracks_recording` writes vehicle trajectories
as a complete recording, deriving ``laneId``, the neighbour ids, headways, sight
distances and both meta files; :func:`write_recording` writes given frames. The image
frame (y down), the lane numbering and the sign of the lateral offset are described in
``docs/highd.md``; the analysis of a recording is :mod:`personalization.naturalistic`.
"""


from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.io import atomic_write_text

__all__ = [
    "DRIVING_DIRECTIONS",
    "HIGHD_DOC",
    "RECORDING_META_COLUMNS",
    "TRACKS_COLUMNS",
    "TRACKS_META_COLUMNS",
    "TRAJECTORY_COLUMNS",
    "HighDRecording",
    "available_recordings",
    "format_lane_markings",
    "lane_boundaries_m",
    "lane_centres_m",
    "lane_ids",
    "lateral_offsets",
    "load_recording",
    "parse_lane_markings",
    "recording_paths",
    "sight_distances",
    "track_relations",
    "tracks_meta_from_tracks",
    "write_recording",
    "write_tracks_recording",
]

#: Where the format and its conventions are documented (named in error messages).
HIGHD_DOC = "docs/highd.md"

#: ``drivingDirection`` values.
DRIVING_DIRECTIONS: dict[int, str] = {
    1: "upper carriageway, towards decreasing x",
    2: "lower carriageway, towards increasing x",
}

# Kinds: "int" (integral numbers), "float", "str".
#: ``NN_tracks.csv`` columns, in file order, with their kind.
TRACKS_COLUMNS: dict[str, str] = {
    "frame": "int", "id": "int", "x": "float", "y": "float", "width": "float",
    "height": "float", "xVelocity": "float", "yVelocity": "float",
    "xAcceleration": "float", "yAcceleration": "float", "frontSightDistance": "float",
    "backSightDistance": "float", "dhw": "float", "thw": "float", "ttc": "float",
    "precedingXVelocity": "float", "precedingId": "int", "followingId": "int",
    "leftPrecedingId": "int", "leftAlongsideId": "int", "leftFollowingId": "int",
    "rightPrecedingId": "int", "rightAlongsideId": "int", "rightFollowingId": "int",
    "laneId": "int",
}
#: ``NN_tracksMeta.csv`` columns, in file order.
TRACKS_META_COLUMNS: dict[str, str] = {
    "id": "int", "width": "float", "height": "float", "initialFrame": "int",
    "finalFrame": "int", "numFrames": "int", "class": "str", "drivingDirection": "int",
    "traveledDistance": "float", "minXVelocity": "float", "maxXVelocity": "float",
    "meanXVelocity": "float", "minDHW": "float", "minTHW": "float", "minTTC": "float",
    "numLaneChanges": "int",
}
#: ``NN_recordingMeta.csv`` columns, in file order.
RECORDING_META_COLUMNS: dict[str, str] = {
    "id": "int", "frameRate": "float", "locationId": "int", "speedLimit": "float",
    "month": "str", "weekDay": "str", "startTime": "str", "duration": "float",
    "totalDrivenDistance": "float", "totalDrivenTime": "float", "numVehicles": "int",
    "numCars": "int", "numTrucks": "int", "upperLaneMarkings": "str",
    "lowerLaneMarkings": "str",
}

_FILES = {"tracks": "tracks", "tracks_meta": "tracksMeta", "recording_meta": "recordingMeta"}
_COLUMNS = {"tracks": TRACKS_COLUMNS, "tracks_meta": TRACKS_META_COLUMNS,
            "recording_meta": RECORDING_META_COLUMNS}
#: Largest share of track rows whose laneId is not a lane of their carriageway.
_MAX_OFF_LANE_SHARE = 0.01


# --------------------------------------------------------------------------- paths


def _recording_label(recording: str | int) -> str:
    text = str(recording).strip()
    if not re.fullmatch(r"\d{1,3}", text):
        raise ConfigError(
            f"recording = {recording!r} is not a recording number; pass e.g. 01 (the NN of NN_tracks.csv)"
        )
    return f"{int(text):02d}"


def recording_paths(directory: str | os.PathLike[str], recording: str | int) -> dict[str, Path]:
    """The three files of recording ``recording`` in ``directory``.

    Returns:
        ``{"tracks", "tracks_meta", "recording_meta"}`` -> path (``NN_tracks.csv`` ...).
    """
    label = _recording_label(recording)
    directory = Path(directory)
    return {key: directory / f"{label}_{suffix}.csv" for key, suffix in _FILES.items()}


def available_recordings(directory: str | os.PathLike[str]) -> list[str]:
    """Recording numbers (``"01"``, ...) with all three files in ``directory``, sorted."""
    directory = Path(directory)
    labels = sorted({m.group(1) for p in directory.glob("*_tracks.csv")
                     if (m := re.fullmatch(r"(\d+)_tracks\.csv", p.name))}, key=int)
    return [lab for lab in labels
            if all(p.is_file() for p in recording_paths(directory, lab).values())]


# --------------------------------------------------------------------------- lanes


def parse_lane_markings(text: Any, name: str = "lane markings") -> np.ndarray:
    """``"8.51;12.59;16.43"`` -> ascending y values [m].

    Raises:
        DataFormatError: Not at least 2 finite, strictly ascending numbers.
    """
    parts = [p for p in str(text).strip().split(";") if p.strip()]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise DataFormatError(
            f"{name} = {text!r} is not a ';'-separated list of numbers (e.g. 8.51;12.59;16.43)"
        ) from None
    if values.size < 2 or not np.all(np.isfinite(values)) or np.any(np.diff(values) <= 0):
        raise DataFormatError(
            f"{name} = {text!r} must list at least 2 finite y values in ascending order [m]"
        )
    return values


def format_lane_markings(values: Sequence[float]) -> str:
    """Ascending y values [m] -> highD's ``"8.51;12.59;16.43"``."""
    return ";".join(f"{float(v):.2f}" for v in values)


def lane_boundaries_m(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """All markings from the top, ``m_1 < ... < m_K`` (lane ``k`` is ``m_{k-1}..m_k``).

    Raises:
        DataFormatError: The upper markings do not all lie above the lower ones.
    """
    upper = np.asarray(upper, dtype=float)
    lower = np.asarray(lower, dtype=float)
    if upper[-1] >= lower[0]:
        raise DataFormatError(
            f"upperLaneMarkings end at y = {upper[-1]} m, not above lowerLaneMarkings starting "
            f"at y = {lower[0]} m; the upper carriageway must lie above (smaller y) the lower one"
        )
    return np.concatenate([upper, lower])


def lane_ids(y_center_m: Any, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """highD ``laneId`` of lateral positions: 1 + the number of markings above (int64)."""
    bounds = lane_boundaries_m(upper, lower)
    return 1 + np.searchsorted(bounds, np.asarray(y_center_m, dtype=float), side="right")


def lane_centres_m(upper: np.ndarray, lower: np.ndarray) -> dict[int, tuple[int, float]]:
    """``laneId`` -> (drivingDirection, centre y [m]) for every driving lane."""
    bounds = lane_boundaries_m(upper, lower)
    out: dict[int, tuple[int, float]] = {}
    n_upper = len(upper)
    for k in range(2, len(bounds) + 1):
        if k == n_upper + 1:
            continue  # the median between the carriageways
        direction = 1 if k <= n_upper else 2
        out[k] = (direction, 0.5 * (bounds[k - 2] + bounds[k - 1]))
    return out


def lateral_offsets(
    y_center_m: Any, lane_id: Any, driving_direction: Any, upper: np.ndarray, lower: np.ndarray
) -> np.ndarray:
    """Offset of each centre from its lane centre, + to the driver's left [m].

    Args:
        y_center_m: Centre y per row [m] (image frame, y down).
        lane_id: ``laneId`` per row.
        driving_direction: ``drivingDirection`` (1 or 2) per row.
        upper, lower: The lane markings [m].

    Returns:
        Offsets [m]; NaN where ``laneId`` is not a lane of the row's carriageway.
    """
    y = np.asarray(y_center_m, dtype=float)
    lane = np.asarray(lane_id, dtype=np.int64)
    direction = np.asarray(driving_direction, dtype=np.int64)
    n_ids = len(upper) + len(lower) + 2
    centre = np.full(n_ids, np.nan)
    lane_direction = np.zeros(n_ids, dtype=np.int64)
    for k, (d, c) in lane_centres_m(upper, lower).items():
        centre[k], lane_direction[k] = c, d
    inside = (lane >= 0) & (lane < n_ids)
    safe = np.where(inside, lane, 0)
    valid = inside & (lane_direction[safe] == direction)
    sign = np.where(direction == 1, 1.0, -1.0)
    return np.where(valid, sign * (y - centre[safe]), np.nan)


# --------------------------------------------------------------------------- reading


def _read_csv(path: Path, what: str, columns: Mapping[str, str]) -> pd.DataFrame:
    if not path.is_file():
        raise DataFormatError(
            f"{path} does not exist; point the command at the folder holding the highD "
            f"NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv files (see {HIGHD_DOC})"
        )
    try:
        header = pd.read_csv(path, nrows=0).columns
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise DataFormatError(f"{path.name}: cannot be read as CSV ({' '.join(str(exc).split())})") from exc
    missing = [c for c in columns if c not in header]
    if missing:
        raise DataFormatError(
            f"{path.name}: missing {what} column(s) {missing}; is it a highD {what} file? "
            f"(the official column names are listed in {HIGHD_DOC})"
        )
    strings = [c for c, kind in columns.items() if kind == "str"]
    try:
        # pandas' C parser, not its pyarrow engine: pyarrow's thread pools race at interpreter
        # exit (apache/arrow#34314, SIGABRT about once in 100 commands; see hwp_env/logs.py).
        # Every column is parsed (no usecols), or the C parser accepts rows with extra fields.
        frame = pd.read_csv(path, engine="c", dtype={c: str for c in strings} or None)[list(columns)]
    except (pd.errors.ParserError, ValueError, UnicodeDecodeError, OSError) as exc:
        raise DataFormatError(
            f"{path.name}: malformed CSV ({' '.join(str(exc).split())[:200]}); re-export the file"
        ) from exc
    for name, kind in columns.items():
        values = frame[name]
        if kind == "str":
            if values.isna().any():
                raise DataFormatError(f"{path.name}: column {name!r} has empty values")
            continue
        if values.dtype.kind not in "iuf":
            numeric = pd.to_numeric(values, errors="coerce")
            bad = numeric.isna() & values.notna()
            row = int(np.flatnonzero(bad.to_numpy())[0]) if bad.any() else 0
            raise DataFormatError(
                f"{path.name}: column {name!r} must be numeric, found {values.iloc[row]!r} "
                f"in data row {row + 1}"
            )
        array = values.to_numpy()
        if values.dtype.kind == "f":
            finite = np.isfinite(array)
            if not finite.all():
                row = int(np.flatnonzero(~finite)[0])
                raise DataFormatError(
                    f"{path.name}: column {name!r} has a missing or non-finite value in data row "
                    f"{row + 1}; every highD column is filled (0 or -1 stand for 'none')"
                )
            if kind == "int":
                if np.any(array != np.round(array)):
                    row = int(np.flatnonzero(array != np.round(array))[0])
                    raise DataFormatError(
                        f"{path.name}: column {name!r} must hold integers, found {array[row]} "
                        f"in data row {row + 1}"
                    )
                frame[name] = array.astype(np.int64)
    return frame


@dataclass(frozen=True, eq=False)
class HighDRecording:
    """One loaded, validated highD-format recording.

    Attributes:
        recording_id: ``"01"`` etc.
        directory: Folder the files were read from.
        frame_rate_hz: ``frameRate`` (25 Hz in highD) [Hz].
        upper_lane_markings_m: ``upperLaneMarkings`` [m], ascending.
        lower_lane_markings_m: ``lowerLaneMarkings`` [m], ascending.
        recording_meta: The ``recordingMeta`` row as a dict.
        tracks_meta: ``tracksMeta``, sorted by ``id``.
        tracks: ``tracks``, sorted by ``id`` then ``frame``, every vehicle's frames
            contiguous, plus the derived columns ``time_s`` (frame / frameRate),
            ``x_center_m``, ``y_center_m``, ``drivingDirection``, ``speed_mps``
            (``|xVelocity|``) and ``lateral_offset_m`` (+ left, NaN off-lane).
        n_off_lane_rows: Rows whose ``laneId`` is not a lane of their carriageway.
    """

    recording_id: str
    directory: Path
    frame_rate_hz: float
    upper_lane_markings_m: np.ndarray
    lower_lane_markings_m: np.ndarray
    recording_meta: dict[str, Any] = field(repr=False)
    tracks_meta: pd.DataFrame = field(repr=False)
    tracks: pd.DataFrame = field(repr=False)
    n_off_lane_rows: int = 0

    @property
    def sample_time_s(self) -> float:
        """Time between frames [s]."""
        return 1.0 / self.frame_rate_hz

    @property
    def n_vehicles(self) -> int:
        return int(len(self.tracks_meta))


def _read_recording_meta(path: Path) -> tuple[dict[str, Any], float, np.ndarray, np.ndarray]:
    """The ``recordingMeta`` row, its frame rate [Hz] and the upper and lower markings [m]."""
    meta_df = _read_csv(path, "recordingMeta", RECORDING_META_COLUMNS)
    if len(meta_df) != 1:
        raise DataFormatError(f"{path.name}: must hold exactly one row, found {len(meta_df)}")
    meta = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in meta_df.iloc[0].items()}
    rate = check_scalar(meta["frameRate"], f"{path.name}: frameRate", min_val=0.0, include_boundaries="neither",
                        unit="Hz", error=DataFormatError)
    upper = parse_lane_markings(meta["upperLaneMarkings"], f"{path.name}: upperLaneMarkings")
    lower = parse_lane_markings(meta["lowerLaneMarkings"], f"{path.name}: lowerLaneMarkings")
    lane_boundaries_m(upper, lower)
    return meta, rate, upper, lower


def _read_tracks_meta(path: Path) -> pd.DataFrame:
    """``tracksMeta`` sorted by id, with unique ids >= 1 and a valid drivingDirection."""
    tmeta = _read_csv(path, "tracksMeta", TRACKS_META_COLUMNS)
    tmeta = tmeta.sort_values("id", kind="stable").reset_index(drop=True)
    ids = tmeta["id"].to_numpy()
    if len(ids) and (ids.min() < 1 or np.any(np.diff(ids) == 0)):
        raise DataFormatError(f"{path.name}: vehicle ids must be unique integers >= 1 (0 means 'none' in highD)")
    bad_dir = ~np.isin(tmeta["drivingDirection"].to_numpy(), list(DRIVING_DIRECTIONS))
    if bad_dir.any():
        raise DataFormatError(
            f"{path.name}: drivingDirection of vehicle {int(ids[bad_dir][0])} is "
            f"{tmeta['drivingDirection'].to_numpy()[bad_dir][0]}, must be 1 (upper) or 2 (lower)"
        )
    return tmeta


def load_recording(directory: str | os.PathLike[str], recording: str | int = "01") -> HighDRecording:
    """Read and validate recording ``recording`` (``NN_*.csv``) from ``directory``.

    Raises:
        DataFormatError: A file is missing or unreadable, lacks an official column, has a
            non-numeric, missing or non-integer value where a number is required, the
            recording meta is not one row, the frame rate or the lane markings are
            invalid, a vehicle is missing from ``tracksMeta`` or has duplicate or
            non-contiguous frames, or more than 1% of the rows lie off their carriageway's
            lanes. The message names the file and the column.
        ConfigError: ``recording`` is not a number.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DataFormatError(
            f"highD folder {directory} does not exist; pass the folder holding NN_tracks.csv (see {HIGHD_DOC})"
        )
    paths = recording_paths(directory, recording)
    label = _recording_label(recording)
    name = paths["recording_meta"].name
    meta, rate, upper, lower = _read_recording_meta(paths["recording_meta"])
    tmeta = _read_tracks_meta(paths["tracks_meta"])
    tname = paths["tracks_meta"].name
    ids = tmeta["id"].to_numpy()

    tracks = _read_csv(paths["tracks"], "tracks", TRACKS_COLUMNS)
    kname = paths["tracks"].name
    tracks = _sorted_tracks(tracks, kname)
    track_ids = tracks["id"].to_numpy()
    lookup_size = int(max(ids.max() if len(ids) else 0, track_ids.max() if len(track_ids) else 0)) + 1
    direction_of = np.zeros(lookup_size, dtype=np.int64)
    direction_of[ids] = tmeta["drivingDirection"].to_numpy()
    unknown = direction_of[track_ids] == 0
    if unknown.any():
        raise DataFormatError(
            f"{kname}: vehicle {int(track_ids[unknown][0])} has no row in {tname}; use the "
            f"tracksMeta file of the same recording"
        )
    x_center = tracks["x"].to_numpy() + 0.5 * tracks["width"].to_numpy()
    y_center = tracks["y"].to_numpy() + 0.5 * tracks["height"].to_numpy()
    direction = direction_of[track_ids]
    offset = lateral_offsets(y_center, tracks["laneId"].to_numpy(), direction, upper, lower)
    off_lane = int(np.isnan(offset).sum())
    if len(tracks) and off_lane > _MAX_OFF_LANE_SHARE * len(tracks):
        raise DataFormatError(
            f"{kname}: {off_lane} of {len(tracks)} rows have a laneId that is not a lane of the "
            f"vehicle's carriageway; laneId, drivingDirection and the lane markings of {name} "
            f"disagree (see {HIGHD_DOC})"
        )
    tracks["time_s"] = tracks["frame"].to_numpy() / rate
    tracks["x_center_m"] = x_center
    tracks["y_center_m"] = y_center
    tracks["drivingDirection"] = direction
    tracks["speed_mps"] = np.abs(tracks["xVelocity"].to_numpy())
    tracks["lateral_offset_m"] = offset
    return HighDRecording(
        recording_id=label, directory=directory, frame_rate_hz=rate,
        upper_lane_markings_m=upper, lower_lane_markings_m=lower, recording_meta=meta,
        tracks_meta=tmeta, tracks=tracks, n_off_lane_rows=off_lane,
    )


def _sorted_tracks(tracks: pd.DataFrame, name: str) -> pd.DataFrame:
    ids = tracks["id"].to_numpy()
    frames = tracks["frame"].to_numpy()
    if len(ids) and not (np.all(np.diff(ids) >= 0)):
        order = np.lexsort((frames, ids))
        tracks = tracks.iloc[order].reset_index(drop=True)
        ids, frames = ids[order], frames[order]
    else:
        same = np.diff(ids) == 0
        if np.any(same & (np.diff(frames) < 0)):
            order = np.lexsort((frames, ids))
            tracks = tracks.iloc[order].reset_index(drop=True)
            ids, frames = ids[order], frames[order]
    same = np.diff(ids) == 0
    step = np.diff(frames)
    if np.any(same & (step == 0)):
        i = int(np.flatnonzero(same & (step == 0))[0])
        raise DataFormatError(f"{name}: vehicle {int(ids[i])} has two rows for frame {int(frames[i])}")
    if np.any(same & (step != 1)):
        i = int(np.flatnonzero(same & (step != 1))[0])
        raise DataFormatError(
            f"{name}: vehicle {int(ids[i])} jumps from frame {int(frames[i])} to "
            f"{int(frames[i + 1])}; highD tracks have one row per frame without gaps"
        )
    return tracks


# --------------------------------------------------------------------------- writing


def _check_frame(df: pd.DataFrame, columns: Mapping[str, str], what: str) -> pd.DataFrame:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise DataFormatError(f"cannot write {what}: missing column(s) {missing}")
    return df[list(columns)]


def write_recording(
    directory: str | os.PathLike[str],
    recording: str | int,
    tracks: pd.DataFrame,
    tracks_meta: pd.DataFrame,
    recording_meta: Mapping[str, Any],
) -> dict[str, Path]:
    """Write the three CSV files of a recording, official columns in official order.

    Floats are written with 2 decimals, as in the released dataset (ids and counts as
    integers). Extra columns of the frames are not written.

    Returns:
        The paths, as :func:`recording_paths`.

    Raises:
        DataFormatError: A frame lacks an official column.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = recording_paths(directory, recording)
    meta = pd.DataFrame([{k: recording_meta[k] for k in RECORDING_META_COLUMNS if k in recording_meta}])
    frames = {
        "tracks": _check_frame(tracks, TRACKS_COLUMNS, paths["tracks"].name),
        "tracks_meta": _check_frame(tracks_meta, TRACKS_META_COLUMNS, paths["tracks_meta"].name),
        "recording_meta": _check_frame(meta, RECORDING_META_COLUMNS, paths["recording_meta"].name),
    }
    for key, frame in frames.items():
        frame = frame.copy()
        for name, kind in _COLUMNS[key].items():
            if kind == "int":
                frame[name] = np.asarray(frame[name]).astype(np.int64)
        atomic_write_text(paths[key], frame.to_csv(index=False, float_format="%.2f"))
    return paths


#: ``tracks`` columns of the neighbour ids, as :func:`track_relations` returns them.
_NEIGHBOUR_COLUMNS = (
    "precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
    "rightPrecedingId", "rightAlongsideId", "rightFollowingId",
)


@dataclass(frozen=True, eq=False)
class _LaneOrder:
    """Rows sorted by (frame, lane, position along the driving direction).

    ``key`` of a row is ``frame * n_lane_ids + lane`` plus its position scaled into
    [0, 1): one sort then puts every lane of every frame in a block, vehicles in driving
    order, and a ``searchsorted`` finds a position in any other lane of the same frame.
    """

    group: np.ndarray  # per row: frame * n_lane_ids + lane
    fraction: np.ndarray  # per row: the position part of its key
    order: np.ndarray  # row indices in key order
    sorted_key: np.ndarray
    sorted_group: np.ndarray
    n_lane_ids: int

    @classmethod
    def of(cls, frame: np.ndarray, lane: np.ndarray, s: np.ndarray, n_lane_ids: int) -> _LaneOrder:
        n = len(frame)
        group = frame * n_lane_ids + lane
        span = float(s.max() - s.min()) + 1.0 if n else 1.0
        fraction = (s - (s.min() if n else 0.0)) / span * 0.999
        key = group + fraction
        order = np.argsort(key, kind="stable")
        return cls(group, fraction, order, key[order], group[order], n_lane_ids)


def _same_lane_neighbours(index: _LaneOrder) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(row ahead, has one, row behind, has one) of every row: its neighbours in key order."""
    order, sgroup, group = index.order, index.sorted_group, index.group
    n = len(order)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    nxt = pos + 1
    has_next = nxt < n
    nxt_c = np.minimum(nxt, n - 1)
    has_next &= sgroup[nxt_c] == group
    prv = pos - 1
    has_prev = prv >= 0
    prv_c = np.maximum(prv, 0)
    has_prev &= sgroup[prv_c] == group
    return order[nxt_c], has_next, order[prv_c], has_prev


def _adjacent_lane_neighbours(
    index: _LaneOrder, frame: np.ndarray, s: np.ndarray, length: np.ndarray, adjacent: np.ndarray,
    valid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows alongside, ahead and behind each row in its ``adjacent`` lane (-1: none).

    Alongside: the nearest vehicle overlapping longitudinally; ahead / behind: the nearest
    one entirely ahead / behind. ``valid``: whether the adjacent lane exists.
    """
    n = len(frame)
    agroup = frame * index.n_lane_ids + adjacent
    first = np.searchsorted(index.sorted_key, agroup + index.fraction, side="left")  # at or ahead of s
    # Walk a few candidates either side; lanes rarely hold more than a few vehicles
    # within one vehicle length, so 3 either way covers every overlap.
    best = {kind: np.full(n, -1, dtype=np.int64) for kind in ("along", "ahead", "behind")}
    best_d = {kind: np.full(n, np.inf) for kind in best}
    for shift in range(-3, 4):
        p = first + shift
        ok = valid & (p >= 0) & (p < n)
        pc = np.clip(p, 0, max(n - 1, 0))
        ok &= index.sorted_group[pc] == agroup
        row = index.order[pc]
        ds = s[row] - s
        reach = 0.5 * (length + length[row])
        for kind, mask, dist in (
            ("along", ok & (np.abs(ds) < reach), np.abs(ds)),
            ("ahead", ok & (ds >= reach), ds),
            ("behind", ok & (ds <= -reach), -ds),
        ):
            better = mask & (dist < best_d[kind])
            best[kind][better] = row[better]
            best_d[kind][better] = dist[better]
    return best["along"], best["ahead"], best["behind"]


def track_relations(
    frame: np.ndarray,
    vehicle_id: np.ndarray,
    x_center_m: np.ndarray,
    length_m: np.ndarray,
    speed_mps: np.ndarray,
    lane_id: np.ndarray,
    driving_direction: np.ndarray,
    upper: np.ndarray,
    lower: np.ndarray,
) -> dict[str, np.ndarray]:
    """The neighbour ids and headway columns of ``tracks``, from positions (vectorised).

    Per row, within the same frame: ``precedingId`` / ``followingId`` are the nearest
    vehicles ahead / behind in the driving direction in the same lane; on the lane to the
    driver's left and right, ``*AlongsideId`` is the nearest vehicle overlapping
    longitudinally, ``*PrecedingId`` / ``*FollowingId`` the nearest one entirely ahead /
    behind. 0 means none. ``dhw`` is the net gap to the preceding vehicle (front bumper to
    rear bumper) [m], ``thw = dhw / speed`` [s], ``ttc = dhw / closing speed`` when closing
    [s], ``precedingXVelocity`` the preceding vehicle's xVelocity [m/s]; each 0 without a
    preceding vehicle (ttc also when not closing). ``frontSightDistance`` and
    ``backSightDistance`` depend on the recorded section: :func:`sight_distances`.

    Returns:
        Column name -> array, in row order.
    """
    frame = np.asarray(frame, dtype=np.int64)
    vid = np.asarray(vehicle_id, dtype=np.int64)
    length = np.asarray(length_m, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    lane = np.asarray(lane_id, dtype=np.int64)
    direction = np.asarray(driving_direction, dtype=np.int64)
    n_lane_ids = len(upper) + len(lower) + 3
    # Longitudinal coordinate along the driving direction: ahead = larger s.
    x = np.asarray(x_center_m, dtype=float)
    s = np.where(direction == 2, x, -x)
    index = _LaneOrder.of(frame, lane, s, n_lane_ids)
    out = {name: np.zeros(len(frame), dtype=np.int64) for name in _NEIGHBOUR_COLUMNS}

    ahead_row, has_next, behind_row, has_prev = _same_lane_neighbours(index)
    out["precedingId"] = np.where(has_next, vid[ahead_row], 0)
    out["followingId"] = np.where(has_prev, vid[behind_row], 0)

    # Adjacent lanes: left is towards smaller y for direction 2, larger y for direction 1.
    lane_dir = np.zeros(n_lane_ids + 1, dtype=np.int64)
    for k, (d, _) in lane_centres_m(upper, lower).items():
        lane_dir[k] = d
    for side, adjacent in (("left", np.where(direction == 2, lane - 1, lane + 1)),
                           ("right", np.where(direction == 2, lane + 1, lane - 1))):
        valid = (adjacent >= 0) & (adjacent <= n_lane_ids) & \
            (lane_dir[np.clip(adjacent, 0, n_lane_ids)] == direction)
        along, ahead, behind = _adjacent_lane_neighbours(index, frame, s, length, adjacent, valid)
        out[f"{side}AlongsideId"] = np.where(along >= 0, vid[np.maximum(along, 0)], 0)
        out[f"{side}PrecedingId"] = np.where(ahead >= 0, vid[np.maximum(ahead, 0)], 0)
        out[f"{side}FollowingId"] = np.where(behind >= 0, vid[np.maximum(behind, 0)], 0)

    gap = np.where(has_next, s[ahead_row] - s - 0.5 * (length + length[ahead_row]), 0.0)
    v_ahead = np.where(has_next, v[ahead_row], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        thw = np.where(has_next & (v > 0.1), gap / v, 0.0)
        closing = v - v_ahead
        ttc = np.where(has_next & (closing > 1e-6), gap / closing, 0.0)
    signed_v_ahead = np.where(direction == 2, v_ahead, -v_ahead)
    return {**out, "dhw": gap, "thw": thw, "ttc": ttc,
            "precedingXVelocity": np.where(has_next, signed_v_ahead, 0.0)}


def sight_distances(
    x_center_m: np.ndarray, driving_direction: np.ndarray, section_m: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """``frontSightDistance`` and ``backSightDistance``: the centre's distance to the end of
    the recorded section ``(x_lo, x_hi)`` ahead of and behind the vehicle [m].

    Ahead is +x on the lower carriageway (drivingDirection 2), -x on the upper one.
    """
    x = np.asarray(x_center_m, dtype=float)
    x_lo, x_hi = section_m
    towards_x = np.asarray(driving_direction) == 2
    front = np.where(towards_x, x_hi - x, x - x_lo)
    back = np.where(towards_x, x - x_lo, x_hi - x)
    return front, back


def tracks_meta_from_tracks(tracks: pd.DataFrame, vehicle_class: Mapping[int, str]) -> pd.DataFrame:
    """``tracksMeta`` computed from a complete ``tracks`` frame (official columns).

    ``minDHW``, ``minTHW`` and ``minTTC`` are -1 when the vehicle never had a preceding
    vehicle (or never a valid TTC); ``numLaneChanges`` counts ``laneId`` changes.

    Args:
        tracks: Sorted by ``id`` then ``frame``.
        vehicle_class: ``id`` -> ``"Car"`` or ``"Truck"``.
    """
    g = tracks.groupby("id", sort=True)
    first = g.head(1).set_index("id")
    x_center = tracks["x"] + 0.5 * tracks["width"]
    lane_change = (tracks["laneId"].diff().fillna(0) != 0) & (tracks["id"].diff().fillna(1) == 0)
    positive = lambda col: tracks[col].where(tracks[col] > 0)  # noqa: E731
    meta = pd.DataFrame({
        "width": first["width"],
        "height": first["height"],
        "initialFrame": g["frame"].min(),
        "finalFrame": g["frame"].max(),
        "numFrames": g["frame"].size(),
        "drivingDirection": np.where(g["xVelocity"].mean() < 0, 1, 2),
        "traveledDistance": x_center.groupby(tracks["id"]).agg(lambda s: abs(s.iloc[-1] - s.iloc[0])),
        "minXVelocity": g["xVelocity"].apply(lambda s: s.abs().min()),
        "maxXVelocity": g["xVelocity"].apply(lambda s: s.abs().max()),
        "meanXVelocity": g["xVelocity"].apply(lambda s: s.abs().mean()),
        "minDHW": positive("dhw").groupby(tracks["id"]).min().fillna(-1.0),
        "minTHW": positive("thw").groupby(tracks["id"]).min().fillna(-1.0),
        "minTTC": positive("ttc").groupby(tracks["id"]).min().fillna(-1.0),
        "numLaneChanges": lane_change.groupby(tracks["id"]).sum().astype(np.int64),
    })
    meta.index.name = "id"
    meta = meta.reset_index()
    meta["class"] = [vehicle_class.get(int(i), "Car") for i in meta["id"]]
    return meta[list(TRACKS_META_COLUMNS)]


#: Columns :func:`write_tracks_recording` needs: highD's own kinematic columns and the centre.
TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration",
    "yAcceleration", "x_center_m", "y_center_m",
)


def write_tracks_recording(
    directory: str | os.PathLike[str],
    recording: str | int,
    tracks: pd.DataFrame,
    *,
    upper: np.ndarray,
    lower: np.ndarray,
    frame_rate_hz: int,
    vehicle_class: Mapping[int, str] | None = None,
    speed_limit_mps: float = -1.0,
    section_m: tuple[float, float] | None = None,
) -> dict[str, Path]:
    """Write vehicle trajectories as a complete highD recording (simulations, exports).

    Every column highD derives from the positions is derived here: ``laneId``
    (:func:`lane_ids`), the neighbour ids and headways (:func:`track_relations`), the
    sight distances (:func:`sight_distances`), ``tracksMeta``
    (:func:`tracks_meta_from_tracks`) and the ``recordingMeta`` row (``locationId`` 0,
    ``month`` / ``weekDay`` ``"sim"``); :func:`write_recording` writes the three files.
    The driving direction is the sign of ``xVelocity`` (negative: drivingDirection 1).

    Args:
        directory: Output folder (created).
        recording: Recording number (the ``NN`` of the file names).
        tracks: One row per vehicle and frame with :data:`TRAJECTORY_COLUMNS` (highD's
            meaning; ``x_center_m``, ``y_center_m`` the bounding-box centre [m]).
        upper, lower: The lane markings [m], ascending.
        frame_rate_hz: ``frameRate`` [Hz] (highD: 25, written as an integer).
        vehicle_class: ``id`` -> ``"Car"`` or ``"Truck"``; default every vehicle a car.
        speed_limit_mps: ``speedLimit`` [m/s]; -1 for none (highD's convention).
        section_m: ``(x_lo, x_hi)`` of the recorded road [m], the ends the sight distances
            measure to; default the extent of the tracks' bounding boxes.

    Returns:
        The paths, as :func:`recording_paths`.

    Raises:
        DataFormatError: ``tracks`` lacks one of :data:`TRAJECTORY_COLUMNS`.
        ConfigError: ``frame_rate_hz`` is not a positive integer.
    """
    check_scalar(frame_rate_hz, "frame_rate_hz", min_val=1, integer=True, unit="Hz")
    missing = [c for c in TRAJECTORY_COLUMNS if c not in tracks.columns]
    if missing:
        raise DataFormatError(f"cannot write recording {recording}: tracks lack column(s) {missing}")
    tracks = tracks.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)
    direction = np.where(tracks["xVelocity"].to_numpy() < 0, 1, 2)
    x_center = tracks["x_center_m"].to_numpy()
    tracks["laneId"] = lane_ids(tracks["y_center_m"].to_numpy(), upper, lower)
    relations = track_relations(
        tracks["frame"].to_numpy(), tracks["id"].to_numpy(), x_center, tracks["width"].to_numpy(),
        np.abs(tracks["xVelocity"].to_numpy()), tracks["laneId"].to_numpy(), direction, upper, lower)
    for name, values in relations.items():
        tracks[name] = values
    if section_m is None:
        section_m = (float(tracks["x"].min()), float((tracks["x"] + tracks["width"]).max()))
    tracks["frontSightDistance"], tracks["backSightDistance"] = sight_distances(x_center, direction, section_m)
    tracks_meta = tracks_meta_from_tracks(tracks, vehicle_class or {})
    meta = {
        "id": int(_recording_label(recording)), "frameRate": frame_rate_hz, "locationId": 0,
        "speedLimit": round(speed_limit_mps, 2), "month": "sim", "weekDay": "sim",
        "startTime": "00:00", "duration": float(tracks["frame"].max()) / frame_rate_hz,
        "totalDrivenDistance": float(tracks_meta["traveledDistance"].sum()),
        "totalDrivenTime": float(tracks_meta["numFrames"].sum()) / frame_rate_hz,
        "numVehicles": int(len(tracks_meta)),
        "numCars": int((tracks_meta["class"] == "Car").sum()),
        "numTrucks": int((tracks_meta["class"] == "Truck").sum()),
        "upperLaneMarkings": format_lane_markings(upper),
        "lowerLaneMarkings": format_lane_markings(lower),
    }
    return write_recording(directory, recording, tracks, tracks_meta, meta)
