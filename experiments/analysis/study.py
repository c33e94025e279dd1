"""The validation study's results from several participants: statistics tables and Fig. 11/12.

:func:`condition_statistics` flattens :func:`experiments.analysis.statistics.compare_conditions`
(the paper's one-way ANOVA, the repeated-measures ANOVA, Friedman and Holm-corrected paired
Wilcoxon tests) into rows of a CSV; :func:`plot_fig11` draws each participant's mean RRI and
LF/HF per pilot (the paper's Fig. 11), :func:`plot_fig12` their distributions per pilot
with the tests (Fig. 12). The command is ``hwp analyse-study`` (``docs/recordings.md``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.analysis.statistics import ConditionComparison, compare_conditions
from hwp_env.messages import plural

__all__ = ["condition_statistics", "plot_fig11", "plot_fig12"]


def condition_statistics(table: pd.DataFrame, measure: str, *, subject: str = "participant",
                         condition: str = "pilot") -> tuple[ConditionComparison, pd.DataFrame]:
    """The across-pilot tests of one measure, and the same as rows.

    Returns:
        The comparison and a table with columns ``measure``, ``test``, ``a``, ``b``,
        ``statistic``, ``df``, ``p``, ``p_holm``, one row per test and post-hoc pair.
    """
    result = compare_conditions(table, subject=subject, condition=condition, value=measure)
    rows = [{"measure": measure, "test": f"mean {c}", "a": c, "b": "", "statistic": m, "df": "", "p": np.nan,
             "p_holm": np.nan} for c, m in result.means.items()]
    rows.append({"measure": measure, "test": "one-way ANOVA (the paper's)", "a": "", "b": "",
                 "statistic": result.one_way.f, "df": "{}, {}".format(*result.one_way.df), "p": result.one_way.p,
                 "p_holm": np.nan})
    rows.append({"measure": measure, "test": "repeated-measures ANOVA", "a": "", "b": "",
                 "statistic": result.repeated.f, "df": "{}, {}".format(*result.repeated.df),
                 "p": result.repeated.p, "p_holm": np.nan})
    if result.friedman is not None:
        rows.append({"measure": measure, "test": "Friedman", "a": "", "b": "", "statistic": result.friedman.chi2,
                     "df": str(result.friedman.df), "p": result.friedman.p, "p_holm": np.nan})
        rows += [{"measure": measure, "test": "Wilcoxon signed-rank (post hoc)", "a": t.a, "b": t.b,
                  "statistic": t.statistic, "df": "", "p": t.p, "p_holm": t.p_holm} for t in result.friedman.posthoc]
    return result, pd.DataFrame(rows)


def _pilots(table: pd.DataFrame, order: Sequence[str]) -> list[str]:
    present = list(pd.unique(table["pilot"]))
    return [p for p in order if p in present] + [p for p in present if p not in order]


def plot_fig11(workload: pd.DataFrame, path: str | os.PathLike[str], order: Sequence[str] = ("P", "C1", "C2")) -> Path:
    """Fig. 11: every participant's mean RRI [s] (white bars) and LF/HF (blue bars) per pilot."""
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

    pilots = _pilots(workload, order)
    participants = list(pd.unique(workload["participant"]))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.6 * len(participants)), 5.5), sharex=True)
    width = 0.8 / len(pilots)
    x = np.arange(len(participants))
    for (ax, column, label, colour) in ((axes[0], "mean_rri_s", "mean RRI (s)", "white"),
                                        (axes[1], "lf_hf", "LF/HF", "tab:blue")):
        for k, pilot in enumerate(pilots):
            part = workload[workload["pilot"] == pilot].set_index("participant").reindex(participants)
            bars = ax.bar(x + (k - (len(pilots) - 1) / 2) * width, part[column], width, color=colour,
                          edgecolor="black", hatch=["", "//", ".."][k % 3], label=pilot)
            ax.bar_label(bars, labels=[pilot] * len(participants), fontsize=6, padding=1)
        ax.set_ylabel(label)
    axes[0].set_ylim(bottom=min(0.0, float(workload["mean_rri_s"].min())))
    axes[1].set_xticks(x, participants)
    axes[1].set_xlabel("participant")
    axes[0].legend(ncols=len(pilots), fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    fig.suptitle("Average RRI and LF/HF ratio of each participant per pilot (Fig. 11)", y=1.03)
    return save_figure(fig, path)


def plot_fig12(workload: pd.DataFrame, tests: dict[str, ConditionComparison], path: str | os.PathLike[str],
               order: Sequence[str] = ("P", "C1", "C2")) -> Path:
    """Fig. 12: distribution of mean RRI and LF/HF per pilot, with the tests across pilots."""
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

    pilots = _pilots(workload, order)
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.6))
    for ax, column, label in ((axes[0], "mean_rri_s", "mean RRI (s)"), (axes[1], "lf_hf", "LF/HF")):
        data = [workload.loc[workload["pilot"] == p, column].to_numpy(float) for p in pilots]
        ax.boxplot(data)
        ax.set_xticks(range(1, len(pilots) + 1), pilots)
        for k, values in enumerate(data):
            ax.plot(np.full(values.size, k + 1.0), values, "o", color="tab:blue", alpha=0.6, markersize=4)
        result = tests[column]
        friedman = f", Friedman p = {result.friedman.p:.3g}" if result.friedman is not None else ""
        ax.set_title(f"{label}\none-way ANOVA F = {result.one_way.f:.3g}, p = {result.one_way.p:.3g}\n"
                     f"RM-ANOVA F = {result.repeated.f:.3g}, p = {result.repeated.p:.3g}{friedman}", fontsize=8)
        ax.set_ylabel(label)
    fig.suptitle(f"RRI and LF/HF per pilot, {plural(workload['participant'].nunique(), 'participant')} (Fig. 12)", y=1.04)
    return save_figure(fig, path)
