"""A highD-size recording in exact format with known lateral responses (benchmarks, tests).

:func:`synthesise_recording` draws the vehicles and writes them with
:func:`personalization.highd.write_tracks_recording`; ``hwp bench highd`` and the
naturalistic tests analyse it (figures in ``docs/highd.md``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from personalization.highd import lane_centres_m, write_tracks_recording

__all__ = ["SynthesisTruth", "synthesise_recording"]


@dataclass(frozen=True)
class SynthesisTruth:
    """Known truth of :func:`synthesise_recording`.

    Attributes:
        followers: One row per vehicle: ``id``, ``leader_id`` (the vehicle ahead in its
            lane, 0 for the first), ``affected``, ``alpha``, ``tau_s``.
        n_rows: Rows of the tracks file.
    """

    followers: pd.DataFrame
    n_rows: int


def _ou(rng: np.random.Generator, n: int, sd: float, correlation_s: float, dt: float) -> np.ndarray:
    a = math.exp(-dt / correlation_s)
    w = rng.standard_normal(n) * sd * math.sqrt(1.0 - a * a)
    out = lfilter([1.0], [1.0, -a], w)
    return out + sd * rng.standard_normal() * a ** np.arange(n)


#: Frame rate [Hz], its sample time [s], the recorded section [m] and the lane width [m].
_RATE_HZ, _DT_S, _SECTION_M, _LANE_WIDTH_M = 25, 0.04, 420.0, 3.75
#: (drivingDirection, laneId, speed [m/s]) of the six lanes; the slow lane is the outer one.
_LANES = ((1, 2, 24.0), (1, 3, 30.0), (1, 4, 36.0), (2, 6, 36.0), (2, 7, 30.0), (2, 8, 24.0))


@dataclass(frozen=True)
class _Vehicle:
    id: int
    frames: np.ndarray
    x_center_m: np.ndarray
    y_center_m: np.ndarray
    length_m: float
    width_m: float
    x_velocity_mps: float
    vehicle_class: str


def _lane_vehicles(rng: np.random.Generator, direction: int, centre_y: float, speed: float,
                   count: int, affected_share: float, first_id: int) -> tuple[list[_Vehicle], list[dict]]:
    """The vehicles of one lane, in arrival order, and their truth rows."""
    arrivals = np.cumsum(rng.uniform(1.0, 3.0, size=count)) + rng.uniform(0, 2)
    prev: tuple[int, int, np.ndarray, float] | None = None  # id, first frame, offsets, bias
    n = int(_SECTION_M / speed * _RATE_HZ)  # frames in view
    vehicles, truth = [], []
    for vid, t0 in enumerate(arrivals, start=first_id):
        f0 = int(round(t0 * _RATE_HZ)) + 1
        truck = rng.random() < 0.15
        veh_len = rng.uniform(11.0, 16.0) if truck else rng.uniform(4.0, 5.2)
        veh_w = rng.uniform(2.4, 2.6) if truck else rng.uniform(1.7, 2.1)
        bias = rng.normal(0.0, 0.15)
        offset = bias + _ou(rng, n, 0.10, 4.0, _DT_S)
        alpha = tau = 0.0
        affected = prev is not None and rng.random() < affected_share
        if affected:
            alpha, tau = rng.uniform(0.3, 0.9), rng.uniform(0.4, 1.4)
            _, pf0, poff, pbias = prev
            idx = np.clip(f0 + np.arange(n) - int(round(tau * _RATE_HZ)) - pf0, 0, poff.size - 1)
            offset = bias + _ou(rng, n, 0.03, 2.0, _DT_S) + alpha * (poff[idx] - pbias)
        frames = f0 + np.arange(n)
        s = (frames - f0) * _DT_S * speed
        sign = -1.0 if direction == 2 else 1.0  # + left is smaller y on the lower carriageway
        vehicles.append(_Vehicle(vid, frames, s if direction == 2 else _SECTION_M - s,
                                 centre_y + sign * offset, veh_len, veh_w,
                                 speed if direction == 2 else -speed, "Truck" if truck else "Car"))
        truth.append({"id": vid, "leader_id": prev[0] if prev else 0, "affected": affected,
                      "alpha": alpha, "tau_s": tau})
        prev = (vid, f0, offset, bias)
    return vehicles, truth


def _tracks(vehicles: list[_Vehicle]) -> pd.DataFrame:
    """The vehicles' rows with highD's kinematic columns and the centre."""
    def stacked(values: Callable[[_Vehicle], Any]) -> np.ndarray:
        return np.concatenate([np.broadcast_to(values(v), v.frames.shape) for v in vehicles])

    x_c, y_c = stacked(lambda v: v.x_center_m), stacked(lambda v: v.y_center_m)
    length, width = stacked(lambda v: v.length_m), stacked(lambda v: v.width_m)
    # The derivative is taken over the stacked rows, as the first version of this
    # recording did (the rows at a change of vehicle mix two vehicles; kept for identical files).
    yv = np.gradient(y_c) / _DT_S
    return pd.DataFrame({
        "frame": stacked(lambda v: v.frames), "id": stacked(lambda v: v.id),
        "x": x_c - 0.5 * length, "y": y_c - 0.5 * width, "width": length, "height": width,
        "xVelocity": stacked(lambda v: v.x_velocity_mps), "yVelocity": yv,
        "xAcceleration": 0.0, "yAcceleration": np.gradient(yv) / _DT_S,
        "x_center_m": x_c, "y_center_m": y_c,
    })


def synthesise_recording(
    directory: str | os.PathLike[str],
    recording: str = "01",
    *,
    n_vehicles: int = 1000,
    affected_share: float = 0.4,
    seed: int = 0,
) -> SynthesisTruth:
    """Write a highD-size recording in exact format with known lateral responses.

    Three lanes per carriageway over a 420 m section at 25 Hz, vehicles arriving per lane
    at 1.0 to 3.0 s headways, every vehicle of a lane at the lane's speed (24, 30, 36 m/s;
    no lane changes). Each vehicle has a lane bias and an Ornstein-Uhlenbeck wander;
    an ``affected_share`` of the followers add ``alpha * (leader offset tau earlier -
    the leader's bias)`` with alpha in [0.3, 0.9] and tau in [0.4, 1.4] s. 1,000 vehicles
    give about 350,000 track rows (highD's recording 01 has 348,752).

    Returns:
        The truth per vehicle.
    """
    rng = np.random.default_rng(seed)
    upper = 8.0 + _LANE_WIDTH_M * np.arange(4)
    lower = upper[-1] + 2.0 + _LANE_WIDTH_M * np.arange(4)
    centres = lane_centres_m(upper, lower)
    per_lane = np.full(len(_LANES), n_vehicles // len(_LANES))
    per_lane[: n_vehicles % len(_LANES)] += 1
    vehicles: list[_Vehicle] = []
    truth: list[dict] = []
    for (direction, lane, speed), count in zip(_LANES, per_lane):
        lane_vehicles, lane_truth = _lane_vehicles(rng, direction, centres[lane][1], speed, int(count),
                                                   affected_share, len(vehicles) + 1)
        vehicles += lane_vehicles
        truth += lane_truth
    tracks = _tracks(vehicles)
    write_tracks_recording(directory, recording, tracks, upper=upper, lower=lower, frame_rate_hz=_RATE_HZ,
                           vehicle_class={v.id: v.vehicle_class for v in vehicles},
                           section_m=(0.0, _SECTION_M))
    return SynthesisTruth(pd.DataFrame(truth), int(len(tracks)))
