"""Simulated driver populations with known ground truth: ``table2``, ``random:N`` and two controls.

A population is a list of truth profiles (``hwp.profiles/1``) whose ``extra["truth"]``
holds every true parameter of the human-driver and gaze models. ``table2`` is the paper's
16 drivers with Table 2's values exactly, the rest drawn from :data:`DISTRIBUTIONS`;
``random:N`` draws everything. The controls, for which lateral personalization cannot
help: ``null:N`` is ``random:N`` with nobody responding to the leader, ``uniform:N`` is
``random:N`` with one lateral response for everybody; both draw gaze from one distribution.

The lateral model (``human_model``) is Eq. 5 (``"eq5"``, the paper-analog population), one
of :data:`controllers.lateral_models.HUMAN_MODELS`, or ``"mixed"`` (one per driver). The
imperfections (HDM perception errors, lane wander) have the sizes of ``noise``
(:data:`NOISE_LEVELS`): ``"literature"`` (:data:`LITERATURE_DISTRIBUTIONS`, the default)
or ``"low"`` (:data:`LOW_NOISE_DISTRIBUTIONS`, the reduced sizes the Eq. 5 population
had before). Non-Eq. 5 populations draw gaze from one distribution
(:data:`POOLED_GAZE_MEANS`). :func:`human_driver` builds the driver of any truth profile,
:func:`human_drivers` one policy for a whole population (copy k = driver k); driver ``i`` is seeded by ``SeedSequence((seed, i, stream))``. Sources:
``docs/human-driver-model.md``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from controllers.gaze import DEFAULT_MEAN_DWELL_S, GazeParams, visit_shares
from controllers.human import DriverPopulation, HumanDriver, HumanDriverBase, HumanDriverParams
from controllers.lateral_models import (
    HUMAN_MODELS,
    LATERAL_MODELS,
    IntermittentDriver,
    IntermittentParams,
    NonlinearParams,
    TwoPointParams,
    lateral_params_from_dict,
)
from controllers.profiles import DriverProfile, table2_profiles
from hwp_env.config import ScenarioConfig
from hwp_env.units import KMH, PAPER_SPEED_BANDS_KMH
from hwp_env.errors import ConfigError

__all__ = [
    "DISTRIBUTIONS",
    "GAZE_GROUP_MEANS",
    "POOLED_GAZE_MEANS",
    "POPULATION_MODELS",
    "LITERATURE_DISTRIBUTIONS",
    "LOW_NOISE_DISTRIBUTIONS",
    "NOISE_LEVELS",
    "UNIFORM_ALPHA",
    "UNIFORM_TAU_S",
    "LATERAL_DISTRIBUTIONS",
    "SDLP_PER_WANDER_SD",
    "parse_population",
    "check_human_model",
    "check_noise",
    "make_population",
    "human_params",
    "gaze_params",
    "human_model_of",
    "noise_of",
    "lateral_params",
    "human_driver",
    "human_drivers",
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
#: the bounds) or ``normal`` (mean a, standard deviation b, clipped to +-2.5 sd). The
#: imperfections among them (``gap_estimation_error``, ``relative_speed_error_per_s``,
#: ``wander_sd_m``) are the ``low`` sizes (:data:`LOW_NOISE_DISTRIBUTIONS`); they are drawn
#: at every level, so the draws after them do not depend on the level.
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

#: Gaze time proportions of every driver of a population without style-specific gaze
#: (``null:N`` and every non-Eq. 5 model): the mean of the two groups of
#: :data:`GAZE_GROUP_MEANS`, drawn with the same concentration.
POOLED_GAZE_MEANS: dict[str, tuple[float, ...]] = {
    scenario: tuple(round(0.5 * (a + u), 6) for a, u in zip(GAZE_GROUP_MEANS["affected"][scenario],
                                                             GAZE_GROUP_MEANS["unaffected"][scenario]))
    for scenario in ("following", "free")
}

#: ``--human-model`` choices: the lateral models and ``"mixed"`` (one non-Eq. 5 model per driver).
POPULATION_MODELS: tuple[str, ...] = (*HUMAN_MODELS, "mixed")

#: Imperfections at literature sizes, the default ``noise`` of every model (same form as
#: :data:`DISTRIBUTIONS`; they replace its entries of the same name). HDM errors around
#: Treiber, Kesting and Helbing (2006): V_s = 0.1, r_c = 0.01 1/s; ``sdlp_m`` is the
#: target realised standard deviation of lateral position in free driving (Verster and
#: Roth 2011: about 0.18 m for healthy sober drivers at 95 km/h; the between-driver SD of
#: 0.035 m is an assumption), turned into ``wander_sd_m`` by :data:`SDLP_PER_WANDER_SD`.
LITERATURE_DISTRIBUTIONS: dict[str, tuple[str, float, float]] = {
    "gap_estimation_error": ("uniform", 0.05, 0.15),
    "relative_speed_error_per_s": ("uniform", 0.005, 0.015),
    "sdlp_m": ("normal", 0.18, 0.035),
}

#: The reduced imperfections of ``noise="low"`` (the Eq. 5 population's sizes before the
#: literature became the default; docs/human-driver-model.md says why they existed). A
#: non-Eq. 5 driver's wander SD is rescaled to the realised SDLP of the Eq. 5 driver
#: (``wander_sd_m * SDLP_PER_WANDER_SD["eq5"] / SDLP_PER_WANDER_SD[model]``).
LOW_NOISE_DISTRIBUTIONS: dict[str, tuple[str, float, float]] = {
    name: DISTRIBUTIONS[name] for name in ("gap_estimation_error", "relative_speed_error_per_s", "wander_sd_m")}
#: ``noise`` choices: the sizes of the HDM perception errors and the lane wander.
NOISE_LEVELS: tuple[str, ...] = ("literature", "low")

#: Realised free-driving SDLP per metre of ``wander_sd_m`` of each model [-]: the long-run
#: ratio (the on-the-road test drives an hour), measured on 900 s FreeDriving episodes of
#: the 32 drivers of ``random:32``, seed 5, per model (mean ratio; standard error about
#: 0.01; ``eq5`` on the ``low`` population, the ratio does not depend on the wander size).
#: The intermittent and nonlinear drivers steer alike without a leader, so they share the
#: value. A driver's wander SD is its target SDLP over this ratio (calibration to the
#: literature SDLP; docs/human-driver-model.md).
SDLP_PER_WANDER_SD: dict[str, float] = {"eq5": 0.89, "two-point": 1.06, "intermittent": 0.91,
                                        "nonlinear": 0.91}

#: Lateral parameters of the non-Eq. 5 models (same form as :data:`DISTRIBUTIONS`).
#: Responders only: a driver who does not respond has ``leader_weight`` / ``gain`` /
#: both side gains 0. ``gain_scale`` multiplies Salvucci's three gains;
#: ``left_right_ratio`` is ``gain_left / gain_right``.
LATERAL_DISTRIBUTIONS: dict[str, dict[str, tuple[str, float, float]]] = {
    "two-point": {
        "leader_weight": ("uniform", 0.3, 1.0),
        "perception_delay_s": ("uniform", 0.1, 0.3),
        "near_distance_m": ("uniform", 8.0, 10.0),
        "gain_scale": ("uniform", 0.8, 1.25),
    },
    "intermittent": {
        "gain": ("uniform", 0.3, 1.0),
        "delay_s": ("uniform", 0.2, 0.5),
        "time_constant_s": ("uniform", 0.4, 1.0),
    },
    "nonlinear": {
        "gain_right": ("uniform", 0.4, 1.0),
        "left_right_ratio": ("uniform", 0.5, 1.0),
        "dead_band_m": ("uniform", 0.1, 0.3),
        "saturation_m": ("uniform", 0.2, 0.45),
        "delay_s": ("uniform", 0.2, 0.6),
        "time_constant_s": ("uniform", 0.4, 1.0),
    },
}

#: The lateral response of every ``uniform:N`` Eq. 5 driver: the middles of ``random:N``'s
#: ``alpha`` and ``tau_s`` ranges.
UNIFORM_ALPHA = round(0.5 * (DISTRIBUTIONS["alpha"][1] + DISTRIBUTIONS["alpha"][2]), 6)
UNIFORM_TAU_S = round(0.5 * (DISTRIBUTIONS["tau_s"][1] + DISTRIBUTIONS["tau_s"][2]), 6)

_STREAM_POPULATION = 0x9E37
_STREAM_HUMAN_MODEL = 0x51A7
_STREAM_MIXED = 0x3C6E
_POPULATION = re.compile(r"(random|null|uniform):([0-9]+)")
_FORMS = "'table2', 'random:N', 'null:N' or 'uniform:N'"
_MAX_RANDOM = 10_000


def parse_population(spec: str) -> tuple[str, int]:
    """``"table2"`` -> ``("table2", 16)``; ``"random:N"``, ``"null:N"``, ``"uniform:N"`` -> ``(kind, N)``.

    Raises:
        ConfigError: Anything else (the message shows the accepted forms).
    """
    if not isinstance(spec, str):
        raise ConfigError(f"population {spec!r} must be a string: {_FORMS}")
    if spec == "table2":
        return "table2", len(table2_profiles())
    match = _POPULATION.fullmatch(spec)
    if match is None:
        raise ConfigError(f"unknown population {spec!r}; use {_FORMS} with N a positive integer")
    n = int(match.group(2))
    if not 1 <= n <= _MAX_RANDOM:
        raise ConfigError(f"population {spec!r}: N = {n} is out of range [1, {_MAX_RANDOM}]")
    return match.group(1), n


def check_human_model(name: str) -> str:
    """``name`` if it is one of :data:`POPULATION_MODELS`.

    Raises:
        ConfigError: Anything else (the message lists the choices).
    """
    if name not in POPULATION_MODELS:
        raise ConfigError(f"unknown human model {name!r}; use one of {', '.join(POPULATION_MODELS)}")
    return name


def check_noise(level: str) -> str:
    """``level`` if it is one of :data:`NOISE_LEVELS`.

    Raises:
        ConfigError: Anything else (the message lists the choices).
    """
    if level not in NOISE_LEVELS:
        raise ConfigError(f"unknown noise level {level!r}; use one of {', '.join(NOISE_LEVELS)}")
    return level


def _draw(rng: np.random.Generator, name: str,
          table: Mapping[str, tuple[str, float, float]] = DISTRIBUTIONS) -> float:
    kind, a, b = table[name]
    if kind == "uniform":
        return float(rng.uniform(a, b))
    return float(a + b * np.clip(rng.standard_normal(), -2.5, 2.5))


def _gaze(rng: np.random.Generator, style: str | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Personal gaze proportions around the group's means (``style=None``: the pooled means)."""
    means = POOLED_GAZE_MEANS if style is None else GAZE_GROUP_MEANS[style]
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
    for k, band in enumerate(PAPER_SPEED_BANDS_KMH):
        if k:
            level += _draw(rng, "time_headway_step_s")
        value = level + _draw(rng, "time_headway_noise_s")
        headways[band] = round(float(np.clip(value, low, high)), 3)
    return headways


