"""``hwp highd DIR --recording NN --out OUT``: the leader lateral-influence analysis of section 2.1.

Loads highD recording ``NN`` from ``DIR`` (the folder holding ``NN_tracks.csv``,
``NN_tracksMeta.csv`` and ``NN_recordingMeta.csv``: a licensed highD copy's ``data/``
folder, or the output of ``hwp export-highd``), extracts the car-following pairs and
analyses each (:mod:`personalization.naturalistic`). Writes into ``OUT``:

* ``pairs.csv``: one row per pair (:data:`personalization.naturalistic.PAIR_COLUMNS`);
* ``summary.json``: the recording summary and every setting used;
* ``report.md``: the headline figures, the distributions and the figures below;
* ``fig1_clearest_pair.png``: Fig. 1 style, the lateral offsets of the leader (dashed
  red) and the follower (solid blue) of the pair with the clearest response;
* ``distributions.png``: histograms of lag, alpha and tau over the affected pairs.

The outputs are built in a temporary folder inside ``OUT`` and moved into place at the
end. :func:`synthesise_recording` writes a highD-size recording in exact format with
known truth, for the benchmark (:func:`bench_highd`, to be registered as
``hwp bench highd``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from hwp_env.errors import ConfigError
from personalization.highd import (
    format_lane_markings,
    lane_ids,
    load_recording,
    track_relations,
    tracks_meta_from_tracks,
    write_recording,
)
from personalization.naturalistic import (
    FollowingRule,
    NaturalisticConfig,
    NaturalisticResult,
    analyse_recording,
    clearest_pair,
)
from personalization.similarity import AffectedTest

__all__ = [
    "SynthesisTruth",
    "bench_highd",
    "register",
    "run_highd",
    "synthesise_recording",
    "write_outputs",
]

_OUTPUTS = ("pairs.csv", "summary.json", "report.md", "fig1_clearest_pair.png", "distributions.png")


# --------------------------------------------------------------------------- figures


def _plot_pair(result: NaturalisticResult, index: int, path: Path) -> Path:
    from experiments.figures import plt, save_figure

    row = result.table.loc[index]
    pair = result.pairs[index]
    t = pair.time_s
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(t, pair.leader_offset_m, "r--", label=f"leader $V_l$ (id {pair.leader_id})")
    ax.plot(t, pair.follower_offset_m, "b-", label=f"follower $V_f$ (id {pair.follower_id})")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("lateral offset from lane centre [m]\n(+ left)")
    ax.set_title(
        f"recording {result.recording_id}: response lag {row['lag_s']:.2f} s "
        f"(r = {row['lag_correlation']:.2f}), alpha = {row['alpha_pooled']:.2f}, "
        f"tau = {row['tau_s_pooled']:.2f} s", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def _plot_distributions(result: NaturalisticResult, path: Path) -> Path:
    from experiments.figures import plt, save_figure

    hit = result.table[result.table["affected"]]
    fig, axes = plt.subplots(1, 3, figsize=(10, 3))
    for ax, (column, label) in zip(axes, (("lag_s", "response lag [s]"),
                                          ("alpha_pooled", "alpha [-]"),
                                          ("tau_s_pooled", "tau [s]"))):
        values = hit[column].dropna().to_numpy(float)
        if values.size:
            ax.hist(values, bins=min(20, max(5, values.size // 3)), color="tab:blue", alpha=0.8)
        else:
            ax.text(0.5, 0.5, "no affected pair", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("affected pairs")
    fig.suptitle(f"recording {result.recording_id}: {len(hit)} affected of {len(result.table)} pairs",
                 fontsize=10)
    return save_figure(fig, path)


def _fmt(value: float, digits: int = 2) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _report(result: NaturalisticResult, source: Path, seconds: float, clearest: int | None) -> str:
    s = result.summary
    lines = [
        f"# hwp highd: recording {result.recording_id}",
        "",
        f"Source: `{source}` ({s['n_vehicles']} vehicles, {s['n_track_rows']} track rows, "
        f"{s['frame_rate_hz']:g} Hz); analysed in {seconds:.1f} s.",
        "",
        "Car following (paper section 2.1): a follower and its `precedingId` in the same lane "
        f"for at least {result.config.rule.min_duration_s:g} s, leaving out "
        f"{result.config.rule.lane_change_margin_s:g} s around lane changes. Per pair: the "
        "lag-compensated Hausdorff affected test of the personalization pipeline, the response "
        "lag from the cross-correlation of the lateral offsets, alpha and tau from the pooled "
        "Eq. 5 fit (and the paper's grid fit, in `pairs.csv`).",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| car-following pairs | {s['n_pairs']} |",
        f"| followers | {s['n_followers']} |",
        f"| total following time | {s['following_time_s']:.0f} s |",
        f"| affected pairs | {s['n_affected']} ({100 * s['affected_share']:.1f}%) |"
        if s["n_pairs"] else "| affected pairs | 0 |",
        f"| followers with an affected pair | {_fmt(100 * s['affected_follower_share'], 1)}% |",
        f"| pairs with a lateral stimulus (leader moves >= {result.config.min_leader_motion_m:g} m) "
        f"| {s['n_pairs_with_stimulus']} (affected: {_fmt(100 * s['affected_share_with_stimulus'], 1)}%) |",
        "",
        "Over the affected pairs (median [quartiles], range):",
        "",
        "| | n | median | quartiles | range |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("lag_s", "response lag [s]"), ("alpha", "alpha [-]"), ("tau_s", "tau [s]")):
        d = s[key]
        lines.append(f"| {label} | {d['n']} | {_fmt(d['median'])} | {_fmt(d['q1'])} to {_fmt(d['q3'])} "
                     f"| {_fmt(d['min'])} to {_fmt(d['max'])} |")
    lines += ["", "The paper reports about 40% affected followers and a lag of 0.96 s in its Fig. 1 case.", ""]
    if clearest is not None:
        row = result.table.loc[clearest]
        lines += [
            f"Clearest response: follower {int(row['follower_id'])} behind leader "
            f"{int(row['leader_id'])}, frames {int(row['start_frame'])} to {int(row['end_frame'])} "
            f"({row['duration_s']:.1f} s): lag {row['lag_s']:.2f} s, correlation "
            f"{row['lag_correlation']:.2f}, alpha {row['alpha_pooled']:.2f}, tau {row['tau_s_pooled']:.2f} s.",
            "",
            "![clearest pair](fig1_clearest_pair.png)",
            "",
        ]
    else:
        lines += ["No affected pair: no Fig. 1 style figure.", ""]
    lines += ["![distributions](distributions.png)", "",
              "Settings: `" + json.dumps(result.config_dict(), sort_keys=True) + "`", ""]
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def write_outputs(result: NaturalisticResult, out: str | os.PathLike[str], *, source: Path,
                  seconds: float) -> Path:
    """Write the table, summary, report and figures of ``result`` into ``out``.

    Returns:
        The report path.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder; pass a folder")
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".highd-", dir=out))
    try:
        result.table.to_csv(work / "pairs.csv", index=False)
        summary = {**result.summary, "settings": result.config_dict(), "source": str(source),
                   "seconds": seconds}
        (work / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2, sort_keys=True) + "\n",
                                           encoding="utf-8")
        index = clearest_pair(result.table)
        if index is not None:
            _plot_pair(result, index, work / "fig1_clearest_pair.png")
        _plot_distributions(result, work / "distributions.png")
        (work / "report.md").write_text(_report(result, source, seconds, index), encoding="utf-8")
        stale = out / "fig1_clearest_pair.png"
        if index is None and stale.exists():
            stale.unlink()
        for name in _OUTPUTS:
            if (work / name).exists():
                os.replace(work / name, out / name)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out / "report.md"


