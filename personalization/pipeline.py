"""The personalization pipeline: from logged driving to ``hwp.profiles/1`` profiles.

Per driver (:func:`analyse_driver`), from the following-driving episode log and the gaze
logs (:class:`DriverLogs`):

1. **Cases.** Each case label of the log's ``metadata["cases"]`` selects the rows with
   that ``case_index``. A case is *bad* when it has fewer than ``min_case_duration_s`` of
   samples, a NaN/inf in the ego or leader lateral offset or the ego speed, or a sample
   where the leader is not settled in the ego lane. ``on_bad_case="error"`` (default)
   raises a :class:`~hwp_env.errors.DataFormatError` naming the driver and the case;
   ``"skip"`` leaves the case out and lists it in :attr:`DriverAnalysis.skipped_cases`
   (pc_a is then over the evaluated cases).
2. **Affected test** (:mod:`personalization.similarity`): the lag-compensated Hausdorff
   test per case; ``pc_a`` = 100 * affected / evaluated cases [%].
3. **Gaze.** AOI proportions of the following (required) and free-driving (optional)
   gaze logs, over the whole episode; ``pc_g`` = the following-driving ``front`` share [%].
4. **T_p** per speed band (:mod:`personalization.headway`): the mean time headway of the
   samples that are steady car following by :class:`~personalization.headway.SteadyFollowingRule`
   (leader settled in the ego lane, at least 3 s into the stretch, |dv| <= 1 m/s,
   |a| <= 0.5 m/s^2, headway <= 6 s) **and** inside the stage's steady window: its last
   ``steady_cases`` case windows (:func:`hwp_env.scenario.steady_following_window`; an
   IDM-type follower needs ~40 s after the merge to reach its own headway), or the whole
   stage with ``steady_cases=None``. The band of a stage is its speed from the log's
   ``config["stage_speeds_kmh"]``. A band with too few samples takes the nearest measured
   band's value (:func:`~personalization.headway.fill_missing_bands`) and is noted.
5. **alpha, tau** (:mod:`personalization.lateral_fit`): the paper's per-case grid method
   (means over the affected cases) and the pooled joint fit over all cases, both always
   computed; ``method`` picks the one written to the profile.

For the population (:func:`personalize`): styles by :class:`~personalization.styles.DrivingStyleClustering`
on (pc_a, pc_g); unaffected drivers get alpha = tau = 0 in their profile, as in the
paper; the AOI ANOVA between the styles. :func:`recovery_report` compares the result
with known truth (e.g. the ``truth.json`` of a simulated population).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from controllers.lateral import safe_lateral_bound_m
from controllers.profiles import DriverProfile
from hwp_env.errors import ConfigError, DataFormatError, LogFormatError
from hwp_env.recording import (
    EPISODE_SCHEMA,
    GAZE_SCHEMA,
    EpisodeLog,
    TableLog,
    load_episode,
    load_table,
)
from hwp_env.scenario import STEADY_CASES, steady_following_window
from personalization.headway import (
    SteadyFollowingRule,
    fill_missing_bands,
    steady_following_mask,
    time_headway_per_band,
)
from personalization.lateral_fit import (
    CaseGridFit,
    LateralCase,
    LateralFit,
    fit_cases_grid,
    fit_paper,
    fit_pooled,
)
from personalization.similarity import AffectedTest, case_similarity
from personalization.styles import DrivingStyleClustering, aoi_anova, aoi_proportions

__all__ = [
    "METHODS",
    "DriverAnalysis",
    "DriverLogs",
    "PersonalizationConfig",
    "PersonalizationResult",
    "RecoveryReport",
    "analyse_driver",
    "discover_driver_logs",
    "personalize",
    "recovery_report",
]

#: Lateral fit methods: ``pooled`` (default) or ``paper``.
METHODS: tuple[str, ...] = ("pooled", "paper")

#: Safe-boundary defaults (paper Fig. 8) when a log's config does not give the sizes.
_DEFAULT_LANE_WIDTH_M = 3.75
_DEFAULT_EGO_WIDTH_M = 2.1


@dataclass(frozen=True)
class PersonalizationConfig:
    """Every choice of the pipeline (see the module docstring).

    Attributes:
        method: Lateral fit written to the profiles: ``"pooled"`` or ``"paper"``.
        affected_test: Parameters of the affected test.
        steady_cases: T_p uses the last this many case windows of each stage; ``None``:
            the whole stage.
        steady_rule: Steady car-following thresholds for T_p.
        min_case_duration_s: Shortest usable case [s], > 0.
        on_bad_case: ``"error"`` or ``"skip"`` (skipped cases are listed).
        bound_m: Safe bound on the lateral offset [m]; ``None``: from the log's config
            (``lane_width_m``, ``ego_width_m``, 0.2 m margin; paper values if absent).
        random_state: Seed of the K-means clustering.
        n_init: K-means restarts.
    """

    method: Literal["pooled", "paper"] = "pooled"
    affected_test: AffectedTest = AffectedTest()
    steady_cases: int | None = STEADY_CASES
    steady_rule: SteadyFollowingRule = SteadyFollowingRule()
    min_case_duration_s: float = 4.0
    on_bad_case: Literal["error", "skip"] = "error"
    bound_m: float | None = None
    random_state: int | None = 0
    n_init: int = 10

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method = {self.method!r} is not one of {METHODS}")
        if self.on_bad_case not in ("error", "skip"):
            raise ConfigError(f"on_bad_case = {self.on_bad_case!r} is not one of ('error', 'skip')")
        if self.steady_cases is not None and (
            isinstance(self.steady_cases, bool) or not isinstance(self.steady_cases, int)
            or self.steady_cases < 1
        ):
            raise ConfigError(
                f"steady_cases = {self.steady_cases!r} must be an integer >= 1 or None"
            )
        if not (isinstance(self.min_case_duration_s, (int, float))
                and math.isfinite(self.min_case_duration_s) and self.min_case_duration_s > 0):
            raise ConfigError(
                f"min_case_duration_s = {self.min_case_duration_s!r} is out of range (0, inf) s"
            )
        if self.bound_m is not None and not (
            isinstance(self.bound_m, (int, float)) and math.isfinite(self.bound_m)
            and self.bound_m > 0
        ):
            raise ConfigError(f"bound_m = {self.bound_m!r} is out of range (0, inf) m")


@dataclass(frozen=True)
class DriverLogs:
    """The logs of one driver.

    Attributes:
        driver_id: The driver.
        following: Following-driving episode log (with case labels).
        following_gaze: Gaze log of the following episode (``None``: missing, an error).
        free: Free-driving episode log, if any (not used by the fit).
        free_gaze: Gaze log of the free-driving episode, if any.
    """

    driver_id: str
    following: EpisodeLog
    following_gaze: TableLog | None
    free: EpisodeLog | None = None
    free_gaze: TableLog | None = None


@dataclass(frozen=True, eq=False)
class DriverAnalysis:
    """Everything the pipeline measured on one driver.

    Attributes:
        driver_id: The driver.
        cases: Per-case table (one row per evaluated case; see :func:`analyse_driver`).
        skipped_cases: ``(case index, reason)`` of the cases left out.
        pc_a: Percentage of affected cases [%].
        pc_g: Percentage of following-driving gaze time on the front area [%].
        aoi_following: AOI -> percentage of following-driving gaze time [%].
        aoi_free: AOI -> percentage of free-driving gaze time [%] (empty without a log).
        time_headway_s: T_p per band [km/h -> s], every band of the log.
        headway_samples: Steady samples per band.
        filled_bands: Bands whose T_p was filled from the nearest measured band.
        paper: The paper's grid fit (means over the affected cases).
        pooled: The pooled joint fit over all cases.
        sample_time_s: Sample time of the log [s].
        bound_m: Safe bound used in the fits [m].
        notes: Remarks for the report (filled bands, missing free-driving gaze).
    """

    driver_id: str
    cases: pd.DataFrame
    skipped_cases: tuple[tuple[int, str], ...]
    pc_a: float
    pc_g: float
    aoi_following: dict[str, float]
    aoi_free: dict[str, float]
    time_headway_s: dict[int, float]
    headway_samples: dict[int, int]
    filled_bands: tuple[int, ...]
    paper: LateralFit
    pooled: LateralFit
    sample_time_s: float
    bound_m: float
    notes: tuple[str, ...] = ()

    def fit(self, method: str) -> LateralFit:
        """The lateral fit of ``method`` (``"pooled"`` or ``"paper"``)."""
        if method not in METHODS:
            raise ConfigError(f"method = {method!r} is not one of {METHODS}")
        return self.pooled if method == "pooled" else self.paper


@dataclass(frozen=True, eq=False)
class PersonalizationResult:
    """The pipeline's result for a population.

    Attributes:
        config: The configuration used.
        drivers: Per-driver analyses, in input order.
        styles: Style per driver (``"affected"`` / ``"unaffected"``).
        clustering: The fitted style estimator.
        profiles: One ``DriverProfile`` per driver (alpha, tau of ``config.method``;
            0 for unaffected drivers; details under ``extra``).
        anova: :func:`~personalization.styles.aoi_anova` of the following-driving AOI
            proportions between the styles (``None`` when only one style was found).
    """

    config: PersonalizationConfig
    drivers: tuple[DriverAnalysis, ...]
    styles: tuple[str, ...]
    clustering: DrivingStyleClustering
    profiles: tuple[DriverProfile, ...]
    anova: pd.DataFrame | None

    @property
    def case_table(self) -> pd.DataFrame:
        """Per-case table of every driver (column ``driver_id`` first)."""
        return pd.concat([d.cases for d in self.drivers], ignore_index=True)

    @property
    def driver_table(self) -> pd.DataFrame:
        """One row per driver: pc_a, pc_g, style, T_p per band, both lateral fits."""
        rows = []
        for analysis, style in zip(self.drivers, self.styles):
            row: dict[str, Any] = {
                "driver_id": analysis.driver_id,
                "style": style,
                "pc_a": analysis.pc_a,
                "pc_g": analysis.pc_g,
                "n_cases": len(analysis.cases),
                "n_skipped": len(analysis.skipped_cases),
            }
            for band, value in analysis.time_headway_s.items():
                row[f"T_p_{band}"] = value
            for method in ("paper", "pooled"):
                fit = analysis.fit(method)
                row[f"alpha_{method}"] = fit.alpha
                row[f"tau_s_{method}"] = fit.tau_s
                row[f"rmse_m_{method}"] = fit.rmse_m
            rows.append(row)
        return pd.DataFrame(rows)

    @property
    def skipped(self) -> list[tuple[str, int, str]]:
        """``(driver, case, reason)`` of every skipped case."""
        return [(d.driver_id, c, r) for d in self.drivers for c, r in d.skipped_cases]

    @property
    def notes(self) -> list[str]:
        """Every driver's notes, prefixed with the driver."""
        return [f"driver {d.driver_id}: {n}" for d in self.drivers for n in d.notes]


