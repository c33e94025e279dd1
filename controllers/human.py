"""Stochastic human drivers for the hwp scenarios (the manual-driving experiment, simulated).

:class:`HumanDriverBase` is what every simulated human shares: it drives from the
observation alone with stable-baselines3's ``predict`` protocol, like
:class:`controllers.pilot.HighwayPilot`, with the pilot's building blocks. Longitudinally
the IDM with the driver's T_p plus the Human Driver Model's imperfections (reaction time
with anticipation, gap and relative-speed estimation errors as OU processes); laterally a
personal lane centre and an OU wander, tracked with the human steering gains.
:class:`HumanDriver` adds the paper-analog response, Eq. 5 for affected drivers with
trial-to-trial variation; the models that are not Eq. 5 are in
:mod:`controllers.lateral_models`. :class:`HumanDriverParams` holds what makes a driver
human. All draws come from the ``random_state`` generator (one child per env of a batch).
Every choice and its source: ``docs/human-driver-model.md``.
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
from controllers.lateral import ALPHA_RANGE, TAU_RANGE_S, LateralReference, safe_lateral_bound_m
from controllers.profiles import MAX_TIME_HEADWAY_S, STYLES, FrozenMapping
from controllers.policy import PerEnvPolicy
from hwp_env.dynamics import LateralTrackingGains, lateral_tracking_steering
from hwp_env.units import KMH
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.checks import check_known_keys, check_scalar
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS

__all__ = [
    "HumanDriverParams",
    "HumanState",
    "HumanDriverBase",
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
    return check_scalar(value, name, min_val=low, max_val=high, include_boundaries="right" if low_open else "both",
                        unit=unit)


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
            _real("alpha", self.alpha, 0.0, ALPHA_RANGE[1], "for an affected driver", low_open=True)
            _real("tau_s", self.tau_s, *TAU_RANGE_S, "s")
        elif self.alpha != 0.0 or self.tau_s != 0.0:
            raise ConfigError(f"an unaffected driver has alpha = tau_s = 0, got alpha = {self.alpha!r}, "
                              f"tau_s = {self.tau_s!r}; set style='affected' or zero them")
        ranges = {
            "alpha": (0.0, ALPHA_RANGE[1], "", False),
            "tau_s": (*TAU_RANGE_S, "s", False),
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
        check_known_keys(data, [f.name for f in fields(cls)], "human-driver parameter")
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
class HumanState:
    """Per-env episode state shared by every human-driver model.

    Attributes:
        noise: The four OU processes (gap error, relative-speed error, wander, cruise).
        rng: The model's own generator (eq5: the per-trial draws).
        history: Ring buffer of what the driver saw, for the HDM reaction time.
        count: Samples seen so far.
        response_rate_mps: Rate of the leader response of the last sample [m/s].
    """

    noise: _NoiseBlocks
    rng: np.random.Generator
    history: list[tuple[float, ...]]
    count: int = 0
    response_rate_mps: float = 0.0


@dataclass
class _Eq5State(HumanState):
    reference: LateralReference | None = None
    leader_moved: bool = False
    leader_still_s: float = 0.0
    trials: list[dict[str, float]] = field(default_factory=list)


class HumanDriverBase(PerEnvPolicy):
    """What every simulated human driver shares; subclasses add a lateral model.

    Longitudinally the IDM with the driver's T_p and the Human Driver Model's
    imperfections (reaction time with anticipation, gap and relative-speed errors);
    laterally the driver's own path, ``lane_bias_m`` plus an OU wander of SD
    ``wander_sd_m``, and :meth:`_track` to follow a desired offset with the human steering
    gains. A subclass implements :meth:`_steering` (front-wheel angle of one sample) and,
    if it needs more per-env state, :meth:`_make_state`.

    Args:
        params: The driver's true longitudinal and lane-keeping parameters.
        scenario: The env's scenario config (lane width, ego size, rates, action scaling);
            only ``action_mode="control"`` is supported: a human steers.
        random_state: Generator all of the driver's randomness comes from.

    Raises:
        ConfigError: Bad arguments, or the scenario is not in control mode.
    """

    #: Name of the lateral model (``--human-model``).
    model_name = "base"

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
            raise ConfigError(f"{type(self).__name__} steers: use action_mode='control', not {cfg.action_mode!r}")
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
        self._states: list[HumanState] = []

    # -- state -----------------------------------------------------------------------------
    def _make_state(self, **common: Any) -> HumanState:
        """The per-env state; override to return a subclass of :class:`HumanState`."""
        return HumanState(**common)

    def _new_state(self) -> HumanState:
        p = self.params
        noise_rng, model_rng = (np.random.default_rng(s) for s in self.random_state.integers(0, 2**63, size=2))
        noise = _NoiseBlocks((p.perception_correlation_s, p.perception_correlation_s,
                              p.wander_correlation_s, p.cruise_speed_correlation_s), self._dt, noise_rng)
        return self._make_state(noise=noise, rng=model_rng, history=[()] * (self._delay + 1))

    def reset(self) -> None:
        """Forget all per-episode state; the random stream continues (a new episode differs)."""
        self._states = []

    def trial_log(self, env_index: int = 0) -> list[dict[str, float]]:
        """Per-trial draws of the current episode of one env (Eq. 5 only; empty otherwise).

        Each entry: ``time_s`` (episode time of the draw), ``alpha`` and ``tau_s``.
        """
        if env_index >= len(self._states):
            return []
        return list(getattr(self._states[env_index], "trials", ()))

    # -- longitudinal ------------------------------------------------------------------------
    def _acceleration(self, obs: np.ndarray, state: HumanState, noise: tuple[float, ...]) -> float:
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
    def _path_offset(self, noise: tuple[float, ...]) -> float:
        """The offset the driver keeps without a leader response: own lane centre plus wander [m]."""
        p = self.params
        return p.lane_bias_m + p.wander_sd_m * noise[2]

    def _track(self, obs: np.ndarray, state: HumanState, path_m: float, response_m: float,
               rate_mps: float) -> float:
        """Front-wheel angle [rad] tracking ``path + response`` with the response rate as feed-forward."""
        rate_change = (rate_mps - state.response_rate_mps) / self._dt
        state.response_rate_mps = rate_mps
        desired = path_m + response_m + rate_mps * self._dt
        bound = self.desired_bound_m
        desired = min(max(desired, -bound), bound)
        return lateral_tracking_steering(
            float(obs[OBS.ego_lateral_offset_m]), float(obs[OBS.ego_heading_rad]),
            float(obs[OBS.ego_speed_mps]), desired, rate_mps, rate_change,
            length_m=self.scenario.vehicle_length_m, gains=self._gains)

    def _steering(self, obs: np.ndarray, state: HumanState, noise: tuple[float, ...], step: int) -> float:
        """Front-wheel angle [rad] of sample ``step`` (0 at the episode's first observation)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _act(self, obs: np.ndarray, state: HumanState) -> np.ndarray:
        cfg = self.scenario
        step = state.count
        noise = state.noise.next()
        accel = self._acceleration(obs, state, noise)
        steering = self._steering(obs, state, noise, step)
        u_accel = accel / cfg.accel_range_mps2
        u_steer = steering / cfg.steering_range_rad
        return np.array([min(max(u_accel, -1.0), 1.0), min(max(u_steer, -1.0), 1.0)], dtype=np.float32)


class HumanDriver(HumanDriverBase):
    """The paper-analog driver: Eq. 5 response (affected drivers) with trial-to-trial variation.

    The ``predict`` protocol of stable-baselines3; longitudinal model and lane keeping as
    in :class:`HumanDriverBase`. An affected driver's desired offset adds the Eq. 5
    response to the leader (computed by :class:`controllers.lateral.LateralReference`,
    the pilot's own model), with a new gain and delay drawn per leader manoeuvre.

    Args:
        params: The driver's true parameters.
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from.

    Raises:
        ConfigError: Bad arguments, or the scenario is not in control mode.
    """

    model_name = "eq5"

    def _make_state(self, **common: Any) -> _Eq5State:
        return _Eq5State(**common)

    def _new_trial(self, state: _Eq5State) -> None:
        p = self.params
        z_alpha, z_tau = state.rng.standard_normal(2)
        alpha = min(max(p.alpha * (1.0 + p.alpha_case_cv * z_alpha), 0.0), ALPHA_RANGE[1])
        tau = min(max(p.tau_s + p.tau_case_sd_s * z_tau, TAU_RANGE_S[0]), TAU_RANGE_S[1])
        start = state.reference.offset_m if state.reference is not None else 0.0
        state.reference = LateralReference(alpha, tau, self._dt, bound_m=self.response_bound_m,
                                           initial_offset_m=start)
        state.leader_moved = False
        state.leader_still_s = 0.0
        state.trials.append({"time_s": (state.count - 1) * self._dt, "alpha": alpha, "tau_s": tau})

    def _response(self, obs: np.ndarray, state: _Eq5State) -> tuple[float, float]:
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

    def _steering(self, obs: np.ndarray, state: _Eq5State, noise: tuple[float, ...], step: int) -> float:
        response, rate = self._response(obs, state)
        return self._track(obs, state, self._path_offset(noise), response, rate)

    def __repr__(self) -> str:
        p = self.params
        return f"HumanDriver(style={p.style!r}, alpha={p.alpha:g}, tau_s={p.tau_s:g})"
