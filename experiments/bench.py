"""``hwp bench NAME``: benchmarks that print figures (never timed unit tests).

Timings on shared 2-core machines are noisy, so every benchmark measures against a
baseline run in the same process, alternating the two, and reports the ratio.

``hwp bench calibration`` runs ``hwp calibrate-idm`` on the FHWA car-following pairs and
prints the issue-6 figures (see :func:`experiments.calibrate_idm.bench_calibration`).

``hwp bench highd`` loads, extracts and analyses a synthesised highD-size recording
(about 350,000 track rows, 1,000 vehicles; see :func:`experiments.highd.bench_highd`).

``hwp bench rl`` trains PPO with the personalised reward in the reference action mode for
the documented budget (about 15 minutes on 2 cores) and compares it with P, C1 and C2
(see :func:`experiments.train.bench_rl` and docs/rl-baselines.md).

``hwp bench runner`` runs the same 24 short FollowingDriving validation units (8 drivers x
P/C1/C2) through the experiment runner with 1 and 2 local workers and, if Ray is
installed, 2 Ray workers on a local Ray, and prints episodes per minute, the scaling
efficiency and the Ray overhead per unit (see :func:`bench_runner`, docs/runner.md).

``hwp bench env`` compares ``hwp/FollowingDriving-v0`` with stock highway-env
(``highway-v0``) with the same number of vehicles, 50 Hz simulation and policy,
``ContinuousAction`` and the ``Kinematics`` observation, in the default scenario and in a
sparse one (3 to 5 vehicles, the setting in which stock highway-env is fastest).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["register", "bench_env", "steps_per_second"]


def steps_per_second(env: gym.Env, action: np.ndarray, seconds: float, seed: int) -> float:
    """Step ``env`` with a constant action for about ``seconds``; resets count in the time."""
    env.reset(seed=seed)
    steps = 0
    start = time.perf_counter()
    while True:
        for _ in range(50):
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return steps / elapsed


def _make_pair(config: dict[str, Any]) -> tuple[gym.Env, gym.Env, int]:
    import highway_env  # noqa: F401  (registers highway-v0)

    import hwp_env  # noqa: F401

    ours = gym.make("hwp/FollowingDriving-v0", config=config)
    scenario = ours.unwrapped.scenario_config
    n_vehicles = 2 + ours.unwrapped._traffic.count  # ego + leader + adjacent traffic
    stock = gym.make("highway-v0", config={
        "lanes_count": scenario.lanes_count,
        "vehicles_count": n_vehicles - 1,
        "controlled_vehicles": 1,
        "simulation_frequency": 50,
        "policy_frequency": 50,
        "duration": 1e9,
        "action": {"type": "ContinuousAction"},
        "observation": {"type": "Kinematics"},
    })
    return ours, stock, n_vehicles


def bench_env(rounds: int = 3, seconds: float = 2.0, seed: int = 0,
              out: Callable[[str], None] = print) -> dict[str, dict[str, float]]:
    """Measure steps/s of our env and of stock highway-env, alternately, and their ratio."""
    results: dict[str, dict[str, float]] = {}
    settings = {"default": {}, "sparse": {"traffic_density_veh_per_km": 2.0}}
    action = np.zeros(2, dtype=np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # highway-env warns about its own deprecated config keys
        for name, config in settings.items():
            ours, stock, n_vehicles = _make_pair(config)
            ours_sps, stock_sps = [], []
            for r in range(rounds):
                ours_sps.append(steps_per_second(ours, action, seconds, seed + r))
                stock_sps.append(steps_per_second(stock, action, seconds, seed + r))
            a, b = statistics.median(ours_sps), statistics.median(stock_sps)
            results[name] = {"vehicles": n_vehicles, "hwp_steps_per_s": a,
                             "stock_steps_per_s": b, "ratio": a / b}
            out(f"{name:8s} vehicles={n_vehicles:3d}  hwp/FollowingDriving-v0 {a:8.0f} steps/s  "
                f"highway-v0 {b:6.0f} steps/s  ratio {a / b:6.1f}  "
                f"(median of {rounds} alternating rounds of {seconds:g} s)")
            ours.close()
            stock.close()
    return results


#: The work of ``hwp bench runner``: a two-stage FollowingDriving (about 60 s simulated).
RUNNER_BENCH_CONFIG: dict[str, Any] = {"stage_speeds_kmh": (90.0, 120.0), "offset_magnitudes_m": (0.3, 0.6),
                                       "settle_s": 5.0, "offset_hold_s": 1.0, "offset_pause_s": 3.0,
                                       "leaderless_s": 4.0}


def bench_runner(drivers: int = 8, workers: int = 2, out: Callable[[str], None] = print) -> dict[str, float]:
    """Episodes per minute of one fixed set of validation units on each backend.

    Every configuration runs the same units into a fresh folder (checked byte-identical
    afterwards). Times include the start of the worker processes (``spawn``: each imports
    the stack); the Ray figure excludes ``ray.init`` (reported separately), so the Ray
    overhead per unit is the extra wall time per unit of Ray over the local pool with the
    same number of workers.
    """
    import functools
    import hashlib
    import tempfile
    from pathlib import Path

    from controllers.profiles import table2_profiles
    from experiments.runner import run_units
    from experiments.validate import execute_validation_unit, validation_units

    profiles = table2_profiles()[:drivers]
    units = validation_units(profiles, 0)
    execute = functools.partial(execute_validation_unit, fitted={p.driver_id: p for p in profiles},
                                truth={p.driver_id: p for p in profiles}, config=RUNNER_BENCH_CONFIG)

    def digest(folder: Path) -> str:
        h = hashlib.sha256()
        for path in sorted(folder.rglob("*.parquet")):
            h.update(path.read_bytes())
        return h.hexdigest()

    def timed(backend: str, n: int) -> tuple[float, str]:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            report = run_units(units, execute, tmp, backend=backend, workers=n, progress=False)
            elapsed = time.perf_counter() - start
            if not report.ok:
                raise RuntimeError(f"benchmark unit failed: {report.failed}")
            return elapsed, digest(Path(tmp))

    results: dict[str, float] = {"units": len(units)}
    t1, d1 = timed("local", 1)
    tn, dn = timed("local", workers)
    results.update(local_1_s=t1, local_n_s=tn, local_1_epm=len(units) / t1 * 60, local_n_epm=len(units) / tn * 60)
    results["scaling_efficiency"] = t1 / tn / workers
    out(f"{len(units)} FollowingDriving validation units (~60 s simulated each), {os.cpu_count()} CPUs")
    out(f"local, 1 worker : {t1:6.1f} s  {results['local_1_epm']:6.1f} episodes/min")
    out(f"local, {workers} workers: {tn:6.1f} s  {results['local_n_epm']:6.1f} episodes/min  "
        f"speed-up {t1 / tn:.2f}, scaling efficiency {results['scaling_efficiency']:.0%}")
    try:
        import ray
    except ImportError:
        out("ray: not installed (pip install 'hwp[cluster]'); skipped")
    else:
        start = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, logging_level="WARNING")
        results["ray_init_s"] = time.perf_counter() - start
        try:
            tr, dr = timed("ray", workers)
        finally:
            ray.shutdown()
        results.update(ray_n_s=tr, ray_n_epm=len(units) / tr * 60, ray_overhead_per_unit_s=(tr - tn) / len(units))
        out(f"ray,   {workers} workers: {tr:6.1f} s  {results['ray_n_epm']:6.1f} episodes/min  "
            f"(ray.init {results['ray_init_s']:.1f} s not included); overhead per unit vs local "
            f"{results['ray_overhead_per_unit_s'] * 1000:+.0f} ms")
        if dr != d1:
            raise RuntimeError("the ray backend wrote other bytes than the local one")
    if dn != d1:
        raise RuntimeError("two local workers wrote other bytes than one")
    out("identical episode logs on every backend: yes")
    return results


def _bench_calibration(args: argparse.Namespace) -> dict[str, Any]:
    # Imported here so that ``hwp bench env`` does not load the calibration stack.
    from experiments.calibrate_idm import bench_calibration, default_data_dir

    return bench_calibration(args.data if args.data is not None else default_data_dir(), workers=args.workers)


def _bench_highd(args: argparse.Namespace) -> dict[str, float]:
    from experiments.highd import bench_highd

    return bench_highd(rounds=args.rounds)


def _bench_rl(args: argparse.Namespace) -> Any:
    from experiments.train import bench_rl

    return bench_rl()


BENCHMARKS: dict[str, Callable[[argparse.Namespace], Any]] = {
    "env": lambda args: bench_env(rounds=args.rounds, seconds=args.seconds),
    "calibration": _bench_calibration,
    "highd": _bench_highd,
    "rl": _bench_rl,
    "runner": lambda args: bench_runner(workers=args.workers),
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print its figures")
    parser.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    parser.add_argument("--rounds", type=int, default=3, help="env, highd: rounds (default 3)")
    parser.add_argument("--seconds", type=float, default=2.0, help="env: seconds per round and env")
    parser.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="calibration: folder of car-following CSV files "
        "(default: ../shared/data/fhwa-car-following/HV beside the repository)",
    )
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="calibration, runner: processes (default 2)")
    parser.set_defaults(func=lambda args: BENCHMARKS[args.name](args) and 0)
