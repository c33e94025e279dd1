"""The library under ``hwp calibrate-idm``: fit tasks, runner units, profiles and reports.

The units of work (one per pair fit, driver fit, held-out validation or bootstrap) and
their ``hwp.calibration-unit/1`` files, the stages that run them through the experiment
runner, the drivers' profiles, the identifiability report, the spacing figure and the
Markdown summary. The command (:mod:`experiments.data.calibrate_idm`) parses its
arguments and runs these in order. Outputs: ``docs/car-following-calibration.md``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controllers.idm import IDMParams, realised_time_headway_s
from controllers.profiles import DriverProfile
from experiments.cli.options import number
from experiments.runner import RunnerOptions, UnitResult, WorkUnit, run_units
from hwp_env.errors import ConfigError, DataFormatError, LogFormatError
from hwp_env.io import atomic_write_text
from hwp_env.units import mps_to_kmh
from hwp_env.messages import plural
from personalization import identifiability as ident
from personalization.car_following import MIN_CALIBRATION_DURATION_S, CarFollowingPair
from personalization.headway import SteadyFollowingRule, personal_time_headway
from personalization.idm_calibration import (
    PHYSICAL_BOUNDS,
    IDMCalibrator,
    ParameterPrior,
    fit_time_headway_only,
    pooled_prior,
)
from personalization.idm_simulation import SIM_NAMES, simulate_gap
from personalization.idm_validation import (
    ValidationResult,
    group_by_driver,
    leave_one_out_tasks,
    validate,
)
from personalization.idm_calibration import table1_params

#: Bounds of the validation fits: name -> replacements of ``DEFAULT_BOUNDS`` (None: none).
BOUND_SETS: dict[str, dict[str, tuple[float, float]] | None] = {
    "default": None,
    "physical": PHYSICAL_BOUNDS,
}
#: Validation hyperparameters, fixed before validation (see the docs for how they were
#: chosen without the held-out pairs).
VALIDATION_BOUNDS = "physical"
VALIDATION_PRIOR_WEIGHT = 0.0
VALIDATION_PRIOR_LOG_SPACE = True

#: Speed bands of the real-data time headways [km/h]: every 10 km/h, each +-5 km/h wide,
#: so that every highway speed falls in one band (the paper's 90..120 are among them).
REAL_DATA_BANDS_KMH: tuple[int, ...] = tuple(range(20, 140, 10))

#: Schema of the per-unit result files in the work folder.
UNIT_SCHEMA = "hwp.calibration-unit/1"
UNITS_DIR = "units"


@dataclass
class CalibrateIdmArgs:
    """Arguments of ``hwp calibrate-idm`` (and the benchmark)."""

    paths: list[str] = field(default_factory=list)
    out: str = "idm-profiles.json"
    workers: int = 1
    seed: int = 0
    fit_exponent: bool = True
    fit_reaction_time: bool = True
    validate: bool = False
    min_validation_s: float = 15.0
    prior_weight: float = VALIDATION_PRIOR_WEIGHT
    prior_log_space: bool = VALIDATION_PRIOR_LOG_SPACE
    validation_bounds: str = VALIDATION_BOUNDS
    figure_pairs: int = 4
    min_duration_s: float = MIN_CALIBRATION_DURATION_S
    identifiability: bool = False
    bootstrap: int = 20
    duration_study: bool = False
    backend: str = "local"
    ray_address: str | None = None
    progress: bool = False

    def runner_options(self) -> RunnerOptions:
        """Backend, workers and Ray address of the run (validated)."""
        return RunnerOptions(self.backend, self.workers, self.ray_address)

    def work_dir(self) -> Path:
        """The runner's folder beside ``out``: ``<stem>-work``."""
        return Path(f"{Path(self.out).with_suffix('')}-work")

    def settings(self) -> FitSettings:
        """The optimiser settings shared by every fit of the command."""
        return FitSettings(self.seed, self.fit_exponent, self.fit_reaction_time)