# --------------------------------------------------------------------------- one driver


def _sample_time(time_s: np.ndarray, who: str) -> float:
    if time_s.size < 2:
        raise DataFormatError(f"{who}: the following-driving log has fewer than 2 samples")
    dt = np.diff(time_s)
    ts = float(np.median(dt))
    if not (ts > 0.0) or np.max(np.abs(dt - ts)) > 1e-6 + 1e-3 * ts:
        raise DataFormatError(
            f"{who}: the following-driving log is not uniformly sampled (median step {ts} s, "
            f"steps from {dt.min()} to {dt.max()} s); resample it to a constant rate"
        )
    return ts


def _bound(log: EpisodeLog, config: PersonalizationConfig) -> float:
    if config.bound_m is not None:
        return float(config.bound_m)
    scenario = log.metadata.get("config") or {}
    return safe_lateral_bound_m(
        float(scenario.get("lane_width_m", _DEFAULT_LANE_WIDTH_M)),
        float(scenario.get("ego_width_m", _DEFAULT_EGO_WIDTH_M)),
    )


def _case_labels(log: EpisodeLog, who: str) -> list[dict[str, Any]]:
    cases = log.metadata.get("cases")
    if not isinstance(cases, list) or not cases:
        raise DataFormatError(
            f"{who}: {log.path.name} has no case labels (metadata 'cases' is empty); "
            "is it a FollowingDriving episode?"
        )
    for label in cases:
        missing = [k for k in ("index", "stage_index", "offset_index", "start_s", "end_s")
                   if k not in label]
        if missing:
            raise DataFormatError(f"{who}: {log.path.name}: a case label lacks {missing}")
    return sorted(cases, key=lambda c: int(c["index"]))


