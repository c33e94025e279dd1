"""``hwp compare``: trained RL models against the pilots P, C1 and C2, through one code path.

Every policy, rule-based or learned, is driven by :func:`evaluate_policy_on_driver` on the
same 50 Hz FollowingDriving scenario and seeds (only ``action_mode`` may differ), recorded
and scored by :func:`experiments.analysis.metrics.run_metrics`; an episode that ends early
is scored on the part driven. Writes ``comparison.md``, ``comparison.png``,
``trajectories.png`` and ``comparison.json``. See ``docs/rl-baselines.md``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers import HighwayPilot, comparison_algorithms
from controllers.profiles import (
    DriverProfile,
    get_profile,
    load_profiles,
    table2_profiles,
)
from experiments.analysis.metrics import RunMetrics, preference_distance, run_metrics
from experiments.episodes import run_episode
from experiments.rl.heldout_compare import heldout_compare, plot_learning_curves
from experiments.rl.policy import RLPolicy
from hwp_env.io import atomic_write_json, atomic_write_text, json_ready, check_output, check_output_folder, ensure_folder
from experiments.cli.options import FORCE_FLAG, add_force_option, json_object_option, add_seed_option, integer
from hwp_env.config import ACTION_MODES, ScenarioConfig, make_config
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError
from personalization.provenance import check_heldout

__all__ = ["evaluate_policy_on_driver", "compare", "ComparisonReport", "register",
           "PILOTS"]

PILOTS = ("P", "C1", "C2")
_TABLE_COLUMNS = (
    ("lateral_error_m", "lateral error [m]", "{:.3f}"),
    ("mean_headway_error_s", "headway error [s]", "{:.2f}"),
    ("preference_distance", "distance", "{:.2f}"),
    ("boundary_crossing_share", "boundary share", "{:.3f}"),
    ("min_gap_m", "min gap [m]", "{:.1f}"),
    ("min_ttc_s", "min TTC [s]", "{:.1f}"),
    ("rms_jerk_mps3", "RMS jerk [m/s^3]", "{:.2f}"),
    ("peak_lateral_accel_mps2", "peak lat. acc. [m/s^2]", "{:.2f}"),
)


def _policy_scenario(policy: Any) -> ScenarioConfig | None:
    scenario = getattr(policy, "scenario", None)
    return scenario if isinstance(scenario, ScenarioConfig) else None


def _score(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]], profile: DriverProfile,
           config: ScenarioConfig) -> RunMetrics:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # NaN means of stages an early end never reached
        try:
            return run_metrics(data, cases, profile.time_headway_s, profile.alpha, profile.tau_s,
                               stage_speeds_kmh=config.stage_speeds_kmh, lane_width_m=config.lane_width_m,
                               ego_width_m=config.ego_width_m)
        except DataFormatError:
            if bool(data["collision"].any()) or not data["leader_settled"].any():
                # Ended before any following: nothing to compare but the safety flags.
                collision = bool(data["collision"].any())
                nan = math.nan
                n_stages = len(config.stage_speeds_kmh)
                return RunMetrics(
                    lateral_error_m=nan, headway_error_s=(nan,) * n_stages, mean_headway_error_s=nan,
                    collision=collision, boundary_crossing_samples=int(data["safe_boundary_crossed"].sum()),
                    boundary_crossing_share=nan, min_gap_m=nan, min_ttc_s=nan, rms_jerk_mps3=nan,
                    peak_lateral_accel_mps2=nan,
                    preference_distance=preference_distance(nan, nan, collision, 0.0))
            raise


def evaluate_policy_on_driver(policy: Any, profile: DriverProfile, config: ScenarioConfig | Mapping | None,
                              seeds: Iterable[int], *, name: str | None = None,
                              log_dir: str | os.PathLike[str] | None = None,
                              keep: list | None = None) -> list[RunMetrics]:
    """Run ``policy`` (anything with ``predict``) on one episode per seed and score it.

    Args:
        policy: a :class:`~controllers.HighwayPilot`, an :class:`~experiments.rl.policy.RLPolicy`
            or any object with stable-baselines3's ``predict`` protocol. If it has a
            ``scenario`` (a ScenarioConfig), its action mode and rates must match ``config``.
        profile: the driver whose TRUE preferences score the runs.
        config: the scenario (identical for every compared policy but ``action_mode``).
        seeds: one episode per seed.
        name: label of the logs.
        log_dir: keep the episode logs there (default: a temporary folder, removed).
        keep: if given, each episode's ``(data, cases)`` is appended to it.

    Returns:
        One :class:`~experiments.analysis.metrics.RunMetrics` per seed, in order.

    Raises:
        ConfigError: the policy's action mode or rates do not match ``config``.
    """
    config = make_config(config)
    own = _policy_scenario(policy)
    if own is not None:
        for key in ("action_mode", "policy_frequency_hz", "simulation_frequency_hz"):
            if getattr(own, key) != getattr(config, key):
                raise ConfigError(f"policy {name or policy!r} needs {key} = {getattr(own, key)!r} "
                                  f"but the scenario has {getattr(config, key)!r}")
    label = name or getattr(policy, "name", "policy")
    results = []
    with tempfile.TemporaryDirectory(prefix="hwp-compare-") as tmp:
        directory = Path(log_dir) if log_dir is not None else Path(tmp)
        for seed in seeds:
            log = run_episode(policy, config, int(seed), directory, name=f"{label}-seed{seed}")
            results.append(_score(log.data, log.metadata["cases"], profile, config))
            if keep is not None:
                keep.append((log.data, log.metadata["cases"]))
    return results


@dataclass(frozen=True)
class ComparisonReport:
    """What :func:`compare` wrote and found."""

    markdown: str
    summary: list[dict[str, Any]]
    """one row per (driver, policy): episode means of the metrics"""
    table_path: Path
    figure_path: Path
    trajectory_path: Path


def _summarise(driver: str, policy: str, kind: str, runs: Sequence[RunMetrics]) -> dict[str, Any]:
    row: dict[str, Any] = {"driver": driver, "policy": policy, "kind": kind, "episodes": len(runs),
                           "collisions": int(sum(r.collision for r in runs))}
    for f in fields(RunMetrics):
        if f.name in ("collision", "headway_error_s"):
            continue
        values = np.array([float(getattr(r, f.name)) for r in runs], dtype=float)
        finite = values[np.isfinite(values)]
        row[f.name] = float(finite.mean()) if finite.size else math.nan
        row[f"{f.name}_sd"] = float(finite.std()) if finite.size > 1 else 0.0
    stages = np.array([r.headway_error_s for r in runs], dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        row["headway_error_per_stage_s"] = [float(v) for v in np.nanmean(stages, axis=0)]
    return row


def _fmt(value: float, spec: str) -> str:
    return "n/a" if value is None or not math.isfinite(value) else spec.format(value)


def _markdown(rows: Sequence[Mapping[str, Any]], config: ScenarioConfig, seeds: Sequence[int],
              interfaces: Mapping[str, str]) -> str:
    lines = [
        "# RL baselines against the rule-based pilots",
        "",
        f"Scenario: `hwp/FollowingDriving-v0`, {config.simulation_frequency_hz} Hz for every policy, stages "
        f"{', '.join(f'{v:g}' for v in config.stage_speeds_kmh)} km/h, "
        f"{len(config.offset_magnitudes_m)} leader offsets per stage; seeds {list(seeds)} for every policy. "
        "Metrics: `experiments.analysis.metrics.run_metrics` against each driver's true preferences "
        "(means over episodes; distance = preference distance, lower is better).",
        "",
        "Policies: " + "; ".join(f"`{k}`: {v}" for k, v in interfaces.items()) + ".",
        "",
        "| driver | policy | episodes | collisions | " + " | ".join(c[1] for c in _TABLE_COLUMNS) + " |",
        "|---|---|---|---|" + "---|" * len(_TABLE_COLUMNS),
    ]
    for row in rows:
        cells = [_fmt(row[key], spec) for key, _, spec in _TABLE_COLUMNS]
        lines.append(f"| {row['driver']} | {row['policy']} | {row['episodes']} | {row['collisions']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

    panels = [("lateral_error_m", "lateral error [m]"), ("mean_headway_error_s", "headway error [s]"),
              ("preference_distance", "distance"), ("rms_jerk_mps3", "RMS jerk [m/s^3]")]
    labels = [f"{r['driver']}:{r['policy']}" for r in rows]
    colours = ["tab:green" if r["policy"] == "P" else "tab:grey" if r["kind"] == "pilot" else "tab:orange"
               for r in rows]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2 + 0.1 * len(rows)))
    x = np.arange(len(rows))
    for ax, (key, title) in zip(axes, panels):
        values = np.array([r[key] for r in rows], dtype=float)
        errors = np.array([r[f"{key}_sd"] for r in rows], dtype=float)
        ax.bar(x, np.nan_to_num(values), yerr=errors, color=colours, capsize=3)
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("P (green), C1/C2 (grey) and RL models (orange); mean and sd over episodes", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_trajectories(episodes: Mapping[str, tuple[pd.DataFrame, Sequence[Mapping[str, Any]]]],
                       path: Path) -> Path:
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

    fig, axes = plt.subplots(2, 1, figsize=(12, 6), sharex=True)
    first = next(iter(episodes.values()))[0]
    leader = first["leader_lateral_offset_m"].where(first["leader_settled"])
    axes[0].plot(first["time_s"], leader, "--", color="tab:blue", lw=1, label="leader (settled)")
    for label, (data, _) in episodes.items():
        axes[0].plot(data["time_s"], data["ego_lateral_offset_m"], lw=1, label=label)
        axes[1].plot(data["time_s"], data["time_headway_s"], lw=1, label=label)
    axes[0].set_ylabel("lateral offset [m] (+ left)")
    axes[0].set_ylim(-1.0, 1.0)
    axes[1].set_ylabel("time headway [s]")
    axes[1].set_ylim(0.0, 6.0)
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.suptitle("first episode of every policy (same seed)", fontsize=10)
    return save_figure(fig, path)


def _load_models(models: Sequence[str | os.PathLike[str]]):
    loaded = []
    for directory in models:
        policy = RLPolicy.load(directory)
        if policy.profile is None:
            raise DataFormatError(f"{directory}: no profile.json; which driver was the model trained for?")
        loaded.append(policy)
    return loaded


def _base_scenario(models: Sequence[Any], scenario: ScenarioConfig | Mapping | None) -> ScenarioConfig:
    if scenario is not None:
        return make_config(scenario)
    if not models:
        return make_config(None)
    shared = {m.name: make_config(m.scenario, action_mode="control") for m in models}
    first = next(iter(shared.values()))
    for name, config in shared.items():
        if config != first:
            raise ConfigError(f"model {name!r} was trained on another scenario than {models[0].name!r}; "
                              "pass --scenario to compare them on one")
    return first


def compare(models: Sequence[str | os.PathLike[str]] = (), *, profiles: str | os.PathLike[str] | None = None,
            drivers: Sequence[str] | None = None, episodes: int = 3, seed: int = 0,
            out: str | os.PathLike[str] = "results/rl-compare",
            scenario: ScenarioConfig | Mapping | None = None,
            pilot_action_mode: str = "control") -> ComparisonReport:
    """Evaluate P, C1, C2 and every model on identical seeds and write the table and figures.

    Args:
        models: folders written by ``hwp train``.
        profiles: ``hwp.profiles/1`` file of the drivers' true preferences (default: Table 2).
        drivers: drivers to compare the pilots for (default: the models' drivers).
        episodes: episodes per policy (seeds ``seed .. seed + episodes - 1``).
        out: output folder.
        scenario: the scenario (default: the models' training scenario, else the paper's).
        pilot_action_mode: the pilots' interface (``control``: the pilot steers itself).

    Raises:
        ConfigError: no driver to compare, an unknown driver, or inconsistent scenarios.
    """
    check_scalar(episodes, "episodes", min_val=1, integer=True)
    if pilot_action_mode not in ACTION_MODES:
        raise ConfigError(f"pilot_action_mode = {pilot_action_mode!r} must be one of {ACTION_MODES}")
    truth = load_profiles(profiles) if profiles else table2_profiles()
    policies = _load_models(models)
    base = _base_scenario(policies, scenario)
    driver_ids = list(drivers) if drivers else []
    for policy in policies:
        if policy.profile.driver_id not in driver_ids:
            driver_ids.append(policy.profile.driver_id)
    if not driver_ids:
        raise ConfigError("nothing to compare: pass --models DIR... or --drivers ID...")
    seeds = [seed + i for i in range(episodes)]
    out = ensure_folder(check_output_folder(out))

    rows, trajectories = [], {}
    pilot_config = make_config(base, action_mode=pilot_action_mode)
    interfaces = {"P, C1, C2": f"HighwayPilot at {pilot_config.policy_frequency_hz} Hz, "
                               f"action_mode={pilot_action_mode}"}
    for driver in driver_ids:
        profile = get_profile(truth, driver)
        for name, spec in comparison_algorithms(profile).items():
            pilot = HighwayPilot.from_spec(spec, pilot_config)
            keep: list = []
            runs = evaluate_policy_on_driver(pilot, profile, pilot_config, seeds, name=name, keep=keep)
            rows.append(_summarise(driver, name, "pilot", runs))
            trajectories[f"{driver}:{name}"] = keep[0]
        for policy in (p for p in policies if p.profile.driver_id == driver):
            config = make_config(base, action_mode=policy.scenario.action_mode)
            keep = []
            runs = evaluate_policy_on_driver(policy, profile, config, seeds, name=policy.name, keep=keep)
            rows.append(_summarise(driver, policy.name, "rl", runs))
            trajectories[f"{driver}:{policy.name}"] = keep[0]
            interfaces[policy.name] = (f"{type(policy.model).__name__} deciding at {policy.decision_hz} Hz "
                                       f"(action held {policy.frames} frames), "
                                       f"action_mode={policy.scenario.action_mode}")

    markdown = _markdown(rows, base, seeds, interfaces)
    table_path = out / "comparison.md"
    figure_path = _plot(rows, out / "comparison.png")
    trajectory_path = _plot_trajectories(trajectories, out / "trajectories.png")
    markdown += "\n![comparison](comparison.png)\n\n![trajectories](trajectories.png)\n"
    atomic_write_text(table_path, markdown)
    atomic_write_json(out / "comparison.json", json_ready({"seeds": seeds, "scenario": base.to_dict(), "rows": rows}))
    return ComparisonReport(markdown, rows, table_path, figure_path, trajectory_path)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("compare", help="compare trained RL models with the pilots P, C1, C2")
    parser.add_argument("--models", nargs="*", default=[], metavar="DIR", help="folders written by hwp train")
    parser.add_argument("--profiles", default=None, help="hwp.profiles/1 file (default: Table 2)")
    parser.add_argument("--drivers", nargs="*", default=None, metavar="ID",
                        help="drivers to compare the pilots for (default: the models' drivers)")
    parser.add_argument("--episodes", type=integer(1), default=3)
    add_seed_option(parser, "first episode seed")
    parser.add_argument("--out", default="results/rl-compare", help="output folder")
    parser.add_argument("--scenario", default=None,
                        help="ScenarioConfig overrides, JSON object or file (default: the models' scenario)")
    parser.add_argument("--pilot-action-mode", choices=ACTION_MODES, default="control")
    parser.add_argument("--heldout", default=None, metavar="SESSION_B_DIR",
                        help="score on each driver's held-out session-B drive against the human's own drive "
                             "(needs --profiles: the session-A profiles); rows P, C1, C2, human, each method")
    parser.add_argument("--curves", action="store_true", help="--heldout: also plot the models' learning curves")
    parser.add_argument("--workers", type=integer(1), default=1, help="--heldout: drivers scored in parallel")

    add_force_option(parser, "files of the same names in an existing --out folder")

    def run(args: argparse.Namespace) -> int:
        for model in args.models:  # named as given, not by a file inside it
            if not Path(model).is_dir():
                raise ConfigError(f"--models {model}: no such folder; pass folders written by hwp train")
        check_output(args.out, inputs=[args.profiles, args.heldout, *args.models], kind="folder", force=args.force,
                     force_flag=FORCE_FLAG)
        if args.heldout is not None:
            if args.profiles is None:
                raise ConfigError("--heldout needs --profiles: the profiles fitted on session A (hwp personalize)")
            warning = check_heldout(args.profiles, args.heldout)  # before any run
            if warning is not None:
                print(f"hwp compare: warning: {warning}", file=sys.stderr)
            _, _, markdown = heldout_compare(args.models, profiles=args.profiles, heldout_dir=args.heldout,
                                             drivers=args.drivers, out=args.out, workers=args.workers)
            print(markdown)
            print(f"wrote {Path(args.out) / 'heldout-comparison.md'}")
            if args.curves and args.models:
                print(f"wrote {plot_learning_curves(args.models, Path(args.out) / 'learning-curves.png')}")
            return 0
        scenario = json_object_option(args.scenario, "--scenario") if args.scenario else None
        report = compare(args.models, profiles=args.profiles, drivers=args.drivers, episodes=args.episodes,
                         seed=args.seed, out=args.out, scenario=scenario,
                         pilot_action_mode=args.pilot_action_mode)
        print(report.markdown)
        print(f"wrote {report.table_path}, {report.figure_path}, {report.trajectory_path}")
        return 0

    parser.set_defaults(func=run)
