"""How well a personalization result recovers known parameters (simulated populations).

:func:`recovery_report` matches a :class:`~personalization.pipeline.PersonalizationResult`
with the true profiles (e.g. the ``truth.json`` that ``hwp manual`` writes) and gives the
figures of ``hwp personalize``'s recovery report: style accuracy and confusion (of the
chosen style rule, and of K-means), the mean absolute errors of alpha and tau over all
drivers and over the true responders only (the unaffected profiles are 0 = truth by
rule), of T_p, and the paper's Table 2 side by side. The measured figures are in
``docs/personalization.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from controllers.profiles import DriverProfile
from hwp_env.errors import ConfigError
from hwp_env.io import json_ready
from hwp_env.messages import plural
from personalization.lateral_fit import LateralFit
from personalization.pipeline import METHODS, DriverAnalysis, PersonalizationResult

__all__ = ["RecoveryReport", "recovery_report"]


@dataclass(frozen=True, eq=False)
class RecoveryReport:
    """How well a result recovers known parameters.

    Attributes:
        style_accuracy: Share of drivers with the true style [-].
        n_drivers: Drivers compared.
        alpha_mae: Mean |alpha error| of the profiles over all drivers, per method [-].
        tau_mae_s: Mean |tau error| of the profiles over all drivers, per method [s].
        affected_alpha_mae: Mean |alpha error| of the raw fits over truly affected drivers.
        affected_tau_mae_s: Mean |tau error| of the raw fits over truly affected drivers [s].
        affected_profile_alpha_mae: Mean |alpha error| of the profiles over truly affected
            drivers (a missed responder counts with its alpha = 0).
        affected_profile_tau_mae_s: The same for tau [s].
        n_affected: Truly affected drivers.
        confusion: ``confusion[true][fitted]`` driver counts of the chosen styles.
        kmeans_style_accuracy: Share of drivers whose K-means style is the true one
            (NaN when K-means could not run).
        time_headway_mae_s: Mean |T_p error| over drivers and bands [s].
        table: Truth vs fitted per driver (the paper's Table 2 side by side).
        method: The result's method (whose profiles the first figures describe).
    """

    style_accuracy: float
    n_drivers: int
    alpha_mae: dict[str, float]
    tau_mae_s: dict[str, float]
    affected_alpha_mae: dict[str, float]
    affected_tau_mae_s: dict[str, float]
    time_headway_mae_s: float
    table: pd.DataFrame
    method: str
    affected_profile_alpha_mae: dict[str, float]
    affected_profile_tau_mae_s: dict[str, float]
    n_affected: int
    confusion: dict[str, dict[str, int]]
    kmeans_style_accuracy: float
    style_rule: str = "permutation"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the table; NaN figures as ``None``)."""
        return json_ready({
            "method": self.method,
            "n_drivers": self.n_drivers,
            "style_accuracy": self.style_accuracy,
            "alpha_mae": self.alpha_mae,
            "tau_mae_s": self.tau_mae_s,
            "affected_alpha_mae": self.affected_alpha_mae,
            "affected_tau_mae_s": self.affected_tau_mae_s,
            "affected_profile_alpha_mae": self.affected_profile_alpha_mae,
            "affected_profile_tau_mae_s": self.affected_profile_tau_mae_s,
            "n_affected": self.n_affected,
            "confusion": self.confusion,
            "style_rule": self.style_rule,
            "kmeans_style_accuracy": self.kmeans_style_accuracy,
            "time_headway_mae_s": self.time_headway_mae_s,
        })

    def to_markdown(self) -> str:
        """The figures and the truth-vs-fitted table in Markdown."""
        n, k = self.n_drivers, self.n_affected
        lines = [
            f"# Personalization recovery ({plural(n, 'driver')}, {k} truly affected; profiles by the "
            f"`{self.method}` method, styles by `{self.style_rule}`)",
            "",
            "| figure | pooled | paper |",
            "|---|---|---|",
            f"| style accuracy | {self.style_accuracy:.0%} | {self.style_accuracy:.0%} |",
        ]
        for name, values, unit in (
            (f"alpha MAE, profiles (all {plural(n, 'driver')})", self.alpha_mae, ""),
            (f"alpha MAE, profiles ({k} true responders)", self.affected_profile_alpha_mae, ""),
            (f"alpha MAE, fits ({k} true responders)", self.affected_alpha_mae, ""),
            (f"tau MAE, profiles (all {plural(n, 'driver')})", self.tau_mae_s, " s"),
            (f"tau MAE, profiles ({k} true responders)", self.affected_profile_tau_mae_s, " s"),
            (f"tau MAE, fits ({k} true responders)", self.affected_tau_mae_s, " s"),
        ):
            lines.append(f"| {name} | {_figure(values['pooled'], unit)} | {_figure(values['paper'], unit)} |")
        lines.append(
            f"| T_p MAE (all drivers and bands) | {self.time_headway_mae_s:.3f} s | "
            f"{self.time_headway_mae_s:.3f} s |"
        )
        lines += ["", f"The {n - k} truly unaffected drivers' profiles are 0 = truth whenever "
                  "their style is right: the all-driver MAEs are diluted by construction.", "",
                  f"## Styles (`{self.style_rule}` rule): true vs fitted", "",
                  "| true \\ fitted | affected | unaffected |", "|---|---|---|"]
        for true in ("affected", "unaffected"):
            row = self.confusion.get(true, {})
            lines.append(f"| {true} | {row.get('affected', 0)} | {row.get('unaffected', 0)} |")
        lines += ["", f"K-means style accuracy (the paper's clusters): "
                  f"{'n/a' if math.isnan(self.kmeans_style_accuracy) else f'{self.kmeans_style_accuracy:.0%}'}."]
        lines += ["", "## Table 2: truth vs fitted", ""]
        header = "| driver | T_p true (s) | T_p fitted (s) | tau true (s) | tau pooled | tau paper " \
                 "| alpha true | alpha pooled | alpha paper | style true | style fitted |"
        lines += [header, "|" + "---|" * 11]
        for row in self.table.itertuples(index=False):
            lines.append(
                f"| {row.driver_id} | {row.T_p_true} | {row.T_p_fitted} | {row.tau_true:.3f} | "
                f"{row.tau_pooled:.3f} | {row.tau_paper:.3f} | {row.alpha_true:.3f} | "
                f"{row.alpha_pooled:.3f} | {row.alpha_paper:.3f} | {row.style_true} | "
                f"{row.style_fitted}{'' if row.style_true == row.style_fitted else ' (wrong)'} |"
            )
        lines += ["", "alpha/tau pooled and paper are the profile values of each method "
                  "(0 for drivers styled unaffected)."]
        return "\n".join(lines) + "\n"


def _figure(value: float, unit: str) -> str:
    return "n/a" if math.isnan(value) else f"{value:.3f}{unit}"


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _profile_values(fit: LateralFit, style: str) -> tuple[float, float]:
    """(alpha, tau) a profile gets from ``fit``: 0, 0 for a driver clustered unaffected."""
    return (fit.alpha, fit.tau_s) if style == "affected" else (0.0, 0.0)


def _common_bands(true: DriverProfile, analysis: DriverAnalysis) -> list[int]:
    return [b for b in true.time_headway_s if b in analysis.time_headway_s]


def _table_row(analysis: DriverAnalysis, style: str, true: DriverProfile) -> dict[str, Any]:
    """One driver of the Table 2 comparison."""
    row: dict[str, Any] = {"driver_id": analysis.driver_id}
    for method in METHODS:
        row[f"alpha_{method}"], row[f"tau_{method}"] = _profile_values(analysis.fit(method), style)
    bands = _common_bands(true, analysis)
    row.update({
        "T_p_true": "/".join(f"{true.time_headway_s[b]:.2f}" for b in bands),
        "T_p_fitted": "/".join(f"{analysis.time_headway_s[b]:.2f}" for b in bands),
        "tau_true": true.tau_s,
        "alpha_true": true.alpha,
        "style_true": true.style,
        "style_fitted": style,
    })
    return row


def recovery_report(
    result: PersonalizationResult, truth: Sequence[DriverProfile]
) -> RecoveryReport:
    """Compares a result with true profiles (matched by ``driver_id``).

    The profile errors use each method's profile values (0 for drivers styled
    unaffected), over all drivers and over the truly affected ones; the "fits" errors use
    the raw fits of the truly affected drivers (the estimator, whatever the style).

    Raises:
        ConfigError: A driver of the result has no true profile.
    """
    by_id = {p.driver_id: p for p in truth}
    missing = [a.driver_id for a in result.drivers if a.driver_id not in by_id]
    if missing:
        raise ConfigError(
            f"driver {missing[0]!r} has no entry in the truth profiles "
            f"(truth has {sorted(by_id)})"
        )
    errors: dict[str, dict[str, list[float]]] = {
        m: {"alpha": [], "tau": [], "alpha_aff": [], "tau_aff": [], "alpha_prof_aff": [],
            "tau_prof_aff": []} for m in METHODS
    }
    headway_errors: list[float] = []
    for analysis, style in zip(result.drivers, result.styles):
        true = by_id[analysis.driver_id]
        for method in METHODS:
            fit = analysis.fit(method)
            alpha, tau = _profile_values(fit, style)
            errors[method]["alpha"].append(abs(alpha - true.alpha))
            errors[method]["tau"].append(abs(tau - true.tau_s))
            if true.style == "affected":
                errors[method]["alpha_aff"].append(abs(fit.alpha - true.alpha))
                errors[method]["tau_aff"].append(abs(fit.tau_s - true.tau_s))
                errors[method]["alpha_prof_aff"].append(abs(alpha - true.alpha))
                errors[method]["tau_prof_aff"].append(abs(tau - true.tau_s))
        headway_errors += [abs(analysis.time_headway_s[b] - true.time_headway_s[b])
                           for b in _common_bands(true, analysis)]
    true_styles = [by_id[a.driver_id].style for a in result.drivers]
    confusion = {t: {f: sum(1 for a, b in zip(true_styles, result.styles) if (a, b) == (t, f))
                     for f in ("affected", "unaffected")} for t in ("affected", "unaffected")}
    kmeans = result.kmeans_styles
    mae = {key: {m: _mean(errors[m][key]) for m in METHODS} for key in errors[METHODS[0]]}
    return RecoveryReport(
        style_accuracy=float(np.mean([t == s for t, s in zip(true_styles, result.styles)])),
        n_drivers=len(true_styles),
        alpha_mae=mae["alpha"],
        tau_mae_s=mae["tau"],
        affected_alpha_mae=mae["alpha_aff"],
        affected_tau_mae_s=mae["tau_aff"],
        time_headway_mae_s=_mean(headway_errors),
        table=pd.DataFrame([_table_row(a, s, by_id[a.driver_id])
                            for a, s in zip(result.drivers, result.styles)]),
        method=result.config.method,
        affected_profile_alpha_mae=mae["alpha_prof_aff"],
        affected_profile_tau_mae_s=mae["tau_prof_aff"],
        n_affected=true_styles.count("affected"),
        confusion=confusion,
        kmeans_style_accuracy=math.nan if kmeans is None else float(
            np.mean([t == k for t, k in zip(true_styles, kmeans)])),
        style_rule=result.config.styles,
    )