@dataclass(frozen=True)
class FitSettings:
    """What every calibration of a run shares (sent to the worker processes)."""

    seed: int = 0
    fit_exponent: bool = True
    fit_reaction_time: bool = True

    def calibrator(
        self, prior: ParameterPrior | None = None, bounds: dict[str, tuple[float, float]] | None = None
    ) -> IDMCalibrator:
        return IDMCalibrator(
            fit_exponent=self.fit_exponent,
            fit_reaction_time=self.fit_reaction_time,
            bounds=bounds,
            prior=prior,
            random_state=self.seed,
        )


@dataclass(frozen=True)
class PairFit:
    """Per-pair calibration result."""

    pair_id: str
    driver_id: str
    duration_s: float
    rmspe: float
    params: IDMParams
    tp_only_rmspe: float
    tp_only_time_headway_s: float
    reaction_time_s: float = 0.0


@dataclass(frozen=True)
class BootstrapFit:
    """Block-bootstrap refits of one pair: ``samples[i]`` in SIM_NAMES order."""

    pair_id: str
    samples: list[list[float]]


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def _unit_names(ids: Sequence[str]) -> list[str]:
    """File-name safe, unique unit names for pair or driver ids (in order)."""
    names: list[str] = []
    for i, text in enumerate(ids):
        name = _UNSAFE.sub("_", text) or "x"
        names.append(f"{name}-dup{i}" if name in names else name)
    return names


def _pair_digest(pair: CarFollowingPair) -> str:
    """SHA-256 of a pair's samples: a rerun on changed data is not mistaken for a resume."""
    digest = hashlib.sha256(pair.pair_id.encode("utf-8"))
    for array in (pair.time_s, pair.gap_m, pair.follower_speed_mps, pair.leader_speed_mps):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return digest.hexdigest()[:16]


def _cost(job: Any) -> int:
    """Samples to simulate in a job tuple (its pairs and lists of pairs)."""
    parts = job if isinstance(job, tuple) else (job,)
    total = 0
    for part in parts:
        if isinstance(part, CarFollowingPair):
            total += part.n_samples
        elif isinstance(part, list):
            total += sum(p.n_samples for p in part if isinstance(p, CarFollowingPair))
    return total


def _result_to_json(kind: str, result: Any) -> dict[str, Any]:
    if kind in ("pair", "boot"):
        return asdict(result)
    if kind == "driver":
        params, reaction_time_s, rmspe = result
        return {"params": asdict(params), "reaction_time_s": reaction_time_s, "rmspe": rmspe}
    document = asdict(result)
    document["calibration_pair_ids"] = list(result.calibration_pair_ids)
    return document


def _result_from_json(kind: str, document: Mapping[str, Any]) -> Any:
    if kind == "boot":
        return BootstrapFit(**document)
    params = IDMParams(**document["params"])
    if kind == "pair":
        return PairFit(**{**document, "params": params})
    if kind == "driver":
        return params, float(document["reaction_time_s"]), float(document["rmspe"])
    return ValidationResult(**{**document, "params": params,
                               "calibration_pair_ids": tuple(document["calibration_pair_ids"])})


def _unit_path(out_dir: Path, unit: WorkUnit) -> Path:
    return out_dir / UNITS_DIR / unit.scenario / f"{unit.driver_id}.json"


_TASKS: dict[str, Callable[[Any], Any]] = {}


def execute_calibration_unit(unit: WorkUnit, out_dir: Path, *, jobs: Mapping[str, Any]) -> UnitResult:
    """Run one calibration and write its result file (the runner's ``execute``).

    ``unit.scenario`` is the stage (``pair``, ``driver`` or ``loo``), ``jobs`` maps unit
    keys to the job tuples of that stage. The optimiser seed comes from the job's
    settings, identical for every unit, as before the runner (so results do not change).
    """
    result = _TASKS[unit.scenario](jobs[unit.key])
    path = _unit_path(out_dir, unit)
    # Python's JSON keeps floats exact (repr round trip); inf/NaN errors are allowed here.
    document = {"schema": UNIT_SCHEMA, "kind": unit.scenario, "result": _result_to_json(unit.scenario, result)}
    atomic_write_text(path, json.dumps(document, indent=1) + "\n")
    return UnitResult(files=(path.relative_to(out_dir).as_posix(),), summary={"kind": unit.scenario})


