"""``hwp import-gaze CSV --out GAZE --drive LOG [--layout aoi.toml]``: eye tracking as ``hwp.gaze/1``.

The gaze CSV (``docs/recordings.md``) has the tracker's ``time_s`` and either an ``aoi``
label per sample (``panel``, ``front``, ``lane_markers``, ``other``, their codes 0-3, or a
region name of the layout) or screen coordinates ``x_px, y_px`` mapped to AOIs by the
screen layout (:mod:`hwp_env.aoi_layout`, the default one unless ``--layout``). Tracker
time becomes drive time through the sync event: the tracker time of the CSV row whose
``event`` is ``sync`` (or ``--gaze-sync-s``) meets the drive's ``sync_time_s`` metadata
(0, the episode start, if the drive has none). Samples without gaze (blinks, lost
tracking) and outside the drive are dropped and counted in the metadata.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.cli.options import FORCE_FLAG, add_force_option, number
from hwp_env.aoi_layout import AoiLayout, default_layout, load_layout
from hwp_env.csv_tables import first_row, numeric_column, read_csv_table
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.io import atomic_write_text, check_output
from hwp_env.messages import echo, plural, require_utf8, show_path
from hwp_env.plausibility import GAZE_SAMPLING, check_sampling, check_screen_coordinates
from hwp_env.logs import (
    GAZE_AOIS,
    GAZE_SCHEMA,
    TableLog,
    load_episode,
    load_table,
    write_table,
)

__all__ = ["GAZE_CSV_FORMAT", "export_gaze_csv", "import_gaze", "register"]

GAZE_CSV_FORMAT = "hwp.gaze_csv/1"
RECORDINGS_DOC = "docs/recordings.md"
GAZE_SUFFIX = ".gaze.parquet"


def _aoi_from_labels(table: pd.DataFrame, path: Path, layout: AoiLayout) -> np.ndarray:
    """AOI codes from the ``aoi`` column; -1 where the cell is empty (no gaze)."""
    codes = np.full(len(table), -1, dtype=np.int16)
    for i, cell in enumerate(str(c) for c in table["aoi"].tolist()):
        if cell == "":
            continue
        label = cell.lower()
        if label in GAZE_AOIS:
            codes[i] = GAZE_AOIS.index(label)
        elif label.isdigit() and int(label) < len(GAZE_AOIS):
            codes[i] = int(label)
        elif layout.region_aoi(label) is not None:
            codes[i] = GAZE_AOIS.index(layout.region_aoi(label))  # type: ignore[arg-type]
        else:
            names = ", ".join([*GAZE_AOIS, *(r.name for r in layout.regions)])
            raise DataFormatError(f"{path}: column 'aoi', row {i + first_row}: {echo(cell)} is not an AOI; use one of "
                                  f"{names} or a code 0-{len(GAZE_AOIS) - 1}")
    return codes


def _aoi_codes(table: pd.DataFrame, path: Path, layout: AoiLayout) -> np.ndarray:
    if "aoi" in table.columns:
        return _aoi_from_labels(table, path, layout)
    if not {"x_px", "y_px"} <= set(table.columns):
        raise DataFormatError(f"{path}: no column 'aoi' and no columns 'x_px', 'y_px' (columns: "
                              f"{', '.join(table.columns)}); a gaze CSV needs AOI labels or screen coordinates "
                              f"(see {RECORDINGS_DOC})")
    x = numeric_column(table, "x_px", path, allow_empty=True)
    y = numeric_column(table, "y_px", path, allow_empty=True)
    half = np.flatnonzero(np.isfinite(x) != np.isfinite(y))
    if half.size:
        raise DataFormatError(f"{path}: column 'y_px', row {half[0] + first_row}: x_px and y_px must be both given "
                              "or both empty (no gaze)")
    check_screen_coordinates(x, y, layout.width_px, layout.height_px, where=show_path(path))
    codes = layout.aoi_codes(np.nan_to_num(x, nan=-1.0), np.nan_to_num(y, nan=-1.0))
    codes[~np.isfinite(x)] = -1
    return codes


def _tracker_sync_s(table: pd.DataFrame, times: np.ndarray, path: Path, gaze_sync_s: float | None) -> float:
    rows = (np.flatnonzero(table["event"].str.lower().to_numpy(dtype=str) == "sync")
            if "event" in table.columns else np.zeros(0, dtype=int))
    if rows.size > 1:
        raise DataFormatError(f"{path}: column 'event', row {rows[1] + first_row}: a second 'sync' event; keep one")
    if rows.size and gaze_sync_s is not None:
        raise ConfigError(f"{path} has a sync row (row {rows[0] + first_row}) and --gaze-sync-s was given; use one")
    if rows.size:
        return float(times[rows[0]])
    if gaze_sync_s is None:
        raise DataFormatError(f"{path}: no row with event 'sync' and no --gaze-sync-s; the gaze cannot be aligned "
                              f"with the drive (see {RECORDINGS_DOC}, 'Synchronisation')")
    return float(gaze_sync_s)


def import_gaze(csv_path: str | os.PathLike[str], out: str | os.PathLike[str], drive: str | os.PathLike[str], *,
                layout: AoiLayout | None = None, gaze_sync_s: float | None = None, force: bool = False) -> TableLog:
    """Convert a gaze CSV into the ``hwp.gaze/1`` log of ``drive`` and return it loaded.

    Raises:
        DataFormatError: a bad cell (naming file, column and row), no sync event, or no
            sample inside the drive.
        ConfigError: ``out`` not beside ``drive`` or not named ``*.gaze.parquet``.
    """
    path, drive = Path(csv_path), Path(drive)
    out = check_output(out, inputs=[csv_path, drive], force=force, force_flag=FORCE_FLAG)
    require_utf8(out, "--out", "name the gaze log in UTF-8")
    if not out.name.endswith(GAZE_SUFFIX) or out.resolve().parent != drive.resolve().parent:
        raise ConfigError(f"--out {out} must be named *{GAZE_SUFFIX} and lie in the folder of its drive {drive} "
                          "(hwp personalize pairs them there)")
    log = load_episode(drive)
    layout = layout or default_layout()
    table = read_csv_table(path, what="gaze CSV", required=["time_s"], doc=RECORDINGS_DOC)
    times = numeric_column(table, "time_s", path, allow_empty=False, unit="s")
    back = np.flatnonzero(np.diff(times) < 0)
    if back.size:
        raise DataFormatError(f"{path}: column 'time_s', row {back[0] + 1 + first_row}: time goes backwards; "
                              "sort the samples by time")
    check_sampling(times, GAZE_SAMPLING, where=show_path(path))
    is_sync = (table["event"].str.lower().to_numpy(dtype=str) == "sync") if "event" in table.columns \
        else np.zeros(len(table), dtype=bool)
    codes = _aoi_codes(table, path, layout)
    shift = float(log.metadata.get("sync_time_s", 0.0)) - _tracker_sync_s(table, times, path, gaze_sync_s)
    drive_t = times + shift
    end = float(log.data["time_s"].iloc[-1])
    if not ((codes >= 0) & ~is_sync).any():
        column = "aoi" if "aoi" in table.columns else "x_px, y_px"
        raise DataFormatError(f"{path}: no gaze sample: every {column} cell is empty (the tracker lost the eyes, "
                              "or the export left the gaze out); export the gaze again")
    keep = (codes >= 0) & ~is_sync & (drive_t >= -1e-9) & (drive_t <= end + 1e-9)
    if not keep.any():
        raise DataFormatError(f"{path}: no gaze sample falls inside the drive (0-{end:g} s after synchronisation, "
                              f"shift {shift:+g} s); check the sync event")
    t_kept = np.maximum(drive_t[keep], 0.0)
    rate = 1.0 / float(np.median(np.diff(t_kept))) if t_kept.size > 1 else float("nan")
    metadata = {"driver_id": str(log.metadata.get("driver_id", drive.stem)),
                "scenario": "following" if log.metadata.get("cases") else "free",
                "sample_rate_hz": round(rate, 3), "episode_file": drive.name,
                "source": {"format": GAZE_CSV_FORMAT, "file": show_path(path.name), "shift_s": shift,
                           "dropped_no_gaze": int(((codes < 0) & ~is_sync).sum()),
                           "dropped_outside_drive": int(((codes >= 0) & ~is_sync & ~keep).sum()),
                           "mapping": "aoi labels" if "aoi" in table.columns else "screen layout"}}
    frame = pd.DataFrame({"time_s": t_kept.astype("float64"), "aoi": codes[keep].astype("int16")})
    write_table(frame, out, GAZE_SCHEMA, metadata)
    return load_table(out, GAZE_SCHEMA)


def export_gaze_csv(gaze: TableLog, out: str | os.PathLike[str], *, tracker_offset_s: float = 0.0) -> Path:
    """Write a gaze log as a gaze CSV with AOI labels and a sync row at drive time 0.

    Args:
        tracker_offset_s: added to every time (the tracker's clock at the drive's start).
    """
    d = gaze.data
    table = pd.DataFrame({"time_s": np.concatenate([[tracker_offset_s], d["time_s"].to_numpy() + tracker_offset_s]),
                          "aoi": ["", *(GAZE_AOIS[c] for c in d["aoi"].to_numpy())],
                          "event": ["sync", *([""] * len(d))]})
    return atomic_write_text(out, table.to_csv(index=False))


def _main(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout) if args.layout else None
    gaze = import_gaze(args.csv, args.out, args.drive, layout=layout, gaze_sync_s=args.gaze_sync_s, force=args.force)
    source = gaze.metadata["source"]
    shares = np.bincount(gaze.data["aoi"].to_numpy(), minlength=len(GAZE_AOIS)) / len(gaze.data)
    print(f"hwp import-gaze: {plural(len(gaze.data), 'sample')} at {gaze.metadata['sample_rate_hz']:g} Hz ({source['mapping']}, "
          f"shift {source['shift_s']:+g} s; dropped {source['dropped_no_gaze']} without gaze and "
          f"{source['dropped_outside_drive']} outside the drive); "
          + ", ".join(f"{a} {100 * s:.1f} %" for a, s in zip(GAZE_AOIS, shares)) + f"; written to {show_path(args.out)}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import-gaze", help="eye-tracking samples (CSV) as the hwp.gaze/1 log of a drive",
        description="Convert a gaze CSV (time_s and aoi labels, or x_px, y_px screen coordinates mapped by the "
                    "screen layout; an event column with one 'sync' row) into the hwp.gaze/1 log of DRIVE, "
                    "synchronised by the sync event. Format: docs/recordings.md.")
    parser.add_argument("csv", metavar="CSV", help="the gaze CSV")
    parser.add_argument("--out", required=True, help="gaze log to write, <name>.gaze.parquet beside the drive log")
    parser.add_argument("--drive", required=True, metavar="LOG", help="the drive's hwp.episode/1 log")
    parser.add_argument("--layout", default=None, metavar="TOML",
                        help="screen layout for x_px/y_px (default: hwp_env/data/aoi-layout.toml)")
    parser.add_argument("--gaze-sync-s", type=number(), default=None, metavar="S",
                        help="tracker time of the sync event, when the CSV has no sync row")
    add_force_option(parser, "an existing gaze log at --out (e.g. a re-import after fixing the CSV)")
    parser.set_defaults(func=_main)