def _stage_speeds(log: EpisodeLog) -> list[int] | None:
    speeds = (log.metadata.get("config") or {}).get("stage_speeds_kmh")
    if not speeds:
        return None
    return [int(round(float(v))) for v in speeds]


def _time_headways(
    log: EpisodeLog, cases: list[dict[str, Any]], config: PersonalizationConfig, who: str
) -> tuple[dict[int, float], dict[int, int], tuple[int, ...]]:
    df = log.data
    t = df["time_s"].to_numpy(float)
    gap = df["gap_m"].to_numpy(float)
    v = df["ego_speed_mps"].to_numpy(float)
    mask = steady_following_mask(
        t, gap, v, df["leader_speed_mps"].to_numpy(float),
        follower_accel_mps2=df["ego_accel_mps2"].to_numpy(float),
        leader_present=df["leader_present"].to_numpy(bool),
        same_lane=df["leader_settled"].to_numpy(bool),
        rule=config.steady_rule,
    )
    speeds = _stage_speeds(log)
    stage = df["stage_index"].to_numpy(int)
    stages = sorted({int(c["stage_index"]) for c in cases})
    if speeds is None or max(stages) >= len(speeds):
        raise DataFormatError(
            f"{who}: {log.path.name}: metadata config has no stage_speeds_kmh for stages "
            f"{stages}; T_p needs the speed band of each stage"
        )
    bands = np.full(t.shape, np.nan)
    for s in stages:
        if config.steady_cases is None:
            inside = stage == s
        else:
            start, end = steady_following_window(cases, s, config.steady_cases)
            inside = (t >= start) & (t < end)
        bands[inside] = speeds[s]
    measured = time_headway_per_band(
        gap, v, bands, mask, min_samples=config.steady_rule.min_samples
    )
    all_bands = [speeds[s] for s in stages]
    if not measured.time_headway_s:
        raise DataFormatError(
            f"{who}: no stage has {config.steady_rule.min_samples} samples of steady car "
            f"following (samples per band: {measured.n_samples}); T_p cannot be measured"
        )
    filled = fill_missing_bands(measured.time_headway_s, all_bands)
    missing = tuple(b for b in all_bands if b not in measured.time_headway_s)
    counts = {b: int(measured.n_samples.get(b, 0)) for b in all_bands}
    return filled, counts, missing


