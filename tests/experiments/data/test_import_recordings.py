"""hwp import-drive and hwp import-gaze: the documented CSVs, their errors, and the round trip
of our own env's logs through the CSVs into the same ``hwp personalize`` profiles."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.data.import_drive import CaseOptions, export_drive_csv, import_drive
from experiments.data.import_gaze import export_gaze_csv, import_gaze
from experiments.studies.manual import run_manual_experiment
from experiments.studies.reproduce import QUICK_CONFIGS
from hwp_env.aoi_layout import default_layout, load_layout
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.logs import GAZE_AOIS, GAZE_SCHEMA, load_episode, load_table
from hwp_env.messages import echo, show_path

PAUSE_S = QUICK_CONFIGS["following"]["offset_pause_s"]


def _profiles(logs: Path) -> Path:
    return logs.with_name(f"{logs.name}-profiles.json")


@pytest.fixture(scope="module")
def manual(tmp_path_factory):
    out = tmp_path_factory.mktemp("manual")
    run_manual_experiment(out, "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=2)
    # beside the logs: an output inside the input folder is refused
    assert main(["personalize", str(out), "--out", str(_profiles(out))]) == 0
    return out


def _round_trip(manual: Path, root: Path, *, markers: bool) -> Path:
    for d in ("0", "1"):
        folder = manual / "logs" / f"driver-{d}"
        drive_csv, gaze_csv = root / f"drive-{d}.csv", root / f"gaze-{d}.csv"
        export_drive_csv(load_episode(folder / "following.parquet"), drive_csv, markers=markers)
        export_gaze_csv(load_table(folder / "following.gaze.parquet", GAZE_SCHEMA), gaze_csv, tracker_offset_s=512.25)
        log = root / "imported" / d / "following.parquet"
        assert main(["import-drive", str(drive_csv), "--driver-id", d, "--case-pause-s", str(PAUSE_S),
                     "--out", str(log)]) == 0
        assert main(["import-gaze", str(gaze_csv), "--drive", str(log),
                     "--out", str(log.with_name("following.gaze.parquet"))]) == 0
    assert main(["personalize", str(root / "imported"), "--out", str(root / "profiles.json")]) == 0
    return root / "profiles.json"


def test_round_trip_with_markers_gives_the_same_profiles(manual, tmp_path):
    ours = load_profiles(_profiles(manual))
    imported = load_profiles(_round_trip(manual, tmp_path, markers=True))
    for a, b in zip(ours, imported, strict=True):
        assert (a.driver_id, a.style, a.alpha, a.tau_s) == (b.driver_id, b.style, b.alpha, b.tau_s)
        assert dict(a.time_headway_s) == dict(b.time_headway_s)
    gaze = load_table(tmp_path / "imported" / "0" / "following.gaze.parquet", GAZE_SCHEMA)
    original = load_table(manual / "logs" / "driver-0" / "following.gaze.parquet", GAZE_SCHEMA)
    assert np.array_equal(gaze.data["aoi"], original.data["aoi"])
    assert gaze.data["time_s"].to_numpy() == pytest.approx(original.data["time_s"].to_numpy(), abs=1e-9)


def test_cases_found_without_markers(manual, tmp_path):
    ours = {p.driver_id: p for p in load_profiles(_profiles(manual))}
    imported = load_profiles(_round_trip(manual, tmp_path, markers=False))
    truth = load_episode(manual / "logs" / "driver-0" / "following.parquet").metadata["cases"]
    found = load_episode(tmp_path / "imported" / "0" / "following.parquet").metadata["cases"]
    assert [(c["stage_index"], c["offset_index"], c["direction"], c["start_s"]) for c in found] == \
        [(c["stage_index"], c["offset_index"], c["direction"], c["start_s"]) for c in truth]
    # windows end where the leader stops moving back plus the pause: at most 3 samples early
    assert max(abs(f["end_s"] - t["end_s"]) for f, t in zip(found, truth)) <= 0.061
    assert max(abs(f["magnitude_m"] - t["magnitude_m"]) for f, t in zip(found, truth)) < 0.005
    for b in imported:
        a = ours[b.driver_id]
        assert (a.style, a.tau_s) == (b.style, b.tau_s)
        assert b.alpha == pytest.approx(a.alpha, abs=1e-4)
        assert b.time_headway_s[90] == pytest.approx(a.time_headway_s[90], abs=1e-3)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


HEADER = "time_s,ego_lateral_offset_m,ego_speed_mps,leader_lateral_offset_m,leader_speed_mps,gap_m\n"


def _steady_drive(tmp_path: Path, seconds: float = 20.0) -> Path:
    """A drive log of steady following at 25 m/s, 40 m behind the leader, sampled at 10 Hz."""
    rows = "".join(f"{0.1 * i:.1f},0,25,0,25,40\n" for i in range(int(seconds * 10) + 1))
    log = tmp_path / "d.parquet"
    import_drive(_write(tmp_path / "steady.csv", HEADER + rows), log, driver_id="p1")
    return log


@pytest.mark.parametrize(("rows", "message"), [
    ("0,0,25,0,25,40\n0.1,0,abc,0,25,40\n", "column 'ego_speed_mps', row 3: 'abc' is not a number"),
    ("0,0,25,0,25,40\n0.1,0,25,,25,40\n", "column 'leader_lateral_offset_m', row 3: the leader's offset, speed"),
    ("0,0,25,0,25,40\n0.1,0,25,0,25,40\n0.2,0,25,0,25,40\n0.4,0,25,0,25,40\n",
     "column 'time_s', row 5: the drive is not sampled"),
    ("0,,25,0,25,40\n0.1,0,25,0,25,40\n", "column 'ego_lateral_offset_m', row 2: the cell is empty"),
])
def test_drive_csv_errors_name_file_column_row(tmp_path, rows, message):
    csv = _write(tmp_path / "drive.csv", HEADER + rows)
    with pytest.raises(DataFormatError) as err:
        import_drive(csv, tmp_path / "out.parquet", driver_id="x")
    assert str(err.value).startswith(f"{csv}: {message}")
    assert not (tmp_path / "out.parquet").exists()


def test_drive_csv_missing_column_and_sync_event(tmp_path):
    csv = _write(tmp_path / "drive.csv", "time_s,ego_speed_mps\n0,1\n")
    with pytest.raises(DataFormatError, match=r"no column 'ego_lateral_offset_m' \(columns: time_s, ego_speed_mps\)"):
        import_drive(csv, tmp_path / "out.parquet", driver_id="x")
    rows = "".join(f"{0.1 * i:.1f},0,25,0,25,40,{'sync' if i == 3 else ''}\n" for i in range(101))
    csv = _write(tmp_path / "sync.csv", HEADER.replace("\n", ",event\n") + rows)
    log = import_drive(csv, tmp_path / "sync.parquet", driver_id="x", case_options=CaseOptions())
    assert log.metadata["sync_time_s"] == pytest.approx(0.3)
    assert log.metadata["cases"] == [] and log.metadata["scenario"] == "free"


def test_gaze_from_screen_coordinates_synchronised(tmp_path):
    drive = _write(tmp_path / "drive.csv", HEADER.replace("\n", ",event\n") +
                   "".join(f"{0.05 * i:g},0,25,0,25,40,{'sync' if i == 20 else ''}\n" for i in range(201)))
    log = tmp_path / "d.parquet"
    import_drive(drive, log, driver_id="p1")  # sync event at drive time 1.0 s
    # tracker clock (20 Hz): sync at 101.0 s, so tracker 100.0 s is drive 0 s; 99.95 s lies before the drive
    gaze = _write(tmp_path / "gaze.csv", "time_s,x_px,y_px,event\n99.95,960,300,\n100.0,960,300,\n"
                  "100.05,960,1000,\n101.0,,,sync\n101.05,30,540,\n101.1,,,\n101.15,400,700,\n")
    out = tmp_path / "d.gaze.parquet"
    result = import_gaze(gaze, out, log)
    assert result.data["time_s"].to_numpy() == pytest.approx([0.0, 0.05, 1.05, 1.15], abs=1e-9)
    assert [GAZE_AOIS[c] for c in result.data["aoi"]] == ["front", "panel", "other", "lane_markers"]
    src = result.metadata["source"]
    assert (src["shift_s"], src["dropped_no_gaze"], src["dropped_outside_drive"]) == (-100.0, 1, 1)
    assert result.metadata["driver_id"] == "p1" and result.metadata["episode_file"] == "d.parquet"


def test_gaze_errors(tmp_path):
    log = _steady_drive(tmp_path)
    bad = _write(tmp_path / "g1.csv", "time_s,aoi,event\n0,,sync\n0.1,mirror,\n")
    with pytest.raises(DataFormatError, match=r"g1.csv: column 'aoi', row 3: 'mirror' is not an AOI"):
        import_gaze(bad, tmp_path / "d.gaze.parquet", log)
    nosync = _write(tmp_path / "g2.csv", "time_s,aoi\n0,front\n0.05,front\n")
    with pytest.raises(DataFormatError, match=r"g2.csv: no row with event 'sync' and no --gaze-sync-s"):
        import_gaze(nosync, tmp_path / "d.gaze.parquet", log)
    assert import_gaze(nosync, tmp_path / "d.gaze.parquet", log, gaze_sync_s=0.0).data["aoi"].tolist() == [1, 1]
    with pytest.raises(ConfigError, match=r"must be named \*.gaze.parquet and lie in the folder of its drive"):
        import_gaze(nosync, tmp_path / "elsewhere.parquet", log, gaze_sync_s=0.0)


def test_default_layout_round_trips_through_toml(tmp_path):
    layout = default_layout()
    assert [r.name for r in layout.regions][:3] == ["rear_mirror", "left_mirror", "right_mirror"]
    path = _write(tmp_path / "layout.toml", layout.to_toml())
    assert load_layout(path) == layout
    broken = _write(tmp_path / "bad.toml", layout.to_toml().replace('aoi = "panel"', 'aoi = "dashboard"'))
    with pytest.raises(ConfigError, match=r"regions\[3\]: aoi = 'dashboard' is not one of panel, front"):
        load_layout(broken)


# -- plausibility (issue 27, item 3) ------------------------------------------------------------------------------

FULL = "time_s,ego_lateral_offset_m,ego_speed_mps,leader_lateral_offset_m,leader_speed_mps,gap_m,ego_x_m,collision\n"


def _drive_rows(seconds: float = 20.0, rate_hz: float = 10.0) -> dict[str, np.ndarray]:
    """A plausible drive: the leader 1-2 m/s faster or slower than the ego, the gap and ego_x integrated."""
    t = np.arange(int(seconds * rate_hz) + 1) / rate_hz
    ego = 25.0 + np.sin(0.5 * t)
    leader = 25.0 + 2.0 * np.sin(0.3 * t + 1.0)
    integral = lambda v: np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])  # noqa: E731
    return {"time_s": t, "ego_lateral_offset_m": 0.1 * np.sin(t), "ego_speed_mps": ego,
            "leader_lateral_offset_m": 0.3 * np.sin(0.2 * t), "leader_speed_mps": leader,
            "gap_m": 40.0 + integral(leader - ego), "ego_x_m": integral(ego), "collision": np.zeros(t.size)}


def _drive_csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = [n for n in FULL.strip().split(",") if not np.isnan(cols[n]).all()]
    header = ",".join(names) + "\n"
    rows = zip(*(cols[n] for n in names))
    return _write(path, header + "".join(",".join(f"{v:.10g}" for v in row) + "\n" for row in rows))


def _scaled(**factors: float) -> dict[str, np.ndarray]:
    cols = _drive_rows()
    return {k: v * factors.get(k, 1.0) for k, v in cols.items()}


def _set(column: str, row: int, value: float) -> dict[str, np.ndarray]:
    cols = _drive_rows()
    cols[column] = cols[column].copy()
    cols[column][row] = value
    return cols


def _short() -> dict[str, np.ndarray]:
    return {k: v[:10] for k, v in _drive_rows().items()}


def _no_x_kmh() -> dict[str, np.ndarray]:
    cols = _scaled(ego_speed_mps=3.6, leader_speed_mps=3.6)
    cols["ego_x_m"] = np.full(cols["time_s"].size, np.nan)
    return cols


@pytest.mark.parametrize(("make", "message"), [
    pytest.param(lambda: _scaled(ego_speed_mps=3.6, leader_speed_mps=3.6),
                 "column 'ego_speed_mps' is 3.6 times the derivative of 'ego_x_m' (median over 200 steps; row 4: "
                 "90.4487 m/s against 25.1246 m/s); 'ego_speed_mps' looks like km/h: divide it by 3.6 to get m/s",
                 id="speeds-in-kmh"),
    pytest.param(lambda: _scaled(time_s=1000.0),
                 "column 'time_s': the median step 100 s is 0.01 Hz, outside the plausible 1-1000 Hz of a drive "
                 "(simulators log at 1-1000 Hz and one following case lasts over 10 s); the times look like "
                 "milliseconds: divide them by 1000 to get seconds", id="time-in-ms"),
    pytest.param(lambda: _scaled(ego_lateral_offset_m=100.0, leader_lateral_offset_m=100.0),
                 "column 'ego_lateral_offset_m', row 12: 8.41471 m is above the plausible -8 to 8 m (two lane "
                 "widths from the lane centre); the column looks like cm: divide it by 100 to get m",
                 id="offsets-in-cm"),
    pytest.param(lambda: _scaled(gap_m=-1.0),
                 "column 'gap_m', row 2: -40 m is below the plausible 0 to 1000 m (a negative gap means the cars "
                 "overlap: a collision, or leader and follower swapped); check the column's unit (m)",
                 id="negative-gaps"),
    pytest.param(lambda: _set("gap_m", 50, -3.0),
                 "column 'gap_m', row 52: -3 m is below the plausible 0 to 1000 m (a negative gap means the cars "
                 "overlap: a collision, or leader and follower swapped); check the column's unit (m)",
                 id="one-negative-gap"),
    pytest.param(lambda: _set("ego_speed_mps", 30, -2.0),
                 "column 'ego_speed_mps', row 32: -2 m/s is below the plausible 0 to 70 m/s (speeds along the lane "
                 "are never negative); check the column's unit (m/s)", id="negative-speed"),
    pytest.param(lambda: _set("gap_m", 100, 1e300),
                 "column 'gap_m', row 102: 1e+300 m is above the plausible 0 to 1000 m (no driver follows a leader "
                 "1 km ahead); check the column's unit (m)", id="gap-1e300"),
    pytest.param(lambda: {k: v[:1] for k, v in _drive_rows().items()},
                 "column 'time_s': the drive has 1 row; it needs samples at 1-1000 Hz (simulators log at 1-1000 Hz "
                 "and one following case lasts over 10 s)", id="1-row"),
    pytest.param(_short,
                 "column 'time_s': the drive lasts 0.9 s (10 rows); a drive needs at least 10 s (simulators log at "
                 "1-1000 Hz and one following case lasts over 10 s); pass the whole recording", id="10-rows"),
    pytest.param(_no_x_kmh,
                 "column 'leader_speed_mps - ego_speed_mps' is 3.6 times the derivative of 'gap_m' (median over "
                 "190 steps; row 11: 5.26127 m/s against 1.46146 m/s); 'leader_speed_mps - ego_speed_mps' looks like "
                 "km/h: divide it by 3.6 to get m/s", id="kmh-without-ego-x"),
])
def test_implausible_drives_are_refused_naming_file_column_value_and_unit(tmp_path, capsys, make, message):
    csv = _drive_csv(tmp_path / "drive.csv", make())
    out = tmp_path / "out.parquet"
    assert main(["import-drive", str(csv), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"hwp import-drive: error: {csv}: {message}\n"
    assert not out.exists()


def test_plausible_drive_and_a_collision_with_overlap_are_imported(tmp_path):
    log = import_drive(_drive_csv(tmp_path / "drive.csv", _drive_rows()), tmp_path / "a.parquet", driver_id="d")
    assert log.metadata["n_steps"] == 200
    cols = _drive_rows()
    cols["gap_m"][-1], cols["collision"][-1] = -0.4, 1.0  # the cars overlap in the collision's last sample
    log = import_drive(_drive_csv(tmp_path / "crash.csv", cols), tmp_path / "b.parquet", driver_id="d")
    assert bool(log.data["collision"].iloc[-1]) and log.metadata["terminated"] is True


def test_non_utf8_file_name_needs_a_driver_id_and_a_utf8_out(tmp_path, capsys):
    csv = _drive_csv(Path(os.fsdecode(bytes(tmp_path) + b"/dr\xffive.csv")), _drive_rows())
    out = tmp_path / "out.parquet"
    assert main(["import-drive", str(csv), "--out", str(out)]) == 2
    assert capsys.readouterr().err == ("hwp import-drive: error: driver id 'dr\\xffive' is not valid UTF-8 (a name in "
                                       "another encoding?); pass --driver-id\n")
    bad_out = Path(os.fsdecode(bytes(tmp_path) + b"/o\xff.parquet"))
    assert main(["import-drive", str(csv), "--driver-id", "d1", "--out", str(bad_out)]) == 2
    assert capsys.readouterr().err == (f"hwp import-drive: error: --out '{show_path(bad_out)}' is not valid UTF-8 (a "
                                       "name in another encoding?); name the log in UTF-8\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == [os.fsdecode(b"dr\xffive.csv")]
    assert main(["import-drive", str(csv), "--driver-id", "d1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("hwp import-drive: 201 samples, 1 stage at [90.0] km/h, 2 cases ")
    assert load_episode(out).metadata["source"]["file"] == "dr\\xffive.csv"


def test_a_binary_cell_is_echoed_short(tmp_path, capsys):
    junk = "".join(chr(c) for c in range(1, 9)) * 150  # 1.2 KB of control characters
    rows = "".join(f"{0.1 * i:.1f},0,25,0,25,40\n" for i in range(1, 201))
    csv = _write(tmp_path / "drive.csv", HEADER + f"0,0,{junk},0,25,40\n" + rows)
    assert main(["import-drive", str(csv), "--out", str(tmp_path / "o.parquet")]) == 2
    err = capsys.readouterr().err
    assert err == (f"hwp import-drive: error: {csv}: column 'ego_speed_mps', row 2: "
                   f"{echo(junk)} is not a number\n")
    assert len(err) < 250 and "(1200 characters)" in err


def _gaze(tmp_path: Path, rows: str) -> tuple[Path, Path]:
    log = _steady_drive(tmp_path)
    return _write(tmp_path / "gaze.csv", rows), log


@pytest.mark.parametrize(("rows", "message"), [
    pytest.param("time_s,aoi,event\n0,,sync\n" + "".join(f"{40 * i},front,\n" for i in range(1, 13)),
                 "column 'time_s': the median step 40 s is 0.025 Hz, outside the plausible 10-2000 Hz of a gaze "
                 "recording (eye trackers sample at 10-2000 Hz); the times look like milliseconds: divide them by "
                 "1000 to get seconds", id="time-in-ms"),
    pytest.param("time_s,x_px,y_px,event\n0,,,sync\n" + "".join(f"{0.05 * i:g},0.5,0.3,\n" for i in range(1, 13)),
                 "columns 'x_px', 'y_px': every coordinate lies within 0-1; they look normalised: multiply x by 1920 "
                 "and y by 1080 to get pixels of the layout's 1920 x 1080 screen", id="normalised"),
    pytest.param("time_s,x_px,y_px,event\n0,,,sync\n0.05,960,540,\n0.1,1e9,540,\n",
                 "column 'x_px', row 4: 1e+09 px is more than half a screen beyond the layout's 1920 x 1080 px "
                 "screen; give screen pixels (or pass the tracker's screen with --layout)", id="huge"),
    pytest.param("time_s,aoi,event\n0,,sync\n" + "".join(f"{0.05 * i:g},,\n" for i in range(1, 13)),
                 "no gaze sample: every aoi cell is empty (the tracker lost the eyes, or the export left the gaze "
                 "out); export the gaze again", id="all-blank"),
    pytest.param("time_s,x_px,y_px\n" + "".join(f"{0.05 * i:g},,\n" for i in range(1, 13)),
                 "no gaze sample: every x_px, y_px cell is empty (the tracker lost the eyes, or the export left the "
                 "gaze out); export the gaze again", id="all-blank-pixels"),
])
def test_implausible_gaze_is_refused(tmp_path, capsys, rows, message):
    gaze, log = _gaze(tmp_path, rows)
    out = tmp_path / "d.gaze.parquet"
    argv = ["import-gaze", str(gaze), "--drive", str(log), "--out", str(out)]
    assert main(argv + (["--gaze-sync-s", "0"] if "sync" not in rows else [])) == 2
    assert capsys.readouterr().err == f"hwp import-gaze: error: {gaze}: {message}\n"
    assert not out.exists()