_SHARED = ("cruise_speed_mps", "cruise_speed_sd_mps", "reaction_time_s", "gap_estimation_error",
           "relative_speed_error_per_s", "max_accel_mps2", "lane_bias_m", "wander_sd_m", "wander_correlation_s")


def _driver(index: int, seed: int, base: DriverProfile | None, *, kind: str = "random",
            pooled_gaze: bool = False) -> dict[str, Any]:
    rng = np.random.default_rng(np.random.SeedSequence((seed, index, _STREAM_POPULATION)))
    if base is None:
        style = "affected" if rng.random() < AFFECTED_PROBABILITY else "unaffected"
        alpha = round(_draw(rng, "alpha"), 3) if style == "affected" else 0.0
        tau = round(_draw(rng, "tau_s"), 3) if style == "affected" else 0.0
        headways = _random_headways(rng)
        driver_id = str(index)
        if kind == "null":  # random:N driver i with the response switched off
            style, alpha, tau = "unaffected", 0.0, 0.0
        elif kind == "uniform":  # random:N driver i with everybody's response
            style, alpha, tau = "affected", UNIFORM_ALPHA, UNIFORM_TAU_S
    else:
        style, alpha, tau = base.style, base.alpha, base.tau_s
        headways = dict(base.time_headway_s)
        driver_id = base.driver_id
    drawn = {name: _draw(rng, name) for name in _SHARED}
    following, free = _gaze(rng, None if pooled_gaze else style)
    return {"driver_id": driver_id, "style": style, "alpha": alpha, "tau_s": tau,
            "time_headway_s": headways, "drawn": drawn, "following": np.array(following),
            "free": np.array(free)}


