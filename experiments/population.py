"""Simulated driver populations with known ground truth: ``table2`` and ``random:N``.

A population is a list of truth profiles: :class:`controllers.profiles.DriverProfile` s
(the ``hwp.profiles/1`` format, so fitted profiles can be scored against them) whose
``extra["truth"]`` holds every true parameter of the human-driver model
(:class:`controllers.human.HumanDriverParams`, key ``"human"``) and of the gaze model
(:class:`controllers.gaze.GazeParams`, key ``"gaze"``), plus ``"population"`` and
``"driver_index"``.

* ``table2``: the paper's 16 drivers, with Table 2's time headways, tau, alpha and style
  exactly; everything the table does not give is drawn from :data:`DISTRIBUTIONS`, and the
  gaze proportions of each group are shifted so that the group means equal the paper's
  (section 3.3.1) exactly.
* ``random:N``: N drivers drawn entirely from :data:`DISTRIBUTIONS` (style affected with
  probability 0.5, alpha ~ U[0.3, 1], tau ~ U[0.5, 1.5] s, headways in [0.8, 4.5] s
  increasing with the band up to noise).

Driver ``i`` of a population is drawn from its own ``SeedSequence((seed, i, stream))``,
so it does not depend on how many drivers are drawn. The distributions and their sources
are documented in ``docs/human-driver-model.md``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np

from controllers.gaze import DEFAULT_MEAN_DWELL_S, GazeParams, visit_shares
from controllers.human import HumanDriverParams
from controllers.profiles import TABLE2_BAND_SPEEDS_KPH, DriverProfile, table2_profiles
from hwp_env.config import KMH
from hwp_env.errors import ConfigError

__all__ = [
    "DISTRIBUTIONS",
    "GAZE_GROUP_MEANS",
    "parse_population",
    "make_population",
    "human_params",
    "gaze_params",
]

#: Time proportions per AOI (:data:`GAZE_AOIS` order) by style and scenario. Following:
#: panel and front are the paper's group means (section 3.3.1: affected 13.1 % / 53.2 %,
#: unaffected 19.3 % / 42.6 %); lane markers 25 % in both groups (the paper reports no
#: group difference and no value); the rest is "other". Free driving: 15 points of the
#: front share move to the lane markers (Fig. 4: more lane-marker time without a leader).
GAZE_GROUP_MEANS: dict[str, dict[str, tuple[float, ...]]] = {
    "affected": {"following": (0.131, 0.532, 0.25, 0.087), "free": (0.131, 0.382, 0.40, 0.087)},
    "unaffected": {"following": (0.193, 0.426, 0.25, 0.131), "free": (0.193, 0.276, 0.40, 0.131)},
}

#: Distributions of the drawn parameters: ``(kind, a, b)`` with kind ``uniform`` (a, b
#: the bounds) or ``normal`` (mean a, standard deviation b, clipped to +-2.5 sd).
DISTRIBUTIONS: dict[str, tuple[str, float, float]] = {
    "cruise_speed_mps": ("uniform", 100.0 * KMH, 120.0 * KMH),
    "cruise_speed_sd_mps": ("uniform", 0.3, 0.8),
    "reaction_time_s": ("uniform", 0.3, 0.8),
    "gap_estimation_error": ("uniform", 0.005, 0.015),
    "relative_speed_error_per_s": ("uniform", 0.0002, 0.0008),
    "max_accel_mps2": ("uniform", 0.9, 1.3),
    "lane_bias_m": ("normal", 0.0, 0.1),
    "wander_sd_m": ("uniform", 0.11, 0.16),
    "wander_correlation_s": ("uniform", 3.0, 6.0),
    # random:N only
    "alpha": ("uniform", 0.3, 1.0),
    "tau_s": ("uniform", 0.5, 1.5),
    "time_headway_90_s": ("uniform", 1.0, 2.6),
    "time_headway_step_s": ("uniform", 0.0, 0.6),
    "time_headway_noise_s": ("normal", 0.0, 0.1),
}
#: Probability that a random driver is affected.
AFFECTED_PROBABILITY = 0.5
#: Concentration of the Dirichlet around the group's gaze proportions: a per-driver SD of
#: the front share of about 3.5 points, which with the sampling noise of an episode gives
#: the spread behind the paper's front-share ANOVA (F = 31.6 for 8 + 8 drivers implies a
#: within-group SD of about 3.8 points for the 10.5-point difference of the means).
GAZE_CONCENTRATION = 200.0
#: Range of random headways [s].
TIME_HEADWAY_RANGE_S = (0.8, 4.5)

_STREAM_POPULATION = 0x9E37
_RANDOM = re.compile(r"random:([0-9]+)")
_MAX_RANDOM = 10_000


def parse_population(spec: str) -> tuple[str, int]:
    """``"table2"`` -> ``("table2", 16)``; ``"random:N"`` -> ``("random", N)``.

    Raises:
        ConfigError: Anything else (the message shows the accepted forms).
    """
    if not isinstance(spec, str):
        raise ConfigError(f"population {spec!r} must be a string: 'table2' or 'random:N'")
    if spec == "table2":
        return "table2", len(table2_profiles())
    match = _RANDOM.fullmatch(spec)
    if match is None:
        raise ConfigError(f"unknown population {spec!r}; use 'table2' or 'random:N' with N a positive integer")
    n = int(match.group(1))
    if not 1 <= n <= _MAX_RANDOM:
        raise ConfigError(f"population {spec!r}: N = {n} is out of range [1, {_MAX_RANDOM}]")
    return "random", n


def _draw(rng: np.random.Generator, name: str) -> float:
    kind, a, b = DISTRIBUTIONS[name]
    if kind == "uniform":
        return float(rng.uniform(a, b))
    return float(a + b * np.clip(rng.standard_normal(), -2.5, 2.5))


def _gaze(rng: np.random.Generator, style: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    means = GAZE_GROUP_MEANS[style]
    following = rng.dirichlet(GAZE_CONCENTRATION * np.asarray(means["following"]))
    shift = np.asarray(means["free"]) - np.asarray(means["following"])
    free = rng.dirichlet(GAZE_CONCENTRATION * np.clip(following + shift, 0.01, None))
    return tuple(following), tuple(free)


def _feasible_dwell(following: np.ndarray, free: np.ndarray) -> tuple[float, ...]:
    """Default dwell times, lengthened for an AOI that would need >= 45 % of all glances."""
    dwell = np.asarray(DEFAULT_MEAN_DWELL_S, dtype=float)
    for props in (following, free):
        for _ in range(20):
            shares = visit_shares(props, dwell)
            i = int(np.argmax(shares))
            if shares[i] <= 0.45:
                break
            dwell[i] *= 1.2
    return tuple(float(round(d, 6)) for d in dwell)


def _random_headways(rng: np.random.Generator) -> dict[int, float]:
    low, high = TIME_HEADWAY_RANGE_S
    base = _draw(rng, "time_headway_90_s")
    headways, level = {}, base
    for k, band in enumerate(TABLE2_BAND_SPEEDS_KPH):
        if k:
            level += _draw(rng, "time_headway_step_s")
        value = level + _draw(rng, "time_headway_noise_s")
        headways[band] = round(float(np.clip(value, low, high)), 3)
    return headways


def _driver(index: int, seed: int, base: DriverProfile | None) -> dict[str, Any]:
    rng = np.random.default_rng(np.random.SeedSequence((seed, index, _STREAM_POPULATION)))
    if base is None:
        style = "affected" if rng.random() < AFFECTED_PROBABILITY else "unaffected"
        alpha = round(_draw(rng, "alpha"), 3) if style == "affected" else 0.0
        tau = round(_draw(rng, "tau_s"), 3) if style == "affected" else 0.0
        headways = _random_headways(rng)
        driver_id = str(index)
    else:
        style, alpha, tau = base.style, base.alpha, base.tau_s
        headways = dict(base.time_headway_s)
        driver_id = base.driver_id
    drawn = {name: _draw(rng, name) for name in (
        "cruise_speed_mps", "cruise_speed_sd_mps", "reaction_time_s", "gap_estimation_error",
        "relative_speed_error_per_s", "max_accel_mps2", "lane_bias_m", "wander_sd_m",
        "wander_correlation_s")}
    following, free = _gaze(rng, style)
    return {"driver_id": driver_id, "style": style, "alpha": alpha, "tau_s": tau,
            "time_headway_s": headways, "drawn": drawn, "following": np.array(following),
            "free": np.array(free)}


def _recentre(drivers: list[dict[str, Any]]) -> None:
    """Shift each group's gaze proportions so the group mean equals GAZE_GROUP_MEANS."""
    for style, means in GAZE_GROUP_MEANS.items():
        group = [d for d in drivers if d["style"] == style]
        for scenario in ("following", "free"):
            if not group:
                continue
            offset = np.mean([d[scenario] for d in group], axis=0) - np.asarray(means[scenario])
            for d in group:
                d[scenario] = d[scenario] - offset
            low = min(float(d[scenario].min()) for d in group)
            assert low > 0.0, f"re-centred gaze proportion {low} is not positive"


