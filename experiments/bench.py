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

``hwp bench env`` compares ``hwp/FollowingDriving-v0`` with stock highway-env
(``highway-v0``) with the same number of vehicles, 50 Hz simulation and policy,
``ContinuousAction`` and the ``Kinematics`` observation, in the default scenario and in a
sparse one (3 to 5 vehicles, the setting in which stock highway-env is fastest).
"""

from __future__ import annotations

import argparse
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
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="calibration: processes (default 2)")
    parser.set_defaults(func=lambda args: BENCHMARKS[args.name](args) and 0)