def _load_unit_result(out_dir: Path, unit: WorkUnit) -> Any:
    path = _unit_path(out_dir, unit)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        if document.get("schema") != UNIT_SCHEMA or document.get("kind") != unit.scenario:
            raise ValueError(f"not a {UNIT_SCHEMA} {unit.scenario} result")
        return _result_from_json(unit.scenario, document["result"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise LogFormatError(f"{path}: unreadable calibration result ({exc}); delete it to redo the unit") from None


def verify_calibration_unit(unit: WorkUnit, out_dir: Path, files: Sequence[str]) -> bool:
    """Whether a finished unit's result file loads (the runner's ``verify``)."""
    _load_unit_result(out_dir, unit)
    return True


def _run_stage(kind: str, names: Sequence[str], jobs: Sequence[Any], *, work_dir: Path | None,
               options: RunnerOptions, settings: FitSettings, run_info: Mapping[str, Any],
               progress: bool = False) -> list[Any]:
    """One unit per job on the runner; returns the results in job order."""
    units = [WorkUnit(name, i, kind, "idm", settings.seed) for i, name in enumerate(names)]
    by_key = {u.key: job for u, job in zip(units, jobs)}
    costs = {u.key: _cost(job) for u, job in zip(units, jobs)}
    with ExitStack() as stack:
        folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="hwp-calibrate-"))) \
            if work_dir is None else work_dir
        report = run_units(units, functools.partial(execute_calibration_unit, jobs=by_key), folder,
                           run_info={"experiment": "calibrate-idm", "stage": kind, **run_info}, options=options,
                           verify=verify_calibration_unit, priority=lambda u: costs[u.key], progress=progress,
                           description=f"hwp calibrate-idm ({kind})", manifest_name=f"{kind}-manifest.json")
        if not report.ok:
            first = next(iter(report.failed.items()))
            raise DataFormatError(f"{len(report.failed)} {kind} calibration(s) failed, first {first[0]}: "
                                  f"{first[1]}; fix the cause and rerun to redo only those")
        return [_load_unit_result(folder, u) for u in units]


def _data_info(pairs: Sequence[CarFollowingPair], settings: FitSettings) -> dict[str, Any]:
    return {"settings": asdict(settings), "pairs": [[p.pair_id, _pair_digest(p)] for p in pairs]}


def _fit_pair_task(job: tuple[CarFollowingPair, FitSettings]) -> PairFit:
    pair, settings = job
    calibrator = settings.calibrator().fit(pair)
    tp_params, tp_rmspe = fit_time_headway_only(pair)
    return PairFit(
        pair_id=pair.pair_id,
        driver_id=pair.driver_id,
        duration_s=pair.duration_s,
        rmspe=calibrator.rmspe_,
        params=calibrator.params_,
        tp_only_rmspe=tp_rmspe,
        tp_only_time_headway_s=tp_params.time_headway_s,
        reaction_time_s=calibrator.reaction_time_s_,
    )


def _fit_driver_task(job: tuple[list[CarFollowingPair], FitSettings]) -> tuple[IDMParams, float, float]:
    pairs, settings = job
    calibrator = settings.calibrator().fit(pairs)
    return calibrator.params_, calibrator.reaction_time_s_, calibrator.rmspe_


def _validate_task(
    job: tuple[CarFollowingPair, list[CarFollowingPair], ParameterPrior | None, dict[str, tuple[float, float]] | None, FitSettings],
) -> ValidationResult:
    held, others, prior, bounds, settings = job
    return validate(held, others, settings.calibrator(prior, bounds))