def _bad_case_reason(rows: pd.DataFrame, min_samples: int) -> str | None:
    if len(rows) < min_samples:
        return f"too short ({len(rows)} samples, need {min_samples})"
    for column in ("ego_lateral_offset_m", "leader_lateral_offset_m", "ego_speed_mps"):
        values = rows[column].to_numpy(float)
        if not np.all(np.isfinite(values)):
            return f"{int((~np.isfinite(values)).sum())} NaN/inf values in {column}"
    if not rows["leader_settled"].all():
        return "the leader is not settled in the ego lane throughout the case"
    return None


def analyse_driver(
    logs: DriverLogs, config: PersonalizationConfig = PersonalizationConfig()
) -> DriverAnalysis:
    """Steps 1 to 5 of the module docstring for one driver.

    The per-case table has the columns ``driver_id``, ``case``, ``stage_index``,
    ``offset_index``, ``magnitude_m``, ``direction``, ``n_samples``, ``h_ego_leader_m``
    (lag-compensated), ``h_ego_leader_no_lag_m``, ``h_reference_leader_m``, ``lag_s``,
    ``affected``, and the case's own grid optimum ``alpha``, ``tau_s``, ``rmse_m``.

    Raises:
        DataFormatError: The following gaze log is missing, the episode is incomplete,
            the log has no case labels,
            is not uniformly sampled, a case is bad (with ``on_bad_case="error"``), every
            case is bad, or no stage has steady following; the message names the driver.
    """
    who = f"driver {logs.driver_id!r}"
    if logs.following_gaze is None:
        raise DataFormatError(
            f"{who}: no gaze log for the following-driving episode "
            f"{logs.following.path.name}; pc_g needs the driver's gaze data"
        )
    log = logs.following
    if log.metadata.get("complete") is False:
        raise DataFormatError(
            f"{who}: {log.path.name} is an incomplete episode (metadata complete: false); "
            "re-run the episode"
        )
    df = log.data
    labels = _case_labels(log, who)
    ts = _sample_time(df["time_s"].to_numpy(float), who)
    bound = _bound(log, config)
    min_samples = max(2, int(math.ceil(config.min_case_duration_s / ts - 1e-9)))

    case_index = df["case_index"].to_numpy(int)
    rows, lateral_cases, skipped = [], [], []
    notes: list[str] = []
    for label in labels:
        index = int(label["index"])
        case_rows = df[case_index == index]
        reason = _bad_case_reason(case_rows, min_samples)
        if reason is not None:
            if config.on_bad_case == "error":
                raise DataFormatError(
                    f"{who}, case {index}: {reason}; fix the log or use on_bad_case='skip' "
                    "(--skip-bad-cases) to leave such cases out"
                )
            skipped.append((index, reason))
            continue
        ego = case_rows["ego_lateral_offset_m"].to_numpy(float)
        leader = case_rows["leader_lateral_offset_m"].to_numpy(float)
        similarity = case_similarity(
            ego, leader, float(case_rows["ego_speed_mps"].mean()),
            sample_time_s=ts, test=config.affected_test,
        )
        lateral_cases.append(LateralCase(ego, leader, label=f"{who}, case {index}"))
        rows.append({
            "driver_id": logs.driver_id,
            "case": index,
            "stage_index": int(label["stage_index"]),
            "offset_index": int(label["offset_index"]),
            "magnitude_m": float(label.get("magnitude_m", math.nan)),
            "direction": int(label.get("direction", 0)),
            "n_samples": len(case_rows),
            "h_ego_leader_m": similarity.h_ego_leader_m,
            "h_ego_leader_no_lag_m": similarity.h_ego_leader_no_lag_m,
            "h_reference_leader_m": similarity.h_reference_leader_m,
            "lag_s": similarity.lag_s,
            "affected": similarity.affected,
        })
    if not lateral_cases:
        raise DataFormatError(f"{who}: every case is bad ({skipped[0][1]} in case {skipped[0][0]}, ...)")

    grid: CaseGridFit = fit_cases_grid(lateral_cases, sample_time_s=ts, bound_m=bound)
    table = pd.DataFrame(rows)
    table["alpha"] = grid.alpha
    table["tau_s"] = grid.tau_s
    table["rmse_m"] = grid.rmse_m
    affected = table["affected"].to_numpy(bool)
    paper = fit_paper(lateral_cases, affected, sample_time_s=ts, bound_m=bound, grid_fit=grid)
    pooled = fit_pooled(lateral_cases, sample_time_s=ts, bound_m=bound)

    aoi_following = aoi_proportions(logs.following_gaze.data["aoi"].to_numpy())
    if logs.free_gaze is not None:
        aoi_free = aoi_proportions(logs.free_gaze.data["aoi"].to_numpy())
    else:
        aoi_free = {}
        notes.append("no free-driving gaze log; its AOI proportions are not reported")
    headways, counts, filled = _time_headways(log, labels, config, who)
    for band in filled:
        notes.append(
            f"T_p at {band} km/h filled from the nearest band ({counts[band]} steady samples, "
            f"fewer than {config.steady_rule.min_samples})"
        )
    return DriverAnalysis(
        driver_id=logs.driver_id,
        cases=table,
        skipped_cases=tuple(skipped),
        pc_a=100.0 * float(affected.mean()),
        pc_g=aoi_following["front"],
        aoi_following=aoi_following,
        aoi_free=aoi_free,
        time_headway_s=headways,
        headway_samples=counts,
        filled_bands=filled,
        paper=paper,
        pooled=pooled,
        sample_time_s=ts,
        bound_m=bound,
        notes=tuple(notes),
    )


