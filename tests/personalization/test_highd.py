"""highD-format loader and writer: column validation, centres, lanes and the lateral-offset sign."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hwp_env.errors import ConfigError, DataFormatError
from personalization.highd import (
    RECORDING_META_COLUMNS,
    TRACKS_COLUMNS,
    available_recordings,
    format_lane_markings,
    lane_centres_m,
    lane_ids,
    lateral_offsets,
    load_recording,
    parse_lane_markings,
    recording_paths,
    track_relations,
    tracks_meta_from_tracks,
    write_recording,
    write_tracks_recording,
)

UPPER = np.array([8.0, 11.75, 15.5, 19.25])
LOWER = np.array([21.25, 25.0, 28.75, 32.5])


def _centre(lane: int) -> float:
    return lane_centres_m(UPPER, LOWER)[lane][1]


def _vehicle(vid: int, frames: np.ndarray, x_c: np.ndarray, y_c: np.ndarray, speed: float,
             length: float = 4.5, width: float = 1.9) -> pd.DataFrame:
    n = frames.size
    return pd.DataFrame({"frame": frames, "id": vid, "x": x_c - length / 2, "y": y_c - width / 2,
                         "width": length, "height": width, "xVelocity": speed,
                         "yVelocity": 0.0, "xAcceleration": 0.0, "yAcceleration": 0.0,
                         "x_center": x_c, "n": n})


def write_small_recording(directory: Path, *, lane_change: bool = False) -> dict[str, Path]:
    """Four vehicles: a lower-carriageway leader/follower pair (lane 8) and an upper pair (lane 2).

    The lower follower drives 0.3 m left of its lane centre (smaller y), the upper
    follower 0.3 m left of its lane centre (larger y): both offsets must read +0.3.
    """
    frames = np.arange(1, 401)
    t = (frames - 1) / 25.0
    parts = [
        _vehicle(1, frames, 60.0 + 30.0 * t, np.full(400, _centre(8)), 30.0),          # lower leader
        _vehicle(2, frames, 30.0 + 30.0 * t, np.full(400, _centre(8) - 0.3), 30.0),    # lower follower
        _vehicle(3, frames, 400.0 - 30.0 * t, np.full(400, _centre(2)), -30.0),        # upper leader
        _vehicle(4, frames, 430.0 - 30.0 * t, np.full(400, _centre(2) + 0.3), -30.0),  # upper follower
    ]
    if lane_change:
        # The lower follower moves one lane left (to lane 7) from frame 201 on.
        y = parts[1]["y"].to_numpy().copy()
        y[200:] -= 3.75
        parts[1]["y"] = y
    tracks = pd.concat(parts, ignore_index=True)
    y_c = tracks["y"] + tracks["height"] / 2
    tracks["laneId"] = lane_ids(y_c, UPPER, LOWER)
    direction = np.where(tracks["xVelocity"] < 0, 1, 2)
    rel = track_relations(tracks["frame"].to_numpy(), tracks["id"].to_numpy(),
                          tracks["x_center"].to_numpy(), tracks["width"].to_numpy(),
                          np.abs(tracks["xVelocity"].to_numpy()), tracks["laneId"].to_numpy(),
                          direction, UPPER, LOWER)
    for name, values in rel.items():
        tracks[name] = values
    tracks["frontSightDistance"] = 100.0
    tracks["backSightDistance"] = 100.0
    meta = tracks_meta_from_tracks(tracks, {3: "Truck"})
    rec = {"id": 1, "frameRate": 25, "locationId": 1, "speedLimit": -1, "month": "09.2017",
           "weekDay": "Tue", "startTime": "08:38", "duration": 16.0, "totalDrivenDistance": 1.0,
           "totalDrivenTime": 1.0, "numVehicles": 4, "numCars": 3, "numTrucks": 1,
           "upperLaneMarkings": format_lane_markings(UPPER),
           "lowerLaneMarkings": format_lane_markings(LOWER)}
    return write_recording(directory, "01", tracks, meta, rec)


def test_lane_ids_number_the_stripes_of_both_carriageways_from_the_top() -> None:
    y = [7.0, 9.0, 13.0, 17.0, 20.0, 23.0, 27.0, 30.0, 40.0]
    assert lane_ids(y, UPPER, LOWER).tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9]
    centres = lane_centres_m(UPPER, LOWER)
    assert sorted(centres) == [2, 3, 4, 6, 7, 8]  # 5 is the median
    assert centres[2] == (1, pytest.approx(9.875)) and centres[8] == (2, pytest.approx(30.625))


def test_lateral_offset_is_positive_to_the_drivers_left_on_both_carriageways() -> None:
    # Lower carriageway (direction 2, towards +x): left is towards smaller y.
    assert lateral_offsets([30.625 - 0.3], [8], [2], UPPER, LOWER)[0] == pytest.approx(0.3)
    # Upper carriageway (direction 1, towards -x): left is towards larger y.
    assert lateral_offsets([9.875 + 0.3], [2], [1], UPPER, LOWER)[0] == pytest.approx(0.3)
    # A laneId of the other carriageway or the median gives NaN.
    assert np.isnan(lateral_offsets([9.875, 20.0], [2, 5], [2, 1], UPPER, LOWER)).all()


def test_write_then_load_gives_centres_offsets_and_relations(tmp_path: Path) -> None:
    paths = write_small_recording(tmp_path)
    header = paths["tracks"].read_text().splitlines()[0].split(",")
    assert header == list(TRACKS_COLUMNS)
    assert paths["recording_meta"].read_text().splitlines()[0].split(",") == list(RECORDING_META_COLUMNS)
    assert available_recordings(tmp_path) == ["01"]
    rec = load_recording(tmp_path, "1")
    assert rec.recording_id == "01" and rec.frame_rate_hz == 25.0 and rec.sample_time_s == 0.04
    assert rec.n_vehicles == 4 and rec.n_off_lane_rows == 0
    tracks = rec.tracks.set_index(["id", "frame"])
    assert tracks.loc[(2, 1), "x_center_m"] == pytest.approx(30.0)
    assert tracks.loc[(2, 1), "lateral_offset_m"] == pytest.approx(0.3, abs=0.006)
    assert tracks.loc[(4, 1), "lateral_offset_m"] == pytest.approx(0.3, abs=0.006)
    assert tracks.loc[(1, 1), "lateral_offset_m"] == pytest.approx(0.0, abs=0.006)
    assert tracks.loc[(2, 5), "precedingId"] == 1 and tracks.loc[(1, 5), "followingId"] == 2
    assert tracks.loc[(4, 5), "precedingId"] == 3 and tracks.loc[(3, 5), "precedingId"] == 0
    # Net gap 30 m - 4.5 m, at 30 m/s.
    assert tracks.loc[(2, 5), "dhw"] == pytest.approx(25.5) and tracks.loc[(2, 5), "thw"] == pytest.approx(0.85)
    meta = rec.tracks_meta.set_index("id")
    assert meta.loc[3, "class"] == "Truck" and meta.loc[1, "drivingDirection"] == 2
    assert meta.loc[3, "drivingDirection"] == 1 and meta.loc[1, "numFrames"] == 400
    assert meta.loc[1, "minDHW"] == -1.0


def test_relations_find_the_neighbours_on_the_left_and_right() -> None:
    # Direction 2, lanes 6 (left), 7 (ego), 8 (right); one frame.
    y = [_centre(7), _centre(6), _centre(6), _centre(8), _centre(8)]
    x = [100.0, 101.0, 130.0, 80.0, 125.0]
    rel = track_relations(np.ones(5, int), np.arange(1, 6), np.array(x), np.full(5, 4.5),
                          np.full(5, 30.0), lane_ids(y, UPPER, LOWER), np.full(5, 2), UPPER, LOWER)
    assert rel["leftAlongsideId"][0] == 2 and rel["leftPrecedingId"][0] == 3
    assert rel["rightFollowingId"][0] == 4 and rel["rightPrecedingId"][0] == 5
    assert rel["rightAlongsideId"][0] == 0 and rel["precedingId"][0] == 0


def test_lane_markings_parse_and_format() -> None:
    assert parse_lane_markings("8.51;12.59;16.43").tolist() == [8.51, 12.59, 16.43]
    assert format_lane_markings([8.5, 12.25]) == "8.50;12.25"
    with pytest.raises(DataFormatError, match="ascending"):
        parse_lane_markings("12.5;8.5")
    with pytest.raises(DataFormatError, match="not a ';'-separated list"):
        parse_lane_markings("8.5,12.5")


def _edit(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new, 1))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda p: p["tracks"].unlink(), r"01_tracks.csv does not exist; point the command"),
        (lambda p: _edit(p["tracks"], "laneId", "lane"), r"missing tracks column\(s\) \['laneId'\]"),
        (lambda p: _edit(p["tracks"], "\n1,1,", "\n1,abc,"), r"column 'id' must be numeric, found 'abc' in data row 1"),
        (lambda p: _edit(p["tracks"], "\n1,1,", "\n1,1.5,"), r"column 'id' must hold integers"),
        (lambda p: _edit(p["tracks"], "\n1,1,", "\n1,9,"), r"vehicle 9 has no row in 01_tracksMeta.csv"),
        (lambda p: _edit(p["tracks"], "\n2,1,", "\n3,1,"), r"vehicle 1 has two rows for frame 3"),
        (lambda p: p["tracks"].write_text("\n".join(
            line for line in p["tracks"].read_text().splitlines() if not line.startswith("2,1,")) + "\n"),
         r"vehicle 1 jumps from frame 1 to 3; highD tracks have one row per frame"),
        (lambda p: _edit(p["recording_meta"], ",25,", ",0,"), r"01_recordingMeta.csv: frameRate = 0 is out of range \(0, inf\) Hz"),
        (lambda p: _edit(p["recording_meta"], "8.00;11.75", "8.00;abc"), r"upperLaneMarkings = '8.00;abc;15.50;19.25' is not a ';'-separated list"),
        (lambda p: p["recording_meta"].write_text(p["recording_meta"].read_text() + p["recording_meta"].read_text().splitlines()[1] + "\n"),
         r"must hold exactly one row, found 2"),
        (lambda p: _edit(p["tracks_meta"], ",2,", ",3,"), r"drivingDirection of vehicle 1 is 3"),
        (lambda p: _edit(p["tracks"], "\n2,1,", "\n2,1,7,7,"),
         r"01_tracks.csv: malformed CSV \(Error tokenizing data. C error: Expected \d+ fields in line 3, saw \d+\); re-export"),
    ],
)
def test_loader_errors_name_the_file_and_the_problem(tmp_path: Path, mutate, match: str) -> None:
    paths = write_small_recording(tmp_path)
    mutate(paths)
    with pytest.raises(DataFormatError, match=match):
        load_recording(tmp_path, "01")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads through Linux /proc")
def test_loading_a_recording_starts_no_pyarrow_threads(tmp_path: Path) -> None:
    # pandas' pyarrow CSV engine starts pyarrow's thread pools, which race at interpreter
    # exit (apache/arrow#34314: SIGABRT about once in 100 commands); the loader must not.
    write_small_recording(tmp_path)
    script = ("import os, sys; from personalization.highd import load_recording\n"
              "count = lambda: len(os.listdir('/proc/self/task'))\n"
              "before = count(); load_recording(sys.argv[1], '01'); print(count() - before)")
    repo = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(repo)}, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "0"


def test_loader_rejects_lane_ids_that_contradict_the_direction(tmp_path: Path) -> None:
    paths = write_small_recording(tmp_path)
    meta = pd.read_csv(paths["tracks_meta"])
    meta["drivingDirection"] = 2  # the upper vehicles now claim the lower carriageway
    meta.to_csv(paths["tracks_meta"], index=False)
    with pytest.raises(DataFormatError, match="not a lane of the vehicle's carriageway"):
        load_recording(tmp_path, "01")


def test_bad_folder_and_recording_number() -> None:
    with pytest.raises(DataFormatError, match="does not exist; pass the folder"):
        load_recording("/nonexistent/highd", "01")
    with pytest.raises(ConfigError, match="is not a recording number"):
        recording_paths(".", "a1")


def test_write_tracks_recording_derives_every_column_from_the_trajectories(tmp_path: Path) -> None:
    # One vehicle per carriageway over a 0..200 m section, 40 frames at 25 Hz.
    frames = np.arange(1, 41)
    t = (frames - 1) / 25.0
    parts = []
    for vid, x_c, speed, lane in ((1, 50.0 + 30.0 * t, 30.0, 8), (2, 150.0 - 20.0 * t, -20.0, 2)):
        part = _vehicle(vid, frames, x_c, np.full(40, _centre(lane)), speed)
        parts.append(part.assign(x_center_m=x_c, y_center_m=_centre(lane)))
    tracks = pd.concat(parts[::-1], ignore_index=True)  # any row order
    write_tracks_recording(tmp_path, "02", tracks, upper=UPPER, lower=LOWER, frame_rate_hz=25,
                           vehicle_class={2: "Truck"}, speed_limit_mps=120 / 3.6, section_m=(0.0, 200.0))
    rec = load_recording(tmp_path, "02")
    first = rec.tracks.groupby("id").head(1).set_index("id")
    assert first.loc[1, "laneId"] == 8 and first.loc[2, "laneId"] == 2
    # Direction 2 looks towards +x, direction 1 towards -x.
    assert (first.loc[1, "frontSightDistance"], first.loc[1, "backSightDistance"]) == (150.0, 50.0)
    assert (first.loc[2, "frontSightDistance"], first.loc[2, "backSightDistance"]) == (150.0, 50.0)
    meta = rec.recording_meta
    assert meta["id"] == 2 and meta["speedLimit"] == 33.33 and meta["numTrucks"] == 1
    assert meta["duration"] == 1.6 and rec.tracks_meta.set_index("id").loc[2, "drivingDirection"] == 1
    with pytest.raises(DataFormatError, match=r"tracks lack column\(s\) \['y_center_m'\]"):
        write_tracks_recording(tmp_path, "03", tracks.drop(columns="y_center_m"), upper=UPPER,
                               lower=LOWER, frame_rate_hz=25)
    with pytest.raises(ConfigError, match=r"frame_rate_hz = 25.0 must be an integer"):
        write_tracks_recording(tmp_path, "03", tracks, upper=UPPER, lower=LOWER, frame_rate_hz=25.0)