def _bootstrap_task(job: tuple[CarFollowingPair, FitSettings, int]) -> BootstrapFit:
    pair, settings, n_resamples = job
    seed = (int(_pair_digest(pair), 16) + settings.seed) % 2**32
    samples = ident.bootstrap_fit(pair, settings.calibrator(), n_resamples, seed=seed)
    return BootstrapFit(pair.pair_id, samples.tolist())


_TASKS.update(pair=_fit_pair_task, driver=_fit_driver_task, loo=_validate_task, boot=_bootstrap_task)


def bootstrap_pairs(
    pairs: Sequence[CarFollowingPair], n_resamples: int, *, settings: FitSettings = FitSettings(),
    options: RunnerOptions | None = None, work_dir: Path | None = None, progress: bool = False,
) -> list[BootstrapFit]:
    """``n_resamples`` block-bootstrap refits of every pair (one runner unit per pair)."""
    names = _unit_names([p.pair_id for p in pairs])
    return _run_stage("boot", names, [(p, settings, n_resamples) for p in pairs], work_dir=work_dir,
                      options=_options(1, options), settings=settings,
                      run_info={**_data_info(pairs, settings), "resamples": n_resamples}, progress=progress)


def _options(workers: int, options: RunnerOptions | None) -> RunnerOptions:
    if options is not None:
        return options
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers {workers} is invalid; give a number of processes >= 1")
    return RunnerOptions(workers=workers)


def calibrate_pairs(
    pairs: Sequence[CarFollowingPair], *, workers: int = 1, settings: FitSettings = FitSettings(),
    options: RunnerOptions | None = None, work_dir: Path | None = None, progress: bool = False,
) -> list[PairFit]:
    """Full IDM calibration and the T_p-only baseline for every pair (one unit per pair).

    Args:
        workers: Local worker processes (ignored when ``options`` is given).
        options: Backend, workers and Ray address of the runner.
        work_dir: The runner's folder (results kept for resuming); ``None``: a temporary one.
    """
    names = _unit_names([p.pair_id for p in pairs])
    return _run_stage("pair", names, [(p, settings) for p in pairs], work_dir=work_dir,
                      options=_options(workers, options), settings=settings,
                      run_info=_data_info(pairs, settings), progress=progress)


def calibrate_drivers(
    pairs: Sequence[CarFollowingPair], *, workers: int = 1, settings: FitSettings = FitSettings(),
    options: RunnerOptions | None = None, work_dir: Path | None = None, progress: bool = False,
) -> dict[str, tuple[IDMParams, float, float]]:
    """Joint calibration on all pairs of each driver: id -> (params, reaction time, RMSPE)."""
    groups = group_by_driver(pairs)
    results = _run_stage("driver", _unit_names(list(groups)), [(g, settings) for g in groups.values()],
                         work_dir=work_dir, options=_options(workers, options), settings=settings,
                         run_info=_data_info(pairs, settings), progress=progress)
    return dict(zip(groups, results))