def _model_of(index: int, seed: int, human_model: str) -> str:
    if human_model != "mixed":
        return human_model
    rng = np.random.default_rng(np.random.SeedSequence((seed, index, _STREAM_MIXED)))
    choices = HUMAN_MODELS[1:]
    return choices[int(rng.integers(len(choices)))]


def _lateral(model: str, responds: bool, index: int,
             seed: int) -> TwoPointParams | IntermittentParams | NonlinearParams:
    """A driver's lateral parameters; every value is drawn, the response gains zeroed if it does not respond."""
    stream = (seed, index, _STREAM_HUMAN_MODEL, HUMAN_MODELS.index(model))
    rng = np.random.default_rng(np.random.SeedSequence(stream))
    table = LATERAL_DISTRIBUTIONS[model]
    v = {name: _draw(rng, name, table) for name in table}
    on = 1.0 if responds else 0.0
    if model == "two-point":
        defaults, scale = TwoPointParams(), v["gain_scale"]
        return TwoPointParams(leader_weight=on * round(v["leader_weight"], 3),
                              perception_delay_s=round(v["perception_delay_s"], 3),
                              near_distance_m=round(v["near_distance_m"], 3),
                              k_far=round(defaults.k_far * scale, 6), k_near=round(defaults.k_near * scale, 6),
                              k_integral_per_s=round(defaults.k_integral_per_s * scale, 6))
    if model == "intermittent":
        return IntermittentParams(gain=on * round(v["gain"], 3), delay_s=round(v["delay_s"], 3),
                                  time_constant_s=round(v["time_constant_s"], 3))
    right = round(v["gain_right"], 3)
    return NonlinearParams(gain_left=on * round(right * v["left_right_ratio"], 3), gain_right=on * right,
                           dead_band_m=round(v["dead_band_m"], 3), saturation_m=round(v["saturation_m"], 3),
                           delay_s=round(v["delay_s"], 3), time_constant_s=round(v["time_constant_s"], 3))


