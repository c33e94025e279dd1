"""``hwp calibrate-idm``: personal IDM parameters and time headways from real car following.

For every pair in the given files: a full IDM calibration (v0, T, a, b, s0, s1; delta fixed
at 4) by differential evolution on the closed-loop spacing RMSPE. For every driver: a joint
calibration on all of the driver's pairs, the personal time headway per speed band by the
shared T_p rule, and a profile in the ``hwp.profiles/1`` format with the IDM parameters
under ``extra["idm"]``. With ``--validate``, also leave-one-pair-out validation within each
driver, regularised by a prior pooled over the *other* drivers' per-pair fits.

Outputs (all written atomically, next to ``--out``):

* ``FILE``: the profiles (``hwp.profiles/1``),
* ``FILE`` with suffix ``.md``: a Markdown summary,
* ``<stem>-pairs.csv``: one row of fitted parameters and errors per pair,
* ``<stem>-spacing.png``: observed versus simulated spacing for a few pairs.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from controllers.idm import IDMParams, realised_time_headway_s
from controllers.profiles import DriverProfile, save_profiles
from hwp_env.errors import ConfigError
from personalization.car_following import CarFollowingPair, load_pairs
from personalization.headway import SteadyFollowingRule, personal_time_headway
from personalization.idm_calibration import (
    IDMCalibrator,
    ValidationResult,
    fit_time_headway_only,
    group_by_driver,
    leave_one_out_tasks,
    pooled_prior,
    spacing_rmspe,
    simulate_gap,
    validate,
)

#: Speed bands of the real-data time headways [km/h]: every 10 km/h, each +-5 km/h wide,
#: so that every highway speed falls in one band (the paper's 90..120 are among them).
REAL_DATA_BANDS_KMH: tuple[int, ...] = tuple(range(20, 140, 10))

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class CalibrateIdmArgs:
    """Arguments of ``hwp calibrate-idm`` (and the benchmark)."""

    paths: list[str] = field(default_factory=list)
    out: str = "idm-profiles.json"
    workers: int = 1
    seed: int = 0
    fit_exponent: bool = False
    validate: bool = False
    min_validation_s: float = 15.0
    prior_weight: float = 1e-3
    figure_pairs: int = 4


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


def parallel_map(func: Callable[[T], R], items: Sequence[T], workers: int) -> list[R]:
    """``map`` over a process pool of ``workers`` (serial for 1), preserving order."""
    if workers < 1:
        raise ConfigError(f"--workers {workers} is invalid; give a number of processes >= 1")
    if workers == 1 or len(items) <= 1:
        return [func(item) for item in items]
    # Longest jobs first so that the last job does not leave a worker idle.
    order = sorted(range(len(items)), key=lambda i: -_cost(items[i]))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(func, [items[i] for i in order]))
    out: list[Any] = [None] * len(items)
    for i, result in zip(order, results):
        out[i] = result
    return out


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


def _calibrator(seed: int, fit_exponent: bool, prior: Any = None) -> IDMCalibrator:
    return IDMCalibrator(fit_exponent=fit_exponent, prior=prior, random_state=seed)


def _fit_pair_task(job: tuple[CarFollowingPair, int, bool]) -> PairFit:
    pair, seed, fit_exponent = job
    calibrator = _calibrator(seed, fit_exponent).fit(pair)
    tp_params, tp_rmspe = fit_time_headway_only(pair)
    return PairFit(
        pair_id=pair.pair_id,
        driver_id=pair.driver_id,
        duration_s=pair.duration_s,
        rmspe=calibrator.rmspe_,
        params=calibrator.params_,
        tp_only_rmspe=tp_rmspe,
        tp_only_time_headway_s=tp_params.time_headway_s,
    )


def _fit_driver_task(job: tuple[list[CarFollowingPair], int, bool]) -> tuple[IDMParams, float]:
    pairs, seed, fit_exponent = job
    calibrator = _calibrator(seed, fit_exponent).fit(pairs)
    return calibrator.params_, calibrator.rmspe_


def _validate_task(job: tuple[CarFollowingPair, list[CarFollowingPair], Any, int, bool]) -> ValidationResult:
    held, others, prior, seed, fit_exponent = job
    return validate(held, others, _calibrator(seed, fit_exponent, prior))


def calibrate_pairs(
    pairs: Sequence[CarFollowingPair], *, workers: int = 1, seed: int = 0, fit_exponent: bool = False
) -> list[PairFit]:
    """Full IDM calibration and the T_p-only baseline for every pair."""
    return parallel_map(_fit_pair_task, [(p, seed, fit_exponent) for p in pairs], workers)


def calibrate_drivers(
    pairs: Sequence[CarFollowingPair], *, workers: int = 1, seed: int = 0, fit_exponent: bool = False
) -> dict[str, tuple[IDMParams, float]]:
    """Joint calibration on all pairs of each driver: driver id -> (params, RMSPE)."""
    groups = group_by_driver(pairs)
    results = parallel_map(
        _fit_driver_task, [(g, seed, fit_exponent) for g in groups.values()], workers
    )
    return dict(zip(groups, results))


def validate_drivers(
    pairs: Sequence[CarFollowingPair],
    pair_fits: Sequence[PairFit],
    *,
    prior_weight: float,
    min_duration_s: float = 15.0,
    workers: int = 1,
    seed: int = 0,
    fit_exponent: bool = False,
) -> list[ValidationResult]:
    """Leave one pair out within each driver; calibrate jointly on the driver's others.

    With ``prior_weight > 0`` the fit is regularised by :func:`pooled_prior` of the
    per-pair fits (pairs of at least ``min_duration_s``) of the other drivers only, so
    nothing of the held-out pair or its driver enters the prior.
    """
    jobs = []
    for held, others in leave_one_out_tasks(pairs, min_duration_s=min_duration_s):
        prior = None
        if prior_weight > 0.0:
            pool = [
                f.params
                for f in pair_fits
                if f.driver_id != held.driver_id and f.duration_s >= min_duration_s - 1e-9
            ]
            prior = pooled_prior(pool, weight=prior_weight) if pool else None
        jobs.append((held, others, prior, seed, fit_exponent))
    return parallel_map(_validate_task, jobs, workers)


def driver_profiles(
    pairs: Sequence[CarFollowingPair],
    pair_fits: Sequence[PairFit],
    driver_fits: dict[str, tuple[IDMParams, float]],
    rule: SteadyFollowingRule = SteadyFollowingRule(),
) -> list[DriverProfile]:
    """One ``hwp.profiles/1`` profile per driver.

    ``style`` is ``"unaffected"`` with ``alpha = tau_s = 0``: the recordings have no
    lateral channel, so the lateral model keeps the lane centre. ``time_headway_s`` holds
    only the measured bands (:data:`REAL_DATA_BANDS_KMH`, shared T_p rule over all the
    driver's pairs); a driver without any steady following sample gets one band, at their
    mean speed, with the equilibrium headway of their calibrated IDM
    (``extra["time_headway_source"]`` says which).
    """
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
        params, rmspe = driver_fits[driver]
        if headways.time_headway_s:
            time_headway = dict(headways.time_headway_s)
            source = "steady_following_rule"
        else:
            speed = float(np.mean(np.concatenate([p.follower_speed_mps for p in group])))
            band = int(np.clip(round(speed * 3.6 / 10.0) * 10, 10, 250))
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
                    "idm": {**asdict(params), "rmspe": rmspe, "pairs": [p.pair_id for p in group]},
                    "idm_per_pair": {
                        f.pair_id: {**asdict(f.params), "rmspe": f.rmspe}
                        for f in fits_by_driver.get(driver, [])
                    },
                    "time_headway_source": source,
                    "time_headway_samples": {str(k): n for k, n in headways.n_samples.items()},
                    "lateral": "no lateral data: style unaffected, alpha = tau_s = 0",
                },
            )
        )
    return profiles


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def spacing_figure(pairs: Sequence[CarFollowingPair], fits: dict[str, PairFit], path: Path) -> None:
    """Observed versus simulated spacing for ``pairs`` (full IDM and T_p-only fits)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from personalization.idm_calibration import table1_params

    fig, axes = plt.subplots(len(pairs), 1, figsize=(7, 2.2 * len(pairs)), squeeze=False)
    for ax, pair in zip(axes[:, 0], pairs):
        fit = fits[pair.pair_id]
        t = pair.time_s - pair.time_s[0]
        ax.plot(t, pair.gap_m, "k-", lw=1.5, label="observed")
        ax.plot(t, simulate_gap(pair, fit.params), "C0--", label=f"IDM, RMSPE {fit.rmspe:.1%}")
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
    _atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    plt.close(fig)


def _stats(values: Iterable[float]) -> str:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return "n = 0"
    q = np.percentile(v, [25, 50, 75])
    return f"n = {v.size}, median {q[1]:.1%} (IQR {q[0]:.1%} to {q[2]:.1%})"


def summary_markdown(
    args: CalibrateIdmArgs,
    pair_fits: Sequence[PairFit],
    driver_fits: dict[str, tuple[IDMParams, float]],
    validation: Sequence[ValidationResult] | None,
    figure_name: str,
    elapsed_s: float,
) -> str:
    """The Markdown summary written next to the profiles."""
    long = [f for f in pair_fits if f.duration_s >= args.min_validation_s - 1e-9]
    lines = [
        "# IDM calibration on recorded car following",
        "",
        f"{len(pair_fits)} pairs of {len(driver_fits)} drivers; delta "
        f"{'fitted' if args.fit_exponent else 'fixed at 4'}; seed {args.seed}; "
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
        f"![observed vs simulated spacing]({figure_name})",
        "",
        "## Drivers (joint fit on all their pairs)",
        "",
        "| driver | v0 [m/s] | T [s] | a [m/s2] | b [m/s2] | s0 [m] | s1 [m] | delta | RMSPE |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for driver, (p, rmspe) in driver_fits.items():
        lines.append(
            f"| {driver} | {p.desired_speed_mps:.1f} | {p.time_headway_s:.2f} | "
            f"{p.max_accel_mps2:.2f} | {p.comfort_decel_mps2:.2f} | {p.jam_distance_m:.2f} | "
            f"{p.jam_distance_nonlinear_m:.2f} | {p.accel_exponent:.2f} | {rmspe:.1%} |"
        )
    return "\n".join(lines) + "\n"


def run(args: CalibrateIdmArgs) -> dict[str, Any]:
    """The whole command; returns the results (also used by the benchmark)."""
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ConfigError(f"--out {out}: directory {out.parent} does not exist; create it first")
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers} is invalid; give a number of processes >= 1")
    pairs = load_pairs(args.paths)
    if not pairs:
        raise ConfigError("no car-following pair given; pass CSV files or directories")
    start = time.perf_counter()
    pair_fits = calibrate_pairs(pairs, workers=args.workers, seed=args.seed, fit_exponent=args.fit_exponent)
    pair_time = time.perf_counter() - start
    driver_fits = calibrate_drivers(pairs, workers=args.workers, seed=args.seed, fit_exponent=args.fit_exponent)
    validation = None
    if args.validate:
        validation = validate_drivers(
            pairs,
            pair_fits,
            prior_weight=args.prior_weight,
            min_duration_s=args.min_validation_s,
            workers=args.workers,
            seed=args.seed,
            fit_exponent=args.fit_exponent,
        )
    elapsed = time.perf_counter() - start

    save_profiles(driver_profiles(pairs, pair_fits, driver_fits), out)
    stem = out.with_suffix("")
    table = pd.DataFrame(
        [
            {
                "pair_id": f.pair_id,
                "driver_id": f.driver_id,
                "duration_s": f.duration_s,
                **asdict(f.params),
                "rmspe": f.rmspe,
                "tp_only_time_headway_s": f.tp_only_time_headway_s,
                "tp_only_rmspe": f.tp_only_rmspe,
            }
            for f in pair_fits
        ]
    )
    csv_path = Path(f"{stem}-pairs.csv")
    _atomic_write(csv_path, lambda p: table.to_csv(p, index=False))
    fits = {f.pair_id: f for f in pair_fits}
    shown = sorted(pairs, key=lambda p: -p.duration_s)[: max(args.figure_pairs, 1)]
    figure = Path(f"{stem}-spacing.png")
    spacing_figure(shown, fits, figure)
    md = summary_markdown(args, pair_fits, driver_fits, validation, figure.name, elapsed)
    md_path = out.with_suffix(".md")
    _atomic_write(md_path, lambda p: p.write_text(md, encoding="utf-8"))
    return {
        "pairs": pairs,
        "pair_fits": pair_fits,
        "driver_fits": driver_fits,
        "validation": validation,
        "pair_time_s": pair_time,
        "elapsed_s": elapsed,
        "outputs": [out, md_path, csv_path, figure],
    }


def _main(ns: argparse.Namespace) -> int:
    args = CalibrateIdmArgs(
        paths=list(ns.paths),
        out=ns.out,
        workers=ns.workers,
        seed=ns.seed,
        fit_exponent=ns.fit_exponent,
        validate=ns.validate,
        prior_weight=ns.prior_weight,
    )
    result = run(args)
    for path in result["outputs"]:
        print(path)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``calibrate-idm`` to the ``hwp`` command."""
    parser = subparsers.add_parser(
        "calibrate-idm",
        help="calibrate personal IDM parameters on recorded car-following pairs",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="CSV files or directories of them")
    parser.add_argument("--out", required=True, metavar="FILE", help="profiles file to write (JSON)")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="processes (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="optimiser seed (default 0)")
    parser.add_argument("--fit-exponent", action="store_true", help="also fit delta (default: fixed at 4)")
    parser.add_argument(
        "--validate", action="store_true", help="also leave-one-pair-out validation per driver"
    )
    parser.add_argument(
        "--prior-weight",
        type=float,
        default=CalibrateIdmArgs.prior_weight,
        help="weight of the pooled prior in validation fits (0 disables it)",
    )
    parser.set_defaults(func=_main)