def validate_drivers(
    pairs: Sequence[CarFollowingPair],
    pair_fits: Sequence[PairFit],
    *,
    prior_weight: float = VALIDATION_PRIOR_WEIGHT,
    prior_log_space: bool = VALIDATION_PRIOR_LOG_SPACE,
    bounds: str = VALIDATION_BOUNDS,
    min_duration_s: float = 15.0,
    workers: int = 1,
    settings: FitSettings = FitSettings(),
    options: RunnerOptions | None = None,
    work_dir: Path | None = None,
    progress: bool = False,
) -> list[ValidationResult]:
    """Leave one pair out within each driver; calibrate jointly on the driver's others.

    With ``prior_weight > 0`` the fit is regularised by :func:`pooled_prior` of the
    per-pair fits (pairs of at least ``min_duration_s``) of the other drivers only, so
    nothing of the held-out pair or its driver enters the prior. ``bounds`` is
    ``"physical"`` (:data:`PHYSICAL_BOUNDS`) or ``"default"``; every hyperparameter here
    is fixed before validation (see ``docs/car-following-calibration.md``).
    """
    if bounds not in BOUND_SETS:
        raise ConfigError(f"validation bounds {bounds!r} unknown; use one of {sorted(BOUND_SETS)}")
    jobs, held_ids = [], []
    for held, others in leave_one_out_tasks(pairs, min_duration_s=min_duration_s):
        held_ids.append(held.pair_id)
        prior = None
        if prior_weight > 0.0:
            pool = [
                {**asdict(f.params), "reaction_time_s": f.reaction_time_s}
                for f in pair_fits
                if f.driver_id != held.driver_id and f.duration_s >= min_duration_s - 1e-9
            ]
            prior = pooled_prior(pool, weight=prior_weight, log_space=prior_log_space) if pool else None
        # Validation fits hold delta at 4: with tighter bounds and few pairs it is not
        # identified (the measured variants all fixed it).
        jobs.append((held, others, prior, BOUND_SETS[bounds], replace(settings, fit_exponent=False)))
    info = {**_data_info(pairs, settings), "prior_weight": prior_weight, "prior_log_space": prior_log_space,
            "bounds": bounds, "min_duration_s": min_duration_s}
    return _run_stage("loo", _unit_names(held_ids), jobs, work_dir=work_dir, options=_options(workers, options),
                      settings=settings, run_info=info, progress=progress)


def driver_profiles(
    pairs: Sequence[CarFollowingPair],
    pair_fits: Sequence[PairFit],
    driver_fits: dict[str, tuple[IDMParams, float, float]],
    rule: SteadyFollowingRule = SteadyFollowingRule(),
    assessments: Mapping[tuple[str, str], Mapping[str, Any]] | None = None,
) -> list[DriverProfile]:
    """One ``hwp.profiles/1`` profile per driver.

    ``style`` is ``"unaffected"`` with ``alpha = tau_s = 0``: the recordings have no
    lateral channel, so the lateral model keeps the lane centre. ``time_headway_s`` holds
    only the measured bands (:data:`REAL_DATA_BANDS_KMH`, shared T_p rule over all the
    driver's pairs); a driver without any steady following sample gets one band, at their
    mean speed, with the equilibrium headway of their calibrated IDM
    (``extra["time_headway_source"]`` says which). ``assessments`` (``("driver", id)`` or
    ``("pair", id)`` -> the :func:`personalization.identifiability.assess` entry of that fit) adds ``not_identified``, ``interval_90``
    and ``standard_check`` to ``extra["idm"]`` and to each ``extra["idm_per_pair"]`` entry.
    """
    assessments = assessments or {}
    fits_by_driver: dict[str, list[PairFit]] = {}
    for fit in pair_fits:
        fits_by_driver.setdefault(fit.driver_id, []).append(fit)
    profiles = []
    for driver, group in group_by_driver(pairs).items():
        # Concatenating pairs is safe for the rule: each pair restarts the settle time
        # because a NaN gap separates them (no leader between pairs).
        pieces = []
        offset = 0.0
        for p in group:
            t = p.time_s - p.time_s[0] + offset
            pieces.append((t, p.gap_m, p.follower_speed_mps, p.leader_speed_mps))
            offset = t[-1] + 1.0
            pieces.append((np.array([offset - 0.5]), np.array([np.nan]), np.zeros(1), np.zeros(1)))
        t, gap, v, v_lead = (np.concatenate(parts) for parts in zip(*pieces))
        headways = personal_time_headway(
            t, gap, v, v_lead, bands_kmh=REAL_DATA_BANDS_KMH, half_width_kmh=5.0, rule=rule
        )
        params, reaction_time_s, rmspe = driver_fits[driver]
        if headways.time_headway_s:
            time_headway = dict(headways.time_headway_s)
            source = "steady_following_rule"
        else:
            speed = float(np.mean(np.concatenate([p.follower_speed_mps for p in group])))
            band = int(np.clip(round(mps_to_kmh(speed) / 10.0) * 10, 10, 250))
            time_headway = {
                band: float(np.clip(realised_time_headway_s(params.time_headway_s, max(speed, 0.1), params), 0.05, 10.0))
            }
            source = "idm_equilibrium"
        profiles.append(
            DriverProfile(
                driver_id=driver,
                style="unaffected",
                time_headway_s=time_headway,
                alpha=0.0,
                tau_s=0.0,
                extra={
                    "idm": {
                        **asdict(params),
                        "reaction_time_s": reaction_time_s,
                        "rmspe": rmspe,
                        "pairs": [p.pair_id for p in group],
                        **assessments.get(("driver", driver), {}),
                    },
                    "idm_per_pair": {
                        f.pair_id: {**asdict(f.params), "reaction_time_s": f.reaction_time_s, "rmspe": f.rmspe,
                                    **assessments.get(("pair", f.pair_id), {})}
                        for f in fits_by_driver.get(driver, [])
                    },
                    "time_headway_source": source,
                    "time_headway_samples": {str(k): n for k, n in headways.n_samples.items()},
                    "lateral": "no lateral data: style unaffected, alpha = tau_s = 0",
                },
            )
        )
    return profiles