def _imperfections(index: int, seed: int, model: str, noise: str, drawn: Mapping[str, float]) -> dict[str, float]:
    """HDM errors and the wander SD of a driver at a noise level (the same draws for every model).

    ``low``: the values ``drawn`` from :data:`LOW_NOISE_DISTRIBUTIONS` with the driver's other
    parameters, the wander rescaled to the Eq. 5 driver's SDLP. ``literature``: a stream of
    their own, the wander from the target SDLP.
    """
    if noise == "low":
        values = {name: drawn[name] for name in LOW_NOISE_DISTRIBUTIONS}
        values["wander_sd_m"] *= SDLP_PER_WANDER_SD["eq5"] / SDLP_PER_WANDER_SD[model]  # x 1.0 for eq5
        return values
    rng = np.random.default_rng(np.random.SeedSequence((seed, index, _STREAM_HUMAN_MODEL)))
    values = {name: _draw(rng, name, LITERATURE_DISTRIBUTIONS) for name in LITERATURE_DISTRIBUTIONS}
    sdlp = values.pop("sdlp_m")
    values["wander_sd_m"] = sdlp / SDLP_PER_WANDER_SD[model]
    return values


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


def make_population(spec: str, seed: int, human_model: str = "eq5",
                    noise: str = "literature") -> list[DriverProfile]:
    """The truth profiles of a population.

    Args:
        spec: ``"table2"``, ``"random:N"``, ``"null:N"`` or ``"uniform:N"``.
        seed: Base seed, a non-negative integer.
        human_model: One of :data:`POPULATION_MODELS`; ``"eq5"`` is the paper-analog
            population.
        noise: One of :data:`NOISE_LEVELS`: the sizes of the HDM perception errors and the
            lane wander (``"low"`` with ``"eq5"`` is the Eq. 5 population as it was
            before this option existed).

    Returns:
        One :class:`DriverProfile` per driver, in driver order, with the full truth under
        ``extra["truth"]`` (``noise`` included). Its ``style`` is ``"affected"`` exactly
        when the driver responds to the leader; for non-Eq. 5 drivers ``alpha``/``tau_s``
        are the model's nominal labels (``nominal_alpha_tau``; 0/0 for a non-responder),
        not Eq. 5 values.

    Raises:
        ConfigError: Bad ``spec``, ``seed``, ``human_model`` or ``noise``.
    """
    kind, n = parse_population(spec)
    check_human_model(human_model)
    check_noise(noise)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed = {seed!r} must be a non-negative integer")
    seed = int(seed)
    eq5 = human_model == "eq5"
    bases = table2_profiles() if kind == "table2" else [None] * n
    drivers = [_driver(i, seed, base, kind=kind, pooled_gaze=kind in ("null", "uniform") or not eq5)
               for i, base in enumerate(bases)]
    if kind == "table2" and eq5:
        _recentre(drivers)
    # uniform:N: one lateral model and response for all, driver 0's.
    shared_model = _model_of(0, seed, human_model) if kind == "uniform" else None
    profiles = []
    for i, d in enumerate(drivers):
        following = tuple(float(round(v, 6)) for v in d["following"] / d["following"].sum())
        free = tuple(float(round(v, 6)) for v in d["free"] / d["free"].sum())
        # Rounding may leave the sum 1e-6 off; put the remainder on "other".
        following = following[:-1] + (round(1.0 - sum(following[:-1]), 6),)
        free = free[:-1] + (round(1.0 - sum(free[:-1]), 6),)
        gaze = GazeParams(following, free, mean_dwell_s=_feasible_dwell(np.array(following), np.array(free)))
        style, alpha, tau = d["style"], d["alpha"], d["tau_s"]
        model = shared_model or _model_of(i, seed, human_model)
        drawn = {**d["drawn"], **_imperfections(i, seed, model, noise, d["drawn"])}
        if eq5:
            human = HumanDriverParams(time_headway_s=d["time_headway_s"], style=style, alpha=alpha, tau_s=tau,
                                      **{k: round(v, 6) for k, v in drawn.items()})
            truth = {"population": spec, "driver_index": i, "noise": noise, "human": human.to_dict(),
                     "gaze": gaze.to_dict()}
        else:
            lateral = _lateral(model, style == "affected", 0 if shared_model else i, seed)
            # The Eq. 5 response of HumanDriverParams is off: the lateral model responds.
            human = HumanDriverParams(time_headway_s=d["time_headway_s"],
                                      **{k: round(v, 6) for k, v in drawn.items()})
            alpha, tau = (round(v, 6) for v in lateral.nominal_alpha_tau) if lateral.responds else (0.0, 0.0)
            truth = {"population": spec, "driver_index": i, "noise": noise, "human_model": model,
                     "responds": lateral.responds, "human": human.to_dict(), "lateral": lateral.to_dict(),
                     "gaze": gaze.to_dict()}
        profiles.append(DriverProfile(driver_id=d["driver_id"], style=style,
                                      time_headway_s=d["time_headway_s"], alpha=alpha,
                                      tau_s=tau, extra={"truth": truth}))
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