def run_highd(directory: str | os.PathLike[str], recording: str, out: str | os.PathLike[str],
              config: NaturalisticConfig = NaturalisticConfig()) -> tuple[NaturalisticResult, Path]:
    """Load, analyse and write; returns the result and the report path."""
    start = time.perf_counter()
    loaded = load_recording(directory, recording)
    result = analyse_recording(loaded, config)
    seconds = time.perf_counter() - start
    report = write_outputs(result, out, source=Path(directory), seconds=seconds)
    return result, report


def register(subparsers: argparse._SubParsersAction) -> None:
    defaults_rule, defaults = FollowingRule(), NaturalisticConfig()
    parser = subparsers.add_parser(
        "highd", help="leader lateral-influence analysis of a highD-format recording (section 2.1)")
    parser.add_argument("directory", help="folder holding NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv")
    parser.add_argument("--recording", default="01", help="recording number NN (default 01)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--min-duration-s", type=float, default=defaults_rule.min_duration_s,
                        help=f"shortest car following in one lane [s] (default {defaults_rule.min_duration_s:g})")
    parser.add_argument("--lane-change-margin-s", type=float, default=defaults_rule.lane_change_margin_s,
                        help="frames this close to a lane change are left out [s] "
                             f"(default {defaults_rule.lane_change_margin_s:g})")
    parser.add_argument("--max-lag-s", type=float, default=defaults.max_lag_s,
                        help=f"largest cross-correlation lag [s] (default {defaults.max_lag_s:g})")
    parser.add_argument("--align", choices=("none", "mean"), default=defaults.affected_test.align,
                        help="affected test: compare raw offsets (none, the paper's) or move the "
                             f"follower's mean onto the leader's (default {defaults.affected_test.align})")

    def run(args: argparse.Namespace) -> int:
        config = NaturalisticConfig(
            rule=FollowingRule(args.min_duration_s, args.lane_change_margin_s),
            affected_test=AffectedTest(align=args.align), max_lag_s=args.max_lag_s)
        result, report = run_highd(args.directory, args.recording, args.out, config)
        s = result.summary
        share = f"{100 * s['affected_share']:.1f}%" if s["n_pairs"] else "n/a"
        print(f"recording {result.recording_id}: {s['n_pairs']} car-following pairs, "
              f"{s['n_affected']} affected ({share}); wrote {report}")
        return 0

    parser.set_defaults(func=run)