def fitted_names(settings: FitSettings) -> list[str]:
    """The parameters the run fits (SIM_NAMES order)."""
    fixed = ({"accel_exponent"} if not settings.fit_exponent else set()) | (
        {"reaction_time_s"} if not settings.fit_reaction_time else set())
    return [n for n in SIM_NAMES if n not in fixed]


def pair_row(fit: PairFit, assessment: Mapping[str, Any], fitted: Sequence[str]) -> dict[str, Any]:
    """One row of ``<stem>-pairs.csv``: the fit, what it does not identify, the check."""
    row = {
        "pair_id": fit.pair_id, "driver_id": fit.driver_id, "duration_s": fit.duration_s,
        **asdict(fit.params), "reaction_time_s": fit.reaction_time_s, "rmspe": fit.rmspe,
        "tp_only_time_headway_s": fit.tp_only_time_headway_s, "tp_only_rmspe": fit.tp_only_rmspe,
        "not_identified": " ".join(assessment["not_identified"]),
    }
    for name, (lo, hi) in assessment.get("interval_90", {}).items():
        row[f"{name}_lo90"], row[f"{name}_hi90"] = lo, hi
    row.update({f"check_{k}": v for k, v in assessment["standard_check"].items()})
    return row


def _share(flags: Iterable[bool]) -> str:
    v = list(flags)
    return f"{sum(v)}/{len(v)}" if v else "-"