# --------------------------------------------------------------------------- population


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _fit_dict(fit: LateralFit) -> dict[str, Any]:
    return {"alpha": fit.alpha, "tau_s": fit.tau_s, "n_cases": fit.n_cases,
            "rmse_m": _finite_or_none(fit.rmse_m)}


def personalize(
    drivers: Sequence[DriverLogs], config: PersonalizationConfig = PersonalizationConfig()
) -> PersonalizationResult:
    """Analyses every driver, clusters the styles and builds the profiles.

    Args:
        drivers: The drivers' logs (at least 2 drivers, unique ids).
        config: The pipeline's choices.

    Returns:
        The result; ``profiles`` are ready for :func:`controllers.profiles.save_profiles`.

    Raises:
        ConfigError: Fewer than 2 drivers, duplicate ids, or features that cannot be
            clustered.
        DataFormatError: See :func:`analyse_driver`.
    """
    drivers = list(drivers)
    ids = [d.driver_id for d in drivers]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ConfigError(f"duplicate driver_id {duplicates[0]!r} in the population")
    if len(drivers) < 2:
        raise ConfigError(
            f"{len(drivers)} driver(s): the style clustering needs at least 2 drivers"
        )
    analyses = tuple(analyse_driver(d, config) for d in drivers)
    features = np.array([[a.pc_a, a.pc_g] for a in analyses])
    clustering = DrivingStyleClustering(n_init=config.n_init, random_state=config.random_state)
    clustering.fit(features)
    styles = tuple(str(s) for s in clustering.styles_)

    profiles = []
    for analysis, style in zip(analyses, styles):
        chosen = analysis.fit(config.method)
        alpha, tau = (chosen.alpha, chosen.tau_s) if style == "affected" else (0.0, 0.0)
        profile_style, style_note = style, None
        if style == "affected" and alpha <= 0.0:
            # A Following pilot needs alpha > 0: a driver clustered affected whose fit finds
            # no lateral response is profiled as unaffected, and the profile says why.
            profile_style, alpha, tau = "unaffected", 0.0, 0.0
            style_note = (f"clustered affected, but the {config.method} fit found no lateral response "
                          "(alpha = 0); profiled as unaffected")
        profiles.append(DriverProfile(
            driver_id=analysis.driver_id,
            style=profile_style,
            time_headway_s=analysis.time_headway_s,
            alpha=alpha,
            tau_s=tau,
            extra={"personalization": {
                "method": config.method,
                "pc_a": analysis.pc_a,
                "pc_g": analysis.pc_g,
                "n_cases": int(len(analysis.cases)),
                "affected_cases": [int(c) for c in analysis.cases["case"][analysis.cases["affected"]]],
                "skipped_cases": [{"case": c, "reason": r} for c, r in analysis.skipped_cases],
                "paper": _fit_dict(analysis.paper),
                "pooled": _fit_dict(analysis.pooled),
                "headway_samples": {str(b): n for b, n in analysis.headway_samples.items()},
                "filled_bands": list(analysis.filled_bands),
                "cluster_style": style,
                **({"style_note": style_note} if style_note else {}),
            }},
        ))
    anova = None
    if len(set(styles)) == 2:
        proportions = pd.DataFrame([a.aoi_following for a in analyses])
        anova = aoi_anova(proportions, styles)
    return PersonalizationResult(
        config=config,
        drivers=analyses,
        styles=styles,
        clustering=clustering,
        profiles=tuple(profiles),
        anova=anova,
    )


