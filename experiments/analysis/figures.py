"""Figures of hwp runs (matplotlib, headless ``Agg`` backend), written atomically as PNG."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from hwp_env.io import atomic_path  # noqa: E402
from hwp_env.units import mps_to_kmh  # noqa: E402

__all__ = ["save_figure", "plot_episode_trajectory", "plot_power"]


def save_figure(fig: plt.Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Save ``fig`` to ``path`` via a temporary file and a rename; close the figure."""
    try:
        with atomic_path(path, suffix=Path(path).suffix) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def plot_episode_trajectory(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]],
                            path: str | os.PathLike[str], title: str = "") -> Path:
    """Lateral offsets, gap/time headway and speeds of one FollowingDriving episode.

    Args:
        data: an episode table (``hwp.episode/1``).
        cases: the episode's case labels (``metadata["cases"]``); their windows are shaded.
        path: output PNG.
        title: figure title.
    """
    t = data["time_s"].to_numpy()
    fig, axes = plt.subplots(3, 1, figsize=(12, 7.5), sharex=True)
    ax = axes[0]
    for i, case in enumerate(cases):
        ax.axvspan(case["start_s"], case["end_s"], color="0.88" if i % 2 else "0.94", lw=0)
    leader = data["leader_lateral_offset_m"].where(data["leader_settled"])
    ax.plot(t, leader, "--", color="tab:blue", lw=1, label="leader (settled in the ego lane)")
    ax.plot(t, data["ego_lateral_offset_m"], color="tab:red", lw=1, label="ego")
    ax.set_ylabel("lateral offset [m]\n(+ left)")
    ax.set_ylim(-1.0, 1.0)
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    ax.plot(t, data["gap_m"], color="tab:green", lw=1)
    ax.set_ylabel("net gap [m]", color="tab:green")
    twin = ax.twinx()
    twin.plot(t, data["time_headway_s"], color="tab:purple", lw=1)
    twin.set_ylabel("time headway [s]", color="tab:purple")
    twin.set_ylim(0, 6)
    ax = axes[2]
    ax.plot(t, mps_to_kmh(data["ego_speed_mps"]), color="tab:red", lw=1, label="ego")
    ax.plot(t, mps_to_kmh(data["leader_speed_mps"]), "--", color="tab:blue", lw=1, label="leader")
    ax.set_ylabel("speed [km/h]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="lower right", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)



#: Colour of each verdict in :func:`plot_power`.
VERDICT_COLOURS = {"helps": "tab:green", "equivalent": "tab:blue", "harms": "tab:red", "inconclusive": "tab:grey"}


def plot_power(table: pd.DataFrame, path: str | os.PathLike[str], comparator: str, title: str = "",
               endpoints: Sequence[str] = ("response_mismatch_m", "mean_headway_error_s")) -> Path:
    """Share of each verdict of P vs ``comparator`` against the number of participants (``hwp power``)."""
    shown = [e for e in endpoints if e in set(table["endpoint"])]
    fig, axes = plt.subplots(1, len(shown), figsize=(5.5 * len(shown), 3.8), squeeze=False)
    for ax, endpoint in zip(axes[0], shown):
        rows = table[(table["comparator"] == comparator) & (table["endpoint"] == endpoint)]
        for verdict, colour in VERDICT_COLOURS.items():
            ax.plot(rows["participants"], rows[f"share_{verdict}"], "o-", color=colour, label=verdict)
        ax.set_xscale("log", base=2)
        ax.set_xticks(rows["participants"], [str(n) for n in rows["participants"]])
        ax.set_ylim(-0.03, 1.03)
        ax.axhline(0.8, color="black", lw=0.6, ls=":")
        ax.set_xlabel("participants")
        ax.set_ylabel("share of simulated studies")
        ax.set_title(f"P vs {comparator}: {endpoint}", fontsize=10)
        ax.legend(fontsize=8, loc="center right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