def identifiability_markdown(args: CalibrateIdmArgs, durations: np.ndarray, theta: np.ndarray,
                             boot: Sequence[np.ndarray], assessments: Sequence[Mapping[str, Any]],
                             fitted: Sequence[str]) -> tuple[str, pd.DataFrame]:
    """The identifiability table (all pairs, then split at the minimum duration)."""
    groups = {"all": np.ones(len(durations), bool),
              f">= {MIN_CALIBRATION_DURATION_S:g} s": durations >= MIN_CALIBRATION_DURATION_S - 1e-9,
              f"< {MIN_CALIBRATION_DURATION_S:g} s": durations < MIN_CALIBRATION_DURATION_S - 1e-9}
    lines = [f"# Identifiability of the IDM parameters ({plural(len(durations), 'pair')})", "",
             (f"Block bootstrap: {args.bootstrap} resamples of {ident.BOOTSTRAP_BLOCKS} moving blocks per pair; "
              f"90% percentile intervals; not identified = within {ident.AT_BOUND_FRACTION:.0%} of the range from "
              f"a search bound, or an interval wider than {ident.WIDE_INTERVAL_FRACTION:.0%} of the range."), ""]
    frames = []
    for label, keep in groups.items():
        if not keep.any():
            continue
        rows = ident.identifiability_table(theta[keep], fitted, [b for b, k in zip(boot, keep) if k])
        lines += [f"## Pairs {label} ({int(keep.sum())})", "",
                  ("| parameter | at lower bound | at upper bound | median | median 90% interval width | "
                   "width / range | not identified |"), "|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['parameter']} | {r['lower']:.0%} | {r['upper']:.0%} | {r['median']:.3g} | "
                         f"{r['median_width']:.3g} | {r['median_width_frac']:.0%} | {r['not_identified']:.0%} |")
        checks = [a["standard_check"] for a, k in zip(assessments, keep) if k]
        h90 = [c["headway_90_s"] for c in checks if c["headway_90_s"] is not None]
        h120 = [c["headway_120_s"] for c in checks if c["headway_120_s"] is not None]
        lines += ["", "| standard check | value |", "|---|---|",
                  (f"| implausible (collision, >= {ident.CHECK_LIMITS.max_decel_mps2:g} m/s2 braking or headway < "
                   f"{ident.CHECK_LIMITS.min_headway_s:g} s) | {_share(c['implausible'] for c in checks)} |"),
                  f"| collision, leader braking 3 m/s2 from 90 km/h | {_share(c['collision'] for c in checks)} |",
                  f"| follows a 120 km/h leader | {_share(c['follows_120'] for c in checks)} |",
                  f"| realised headway at 90 km/h, median (IQR) | {_quartiles(h90)} |",
                  f"| realised headway at 120 km/h, median (IQR), followers only | {_quartiles(h120)} |", ""]
        frames.append(pd.DataFrame(rows).assign(pairs=label))
    return "\n".join(lines) + "\n", pd.concat(frames, ignore_index=True)


def _quartiles(values: Sequence[float]) -> str:
    if not values:
        return "-"
    q = np.percentile(values, [25, 50, 75])
    return f"{q[1]:.2f} s ({q[0]:.2f} to {q[2]:.2f} s)"


def write_identifiability(path: Path, args: CalibrateIdmArgs, pair_fits: Sequence[PairFit], theta: np.ndarray,
                          boot: Sequence[np.ndarray], assessments: Sequence[Mapping[str, Any]],
                          fitted: Sequence[str]) -> list[Path]:
    """``<stem>-identifiability.md`` and ``.csv``; returns both paths."""
    durations = np.array([f.duration_s for f in pair_fits])
    text, frame = identifiability_markdown(args, durations, theta, boot, assessments, fitted)
    atomic_write_text(path, text)
    csv_path = path.with_suffix(".csv")
    atomic_write_text(csv_path, frame.to_csv(index=False))
    return [path, csv_path]


def spacing_figure(pairs: Sequence[CarFollowingPair], fits: dict[str, PairFit], path: Path) -> None:
    """Observed versus simulated spacing for ``pairs`` (full IDM and T_p-only fits)."""
    from experiments.analysis.figures import plt, save_figure  # matplotlib only when drawing

    fig, axes = plt.subplots(len(pairs), 1, figsize=(7, 2.2 * len(pairs)), squeeze=False)
    for ax, pair in zip(axes[:, 0], pairs):
        fit = fits[pair.pair_id]
        t = pair.time_s - pair.time_s[0]
        ax.plot(t, pair.gap_m, "k-", lw=1.5, label="observed")
        ax.plot(
            t,
            simulate_gap(pair, fit.params, fit.reaction_time_s),
            "C0--",
            label=f"IDM, tau {fit.reaction_time_s:.2f} s, RMSPE {fit.rmspe:.1%}",
        )
        ax.plot(
            t,
            simulate_gap(pair, table1_params(fit.tp_only_time_headway_s)),
            "C1:",
            label=f"T_p only, RMSPE {fit.tp_only_rmspe:.1%}",
        )
        ax.set_title(pair.pair_id, fontsize=9)
        ax.set_ylabel("spacing [m]")
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def _stats(values: Iterable[float]) -> str:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return "n = 0"
    q = np.percentile(v, [25, 50, 75])
    return f"n = {v.size}, median {q[1]:.1%} (IQR {q[0]:.1%} to {q[2]:.1%})"


