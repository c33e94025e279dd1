"""Reward wrappers for RL on the hwp scenarios: ``generic`` and ``personalized``.

Both replace the env's reward; they are computed on every 50 Hz frame from the ``info``
dict as a rate per second of driving times ``dt`` plus per-event terms, so a return does
not depend on the decision rate. :func:`generic_reward` and :func:`personalized_reward`
hold the maths; the wrappers read the info, keep the one-step history and add
``info["reward_terms"]`` and, at an episode's end, ``info["episode_terms"]`` (the learning
curve's diagnostics). Terms, weights and why: ``docs/rl-baselines.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.idm import PersonalHeadway
from controllers.lateral import LateralReference, safe_lateral_bound_m
from controllers.profiles import DriverProfile
from hwp_env.units import KMH
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError

__all__ = [
    "TENT_WIDTH",
    "HEADWAY_JND_S",
    "LATERAL_JND_M",
    "SPEED_JND_MPS",
    "MIN_SAFE_HEADWAY_S",
    "REWARDS",
    "tent",
    "GenericRewardWeights",
    "PersonalizedRewardWeights",
    "generic_reward",
    "personalized_reward",
    "GenericReward",
    "PersonalizedReward",
    "make_reward_wrapper",
]

#: Width of the tents in just-noticeable differences.
TENT_WIDTH = 5.0
#: Just-noticeable difference of time headway [s] (as in the preference distance).
HEADWAY_JND_S = 0.30
#: Just-noticeable difference of lateral position [m] (as in the preference distance).
LATERAL_JND_M = 0.10
#: Scale of the speed-tracking tent [m/s].
SPEED_JND_MPS = 2.0
#: Below this time headway behind a targeted leader the personalized reward penalises [s].
MIN_SAFE_HEADWAY_S = 0.6
#: Lateral acceleration normalising the comfort term [m/s^2], and the cap of its square.
_LATERAL_ACCEL_REF_MPS2 = 1.0
_LATERAL_ACCEL_CAP = 4.0
#: The cap of |THW - T_p| in the diagnostic headway error of an episode [s].
MAX_DIAGNOSTIC_HEADWAY_ERROR_S = 10.0

REWARDS = ("generic", "personalized")


def tent(error, scale: float, width: float = TENT_WIDTH, floor: float = 0.0):
    """``max(1 - |error| / (width * scale), floor)``: 1 on target, 0 at ``width`` scales (floats or arrays)."""
    return np.maximum(1.0 - np.abs(error) / (width * scale), floor)


def _lateral_accel_cost(lateral_accel_mps2):
    return np.minimum((lateral_accel_mps2 / _LATERAL_ACCEL_REF_MPS2) ** 2, _LATERAL_ACCEL_CAP)


@dataclass(frozen=True)
class GenericRewardWeights:
    """Weights of the generic reward (see the module docstring for the terms)."""

    progress_per_s: float = 1.0
    centring_per_s: float = 0.5
    jerk_per_mps2: float = 0.05
    lateral_accel_per_s: float = 0.2
    boundary_per_s: float = 2.0
    crash: float = 50.0

    def __post_init__(self) -> None:
        _check_weights(self)


@dataclass(frozen=True)
class PersonalizedRewardWeights:
    """Weights of the personalized reward (see the module docstring for the terms)."""

    headway_per_s: float = 1.0
    lateral_per_s: float = 1.0
    jerk_per_mps2: float = 0.02
    lateral_accel_per_s: float = 0.1
    boundary_per_s: float = 5.0
    close_following_per_s: float = 5.0
    crash: float = 100.0

    def __post_init__(self) -> None:
        _check_weights(self)


def _check_weights(weights: Any) -> None:
    for name, value in asdict(weights).items():
        check_scalar(value, f"{type(weights).__name__}.{name}", min_val=0.0)


def generic_reward(*, speed_mps: float, desired_speed_mps: float, lateral_offset_m: float,
                   accel_change_mps2: float, lateral_accel_mps2: float, boundary_crossed: bool,
                   crashed: bool, dt_s: float,
                   weights: GenericRewardWeights = GenericRewardWeights()) -> tuple[float, dict[str, float]]:
    """The generic reward of one simulation step and its terms (floats, or arrays over copies).

    Args:
        speed_mps: ego speed [m/s]; desired_speed_mps: the progress target [m/s].
        lateral_offset_m: ego offset from the lane centre [m].
        accel_change_mps2: change of the ego acceleration over the step [m/s^2].
        lateral_accel_mps2: ego lateral acceleration [m/s^2].
        boundary_crossed: an ego body edge beyond the safe boundary.
        crashed: collision or off road (the terminating step).
        dt_s: step length [s].

    Returns:
        ``(reward, terms)`` with the terms as rates [1/s] or per-step values (``jerk``, ``crash``).
    """
    w = weights
    progress = tent(speed_mps - desired_speed_mps, SPEED_JND_MPS, floor=-1.0)
    terms = {
        "progress": w.progress_per_s * progress,
        "centring": w.centring_per_s * np.maximum(progress, 0.0) * tent(lateral_offset_m, LATERAL_JND_M),
        "lateral_accel": -w.lateral_accel_per_s * _lateral_accel_cost(lateral_accel_mps2),
        "boundary": -w.boundary_per_s * np.asarray(boundary_crossed, dtype=float),
        "jerk": -w.jerk_per_mps2 * np.abs(accel_change_mps2),
        "crash": -w.crash * np.asarray(crashed, dtype=float),
    }
    return _total(terms, ("progress", "centring", "lateral_accel", "boundary"), dt_s)


def _total(terms: dict, rates: tuple[str, ...], dt_s: float):
    """``sum(rates) * dt + jerk + crash``; Python floats for scalar inputs, arrays for arrays."""
    rate = terms[rates[0]]
    for name in rates[1:]:
        rate = rate + terms[name]
    total = rate * dt_s + terms["jerk"] + terms["crash"]
    if np.ndim(total) == 0:
        return float(total), {k: float(v) for k, v in terms.items()}
    return total, terms


def personalized_reward(*, targeted: bool, time_headway_s: float | None, preferred_headway_s: float,
                        speed_mps: float, desired_speed_mps: float, lateral_error_m: float,
                        accel_change_mps2: float, lateral_accel_mps2: float, boundary_crossed: bool,
                        crashed: bool, dt_s: float,
                        weights: PersonalizedRewardWeights = PersonalizedRewardWeights(),
                        ) -> tuple[float, dict[str, float]]:
    """The personalized reward of one simulation step and its terms (floats, or arrays over copies).

    Args:
        targeted: a leader is present with its body over the ego lane.
        time_headway_s: net gap over ego speed [s] (``None`` or NaN without a leader or when stopped).
        preferred_headway_s: the driver's T_p at the leader's speed [s].
        speed_mps, desired_speed_mps: ego speed and its target without a targeted leader [m/s].
        lateral_error_m: ego offset minus the driver's preferred offset [m].
        accel_change_mps2, lateral_accel_mps2, boundary_crossed, crashed, dt_s: as in
            :func:`generic_reward`.

    Returns:
        ``(reward, terms)`` as in :func:`generic_reward`.
    """
    w = weights
    thw = np.asarray(np.nan if time_headway_s is None else time_headway_s, dtype=float)
    following = np.asarray(targeted, dtype=bool) & ~np.isnan(thw)
    with np.errstate(invalid="ignore"):
        longitudinal = np.where(following, tent(thw - preferred_headway_s, HEADWAY_JND_S, floor=-1.0),
                                tent(speed_mps - desired_speed_mps, SPEED_JND_MPS, floor=-1.0))
        close = following & (thw < MIN_SAFE_HEADWAY_S)
    terms = {
        "headway": w.headway_per_s * longitudinal,
        "lateral": w.lateral_per_s * np.maximum(longitudinal, 0.0) * tent(lateral_error_m, LATERAL_JND_M),
        "lateral_accel": -w.lateral_accel_per_s * _lateral_accel_cost(lateral_accel_mps2),
        "boundary": -w.boundary_per_s * np.asarray(boundary_crossed, dtype=float),
        "close_following": -w.close_following_per_s * close.astype(float),
        "jerk": -w.jerk_per_mps2 * np.abs(accel_change_mps2),
        "crash": -w.crash * np.asarray(crashed, dtype=float),
    }
    return _total(terms, ("headway", "lateral", "lateral_accel", "boundary", "close_following"), dt_s)


class _RewardWrapper(gym.Wrapper):
    """Shared bookkeeping: the one-step history and the episode diagnostics."""

    name = ""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        config = getattr(env.unwrapped, "scenario_config", None)
        if not isinstance(config, ScenarioConfig):
            raise ConfigError(f"{type(self).__name__} needs an hwp scenario env, got {env.unwrapped!r}")
        self.scenario: ScenarioConfig = config
        self.dt_s = config.policy_dt_s
        self.desired_speed_mps = config.speed_limit_kmh * KMH
        self.safe_bound_m = safe_lateral_bound_m(config.lane_width_m, config.ego_width_m,
                                                 SAFE_BOUNDARY_MARGIN_M)
        self._reset_history(None)

    def _reset_history(self, info: dict[str, Any] | None) -> None:
        self._accel = info["ego_accel_mps2"] if info else 0.0
        self._heading = info["ego_heading_rad"] if info else 0.0
        self._sums = {"headway_abs": 0.0, "headway_n": 0, "lateral_sq": 0.0, "lateral_n": 0,
                      "boundary": 0, "steps": 0}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._reset_history(info)
        self._on_reset()
        return obs, info

    def _on_reset(self) -> None:
        pass

    def _kinematics(self, info: dict[str, Any]) -> tuple[float, float]:
        accel_change = info["ego_accel_mps2"] - self._accel
        lateral_accel = info["ego_speed_mps"] * (info["ego_heading_rad"] - self._heading) / self.dt_s
        self._accel, self._heading = info["ego_accel_mps2"], info["ego_heading_rad"]
        return accel_change, lateral_accel

    def _targeted(self, info: dict[str, Any]) -> bool:
        position = info["leader_lane_position_m"]
        return bool(info["leader_present"] and position is not None
                    and abs(position) < 0.5 * self.scenario.lane_width_m)

    def _account(self, info: dict[str, Any], headway_error: float | None, lateral_error: float | None) -> None:
        s = self._sums
        s["steps"] += 1
        s["boundary"] += int(info["safe_boundary_crossed"])
        if headway_error is not None:
            s["headway_abs"] += min(abs(headway_error), MAX_DIAGNOSTIC_HEADWAY_ERROR_S)
            s["headway_n"] += 1
        if lateral_error is not None:
            s["lateral_sq"] += lateral_error ** 2
            s["lateral_n"] += 1

    def _episode_terms(self, info: dict[str, Any]) -> dict[str, float]:
        s = self._sums
        return {
            "headway_error_s": s["headway_abs"] / s["headway_n"] if s["headway_n"] else math.nan,
            "lateral_error_m": math.sqrt(s["lateral_sq"] / s["lateral_n"]) if s["lateral_n"] else math.nan,
            "boundary_share": s["boundary"] / max(s["steps"], 1),
            "crash": float(info["collision"] or info["off_road"]),
        }

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        reward, terms = self._reward(info)
        info["reward_terms"] = terms
        if terminated or truncated:
            info["episode_terms"] = self._episode_terms(info)
        return obs, reward, terminated, truncated, info

    def _reward(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        raise NotImplementedError


class GenericReward(_RewardWrapper):
    """The generic driving reward (module docstring); replaces the env's reward.

    Args:
        env: an hwp scenario env (any wrappers around it).
        weights: the term weights.
    """

    name = "generic"

    def __init__(self, env: gym.Env, weights: GenericRewardWeights = GenericRewardWeights()) -> None:
        super().__init__(env)
        self.weights = weights

    def _reward(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        accel_change, lateral_accel = self._kinematics(info)
        y = info["ego_lateral_offset_m"]
        self._account(info, None, y if info["leader_settled"] else None)
        return generic_reward(
            speed_mps=info["ego_speed_mps"], desired_speed_mps=self.desired_speed_mps, lateral_offset_m=y,
            accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
            boundary_crossed=bool(info["safe_boundary_crossed"]),
            crashed=bool(info["collision"] or info["off_road"]), dt_s=self.dt_s, weights=self.weights)


class PersonalizedReward(_RewardWrapper):
    """The personalized reward of one driver (module docstring); replaces the env's reward.

    Args:
        env: an hwp scenario env (any wrappers around it).
        profile: the driver whose preferences are rewarded.
        weights: the term weights.
    """

    name = "personalized"

    def __init__(self, env: gym.Env, profile: DriverProfile,
                 weights: PersonalizedRewardWeights = PersonalizedRewardWeights()) -> None:
        if not isinstance(profile, DriverProfile):
            raise ConfigError(f"PersonalizedReward needs a DriverProfile, got {profile!r}")
        super().__init__(env)
        self.profile = profile
        self.weights = weights
        self.headway = PersonalHeadway.from_kph(profile.time_headway_s)
        self.preferred = LateralReference(profile.alpha, profile.tau_s, self.dt_s, bound_m=self.safe_bound_m)

    def _on_reset(self) -> None:
        self.preferred.reset()

    def preferred_headway_s(self, info: dict[str, Any]) -> float:
        """The driver's T_p behind the current leader (at its speed) [s]."""
        speed = info["leader_speed_mps"] if info["leader_speed_mps"] is not None else info["ego_speed_mps"]
        return float(self.headway.at(max(speed, 0.1)))

    def _reward(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        accel_change, lateral_accel = self._kinematics(info)
        settled = bool(info["leader_settled"])
        y_pref = float(self.preferred.update(info["leader_lateral_offset_m"] if info["leader_present"] else None,
                                             settled)[0])
        lateral_error = info["ego_lateral_offset_m"] - y_pref
        targeted = self._targeted(info)
        preferred_headway = self.preferred_headway_s(info)
        thw = info["time_headway_s"]
        headway_error = thw - preferred_headway if targeted and thw is not None else None
        self._account(info, headway_error, lateral_error if settled else None)
        info["preferred_lateral_offset_m"] = y_pref
        return personalized_reward(
            targeted=targeted, time_headway_s=thw, preferred_headway_s=preferred_headway,
            speed_mps=info["ego_speed_mps"],
            desired_speed_mps=info["leader_speed_mps"] if info["leader_present"] else self.desired_speed_mps,
            lateral_error_m=lateral_error, accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
            boundary_crossed=bool(info["safe_boundary_crossed"]),
            crashed=bool(info["collision"] or info["off_road"]), dt_s=self.dt_s, weights=self.weights)


def make_reward_wrapper(env: gym.Env, reward: str, profile: DriverProfile | None = None) -> gym.Wrapper:
    """Wrap ``env`` with the named reward (``"generic"`` or ``"personalized"``).

    Raises:
        ConfigError: an unknown reward name, or ``personalized`` without a profile.
    """
    if reward == "generic":
        return GenericReward(env)
    if reward == "personalized":
        if profile is None:
            raise ConfigError("reward 'personalized' needs a driver profile (--profiles P.json --driver ID)")
        return PersonalizedReward(env, profile)
    raise ConfigError(f"reward = {reward!r} must be one of {REWARDS}")
