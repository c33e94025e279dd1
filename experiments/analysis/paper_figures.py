"""Analogs of the paper's figures, drawn from hwp results (matplotlib, written atomically).

Each function takes plain tables (the personalization result's driver and case tables, a
validation metrics table, an episode log) so it works on simulated and recorded studies.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments.analysis.figures import plt, save_figure

__all__ = ["plot_case_grid", "plot_gaze_groups", "plot_affected_share", "plot_clustering",
           "plot_measure_by_algorithm"]

_STYLE_COLORS = {"affected": "tab:red", "unaffected": "tab:blue"}
_ALGORITHM_COLORS = {"P": "tab:green", "C1": "tab:orange", "C2": "tab:purple"}


def plot_case_grid(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]], affected: Mapping[int, bool],
                   path: str | os.PathLike[str], title: str = "") -> Path:
    """Fig. 5: ego (solid red) and leader (dashed blue) lateral offsets per case.

    Columns are stages, rows offsets; affected cases have a green background.
    """
    stages = sorted({c["stage_index"] for c in cases})
    offsets = sorted({c["offset_index"] for c in cases})
    fig, axes = plt.subplots(len(offsets), len(stages), figsize=(3.0 * len(stages), 1.7 * len(offsets)),
                             sharex=True, sharey=True, squeeze=False)
    t = data["time_s"].to_numpy()
    for case in cases:
        ax = axes[offsets.index(case["offset_index"])][stages.index(case["stage_index"])]
        inside = (t >= case["start_s"]) & (t <= case["end_s"])
        if affected.get(case["index"], False):
            ax.set_facecolor("#d9f2d9")
        ax.plot(t[inside] - case["start_s"], data["leader_lateral_offset_m"].to_numpy()[inside], "--",
                color="tab:blue", lw=1)
        ax.plot(t[inside] - case["start_s"], data["ego_lateral_offset_m"].to_numpy()[inside],
                color="tab:red", lw=1)
        ax.set_title(f"case{case['index']}", fontsize=8)
        ax.grid(alpha=0.3)
    for k, stage in enumerate(stages):
        speed = next(c.get("stage_speed_kmh") for c in cases if c["stage_index"] == stage)
        axes[-1][k].set_xlabel(f"t [s]  ({speed:.0f} km/h)" if speed else "t [s]")
    for j in range(len(offsets)):
        axes[j][0].set_ylabel("lateral [m]")
    fig.suptitle(title or "Trajectory similarity per case (green: affected)")
    return save_figure(fig, path)


def plot_gaze_groups(proportions: pd.DataFrame, path: str | os.PathLike[str],
                     anova: pd.DataFrame | None = None) -> Path:
    """Figs. 4 and 10: gaze share per AOI, by group and scenario.

    Args:
        proportions: one row per driver with ``style``, ``scenario`` (``following`` or
            ``free``) and one column per AOI [%].
        anova: optional per-AOI ANOVA (index AOI, columns F, p) of the following scenario.
    """
    aois = [c for c in ("panel", "front", "lane_markers", "other") if c in proportions.columns]
    scenarios = [s for s in ("free", "following") if s in set(proportions["scenario"])]
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 3.6), squeeze=False)
    width = 0.38
    for ax, scenario in zip(axes[0], scenarios):
        rows = proportions[proportions["scenario"] == scenario]
        x = np.arange(len(aois))
        for k, style in enumerate(("affected", "unaffected")):
            group = rows[rows["style"] == style]
            if group.empty:
                continue
            ax.bar(x + (k - 0.5) * width, group[aois].mean(), width, yerr=group[aois].std(ddof=1) if len(group) > 1
                   else None, color=_STYLE_COLORS[style], alpha=0.75, capsize=3, label=f"{style} (n={len(group)})")
        labels = list(aois)
        if scenario == "following" and anova is not None:
            labels = [f"{a}\nF={anova.loc[a, 'F']:.1f}\np={anova.loc[a, 'p']:.2g}" if a in anova.index else a
                      for a in aois]
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_ylabel("share of gaze time [%]")
        ax.set_title(f"{scenario} driving")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)


def plot_affected_share(drivers: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Fig. 6: percentage of affected cases per driver, coloured by fitted style."""
    fig, ax = plt.subplots(figsize=(8, 3.2))
    colors = [_STYLE_COLORS.get(s, "0.5") for s in drivers["style"]]
    ax.bar(drivers["driver_id"].astype(str), drivers["pc_a"], color=colors, alpha=0.8)
    ax.set_xlabel("driver")
    ax.set_ylabel("affected cases pc_a [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3, axis="y")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c, alpha=0.8) for c in _STYLE_COLORS.values()]
    ax.legend(handles, list(_STYLE_COLORS), fontsize=8)
    return save_figure(fig, path)


def plot_clustering(drivers: pd.DataFrame, centers: np.ndarray, center_styles: Sequence[str],
                    path: str | os.PathLike[str], *, style_column: str = "style", title: str = "") -> Path:
    """Fig. 9: drivers in (pc_a, pc_g) by style (``style_column``), with the K-means centres."""
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    markers = {"affected": "^", "unaffected": "s"}
    for style in ("affected", "unaffected"):
        rows = drivers[drivers[style_column] == style]
        ax.scatter(rows["pc_a"], rows["pc_g"], marker=markers[style], color=_STYLE_COLORS[style],
                   label=f"{style} ({len(rows)})")
        for _, row in rows.iterrows():
            ax.annotate(str(row["driver_id"]), (row["pc_a"], row["pc_g"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.scatter(centers[:, 0], centers[:, 1], marker="*", s=220, color="gold", edgecolor="k", label="centres")
    for (x, y), style in zip(centers, center_styles):
        ax.annotate(f"C_{'a' if style == 'affected' else 'u'}", (x, y), fontsize=9, xytext=(6, -10),
                    textcoords="offset points")
    ax.set_xlabel("affected cases pc_a [%]")
    ax.set_ylabel("gaze on the leader pc_g [%]")
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_measure_by_algorithm(metrics: pd.DataFrame, path: str | os.PathLike[str], measure: str = "preference_distance",
                              anova: tuple[float, float] | None = None, ylabel: str = "preference distance", *,
                              column: str = "algorithm", conditions: Sequence[str] = ("P", "C1", "C2")) -> Path:
    """A measure per driver and algorithm (bars), and its distribution per algorithm (boxes)."""
    wide = metrics.pivot(index="driver_id", columns=column, values=measure)
    wide = wide.loc[sorted(wide.index, key=lambda s: (len(s), s))]
    algorithms = [a for a in conditions if a in wide.columns]
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 3.8), gridspec_kw={"width_ratios": [3, 1]})
    x = np.arange(len(wide))
    width = 0.8 / len(algorithms)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, name in enumerate(algorithms):
        left.bar(x + (k - (len(algorithms) - 1) / 2) * width, wide[name], width,
                 color=_ALGORITHM_COLORS.get(name, palette[k % len(palette)]), label=name)
    left.set_xticks(x, wide.index)
    left.set_xlabel("driver")
    left.set_ylabel(ylabel)
    left.legend(fontsize=8, ncol=min(len(algorithms), 4))
    left.grid(alpha=0.3, axis="y")
    right.boxplot([wide[a].dropna().to_numpy() for a in algorithms], tick_labels=algorithms)
    right.tick_params(axis="x", labelrotation=45 if len(algorithms) > 3 else 0)
    if anova is not None:
        right.set_title(f"ANOVA F = {anova[0]:.2f}, p = {anova[1]:.2g}", fontsize=9)
    right.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)