# --------------------------------------------------------------------------- recovery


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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the table)."""
        def clean(values: Mapping[str, float]) -> dict[str, float | None]:
            return {k: _finite_or_none(v) for k, v in values.items()}

        return {
            "method": self.method,
            "n_drivers": self.n_drivers,
            "style_accuracy": self.style_accuracy,
            "alpha_mae": clean(self.alpha_mae),
            "tau_mae_s": clean(self.tau_mae_s),
            "affected_alpha_mae": clean(self.affected_alpha_mae),
            "affected_tau_mae_s": clean(self.affected_tau_mae_s),
            "time_headway_mae_s": _finite_or_none(self.time_headway_mae_s),
        }

    def to_markdown(self) -> str:
        """The figures and the truth-vs-fitted table in Markdown."""
        lines = [
            f"# Personalization recovery ({self.n_drivers} drivers, profiles by the "
            f"`{self.method}` method)",
            "",
            "| figure | pooled | paper |",
            "|---|---|---|",
            f"| style accuracy | {self.style_accuracy:.0%} | {self.style_accuracy:.0%} |",
        ]
        for name, values, unit in (
            ("alpha MAE, profiles (all drivers)", self.alpha_mae, ""),
            ("tau MAE, profiles (all drivers)", self.tau_mae_s, " s"),
            ("alpha MAE, fits (affected drivers)", self.affected_alpha_mae, ""),
            ("tau MAE, fits (affected drivers)", self.affected_tau_mae_s, " s"),
        ):
            lines.append(f"| {name} | {values['pooled']:.3f}{unit} | {values['paper']:.3f}{unit} |")
        lines.append(
            f"| T_p MAE (all drivers and bands) | {self.time_headway_mae_s:.3f} s | "
            f"{self.time_headway_mae_s:.3f} s |"
        )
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
                  "(0 for drivers clustered as unaffected)."]
        return "\n".join(lines) + "\n"


def recovery_report(
    result: PersonalizationResult, truth: Sequence[DriverProfile]
) -> RecoveryReport:
    """Compares a result with true profiles (matched by ``driver_id``).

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
    rows = []
    errors: dict[str, dict[str, list[float]]] = {
        m: {"alpha": [], "tau": [], "alpha_aff": [], "tau_aff": []} for m in METHODS
    }
    headway_errors: list[float] = []
    for analysis, style in zip(result.drivers, result.styles):
        true = by_id[analysis.driver_id]
        row: dict[str, Any] = {"driver_id": analysis.driver_id}
        for method in METHODS:
            fit = analysis.fit(method)
            alpha, tau = (fit.alpha, fit.tau_s) if style == "affected" else (0.0, 0.0)
            row[f"alpha_{method}"], row[f"tau_{method}"] = alpha, tau
            errors[method]["alpha"].append(abs(alpha - true.alpha))
            errors[method]["tau"].append(abs(tau - true.tau_s))
            if true.style == "affected":
                errors[method]["alpha_aff"].append(abs(fit.alpha - true.alpha))
                errors[method]["tau_aff"].append(abs(fit.tau_s - true.tau_s))
        bands = [b for b in true.time_headway_s if b in analysis.time_headway_s]
        headway_errors += [abs(analysis.time_headway_s[b] - true.time_headway_s[b]) for b in bands]
        row.update({
            "T_p_true": "/".join(f"{true.time_headway_s[b]:.2f}" for b in bands),
            "T_p_fitted": "/".join(f"{analysis.time_headway_s[b]:.2f}" for b in bands),
            "tau_true": true.tau_s,
            "alpha_true": true.alpha,
            "style_true": true.style,
            "style_fitted": style,
        })
        rows.append(row)

    def mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else math.nan

    correct = [by_id[a.driver_id].style == s for a, s in zip(result.drivers, result.styles)]
    return RecoveryReport(
        style_accuracy=float(np.mean(correct)),
        n_drivers=len(correct),
        alpha_mae={m: mean(errors[m]["alpha"]) for m in METHODS},
        tau_mae_s={m: mean(errors[m]["tau"]) for m in METHODS},
        affected_alpha_mae={m: mean(errors[m]["alpha_aff"]) for m in METHODS},
        affected_tau_mae_s={m: mean(errors[m]["tau_aff"]) for m in METHODS},
        time_headway_mae_s=mean(headway_errors),
        table=pd.DataFrame(rows),
        method=result.config.method,
    )