def human_model_of(profile: DriverProfile) -> str:
    """The lateral model of a truth profile (``"eq5"`` when the truth names none)."""
    model = _truth(profile).get("human_model", "eq5")
    if model not in HUMAN_MODELS:
        raise ConfigError(f"driver {profile.driver_id!r}: unknown human_model {model!r} in its truth; "
                          f"expected one of {HUMAN_MODELS}")
    return model


def noise_of(profile: DriverProfile) -> str:
    """The noise level of a truth profile (one of :data:`NOISE_LEVELS`).

    A truth written before the level was recorded has the sizes its model had then:
    ``"low"`` for an Eq. 5 driver, ``"literature"`` for the others.
    """
    truth = _truth(profile)
    level = truth.get("noise", "low" if truth.get("human_model", "eq5") == "eq5" else "literature")
    if level not in NOISE_LEVELS:
        raise ConfigError(f"driver {profile.driver_id!r}: unknown noise level {level!r} in its truth; "
                          f"expected one of {NOISE_LEVELS}")
    return level


def lateral_params(profile: DriverProfile) -> TwoPointParams | IntermittentParams | NonlinearParams | None:
    """The true lateral-model parameters of a truth profile (``None`` for an Eq. 5 driver)."""
    if human_model_of(profile) == "eq5":
        return None
    truth = _truth(profile)
    if "lateral" not in truth:
        raise ConfigError(f"driver {profile.driver_id!r}: its truth names human_model "
                          f"{truth['human_model']!r} but has no 'lateral' parameters")
    return lateral_params_from_dict(_thaw(truth["lateral"]))