def summary_markdown(
    args: CalibrateIdmArgs,
    pair_fits: Sequence[PairFit],
    driver_fits: dict[str, tuple[IDMParams, float, float]],
    validation: Sequence[ValidationResult] | None,
    figure_name: str,
    elapsed_s: float,
    assessments: Mapping[tuple[str, str], Mapping[str, Any]] | None = None,
) -> str:
    """The Markdown summary written next to the profiles (``assessments``: as for
    :func:`driver_profiles`, adding what each driver's fit does not identify and its check)."""
    assessments = assessments or {}
    long = [f for f in pair_fits if f.duration_s >= args.min_validation_s - 1e-9]
    lines = [
        "# IDM calibration on recorded car following",
        "",
        f"{plural(len(pair_fits), 'pair')} of {plural(len(driver_fits), 'driver')}; delta "
        f"{'fitted' if args.fit_exponent else 'fixed at 4'}; reaction time "
        f"{'fitted' if args.fit_reaction_time else 'fixed at 0'}; seed {args.seed}; "
        f"{elapsed_s:.1f} s with {args.workers} worker(s).",
        "",
        "Spacing RMSPE, sqrt(sum((s_sim - s_obs)^2) / sum(s_obs^2)):",
        "",
        "| fit | pairs | RMSPE |",
        "|---|---|---|",
        f"| full IDM, calibration pair | all | {_stats(f.rmspe for f in pair_fits)} |",
        f"| full IDM, calibration pair | >= {args.min_validation_s:g} s | {_stats(f.rmspe for f in long)} |",
        f"| T_p only (Table 1), calibration pair | >= {args.min_validation_s:g} s | {_stats(f.tp_only_rmspe for f in long)} |",
    ]
    if validation is not None:
        lines.append(
            f"| joint fit on driver's other pairs, held-out pair | >= {args.min_validation_s:g} s | "
            f"{_stats(r.validation_rmspe for r in validation)} |"
        )
        lines += [
            "",
            f"Validation fits: {args.validation_bounds} bounds, pooled prior weight "
            f"{args.prior_weight:g}{' (log space)' if args.prior_log_space else ''}.",
        ]
    lines += [
        "",
        f"![observed vs simulated spacing]({figure_name})",
        "",
        "## Drivers (joint fit on all their pairs)",
        "",
        ("Not identified: parameters at a search bound (docs/calibration.md). Standard check: "
         "steady following at 90 km/h (realised headway), a leader braking at 3 m/s2; "
         "implausible = collision, a full brake or a headway below 0.5 s."),
        "",
        ("| driver | v0 [m/s] | T [s] | a [m/s2] | b [m/s2] | s0 [m] | s1 [m] | delta | tau [s] | RMSPE "
         "| not identified | headway 90 km/h [s] | implausible |"),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for driver, (p, tau, rmspe) in driver_fits.items():
        entry = assessments.get(("driver", driver), {})
        check = entry.get("standard_check", {})
        headway = check.get("headway_90_s")
        lines.append(
            f"| {driver} | {p.desired_speed_mps:.1f} | {p.time_headway_s:.2f} | "
            f"{p.max_accel_mps2:.2f} | {p.comfort_decel_mps2:.2f} | {p.jam_distance_m:.2f} | "
            f"{p.jam_distance_nonlinear_m:.2f} | {p.accel_exponent:.2f} | {tau:.2f} | {rmspe:.1%} | "
            f"{', '.join(entry.get('not_identified', {})) or '-'} | "
            f"{'-' if headway is None else f'{headway:.2f}'} | {'yes' if check.get('implausible') else 'no'} |"
        )
    return "\n".join(lines) + "\n"
