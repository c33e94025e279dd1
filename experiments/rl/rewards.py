"""Reward wrappers for RL on the hwp scenarios: ``generic`` and ``personalized``.

Both replace the env's reward; they are computed on every 50 Hz frame from the ``info``
dict as a rate per second of driving times ``dt`` plus per-event terms, so a return does
not depend on the decision rate. :func:`generic_reward` and :func:`personalized_reward`
hold the maths; :class:`RewardTerms` keeps the one-step history and the episode sums of
``n`` copies (the batched training env's), and the wrappers are its batch of one on the
env's info dict, adding ``info["reward_terms"]`` and, at an episode's end,
``info["episode_terms"]`` (the learning curve's diagnostics). Terms, weights and why: ``docs/rl-baselines.md``.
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
    "RewardTerms",
    "info_arrays_of_one",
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


#: The env ``info`` keys the reward reads, with their array dtypes (None becomes NaN).
_INFO_FLOATS = ("ego_accel_mps2", "ego_heading_rad", "ego_speed_mps", "ego_lateral_offset_m",
                "leader_lateral_offset_m", "leader_lane_position_m", "leader_speed_mps", "time_headway_s")
_INFO_FLAGS = ("leader_present", "leader_settled", "safe_boundary_crossed", "collision", "off_road")


def info_arrays_of_one(info: dict[str, Any]) -> dict[str, np.ndarray]:
    """An env's ``info`` dict as the batched scenario's ``info_arrays()`` of one copy (NaN for None)."""
    arrays = {key: np.array([math.nan if info[key] is None else info[key]], dtype=float) for key in _INFO_FLOATS}
    arrays.update({key: np.array([bool(info[key])]) for key in _INFO_FLAGS})
    return arrays


class RewardTerms:
    """The reward of every 50 Hz frame and the episode diagnostics of ``n`` copies.

    The one implementation behind the wrappers (``n = 1``) and the batched training env:
    it keeps each copy's one-step history (acceleration, heading), the driver's preferred
    offset (Eq. 5, ``personalized``) and the episode sums.

    Args:
        n: copies.
        reward: ``generic`` or ``personalized``.
        profile: the driver (``personalized``).
        scenario: the scenario (its 50 Hz step, lane width, speed limit).
        weights: the term weights (the reward's defaults if None).
    """

    def __init__(self, n: int, reward: str, profile: DriverProfile | None, scenario: ScenarioConfig,
                 weights: GenericRewardWeights | PersonalizedRewardWeights | None = None) -> None:
        if reward not in REWARDS:
            raise ConfigError(f"reward = {reward!r} must be one of {REWARDS}")
        if reward == "personalized" and profile is None:
            raise ConfigError("reward 'personalized' needs a driver profile (--profiles P.json --driver ID)")
        self.name, self.n, self.scenario, self.profile = reward, n, scenario, profile
        self.dt_s = scenario.policy_dt_s
        self.desired_speed_mps = scenario.speed_limit_kmh * KMH
        self.safe_bound_m = safe_lateral_bound_m(scenario.lane_width_m, scenario.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
        if reward == "personalized":
            self.headway = PersonalHeadway.from_kph(profile.time_headway_s)
            self.preferred = LateralReference(profile.alpha, profile.tau_s, self.dt_s, bound_m=self.safe_bound_m,
                                              n=n)
            self.weights: Any = PersonalizedRewardWeights() if weights is None else weights
        else:
            self.weights = GenericRewardWeights() if weights is None else weights
        #: The driver's preferred offset of each copy after the last frame [m] (``personalized``).
        self.preferred_offset_m = np.zeros(n)
        self._accel, self._heading = np.zeros(n), np.zeros(n)
        self._sums = {key: np.zeros(n) for key in ("headway_abs", "headway_n", "lateral_sq", "lateral_n",
                                                   "boundary", "steps")}

    def reset(self, rows: np.ndarray, info: dict[str, np.ndarray]) -> None:
        """New episodes in ``rows``; ``info``: the info arrays right after their reset."""
        self._accel[rows] = info["ego_accel_mps2"][rows]
        self._heading[rows] = info["ego_heading_rad"][rows]
        for values in self._sums.values():
            values[rows] = 0.0
        self.preferred_offset_m[rows] = 0.0
        if self.name == "personalized":
            self.preferred.reset(rows)

    def preferred_headway_s(self, info: dict[str, np.ndarray]) -> np.ndarray:
        """The driver's T_p behind each copy's leader (at its speed; the ego's without one) [s]."""
        leader_speed = info["leader_speed_mps"]
        speed = np.where(np.isnan(leader_speed), info["ego_speed_mps"], leader_speed)
        return np.asarray(self.headway.at(np.maximum(speed, 0.1)), dtype=float)

    def step(self, info: dict[str, np.ndarray], rows: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``(reward, terms)`` of one frame in every copy (meaningful where ``rows``, a bool mask)."""
        accel, heading, v = info["ego_accel_mps2"], info["ego_heading_rad"], info["ego_speed_mps"]
        accel_change = accel - self._accel
        lateral_accel = v * (heading - self._heading) / self.dt_s
        self._accel = np.where(rows, accel, self._accel)
        self._heading = np.where(rows, heading, self._heading)
        y = info["ego_lateral_offset_m"]
        settled = info["leader_settled"]
        crashed = info["collision"] | info["off_road"]
        present = info["leader_present"]
        if self.name == "generic":
            self._account(info, rows, None, np.where(settled, y, np.nan))
            return generic_reward(
                speed_mps=v, desired_speed_mps=self.desired_speed_mps, lateral_offset_m=y,
                accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
                boundary_crossed=info["safe_boundary_crossed"], crashed=crashed, dt_s=self.dt_s,
                weights=self.weights)
        y_pref = self.preferred.update(np.where(present, info["leader_lateral_offset_m"], np.nan), settled, rows)
        self.preferred_offset_m = np.where(rows, y_pref, self.preferred_offset_m)
        lateral_error = y - y_pref
        with np.errstate(invalid="ignore"):
            targeted = present & (np.abs(info["leader_lane_position_m"]) < 0.5 * self.scenario.lane_width_m)
        preferred_headway = self.preferred_headway_s(info)
        thw = info["time_headway_s"]
        self._account(info, rows, np.where(targeted & ~np.isnan(thw), thw - preferred_headway, np.nan),
                      np.where(settled, lateral_error, np.nan))
        return personalized_reward(
            targeted=targeted, time_headway_s=thw, preferred_headway_s=preferred_headway, speed_mps=v,
            desired_speed_mps=np.where(present, info["leader_speed_mps"], self.desired_speed_mps),
            lateral_error_m=lateral_error, accel_change_mps2=accel_change, lateral_accel_mps2=lateral_accel,
            boundary_crossed=info["safe_boundary_crossed"], crashed=crashed, dt_s=self.dt_s, weights=self.weights)

    def _account(self, info: dict[str, np.ndarray], rows: np.ndarray, headway_error: np.ndarray | None,
                 lateral_error: np.ndarray) -> None:
        s = self._sums
        s["steps"] += rows
        s["boundary"] += rows & info["safe_boundary_crossed"]
        if headway_error is not None:
            has = rows & ~np.isnan(headway_error)
            s["headway_abs"] += np.where(has, np.minimum(np.abs(headway_error), MAX_DIAGNOSTIC_HEADWAY_ERROR_S), 0.0)
            s["headway_n"] += has
        has = rows & ~np.isnan(lateral_error)
        s["lateral_sq"] += np.where(has, lateral_error, 0.0) ** 2
        s["lateral_n"] += has

    def episode_terms(self, k: int, info: dict[str, np.ndarray]) -> dict[str, float]:
        """Copy ``k``'s episode diagnostics (the wrappers' ``info["episode_terms"]``)."""
        s = {key: float(values[k]) for key, values in self._sums.items()}
        return {
            "headway_error_s": s["headway_abs"] / s["headway_n"] if s["headway_n"] else math.nan,
            "lateral_error_m": float(np.sqrt(s["lateral_sq"] / s["lateral_n"])) if s["lateral_n"] else math.nan,
            "boundary_share": s["boundary"] / max(s["steps"], 1),
            "crash": float(info["collision"][k] or info["off_road"][k]),
        }


class _RewardWrapper(gym.Wrapper):
    """A gymnasium reward wrapper: :class:`RewardTerms` of one copy on the env's info dict."""

    name = ""

    def __init__(self, env: gym.Env, profile: DriverProfile | None,
                 weights: GenericRewardWeights | PersonalizedRewardWeights) -> None:
        super().__init__(env)
        config = getattr(env.unwrapped, "scenario_config", None)
        if not isinstance(config, ScenarioConfig):
            raise ConfigError(f"{type(self).__name__} needs an hwp scenario env, got {env.unwrapped!r}")
        self.scenario: ScenarioConfig = config
        self.terms = RewardTerms(1, self.name, profile, config, weights)
        self.weights = weights
        self.dt_s, self.desired_speed_mps, self.safe_bound_m = (
            self.terms.dt_s, self.terms.desired_speed_mps, self.terms.safe_bound_m)
        self._one = np.ones(1, dtype=bool)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.terms.reset(np.arange(1), info_arrays_of_one(info))
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        arrays = info_arrays_of_one(info)
        reward, terms = self.terms.step(arrays, self._one)
        info["reward_terms"] = {key: float(value[0]) for key, value in terms.items()}
        if self.name == "personalized":
            info["preferred_lateral_offset_m"] = float(self.terms.preferred_offset_m[0])
        if terminated or truncated:
            info["episode_terms"] = self.terms.episode_terms(0, arrays)
        return obs, float(reward[0]), terminated, truncated, info


class GenericReward(_RewardWrapper):
    """The generic driving reward (module docstring); replaces the env's reward.

    Args:
        env: an hwp scenario env (any wrappers around it).
        weights: the term weights.
    """

    name = "generic"

    def __init__(self, env: gym.Env, weights: GenericRewardWeights = GenericRewardWeights()) -> None:
        super().__init__(env, None, weights)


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
        super().__init__(env, profile, weights)
        self.profile = profile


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
