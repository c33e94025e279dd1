"""A stochastic human driver for the hwp scenarios (the manual-driving experiment, simulated).

:class:`HumanDriver` drives from the observation alone with stable-baselines3's
``predict`` protocol, like :class:`controllers.pilot.HighwayPilot`, and shares the pilot's
building blocks; what makes it human is in :class:`HumanDriverParams`. Every model choice
and its source is in ``docs/human-driver-model.md``.

Longitudinal: the Human Driver Model (Treiber, Kesting and Helbing 2006)
    The IDM (:func:`controllers.idm.idm_acceleration_array`) with the driver's own time
    headway T_p per speed band, interpolated on the leader's perceived speed and mapped to
    the IDM ``T`` that realises it (:func:`controllers.idm.idm_time_headway_for`), exactly
    as the pilot does, plus three imperfections of the HDM:

    * reaction time ``T'``: the driver acts on what it saw ``T'`` ago (a ring buffer of
      observations), extrapolated to now at constant speeds (HDM's "temporal
      anticipation": ``s = s(t-T') + T' dv(t-T')``, ``v = v(t-T') + T' a(t-T')``);
    * gap estimation error: ``s_est = s exp(V_s w_s + V_s^2 / 2)``; the ``V_s^2 / 2`` makes
      the kept gap unbiased in the mean (``E[s] = s_desired``; HDM's plain
      ``exp(V_s w_s)`` keeps it ``exp(V_s^2 / 2)`` too long on average);
    * relative-speed error: ``dv_est = dv + s r_c w_a`` (an error in the inverse
      time-to-collision ``dv / s``),

    ``w_s`` and ``w_a`` being independent unit-variance Ornstein-Uhlenbeck processes (the
    HDM's "Wiener processes" with correlation time ``perception_correlation_s``). Without a
    targeted leader (free driving, between stages) the driver holds a personal cruise speed
    (at most 120 km/h) that fluctuates as another OU process; behind a leader the speed is
    capped at ``following_max_speed_mps`` only (the instruction is to follow).

Lateral: personal lane centre, wander and the leader response (paper Eq. 5)
    The desired lateral offset is ``lane_bias_m`` (the driver's own "lane centre", paper
    ref. [15]) plus a slow OU wander (``wander_sd_m``, ``wander_correlation_s``) plus, for
    affected drivers, the Eq. 5 response to the leader's in-lane offset computed by
    :class:`controllers.lateral.LateralReference` (the pilot's model, so the truth is
    exactly what the personalization fits). Each leader manoeuvre (out and back) is one
    *trial*: once the leader is back at its lane centre and has been laterally still there
    for ``tau + 1 s`` after a move, the next trial's gain
    ``alpha (1 + alpha_case_cv N(0, 1))`` and delay ``tau + tau_case_sd_s N(0, 1)`` are
    drawn and a new reference continues from the current one. The body tracks the desired
    offset with :func:`controllers.steering.lateral_tracking_steering` with softer gains
    than the pilot's (feed-forward of the leader response only: the wander is the driver's
    imprecision, not a path it means to follow). The desired offset is kept inside the lane
    markings less ``HUMAN_EDGE_MARGIN_M`` on either side, not inside the pilot's safe
    boundaries: a human may cross those.

Randomness
    All draws come from the ``random_state`` generator passed in (one child generator per
    env of a batch, so a batch of one equals the single-env call). Noise is generated in
    blocks of ``_BLOCK`` samples, so an episode's noise does not depend on its length.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
from scipy.signal import lfilter

from controllers.idm import (
    PILOT_DESIRED_SPEED_MPS,
    IDMParams,
    PersonalHeadway,
    idm_acceleration_array,
    idm_time_headway_for,
)
from controllers.lateral import LateralReference, safe_lateral_bound_m
from controllers.profiles import MAX_TIME_HEADWAY_S, STYLES, FrozenMapping
from controllers.policy import PerEnvPolicy
from controllers.steering import LateralTrackingGains, lateral_tracking_steering
from hwp_env.config import KMH, SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS

__all__ = [
    "HumanDriverParams",
    "HumanDriver",
    "MAX_CRUISE_SPEED_MPS",
    "HUMAN_EDGE_MARGIN_M",
    "RESPONSE_TRACKING_MARGIN_M",
]

#: Largest personal cruise speed [m/s]: the experiment's 120 km/h instruction.
MAX_CRUISE_SPEED_MPS = 120.0 * KMH
#: The desired offset keeps the body this far inside the lane markings [m].
HUMAN_EDGE_MARGIN_M = 0.05
#: The Eq. 5 response is bounded like the pilot's: the safe bound less this margin [m].
RESPONSE_TRACKING_MARGIN_M = 0.05
#: Speed-holding gain of the cruise and following caps [1/s].
_CRUISE_GAIN_PER_S = 0.5
#: The leader counts as moving laterally above this lateral speed [m/s] ...
_MOVE_SPEED_MPS = 0.05
#: ... and as still below this one [m/s].
_STILL_SPEED_MPS = 0.02
#: A new trial starts once the leader is back within this distance of its lane centre [m] ...
_CENTRED_M = 0.05
#: ... and has been still there this long beyond the delay [s].
_TRIAL_STILL_S = 1.0
#: Noise samples generated at a time (per process).
_BLOCK = 1024


def _real(name: str, value: Any, low: float, high: float, unit: str, *, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{name} = {value!r} must be a finite number")
    value = float(value)
    if (value <= low if low_open else value < low) or value > high:
        bracket = "(" if low_open else "["
        raise ConfigError(f"{name} = {value!r} is out of range {bracket}{low:g}, {high:g}] {unit}".rstrip())
    return value


@dataclass(frozen=True)
class HumanDriverParams:
    """True parameters of one simulated human driver.

    Attributes:
        time_headway_s: Kept time headway T_p per band speed [km/h -> s], in (0, 10].
        style: ``"affected"`` (responds to the leader's lateral moves) or ``"unaffected"``.
        alpha: Eq. 5 sensitivity [-]: (0, 1] if affected, 0 if unaffected.
        tau_s: Eq. 5 response delay [s]: [0, 2] if affected, 0 if unaffected.
        cruise_speed_mps: Free-road cruise speed [m/s], (0, 120 km/h].
        cruise_speed_sd_mps: Standard deviation of the cruise speed's fluctuation [m/s].
        cruise_speed_correlation_s: Correlation time of that fluctuation [s].
        following_max_speed_mps: Speed cap while following a leader [m/s].
        reaction_time_s: HDM reaction time T' [s], [0, 2].
        gap_estimation_error: HDM V_s, relative standard deviation of the gap estimate [-].
        relative_speed_error_per_s: HDM r_c, standard deviation of the inverse TTC
            estimate [1/s].
        perception_correlation_s: Correlation time of both estimation errors [s].
        max_accel_mps2: IDM maximum acceleration a [m/s^2].
        comfort_decel_mps2: IDM comfortable deceleration b [m/s^2].
        lane_bias_m: The driver's own lane centre, offset from the real one [m], + left.
        wander_sd_m: Stationary standard deviation of the lane-keeping wander of the
            desired offset [m].
        wander_correlation_s: Correlation time of the wander [s].
        alpha_case_cv: Trial-to-trial coefficient of variation of the gain [-].
        tau_case_sd_s: Trial-to-trial standard deviation of the delay [s].
        lateral_gain_per_s: Steering law's lateral-error gain k_y [1/s].
        heading_gain_per_s: Steering law's course-error gain k_psi [1/s].

    Raises:
        ConfigError: A value is out of range or alpha/tau do not fit the style (the message
            names the field, the value and the range).
    """

    time_headway_s: Mapping[int, float]
    style: Literal["affected", "unaffected"] = "unaffected"
    alpha: float = 0.0
    tau_s: float = 0.0
    cruise_speed_mps: float = 110.0 * KMH
    cruise_speed_sd_mps: float = 0.5
    cruise_speed_correlation_s: float = 15.0
    following_max_speed_mps: float = 130.0 * KMH
    reaction_time_s: float = 0.5
    gap_estimation_error: float = 0.01
    relative_speed_error_per_s: float = 0.0005
    perception_correlation_s: float = 20.0
    max_accel_mps2: float = 1.0
    comfort_decel_mps2: float = 1.67
    lane_bias_m: float = 0.0
    wander_sd_m: float = 0.15
    wander_correlation_s: float = 4.0
    alpha_case_cv: float = 0.15
    tau_case_sd_s: float = 0.1
    lateral_gain_per_s: float = 1.0
    heading_gain_per_s: float = 4.0

    def __post_init__(self) -> None:
        headways = self.time_headway_s
        if not isinstance(headways, Mapping) or not headways:
            raise ConfigError(f"time_headway_s = {headways!r} must map band speeds [km/h] to headways [s]")
        clean = {}
        for band, value in headways.items():
            if isinstance(band, bool) or not isinstance(band, numbers.Integral) or not 0 < band <= 250:
                raise ConfigError(f"time_headway_s key {band!r} must be an integer band speed in (0, 250] km/h")
            clean[int(band)] = _real(f"time_headway_s[{band}]", value, 0.0, MAX_TIME_HEADWAY_S, "s",
                                     low_open=True)
        object.__setattr__(self, "time_headway_s", FrozenMapping(sorted(clean.items())))
        if self.style not in STYLES:
            raise ConfigError(f"style = {self.style!r} is not one of {STYLES}")
        if self.style == "affected":
            _real("alpha", self.alpha, 0.0, 1.0, "for an affected driver", low_open=True)
            _real("tau_s", self.tau_s, 0.0, 2.0, "s")
        elif self.alpha != 0.0 or self.tau_s != 0.0:
            raise ConfigError(f"an unaffected driver has alpha = tau_s = 0, got alpha = {self.alpha!r}, "
                              f"tau_s = {self.tau_s!r}; set style='affected' or zero them")
        ranges = {
            "alpha": (0.0, 1.0, "", False),
            "tau_s": (0.0, 2.0, "s", False),
            "cruise_speed_mps": (0.0, MAX_CRUISE_SPEED_MPS, "m/s (120 km/h at most)", True),
            "cruise_speed_sd_mps": (0.0, 3.0, "m/s", False),
            "cruise_speed_correlation_s": (0.0, 600.0, "s", True),
            "following_max_speed_mps": (0.0, 40.0, "m/s", True),
            "reaction_time_s": (0.0, 2.0, "s", False),
            "gap_estimation_error": (0.0, 0.5, "", False),
            "relative_speed_error_per_s": (0.0, 0.1, "1/s", False),
            "perception_correlation_s": (0.0, 600.0, "s", True),
            "max_accel_mps2": (0.0, 5.0, "m/s^2", True),
            "comfort_decel_mps2": (0.0, 9.0, "m/s^2", True),
            "lane_bias_m": (-0.5, 0.5, "m", False),
            "wander_sd_m": (0.0, 0.5, "m", False),
            "wander_correlation_s": (0.0, 120.0, "s", True),
            "alpha_case_cv": (0.0, 1.0, "", False),
            "tau_case_sd_s": (0.0, 0.5, "s", False),
            "lateral_gain_per_s": (0.0, 50.0, "1/s", True),
            "heading_gain_per_s": (0.0, 50.0, "1/s", True),
        }
        for name, (low, high, unit, low_open) in ranges.items():
            object.__setattr__(self, name, _real(name, getattr(self, name), low, high, unit, low_open=low_open))
        if self.following_max_speed_mps >= PILOT_DESIRED_SPEED_MPS:
            raise ConfigError(f"following_max_speed_mps = {self.following_max_speed_mps!r} must be below the "
                              f"IDM desired speed {PILOT_DESIRED_SPEED_MPS:.4g} m/s")

    # -- derived -------------------------------------------------------------------------
    @property
    def idm_params(self) -> IDMParams:
        """The driver's IDM (Table 1 but for its own a and b; v0 = 150 km/h as the pilot's)."""
        return IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS, max_accel_mps2=self.max_accel_mps2,
                         comfort_decel_mps2=self.comfort_decel_mps2)

    @property
    def tracking_gains(self) -> LateralTrackingGains:
        return LateralTrackingGains(self.lateral_gain_per_s, self.heading_gain_per_s)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (band keys as strings, as in ``hwp.profiles/1``)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = {str(k): v for k, v in value.items()} if f.name == "time_headway_s" else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> HumanDriverParams:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming the key."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown human-driver parameter {unknown[0]!r}; known: {', '.join(sorted(names))}")
        values = dict(data)
        if isinstance(values.get("time_headway_s"), Mapping):
            try:
                values["time_headway_s"] = {int(k): v for k, v in values["time_headway_s"].items()}
            except ValueError:
                raise ConfigError(f"time_headway_s keys {list(values['time_headway_s'])} must be integer "
                                  "band speeds in km/h") from None
        return cls(**values)


class _NoiseBlocks:
    """Independent unit-variance OU processes sampled every ``dt``, generated in blocks."""

    def __init__(self, correlation_s: tuple[float, ...], dt: float, rng: np.random.Generator) -> None:
        self._phi = np.exp(-dt / np.asarray(correlation_s, dtype=float))
        self._gain = np.sqrt(1.0 - self._phi ** 2)
        self._rng = rng
        self._last = rng.standard_normal(len(correlation_s))  # stationary start
        self._rows: list[tuple[float, ...]] = []
        self._i = 0

    def next(self) -> tuple[float, ...]:
        if self._i >= len(self._rows):
            eps = self._rng.standard_normal((len(self._phi), _BLOCK))
            block = np.empty_like(eps)
            for k, (phi, gain) in enumerate(zip(self._phi, self._gain)):
                block[k], _ = lfilter([gain], [1.0, -phi], eps[k], zi=[phi * self._last[k]])
            self._last = block[:, -1].copy()
            self._rows = list(zip(*block.tolist()))
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row


@dataclass
class _EnvState:
    """Per-env episode state of the driver."""

    noise: _NoiseBlocks
    trial_rng: np.random.Generator
    history: list[tuple[float, ...]]
    count: int = 0
    reference: LateralReference | None = None
    response_rate_mps: float = 0.0
    leader_moved: bool = False
    leader_still_s: float = 0.0
    trials: list[dict[str, float]] = field(default_factory=list)


class HumanDriver(PerEnvPolicy):
    """A simulated human driver with the ``predict`` protocol of stable-baselines3.

    Args:
        params: The driver's true parameters.
        scenario: The env's scenario config (lane width, ego size, rates, action scaling);
            only ``action_mode="control"`` is supported: a human steers.
        random_state: Generator all of the driver's randomness comes from.

    Raises:
        ConfigError: The scenario is not in control mode.
    """

    def __init__(self, params: HumanDriverParams, scenario: ScenarioConfig | Mapping | None = None, *,
                 random_state: np.random.Generator) -> None:
        if not isinstance(params, HumanDriverParams):
            raise ConfigError(f"params must be HumanDriverParams, got {type(params).__name__}")
        if not isinstance(random_state, np.random.Generator):
            raise ConfigError("random_state must be a numpy.random.Generator, e.g. numpy.random.default_rng(seed)")
        self.params = params
        self.scenario = make_config(scenario)
        cfg = self.scenario
        if cfg.action_mode != "control":
            raise ConfigError(f"HumanDriver steers: use action_mode='control', not {cfg.action_mode!r}")
        self.random_state = random_state
        self.headway = PersonalHeadway.from_kph(params.time_headway_s)
        self.idm_params = params.idm_params
        self._dt = cfg.policy_dt_s
        self._delay = int(round(params.reaction_time_s / self._dt))
        self._reaction_s = self._delay * self._dt
        safe = safe_lateral_bound_m(cfg.lane_width_m, cfg.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
        self.response_bound_m = safe - RESPONSE_TRACKING_MARGIN_M
        self.desired_bound_m = 0.5 * cfg.lane_width_m - 0.5 * cfg.ego_width_m - HUMAN_EDGE_MARGIN_M
        self._half_lane = 0.5 * cfg.lane_width_m
        self._speed_limit = min(cfg.speed_limit_kmh * KMH, MAX_CRUISE_SPEED_MPS)
        self._gains = params.tracking_gains
        p = self.idm_params
        self._idm_fixed = (p.max_accel_mps2, p.comfort_decel_mps2, p.accel_exponent,
                           p.jam_distance_m, p.jam_distance_nonlinear_m)
        self._v_leader_max = 0.95 * p.desired_speed_mps
        self._states: list[_EnvState] = []

    # -- state -----------------------------------------------------------------------------
    def _new_state(self) -> _EnvState:
        p = self.params
        noise_rng, trial_rng = (np.random.default_rng(s) for s in self.random_state.integers(0, 2**63, size=2))
        noise = _NoiseBlocks((p.perception_correlation_s, p.perception_correlation_s,
                              p.wander_correlation_s, p.cruise_speed_correlation_s), self._dt, noise_rng)
        return _EnvState(noise=noise, trial_rng=trial_rng, history=[()] * (self._delay + 1))

    def reset(self) -> None:
        """Forget all per-episode state; the random stream continues (a new episode differs)."""
        self._states = []

    def trial_log(self, env_index: int = 0) -> list[dict[str, float]]:
        """The per-trial gain and delay drawn so far in the current episode of one env.

        Each entry: ``time_s`` (episode time of the draw), ``alpha`` and ``tau_s``.
        """
        return list(self._states[env_index].trials) if env_index < len(self._states) else []

    # -- longitudinal ------------------------------------------------------------------------
    def _acceleration(self, obs: np.ndarray, state: _EnvState, noise: tuple[float, ...]) -> float:
        p = self.params
        v_now = float(obs[OBS.ego_speed_mps])
        targeted = bool(obs[OBS.leader_present] > 0.5
                        and abs(float(obs[OBS.leader_lane_position_m])) < self._half_lane)
        size = self._delay + 1
        history = state.history
        history[state.count % size] = (targeted, float(obs[OBS.leader_gap_m]),
                                       float(obs[OBS.leader_relative_speed_mps]), v_now,
                                       float(obs[OBS.ego_accel_mps2]))
        delayed_index = state.count - self._delay
        seen = history[delayed_index % size] if delayed_index >= 0 else history[0]
        state.count += 1
        seen_targeted, gap, rel, v_seen, a_seen = seen
        lead = self._reaction_s
        v_est = max(v_seen + lead * a_seen, 0.0)
        w_gap, w_rate, _, w_cruise = noise
        if seen_targeted:
            s_hat = gap + lead * rel
            v_leader = min(max(v_seen + rel, 0.1), self._v_leader_max)
            rel_hat = v_leader - v_est
            vs = p.gap_estimation_error
            s_est = s_hat * math.exp(vs * w_gap + 0.5 * vs * vs)
            rel_est = rel_hat + max(s_hat, 0.0) * p.relative_speed_error_per_s * w_rate
            t_idm = idm_time_headway_for(float(self.headway.at(v_leader)), v_leader, self.idm_params)
            a_idm = float(idm_acceleration_array(v_est, s_est, -rel_est, self.idm_params.desired_speed_mps,
                                                 t_idm, *self._idm_fixed))
            v_set = p.following_max_speed_mps
        else:
            a_idm = math.inf
            v_set = min(p.cruise_speed_mps + p.cruise_speed_sd_mps * w_cruise, self._speed_limit)
        a_set = min(max(_CRUISE_GAIN_PER_S * (v_set - v_est), -p.comfort_decel_mps2), p.max_accel_mps2)
        return min(a_idm, a_set)

    # -- lateral -----------------------------------------------------------------------------
    def _new_trial(self, state: _EnvState) -> None:
        p = self.params
        z_alpha, z_tau = state.trial_rng.standard_normal(2)
        alpha = min(max(p.alpha * (1.0 + p.alpha_case_cv * z_alpha), 0.0), 1.0)
        tau = min(max(p.tau_s + p.tau_case_sd_s * z_tau, 0.0), 2.0)
        start = state.reference.offset_m if state.reference is not None else 0.0
        state.reference = LateralReference(alpha, tau, self._dt, bound_m=self.response_bound_m,
                                           initial_offset_m=start)
        state.leader_moved = False
        state.leader_still_s = 0.0
        state.trials.append({"time_s": (state.count - 1) * self._dt, "alpha": alpha, "tau_s": tau})

    def _response(self, obs: np.ndarray, state: _EnvState) -> tuple[float, float]:
        """The Eq. 5 part of the desired offset [m] and its rate [m/s]."""
        if self.params.style != "affected":
            return 0.0, 0.0
        present = obs[OBS.leader_present] > 0.5
        settled = bool(present and obs[OBS.leader_settled] > 0.5)
        if settled:
            speed = abs(float(obs[OBS.leader_lateral_speed_mps]))
            if speed > _MOVE_SPEED_MPS:
                state.leader_moved, state.leader_still_s = True, 0.0
            elif speed < _STILL_SPEED_MPS:
                state.leader_still_s += self._dt
            ref = state.reference
            back = abs(float(obs[OBS.leader_lateral_offset_m])) < _CENTRED_M
            if ref is None or (state.leader_moved and back
                               and state.leader_still_s >= ref.tau_s + _TRIAL_STILL_S):
                self._new_trial(state)
        ref = state.reference
        if ref is None:
            return 0.0, 0.0
        offset = ref.update(float(obs[OBS.leader_lateral_offset_m]) if present else None, settled)
        return offset, ref.lateral_speed_mps

    def _act(self, obs: np.ndarray, state: _EnvState) -> np.ndarray:
        cfg, p = self.scenario, self.params
        noise = state.noise.next()
        accel = self._acceleration(obs, state, noise)
        response, rate = self._response(obs, state)
        rate_change = (rate - state.response_rate_mps) / self._dt
        state.response_rate_mps = rate
        desired = p.lane_bias_m + p.wander_sd_m * noise[2] + response + rate * self._dt
        bound = self.desired_bound_m
        desired = min(max(desired, -bound), bound)
        steering = lateral_tracking_steering(
            float(obs[OBS.ego_lateral_offset_m]), float(obs[OBS.ego_heading_rad]),
            float(obs[OBS.ego_speed_mps]), desired, rate, rate_change,
            length_m=cfg.vehicle_length_m, gains=self._gains)
        u_accel = accel / cfg.accel_range_mps2
        u_steer = steering / cfg.steering_range_rad
        return np.array([min(max(u_accel, -1.0), 1.0), min(max(u_steer, -1.0), 1.0)], dtype=np.float32)

    def __repr__(self) -> str:
        p = self.params
        return f"HumanDriver(style={p.style!r}, alpha={p.alpha:g}, tau_s={p.tau_s:g})"