# --------------------------------------------------------------------------- log discovery


def _read_metadata(path: Path) -> dict[str, Any]:
    try:
        raw = pq.read_schema(path).metadata or {}
        return json.loads(raw[b"hwp"])
    except (OSError, KeyError, ValueError) as exc:
        raise LogFormatError(f"{path}: not an hwp log (no readable 'hwp' metadata: {exc})") from exc


def discover_driver_logs(log_dir: str | Path) -> list[DriverLogs]:
    """Finds every driver's logs under ``log_dir`` (recursively) from the files' metadata.

    Gaze logs (``*.gaze.parquet``, :data:`~hwp_env.recording.GAZE_SCHEMA`) name their
    driver, scenario (``following``/``free``) and episode file (next to the gaze log).
    An episode log without a gaze log is attributed by a ``driver_id`` metadata key; a
    following episode is one with case labels.

    Returns:
        Drivers sorted by id (numbers as numbers).

    Raises:
        LogFormatError: ``log_dir`` is not a directory, a file is not a valid log, or
            a gaze log's episode file is missing.
        DataFormatError: No following-driving episode at all, a driver without one, or a
            driver with two.
    """
    root = Path(log_dir)
    if not root.is_dir():
        raise LogFormatError(f"log directory {root} does not exist; check the path")
    gaze_paths = sorted(p for p in root.rglob("*.gaze.parquet") if not p.name.startswith("."))
    episode_paths = sorted(
        p for p in root.rglob("*.parquet")
        if not p.name.endswith(".gaze.parquet") and not p.name.startswith(".")
    )
    found: dict[str, dict[str, Any]] = {}
    attributed: set[Path] = set()
    for path in gaze_paths:
        meta = _read_metadata(path)
        if meta.get("schema") != GAZE_SCHEMA.id:
            continue
        episode = path.parent / str(meta.get("episode_file"))
        if not episode.is_file():
            raise LogFormatError(f"{path}: its episode file {episode.name} is missing")
        scenario = meta.get("scenario")
        if scenario not in ("following", "free"):
            raise LogFormatError(f"{path}: scenario {scenario!r} is not 'following' or 'free'")
        entry = found.setdefault(str(meta.get("driver_id")), {})
        if scenario in entry:
            raise DataFormatError(
                f"driver {meta.get('driver_id')!r} has two {scenario}-driving episodes "
                f"({entry[scenario][0].name}, {episode.name}); keep one per driver"
            )
        entry[scenario] = (episode, path)
        attributed.add(episode)
    for path in episode_paths:
        if path in attributed:
            continue
        meta = _read_metadata(path)
        if meta.get("schema") != EPISODE_SCHEMA.id or "driver_id" not in meta:
            continue
        scenario = "following" if meta.get("cases") else "free"
        entry = found.setdefault(str(meta["driver_id"]), {})
        if scenario in entry:
            raise DataFormatError(
                f"driver {meta['driver_id']!r} has two {scenario}-driving episodes "
                f"({entry[scenario][0].name}, {path.name}); keep one per driver"
            )
        entry[scenario] = (path, None)
    if not any("following" in e for e in found.values()):
        raise DataFormatError(
            f"{root}: no following-driving episode log found (episode logs with case labels "
            "and a driver_id, or with a following-driving gaze log)"
        )
    drivers = []
    for driver_id in sorted(found, key=lambda s: (not s.isdigit(), int(s) if s.isdigit() else 0, s)):
        entry = found[driver_id]
        if "following" not in entry:
            raise DataFormatError(
                f"driver {driver_id!r}: no following-driving episode log in {root}"
            )
        following, following_gaze = entry["following"]
        free, free_gaze = entry.get("free", (None, None))
        drivers.append(DriverLogs(
            driver_id=driver_id,
            following=load_episode(following),
            following_gaze=load_table(following_gaze, GAZE_SCHEMA) if following_gaze else None,
            free=load_episode(free) if free is not None else None,
            free_gaze=load_table(free_gaze, GAZE_SCHEMA) if free_gaze else None,
        ))
    return drivers