def human_driver(profile: DriverProfile, scenario_config: ScenarioConfig | Mapping[str, Any] | None,
                 random_state: np.random.Generator,
                 gaze: tuple[np.ndarray, np.ndarray] | None = None) -> HumanDriverBase:
    """The simulated driver of a truth profile: Eq. 5 :class:`HumanDriver` or a non-Eq. 5 model.

    Args:
        profile: A truth profile (``make_population`` or a ``truth.json`` of ``hwp manual``).
        scenario_config: The env's scenario config (or its overrides).
        random_state: Generator all of the driver's randomness comes from.
        gaze: The driver's gaze during the drive, ``(time_s, aoi)`` at 25 Hz; required by
            the intermittent model (its response is gated by it), ignored by the others.

    Returns:
        A :class:`controllers.policy.PerEnvPolicy` with the ``predict`` protocol.

    Raises:
        ConfigError: The profile has no usable truth, or an intermittent driver gets no gaze.
    """
    model = human_model_of(profile)
    params = human_params(profile)
    if model == "eq5":
        return HumanDriver(params, scenario_config, random_state=random_state)
    lateral = lateral_params(profile)
    if model == "intermittent":
        if gaze is None:
            raise ConfigError(f"driver {profile.driver_id!r} is an intermittent driver: pass its gaze "
                              "(time_s, aoi), e.g. gaze_sequence(gaze_params(profile), 'following', ...)")
        return IntermittentDriver(params, lateral, scenario_config, random_state=random_state, gaze=gaze)
    return LATERAL_MODELS[model][1](params, lateral, scenario_config, random_state=random_state)


def human_drivers(profiles: Sequence[DriverProfile], scenario_config: ScenarioConfig | Mapping[str, Any] | None,
                  random_states: Sequence[np.random.Generator],
                  gazes: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None
                  ) -> HumanDriverBase | DriverPopulation:
    """One policy for a population: copy k of an ``n``-copy batch is the driver of ``profiles[k]``.

    Copy k acts exactly as ``human_driver(profiles[k], scenario_config, random_states[k],
    gazes[k])`` on a batch of one. The drivers of one model family step together; a
    mixed population is a :class:`controllers.human.DriverPopulation` of the families.

    Args:
        profiles: Truth profiles, one per copy.
        scenario_config: The env's scenario config (or its overrides).
        random_states: One generator per profile.
        gazes: One ``(time_s, aoi)`` per profile (required for intermittent drivers,
            ignored for the others), or ``None``.

    Returns:
        A policy with the ``predict`` protocol for batches of ``len(profiles)`` envs.

    Raises:
        ConfigError: Mismatched lengths, a profile without usable truth, or an
            intermittent driver without gaze.
    """
    n = len(profiles)
    gazes = [None] * n if gazes is None else list(gazes)
    if n == 0 or len(random_states) != n or len(gazes) != n:
        raise ConfigError(f"human_drivers needs one generator and one gaze (or None) per profile: got "
                          f"{n} profiles, {len(random_states)} generators, {len(gazes)} gazes")
    families: dict[str, list[int]] = {}
    for k, profile in enumerate(profiles):
        families.setdefault(human_model_of(profile), []).append(k)
    groups = []
    for model, rows in families.items():
        params = [human_params(profiles[k]) for k in rows]
        rngs = [random_states[k] for k in rows]
        if model == "eq5":
            groups.append((HumanDriver(params, scenario_config, random_state=rngs), rows))
            continue
        laterals = [lateral_params(profiles[k]) for k in rows]
        if model == "intermittent":
            missing = [profiles[k].driver_id for k in rows if gazes[k] is None]
            if missing:
                raise ConfigError(f"driver {missing[0]!r} is an intermittent driver: pass its gaze "
                                  "(time_s, aoi), e.g. gaze_sequence(gaze_params(profile), 'following', ...)")
            driver = IntermittentDriver(params, laterals, scenario_config, random_state=rngs,
                                        gaze=[gazes[k] for k in rows])
        else:
            driver = LATERAL_MODELS[model][1](params, laterals, scenario_config, random_state=rngs)
        groups.append((driver, rows))
    return groups[0][0] if len(groups) == 1 else DriverPopulation(groups)
