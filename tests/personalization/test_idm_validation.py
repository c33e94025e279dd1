"""Leave-one-pair-out validation of the IDM calibration on the test copies of the FHWA pairs."""

from __future__ import annotations

from pathlib import Path

from personalization.car_following import load_pairs
from personalization.idm_calibration import PHYSICAL_BOUNDS, IDMCalibrator
from personalization.idm_validation import leave_one_out, leave_one_out_tasks

DATA = Path(__file__).resolve().parents[1] / "data" / "fhwa"


def test_leave_one_out_on_real_pairs() -> None:
    pairs = load_pairs([DATA])
    tasks = leave_one_out_tasks(pairs, min_duration_s=15.0)
    held = sorted(h.pair_id for h, _ in tasks)
    assert held == ["run-18-veh-32-pair-1691", "run-20-veh-30-pair-2030",
                    "run-20-veh-30-pair-2082", "run-20-veh-30-pair-2103"]
    results = leave_one_out(
        [p for p in pairs if p.driver_id == "run-20-veh-30"],
        calibrator=IDMCalibrator(bounds=PHYSICAL_BOUNDS),
    )
    assert len(results) == 3
    for r in results:
        assert r.pair_id not in r.calibration_pair_ids
        # One of the three held-out pairs is predicted badly (about 110%): its driver keeps
        # a different gap there than on the two calibration pairs.
        assert 0.0 < r.calibration_rmspe < 0.2 and 0.0 < r.validation_rmspe < 1.5
