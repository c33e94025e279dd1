"""Recorded car-following pairs: one human follower behind one leader, longitudinal only.

Two file formats are read (both documented in ``docs/car-following-calibration.md``):

* **FHWA** (``run-<run>-veh-<follower id>-pair-<pair id>.csv``): the U.S. FHWA human
  car-following pairs, columns ``timestamp, xLeaderReal, vLeaderReal, xFollowerReal,
  vFollowerReal, spacing, run_no, follower_id, leader_id`` (others are ignored).
* **generic**: the documented format for users' own data, columns ``time_s,
  leader_position_m, leader_speed_mps, follower_position_m, follower_speed_mps`` and
  optionally ``gap_m`` (net gap, bumper to bumper) and ``driver_id``.

The format is recognised from the header. Every problem with a file raises
:class:`~hwp_env.errors.DataFormatError` with a one-line message naming the file, the
column or line and how to fix it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from hwp_env.checks import check_scalar, show_value
from hwp_env.errors import DataFormatError
from hwp_env.io import atomic_write_text
from hwp_env.messages import show_path
from hwp_env.plausibility import GAP, PAIR_SAMPLING, SPEED, check_derivative, check_range, check_sampling

__all__ = [
    "DEFAULT_VEHICLE_LENGTH_M",
    "FHWA_COLUMNS",
    "GENERIC_COLUMNS",
    "MIN_CALIBRATION_DURATION_S",
    "CarFollowingPair",
    "expand_paths",
    "load_pair",
    "load_pairs",
    "save_generic_csv",
]

#: Leader length [m] used to turn positions into a net gap when a file gives no gap.
DEFAULT_VEHICLE_LENGTH_M = 5.0

#: Required columns of the FHWA format (file column -> meaning).
FHWA_COLUMNS: dict[str, str] = {
    "timestamp": "time [s]",
    "xLeaderReal": "leader position [m]",
    "vLeaderReal": "leader speed [m/s]",
    "xFollowerReal": "follower position [m]",
    "vFollowerReal": "follower speed [m/s]",
    "spacing": "net gap [m]",
    "run_no": "run number",
    "follower_id": "follower vehicle id",
}

#: Required columns of the generic format.
GENERIC_COLUMNS: dict[str, str] = {
    "time_s": "time [s]",
    "leader_position_m": "leader front position along the lane [m]",
    "leader_speed_mps": "leader speed [m/s]",
    "follower_position_m": "follower front position along the lane [m]",
    "follower_speed_mps": "follower speed [m/s]",
}
#: Optional columns of the generic format.
GENERIC_OPTIONAL_COLUMNS: dict[str, str] = {
    "gap_m": "net gap, leader rear to follower front [m]",
    "driver_id": "follower driver id (one value per file)",
}

_FHWA_NAME = re.compile(r"run-(?P<run>[^-]+)-veh-(?P<veh>[^-]+)-pair-(?P<pair>[^-]+)$")
# Largest spread [m] of (leader position - follower position - gap) accepted as "one
# vehicle length"; above it the gap column and the positions disagree.
_LENGTH_TOLERANCE_M = 0.5
_MIN_ROWS = 2
#: Shortest pair ``hwp calibrate-idm`` calibrates [s]: shorter pairs cannot identify the
#: IDM parameters (derived from refits of cut FHWA pairs, docs/calibration.md).
MIN_CALIBRATION_DURATION_S = 15.0


@dataclass(frozen=True, eq=False)
class CarFollowingPair:
    """One recorded car-following pair (arrays share one time base).

    Attributes:
        pair_id: Unique id of the pair (the file stem for FHWA files).
        driver_id: Id of the human follower; pairs with the same id are the same driver.
        time_s: Sample times [s], strictly increasing.
        leader_position_m: Leader position [m].
        leader_speed_mps: Leader speed [m/s].
        follower_position_m: Follower position [m].
        follower_speed_mps: Follower speed [m/s].
        gap_m: Net gap [m] = leader position - follower position - vehicle_length_m.
        vehicle_length_m: Leader length [m] used (or implied) by the gap.
        source: File the pair was read from ("" when built in memory).
    """

    pair_id: str
    driver_id: str
    time_s: np.ndarray = field(repr=False)
    leader_position_m: np.ndarray = field(repr=False)
    leader_speed_mps: np.ndarray = field(repr=False)
    follower_position_m: np.ndarray = field(repr=False)
    follower_speed_mps: np.ndarray = field(repr=False)
    gap_m: np.ndarray = field(repr=False)
    vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M
    source: str = ""

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for name in (
            "leader_position_m",
            "leader_speed_mps",
            "follower_position_m",
            "follower_speed_mps",
            "gap_m",
        ):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"CarFollowingPair.{name} has {len(getattr(self, name))} samples, "
                    f"time_s has {n}; give every array the same length"
                )
        if n < _MIN_ROWS:
            raise ValueError(f"CarFollowingPair needs at least {_MIN_ROWS} samples, got {n}")

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return len(self.time_s)

    @property
    def duration_s(self) -> float:
        """Recorded duration [s] (last time minus first time)."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def relative_speed_mps(self) -> np.ndarray:
        """Leader speed minus follower speed [m/s] (negative while closing in)."""
        return self.leader_speed_mps - self.follower_speed_mps


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Expand directories into their ``*.csv`` files (sorted); keep files as given.

    Only the directory's own files are taken, not its subfolders' (a data folder often
    keeps other recordings in subfolders); a directory whose CSVs are all in subfolders
    is refused with the subfolders to pass instead.

    Raises:
        DataFormatError: if a path does not exist or a directory holds no CSV file.
    """
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            found = sorted(p for p in path.glob("*.csv") if p.is_file())
            if not found:
                raise DataFormatError(_no_csv_message(path))
            out.extend(found)
        elif path.is_file():
            out.append(path)
        else:
            raise DataFormatError(f"{path}: no such file or directory; check the path")
    return out


def _no_csv_message(path: Path) -> str:
    """Why a directory gave no CSV, naming the subfolders that hold some."""
    folders = sorted({p.parent for p in path.rglob("*.csv") if p.is_file()})
    if not folders:
        return (f"{path}: directory holds no *.csv file; pass car-following CSV files "
                "or a directory that contains them")
    shown = " ".join(str(f) for f in folders[:3]) + (" ..." if len(folders) > 3 else "")
    count = sum(1 for _ in path.rglob("*.csv"))
    return (f"{path}: no *.csv directly in this directory, {count} in {len(folders)} subfolder(s); "
            f"pass the subfolder(s) instead, e.g. {shown} (subfolders are not searched)")


def load_pairs(
    paths: Iterable[str | Path], *, vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M
) -> list[CarFollowingPair]:
    """Load every pair in ``paths`` (files or directories of ``*.csv``).

    Raises:
        DataFormatError: on any malformed file, or two files with the same pair id.
    """
    pairs = [load_pair(p, vehicle_length_m=vehicle_length_m) for p in expand_paths(paths)]
    seen: dict[str, str] = {}
    for pair in pairs:
        if pair.pair_id in seen:
            raise DataFormatError(
                f"{pair.source}: pair id {pair.pair_id!r} already read from "
                f"{seen[pair.pair_id]}; pass each pair once (file stems must be unique)"
            )
        seen[pair.pair_id] = pair.source
    return pairs


def load_pair(
    path: str | Path, *, vehicle_length_m: float = DEFAULT_VEHICLE_LENGTH_M
) -> CarFollowingPair:
    """Load one pair from an FHWA or generic car-following CSV file.

    Args:
        path: CSV file.
        vehicle_length_m: Leader length [m] used to compute the net gap when a generic
            file has no ``gap_m`` column.

    Raises:
        DataFormatError: if the file cannot be read, misses columns, has non-numeric
            values or NaNs, non-increasing time, negative speed or a negative gap.
        ConfigError: ``vehicle_length_m`` is negative or not a number (when it is used).
    """
    path = Path(path)
    try:
        frame = pd.read_csv(path, **_dialect(path))
    except FileNotFoundError:
        raise DataFormatError(f"{path}: no such file; check the path") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise DataFormatError(
            f"{path}: not a readable CSV file ({reason}); save it as comma-separated text "
            "with one header line"
        ) from None
    if frame.empty:
        raise DataFormatError(
            f"{path}: header only, no data rows; a car-following pair needs at least "
            f"{_MIN_ROWS} samples (and {MIN_CALIBRATION_DURATION_S:g} s to be calibrated)"
        )
    columns = set(frame.columns)
    if "xLeaderReal" in columns or "timestamp" in columns:
        return _from_fhwa(frame, path)
    return _from_generic(frame, path, vehicle_length_m)


def _dialect(path: Path) -> dict[str, str]:
    """``read_csv`` options of the file: semicolon-separated when the header has semicolons
    and no commas (a spreadsheet export in many European locales), then with decimal
    commas when the first data line has commas; plain comma-separated otherwise."""
    try:
        with path.open(encoding="utf-8", errors="replace") as handle:
            header, first = handle.readline(), handle.readline()
    except OSError:
        return {}
    if ";" in header and "," not in header:
        return {"sep": ";", "decimal": ","} if "," in first else {"sep": ";"}
    return {}


def save_generic_csv(pair: CarFollowingPair, path: str | Path) -> None:
    """Write ``pair`` in the generic format (with ``gap_m`` and ``driver_id``), atomically."""
    frame = pd.DataFrame(
        {
            "time_s": pair.time_s,
            "leader_position_m": pair.leader_position_m,
            "leader_speed_mps": pair.leader_speed_mps,
            "follower_position_m": pair.follower_position_m,
            "follower_speed_mps": pair.follower_speed_mps,
            "gap_m": pair.gap_m,
            "driver_id": pair.driver_id,
        }
    )
    atomic_write_text(path, frame.to_csv(index=False))


def _require_columns(frame: pd.DataFrame, path: Path, required: Sequence[str], fmt: str) -> None:
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise DataFormatError(
            f"{path}: missing column(s) {', '.join(missing)} for the {fmt} car-following "
            f"format; the header must contain {', '.join(required)} "
            "(see docs/car-following-calibration.md)"
        )


def _numeric(frame: pd.DataFrame, column: str, path: Path) -> np.ndarray:
    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raw = frame[column].iloc[row]
        # Line numbers count the header as line 1, as an editor shows them.
        raise DataFormatError(
            f"{path}: column {column} line {row + 2} is {show_value(raw)}, not a finite number; "
            f"fill in or drop that row ({int(bad.sum())} such value(s) in the column)"
        )
    return values


def _single_value(frame: pd.DataFrame, column: str, path: Path) -> str:
    values = frame[column].dropna().unique()
    if len(values) != 1:
        raise DataFormatError(
            f"{path}: column {column} must hold one value for the whole file, found "
            f"{len(values)}; split the file into one pair per file"
        )
    value = values[0]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return str(value)


def _from_fhwa(frame: pd.DataFrame, path: Path) -> CarFollowingPair:
    _require_columns(frame, path, list(FHWA_COLUMNS), "FHWA")
    run = _single_value(frame, "run_no", path)
    follower = _single_value(frame, "follower_id", path)
    match = _FHWA_NAME.match(path.stem)
    pair_id = path.stem if match else f"run-{run}-veh-{follower}-{path.stem}"
    arrays = {
        "time_s": _numeric(frame, "timestamp", path),
        "leader_position_m": _numeric(frame, "xLeaderReal", path),
        "leader_speed_mps": _numeric(frame, "vLeaderReal", path),
        "follower_position_m": _numeric(frame, "xFollowerReal", path),
        "follower_speed_mps": _numeric(frame, "vFollowerReal", path),
        "gap_m": _numeric(frame, "spacing", path),
    }
    names = {
        "time_s": "timestamp",
        "leader_speed_mps": "vLeaderReal",
        "follower_speed_mps": "vFollowerReal",
        "gap_m": "spacing",
        "leader_position_m": "xLeaderReal",
        "follower_position_m": "xFollowerReal",
    }
    return _build(arrays, names, path, pair_id, f"run-{run}-veh-{follower}", None)


def _from_generic(frame: pd.DataFrame, path: Path, vehicle_length_m: float) -> CarFollowingPair:
    _require_columns(frame, path, list(GENERIC_COLUMNS), "generic")
    arrays = {name: _numeric(frame, name, path) for name in GENERIC_COLUMNS}
    if "gap_m" in frame.columns:
        arrays["gap_m"] = _numeric(frame, "gap_m", path)
        length = None
    else:
        check_scalar(vehicle_length_m, "vehicle_length_m", min_val=0.0, unit="m")
        arrays["gap_m"] = (
            arrays["leader_position_m"] - arrays["follower_position_m"] - vehicle_length_m
        )
        length = float(vehicle_length_m)
    driver = _single_value(frame, "driver_id", path) if "driver_id" in frame.columns else path.stem
    names = {name: name for name in arrays}
    return _build(arrays, names, path, path.stem, driver, length)


def _check_physics(arrays: dict[str, np.ndarray], names: dict[str, str], path: Path) -> None:
    """Sampling, each speed against its position's derivative (km/h, mph, ms), then ranges."""
    where = show_path(path)
    check_sampling(arrays["time_s"], PAIR_SAMPLING, where=where, column=names["time_s"])
    def ranges() -> None:
        for who in ("leader", "follower"):
            check_range(arrays[f"{who}_speed_mps"], SPEED, where=where, column=names[f"{who}_speed_mps"])
        check_range(np.maximum(arrays["gap_m"], 0.0), GAP, where=where,
                    column=names.get("gap_m", "gap (from positions)"))

    for who in ("leader", "follower"):  # the derivative tells km/h from mph; a range names a 1e308 better
        check_derivative(arrays["time_s"], arrays[f"{who}_position_m"], arrays[f"{who}_speed_mps"], where=where,
                         position_column=names[f"{who}_position_m"], rate_column=names[f"{who}_speed_mps"],
                         explain=ranges)
    ranges()


