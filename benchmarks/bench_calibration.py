"""Benchmark of ``hwp calibrate-idm`` on the FHWA car-following pairs (issue 6 targets).

Prints: the runtime of the per-pair calibration of every pair with ``--workers``, the
median calibration RMSPE (pairs of at least 15 s), the T_p-only (Table 1) median, and the
median leave-one-out validation RMSPE for each prior weight in ``--prior-weights``
(0 = plain joint fit on the driver's other pairs).

    .venv/bin/python benchmarks/bench_calibration.py --workers 2
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.calibrate_idm import CalibrateIdmArgs, run, validate_drivers

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "fhwa-car-following" / "HV"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="directory of pair CSV files")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--prior-weights", default="0,1e-3", help="comma-separated weights")
    ns = parser.parse_args()
    weights = [float(w) for w in ns.prior_weights.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        args = CalibrateIdmArgs(paths=[ns.data], out=str(Path(tmp) / "profiles.json"), workers=ns.workers)
        start = time.perf_counter()
        result = run(args)
        total = time.perf_counter() - start
    fits = result["pair_fits"]
    long = [f for f in fits if f.duration_s >= 15.0 - 1e-9]
    print(f"pairs: {len(fits)} ({len(long)} of at least 15 s), drivers: {len(result['driver_fits'])}")
    print(f"per-pair calibration of all pairs, {ns.workers} workers: {result['pair_time_s']:.1f} s")
    print(f"whole command (pairs + drivers + outputs): {total:.1f} s")
    print(f"median calibration RMSPE (>= 15 s): {np.median([f.rmspe for f in long]):.2%}")
    print(f"median calibration RMSPE (all pairs): {np.median([f.rmspe for f in fits]):.2%}")
    print(f"T_p-only (Table 1) median RMSPE (>= 15 s): {np.median([f.tp_only_rmspe for f in long]):.2%}")
    for weight in weights:
        start = time.perf_counter()
        val = validate_drivers(result["pairs"], fits, prior_weight=weight, workers=ns.workers)
        v = np.array([r.validation_rmspe for r in val])
        c = np.array([r.calibration_rmspe for r in val])
        print(
            f"LOO prior weight {weight:g}: {len(val)} held-out pairs, median validation "
            f"{np.median(v):.2%} (IQR {np.percentile(v, 25):.2%} to {np.percentile(v, 75):.2%}), "
            f"median calibration {np.median(c):.2%}, {time.perf_counter() - start:.1f} s"
        )


if __name__ == "__main__":
    main()