# --------------------------------------------------------------------------- synthetic data


@dataclass(frozen=True)
class SynthesisTruth:
    """Known truth of :func:`synthesise_recording`.

    Attributes:
        followers: One row per vehicle: ``id``, ``leader_id`` (the vehicle ahead in its
            lane, 0 for the first), ``affected``, ``alpha``, ``tau_s``.
        n_rows: Rows of the tracks file.
    """

    followers: pd.DataFrame
    n_rows: int


def _ou(rng: np.random.Generator, n: int, sd: float, correlation_s: float, dt: float) -> np.ndarray:
    a = math.exp(-dt / correlation_s)
    w = rng.standard_normal(n) * sd * math.sqrt(1.0 - a * a)
    out = lfilter([1.0], [1.0, -a], w)
    return out + sd * rng.standard_normal() * a ** np.arange(n)


def synthesise_recording(
    directory: str | os.PathLike[str],
    recording: str = "01",
    *,
    n_vehicles: int = 1000,
    affected_share: float = 0.4,
    seed: int = 0,
) -> SynthesisTruth:
    """Write a highD-size recording in exact format with known lateral responses.

    Three lanes per carriageway over a 420 m section at 25 Hz, vehicles arriving per lane
    at 1.0 to 3.0 s headways, every vehicle of a lane at the lane's speed (24, 30, 36 m/s;
    no lane changes). Each vehicle has a lane bias and an Ornstein-Uhlenbeck wander;
    an ``affected_share`` of the followers add ``alpha * (leader offset tau earlier -
    the leader's bias)`` with alpha in [0.3, 0.9] and tau in [0.4, 1.4] s. 1,000 vehicles
    give about 350,000 track rows (highD's recording 01 has 348,752).

    Returns:
        The truth per vehicle.
    """
    rng = np.random.default_rng(seed)
    rate, dt, length_m, lane_w = 25, 0.04, 420.0, 3.75
    upper = 8.0 + lane_w * np.arange(4)
    lower = upper[-1] + 2.0 + lane_w * np.arange(4)
    # (direction, laneId, speed) for the six lanes; the slow lane is the outer one.
    lanes = [(1, 2, 24.0), (1, 3, 30.0), (1, 4, 36.0), (2, 6, 36.0), (2, 7, 30.0), (2, 8, 24.0)]
    centre = {2: 0.5 * (upper[0] + upper[1]), 3: 0.5 * (upper[1] + upper[2]),
              4: 0.5 * (upper[2] + upper[3]), 6: 0.5 * (lower[0] + lower[1]),
              7: 0.5 * (lower[1] + lower[2]), 8: 0.5 * (lower[2] + lower[3])}
    per_lane = np.full(len(lanes), n_vehicles // len(lanes))
    per_lane[: n_vehicles % len(lanes)] += 1
    blocks, truth = [], []
    next_id = 1
    for (direction, lane, speed), count in zip(lanes, per_lane):
        arrivals = np.cumsum(rng.uniform(1.0, 3.0, size=count)) + rng.uniform(0, 2)
        prev: tuple[int, int, np.ndarray, float] | None = None  # id, first frame, offsets, bias
        visible_frames = int(length_m / speed * rate)
        for t0 in arrivals:
            f0 = int(round(t0 * rate)) + 1
            n = visible_frames
            truck = rng.random() < 0.15
            veh_len = rng.uniform(11.0, 16.0) if truck else rng.uniform(4.0, 5.2)
            veh_w = rng.uniform(2.4, 2.6) if truck else rng.uniform(1.7, 2.1)
            bias = rng.normal(0.0, 0.15)
            offset = bias + _ou(rng, n, 0.10, 4.0, dt)
            alpha = tau = 0.0
            affected = prev is not None and rng.random() < affected_share
            if affected:
                alpha, tau = rng.uniform(0.3, 0.9), rng.uniform(0.4, 1.4)
                pid, pf0, poff, pbias = prev
                frames = f0 + np.arange(n) - int(round(tau * rate))
                idx = np.clip(frames - pf0, 0, poff.size - 1)
                offset = bias + _ou(rng, n, 0.03, 2.0, dt) + alpha * (poff[idx] - pbias)
            frames = f0 + np.arange(n)
            s = (frames - f0) * dt * speed
            x_c = s if direction == 2 else length_m - s
            sign = -1.0 if direction == 2 else 1.0  # + left is smaller y on the lower carriageway
            y_c = centre[lane] + sign * offset
            blocks.append((next_id, frames, x_c, y_c, veh_len, veh_w,
                           speed if direction == 2 else -speed, "Truck" if truck else "Car"))
            truth.append({"id": next_id, "leader_id": prev[0] if prev else 0, "affected": affected,
                          "alpha": alpha, "tau_s": tau})
            prev = (next_id, f0, offset, bias)
            next_id += 1
    ids = np.concatenate([np.full(b[1].size, b[0]) for b in blocks])
    frames = np.concatenate([b[1] for b in blocks])
    x_c = np.concatenate([b[2] for b in blocks])
    y_c = np.concatenate([b[3] for b in blocks])
    length = np.concatenate([np.full(b[1].size, b[4]) for b in blocks])
    width = np.concatenate([np.full(b[1].size, b[5]) for b in blocks])
    xv = np.concatenate([np.full(b[1].size, b[6]) for b in blocks])
    direction = np.where(xv < 0, 1, 2)
    yv = np.gradient(y_c) / dt
    tracks = pd.DataFrame({
        "frame": frames, "id": ids, "x": x_c - 0.5 * length, "y": y_c - 0.5 * width,
        "width": length, "height": width, "xVelocity": xv, "yVelocity": yv,
        "xAcceleration": 0.0, "yAcceleration": np.gradient(yv) / dt,
    })
    tracks["laneId"] = lane_ids(y_c, upper, lower)
    relations = track_relations(frames, ids, x_c, length, np.abs(xv), tracks["laneId"].to_numpy(),
                                direction, upper, lower)
    for name, values in relations.items():
        tracks[name] = values
    tracks["frontSightDistance"] = np.where(direction == 2, length_m - x_c, x_c)
    tracks["backSightDistance"] = length_m - tracks["frontSightDistance"]
    classes = {b[0]: b[7] for b in blocks}
    tracks_meta = tracks_meta_from_tracks(tracks, classes)
    meta = {
        "id": int(recording), "frameRate": rate, "locationId": 0, "speedLimit": -1.0,
        "month": "sim", "weekDay": "sim", "startTime": "00:00",
        "duration": float(frames.max()) / rate,
        "totalDrivenDistance": float(tracks_meta["traveledDistance"].sum()),
        "totalDrivenTime": float(tracks_meta["numFrames"].sum()) / rate,
        "numVehicles": int(len(tracks_meta)),
        "numCars": int((tracks_meta["class"] == "Car").sum()),
        "numTrucks": int((tracks_meta["class"] == "Truck").sum()),
        "upperLaneMarkings": format_lane_markings(upper),
        "lowerLaneMarkings": format_lane_markings(lower),
    }
    write_recording(directory, recording, tracks, tracks_meta, meta)
    return SynthesisTruth(pd.DataFrame(truth), int(len(tracks)))


def bench_highd(rounds: int = 3, n_vehicles: int = 1000, seed: int = 0,
                out: Callable[[str], None] = print) -> dict[str, float]:
    """Time load + extract + analyse of a synthesised highD-size recording.

    The recording is written once to a temporary folder (not timed); each round loads
    it from disk, extracts the pairs and analyses them. Prints and returns the median.
    """
    with tempfile.TemporaryDirectory(prefix="hwp-bench-highd-") as tmp:
        truth = synthesise_recording(tmp, "01", n_vehicles=n_vehicles, seed=seed)
        times, load_times = [], []
        result = None
        for _ in range(rounds):
            start = time.perf_counter()
            recording = load_recording(tmp, "01")
            loaded = time.perf_counter()
            result = analyse_recording(recording)
            times.append(time.perf_counter() - start)
            load_times.append(loaded - start)
    assert result is not None
    figures = {
        "track_rows": float(truth.n_rows), "vehicles": float(n_vehicles),
        "pairs": float(result.summary["n_pairs"]),
        "seconds_median": float(np.median(times)), "load_seconds_median": float(np.median(load_times)),
        "affected_share": float(result.summary["affected_share"]),
    }
    out(f"highd   rows={truth.n_rows}  vehicles={n_vehicles}  pairs={result.summary['n_pairs']}  "
        f"load+extract+analyse {figures['seconds_median']:.2f} s (load {figures['load_seconds_median']:.2f} s; "
        f"median of {rounds})  affected share {figures['affected_share']:.2f}")
    return figures