def _build(
    arrays: dict[str, np.ndarray],
    names: dict[str, str],
    path: Path,
    pair_id: str,
    driver_id: str,
    vehicle_length_m: float | None,
) -> CarFollowingPair:
    n = len(arrays["time_s"])
    if n < _MIN_ROWS:
        raise DataFormatError(
            f"{path}: {n} data row(s); a car-following pair needs at least {_MIN_ROWS} samples"
        )
    steps = np.diff(arrays["time_s"])
    if (steps <= 0).any():
        row = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise DataFormatError(
            f"{path}: column {names['time_s']} is not strictly increasing at line {row + 2} "
            f"({show_value(arrays['time_s'][row - 1])} then {show_value(arrays['time_s'][row])}); sort the rows "
            "by time and drop duplicate samples"
        )
    for key in ("leader_speed_mps", "follower_speed_mps"):
        negative = arrays[key] < 0.0
        if negative.any():
            row = int(np.flatnonzero(negative)[0])
            raise DataFormatError(
                f"{path}: column {names[key]} line {row + 2} is negative "
                f"({show_value(arrays[key][row])} m/s); speeds must be >= 0 m/s along the lane"
            )
    _check_physics(arrays, names, path)
    negative = arrays["gap_m"] < 0.0
    if negative.any():
        row = int(np.flatnonzero(negative)[0])
        what = names.get("gap_m", "gap (from positions)")
        raise DataFormatError(
            f"{path}: negative spacing {arrays['gap_m'][row]:.3f} m in {what} at line "
            f"{row + 2}; the follower is ahead of the leader's rear there: check that the "
            "leader and follower columns are not swapped and that the vehicle length is right"
        )
    implied = arrays["leader_position_m"] - arrays["follower_position_m"] - arrays["gap_m"]
    if vehicle_length_m is None:
        if np.ptp(implied) > _LENGTH_TOLERANCE_M:
            row = int(np.argmax(np.abs(implied - np.median(implied))))
            raise DataFormatError(
                f"{path}: the gap column disagrees with the positions by "
                f"{np.ptp(implied):.2f} m (worst at line {row + 2}); the gap must be leader "
                "position - follower position - one constant vehicle length"
            )
        vehicle_length_m = float(np.median(implied))
    return CarFollowingPair(
        pair_id=pair_id,
        driver_id=driver_id,
        vehicle_length_m=round(vehicle_length_m, 6),
        source=str(path),
        **arrays,
    )
