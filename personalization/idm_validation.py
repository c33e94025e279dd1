"""Leave-one-pair-out validation of the IDM calibration, within each driver.

For every pair long enough whose driver has other pairs, :class:`~personalization.idm_calibration.IDMCalibrator`
is fitted on the driver's other pairs and scored on the held-out one
(:func:`leave_one_out`; :func:`leave_one_out_tasks` and :func:`validate` are the pieces
``hwp calibrate-idm --validate`` runs on parallel workers). The settings used and the
measured errors are in ``docs/car-following-calibration.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from controllers.idm import IDMParams
from personalization.car_following import CarFollowingPair
from personalization.idm_calibration import IDMCalibrator

__all__ = [
    "ValidationResult",
    "group_by_driver",
    "leave_one_out",
    "leave_one_out_tasks",
    "validate",
]


@dataclass(frozen=True)
class ValidationResult:
    """One leave-one-out validation: calibrate on the driver's other pairs, test on one.

    Attributes:
        pair_id: Held-out pair.
        driver_id: Its driver.
        duration_s: Held-out pair duration [s].
        calibration_pair_ids: Pairs the parameters were fitted on.
        calibration_rmspe: RMSPE on the calibration pairs.
        validation_rmspe: RMSPE on the held-out pair.
        params: Fitted parameters.
        reaction_time_s: Fitted reaction time [s].
    """

    pair_id: str
    driver_id: str
    duration_s: float
    calibration_pair_ids: tuple[str, ...]
    calibration_rmspe: float
    validation_rmspe: float
    params: IDMParams = field(repr=False)
    reaction_time_s: float = 0.0


def group_by_driver(pairs: Sequence[CarFollowingPair]) -> dict[str, list[CarFollowingPair]]:
    """Pairs grouped by driver id, in input order."""
    groups: dict[str, list[CarFollowingPair]] = {}
    for pair in pairs:
        groups.setdefault(pair.driver_id, []).append(pair)
    return groups


def leave_one_out_tasks(
    pairs: Sequence[CarFollowingPair], *, min_duration_s: float = 15.0
) -> list[tuple[CarFollowingPair, list[CarFollowingPair]]]:
    """(held-out pair, calibration pairs) for every pair of at least ``min_duration_s``
    whose driver has other pairs."""
    tasks = []
    for group in group_by_driver(pairs).values():
        for held in group:
            others = [p for p in group if p is not held]
            if others and held.duration_s >= min_duration_s - 1e-9:
                tasks.append((held, others))
    return tasks


def validate(
    held_out: CarFollowingPair, calibration: Sequence[CarFollowingPair], calibrator: IDMCalibrator
) -> ValidationResult:
    """Fit ``calibrator`` on ``calibration`` and score it on ``held_out``."""
    calibrator.fit(calibration)
    return ValidationResult(
        pair_id=held_out.pair_id,
        driver_id=held_out.driver_id,
        duration_s=held_out.duration_s,
        calibration_pair_ids=tuple(p.pair_id for p in calibration),
        calibration_rmspe=calibrator.rmspe_,
        validation_rmspe=calibrator.rmspe(held_out),
        params=calibrator.params_,
        reaction_time_s=calibrator.reaction_time_s_,
    )


def leave_one_out(
    pairs: Sequence[CarFollowingPair],
    *,
    min_duration_s: float = 15.0,
    calibrator: IDMCalibrator | None = None,
) -> list[ValidationResult]:
    """Leave-one-pair-out validation within each driver (serial; see the CLI for workers)."""
    calibrator = calibrator if calibrator is not None else IDMCalibrator()
    return [
        validate(held, others, calibrator)
        for held, others in leave_one_out_tasks(pairs, min_duration_s=min_duration_s)
    ]
