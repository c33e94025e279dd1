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

Every file is written atomically (:mod:`hwp_env.io`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path


from experiments.cli.options import number
from hwp_env.io import atomic_write_json, atomic_write_text, ensure_folder, json_ready, check_output
from personalization.highd import (
    load_recording,
)
from personalization.naturalistic import (
    FollowingRule,
    NaturalisticConfig,
    NaturalisticResult,
    analyse_recording,
    clearest_pair,
)
from personalization.similarity import AffectedTest

__all__ = ["register", "run_highd", "write_outputs"]



# --------------------------------------------------------------------------- figures


def _plot_pair(result: NaturalisticResult, index: int, path: Path) -> Path:
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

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
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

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


def write_outputs(result: NaturalisticResult, out: str | os.PathLike[str], *, source: Path,
                  seconds: float) -> Path:
    """Write the table, summary, report and figures of ``result`` into ``out``.

    Returns:
        The report path.
    """
    out = ensure_folder(out)
    atomic_write_text(out / "pairs.csv", result.table.to_csv(index=False))
    summary = {**result.summary, "settings": result.config_dict(), "source": str(source), "seconds": seconds}
    atomic_write_json(out / "summary.json", json_ready(summary), sort_keys=True)
    index = clearest_pair(result.table)
    stale = out / "fig1_clearest_pair.png"
    if index is not None:
        _plot_pair(result, index, stale)
    elif stale.exists():
        stale.unlink()
    _plot_distributions(result, out / "distributions.png")
    return atomic_write_text(out / "report.md", _report(result, source, seconds, index))


def run_highd(directory: str | os.PathLike[str], recording: str, out: str | os.PathLike[str],
              config: NaturalisticConfig = NaturalisticConfig()) -> tuple[NaturalisticResult, Path]:
    """Load, analyse and write; returns the result and the report path."""
    start = time.perf_counter()
    loaded = load_recording(directory, recording)
    check_output(out, inputs=[directory], kind="folder", force=True)  # never into the recording's folder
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
    parser.add_argument("--min-duration-s", type=number(positive=True), default=defaults_rule.min_duration_s,
                        help=f"shortest car following in one lane [s] (default {defaults_rule.min_duration_s:g})")
    parser.add_argument("--lane-change-margin-s", type=number(0.0), default=defaults_rule.lane_change_margin_s,
                        help="frames this close to a lane change are left out [s] "
                             f"(default {defaults_rule.lane_change_margin_s:g})")
    parser.add_argument("--max-lag-s", type=number(positive=True), default=defaults.max_lag_s,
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