def make_population(spec: str, seed: int) -> list[DriverProfile]:
    """The truth profiles of a population.

    Args:
        spec: ``"table2"`` or ``"random:N"``.
        seed: Base seed, a non-negative integer.

    Returns:
        One :class:`DriverProfile` per driver, in driver order, with the full truth under
        ``extra["truth"]``.

    Raises:
        ConfigError: Bad ``spec`` or ``seed``.
    """
    kind, n = parse_population(spec)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed = {seed!r} must be a non-negative integer")
    bases = table2_profiles() if kind == "table2" else [None] * n
    drivers = [_driver(i, int(seed), base) for i, base in enumerate(bases)]
    if kind == "table2":
        _recentre(drivers)
    profiles = []
    for i, d in enumerate(drivers):
        following = tuple(float(round(v, 6)) for v in d["following"] / d["following"].sum())
        free = tuple(float(round(v, 6)) for v in d["free"] / d["free"].sum())
        # Rounding may leave the sum 1e-6 off; put the remainder on "other".
        following = following[:-1] + (round(1.0 - sum(following[:-1]), 6),)
        free = free[:-1] + (round(1.0 - sum(free[:-1]), 6),)
        gaze = GazeParams(following, free, mean_dwell_s=_feasible_dwell(np.array(following), np.array(free)))
        human = HumanDriverParams(time_headway_s=d["time_headway_s"], style=d["style"], alpha=d["alpha"],
                                  tau_s=d["tau_s"], **{k: round(v, 6) for k, v in d["drawn"].items()})
        truth = {"population": spec, "driver_index": i, "human": human.to_dict(), "gaze": gaze.to_dict()}
        profiles.append(DriverProfile(driver_id=d["driver_id"], style=d["style"],
                                      time_headway_s=d["time_headway_s"], alpha=d["alpha"],
                                      tau_s=d["tau_s"], extra={"truth": truth}))
    return profiles


def _truth(profile: DriverProfile) -> Mapping[str, Any]:
    truth = profile.extra.get("truth")
    if not isinstance(truth, Mapping) or "human" not in truth or "gaze" not in truth:
        raise ConfigError(f"driver {profile.driver_id!r} has no extra['truth'] with 'human' and 'gaze'; "
                          "use a truth.json written by `hwp manual`")
    return truth


def _thaw(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


def human_params(profile: DriverProfile) -> HumanDriverParams:
    """The true human-driver parameters of a truth profile."""
    return HumanDriverParams.from_dict(_thaw(_truth(profile)["human"]))


def gaze_params(profile: DriverProfile) -> GazeParams:
    """The true gaze parameters of a truth profile."""
    return GazeParams.from_dict(_thaw(_truth(profile)["gaze"]))


