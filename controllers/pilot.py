"""The highway pilot: personal IDM speed control plus leader-aware lane keeping (paper Fig. 7).

:class:`HighwayPilot` drives an hwp scenario from its observation alone and speaks
stable-baselines3's ``predict`` protocol (:class:`~controllers.policy.PerEnvPolicy`), so
the pilot, the human-driver models and RL agents go through one evaluation path. Speed:
the IDM with the driver's T_p at the leader's speed, mapped to the IDM T that realises it,
under a cruise cap. Lane keeping: Eq. 5 bounded inside the safe boundaries, tracked by
:func:`hwp_env.dynamics.lateral_tracking_steering`. On a batch of many copies (the batched
simulator) the same laws run over arrays, giving the same actions. Design: ``docs/pilot.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from controllers.algorithms import LateralBehaviour, PilotSpec
from controllers.idm import (
    HEADWAY_MODES,
    PILOT_DESIRED_SPEED_MPS,
    IDMParams,
    PersonalHeadway,
    idm_acceleration_array,
    idm_time_headway_array,
    idm_time_headway_for,
)
from controllers.lateral import LateralReference, safe_lateral_bound_m
from controllers.lateral_batch import LateralReferenceBatch
from controllers.policy import PerEnvPolicy
from hwp_env.dynamics import lateral_tracking_steering, lateral_tracking_steering_array
from hwp_env.units import KMH, PAPER_SPEED_BANDS_KMH
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.checks import check_scalar
from hwp_env.dynamics import MAX_SPEED_MPS
from hwp_env.errors import ConfigError
from hwp_env.observation import OBS

__all__ = ["HighwayPilot", "DEFAULT_TIME_HEADWAY_S", "DEFAULT_CRUISE_SPEED_MPS"]

#: Headway of an un-personalised pilot in every band [s].
DEFAULT_TIME_HEADWAY_S = {band: 1.8 for band in PAPER_SPEED_BANDS_KMH}
#: Cruise set speed on a free road [m/s] (130 km/h).
DEFAULT_CRUISE_SPEED_MPS = 130.0 * KMH
_CRUISE_GAIN_PER_S = 0.5
#: Bound of the lateral-acceleration feed-forward of the reference [m/s^2].
_MAX_FF_ACCEL_MPS2 = 1.0


#: From this many envs on, :meth:`HighwayPilot.predict` acts on the batch over arrays: one
#: numpy pass costs about four per-env Python passes (``docs/pilot.md``).
_ARRAY_MIN_ENVS = 4


@dataclass
class _EnvState:
    reference: LateralReference
    rate_mps: float = 0.0


@dataclass
class _ArrayState:
    reference: LateralReferenceBatch
    rate_mps: np.ndarray


class HighwayPilot(PerEnvPolicy):
    """Rule-based highway pilot with the ``predict`` protocol of stable-baselines3.

    Args:
        lateral: lane-keeping behaviour (Typical, Following or Opposite).
        time_headway_s: T_p per band speed [km/h -> s].
        scenario: the env's scenario config (lane width, ego size, action mode and scaling).
        headway_mode: ``"realised"`` (default) or ``"literal"`` (the paper's T = T_p).
        idm_params: IDM parameters; ``time_headway_s`` is replaced per step.
        cruise_speed_mps: free-road set speed [m/s].
        tracking_margin_m: the reference stays this far inside the safe bound [m].
        name: a label for reports.
    """

    _array_min_envs = _ARRAY_MIN_ENVS

    def __init__(
        self,
        lateral: LateralBehaviour | None = None,
        time_headway_s: Mapping[int, float] | None = None,
        scenario: ScenarioConfig | Mapping | None = None,
        *,
        headway_mode: str = "realised",
        idm_params: IDMParams | None = None,
        cruise_speed_mps: float = DEFAULT_CRUISE_SPEED_MPS,
        tracking_margin_m: float = 0.05,
        name: str = "pilot",
    ) -> None:
        if headway_mode not in HEADWAY_MODES:
            raise ConfigError(f"headway_mode = {headway_mode!r} must be one of {HEADWAY_MODES}")
        check_scalar(cruise_speed_mps, "cruise_speed_mps", min_val=0.0, max_val=MAX_SPEED_MPS,
                     include_boundaries="right", unit="m/s")
        self.lateral = lateral if lateral is not None else LateralBehaviour.typical()
        self.headway = PersonalHeadway.from_kph(time_headway_s or DEFAULT_TIME_HEADWAY_S)
        self.scenario = make_config(scenario)
        self.headway_mode = headway_mode
        self.idm_params = idm_params or IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS)
        if cruise_speed_mps >= self.idm_params.desired_speed_mps:
            raise ConfigError(
                f"cruise_speed_mps = {cruise_speed_mps:.3g} must be below the IDM desired speed "
                f"{self.idm_params.desired_speed_mps:.3g} m/s")
        self.cruise_speed_mps = cruise_speed_mps
        self.name = name
        cfg = self.scenario
        fastest_kmh = max(cfg.stage_speeds_kmh)  # the config holds at least one stage
        if self.idm_params.desired_speed_mps <= fastest_kmh * KMH:
            raise ConfigError(
                f"idm_params.desired_speed_mps = {self.idm_params.desired_speed_mps:.3g} m/s must exceed the "
                f"scenario's fastest stage, {fastest_kmh * KMH:.3g} m/s ({fastest_kmh:g} km/h): no IDM "
                "equilibrium exists behind that leader")
        safe = safe_lateral_bound_m(cfg.lane_width_m, cfg.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
        check_scalar(tracking_margin_m, "tracking_margin_m", min_val=0.0, max_val=safe, include_boundaries="left",
                     unit="m")
        self.bound_m = safe - tracking_margin_m
        self._dt = cfg.policy_dt_s
        self._target_lane_half_width = 0.5 * cfg.lane_width_m
        self._states: list[_EnvState] = []
        p = self.idm_params
        self._idm_fixed = (p.max_accel_mps2, p.comfort_decel_mps2, p.accel_exponent,
                           p.jam_distance_m, p.jam_distance_nonlinear_m)

    # -- construction helpers -----------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: PilotSpec, scenario: ScenarioConfig | Mapping | None = None,
                  **kwargs) -> HighwayPilot:
        """The pilot of one compared algorithm (``comparison_algorithms(profile)[name]``)."""
        kwargs.setdefault("name", spec.name)
        return cls(spec.lateral, spec.time_headway_s, scenario, **kwargs)

    def _new_state(self) -> _EnvState:
        return _EnvState(self.lateral.make_reference(self._dt, bound_m=self.bound_m))

    def _new_array_state(self, n: int) -> _ArrayState:
        return _ArrayState(self.lateral.make_reference(self._dt, bound_m=self.bound_m, n=n), np.zeros(n))

    def _reset_array_rows(self, state: _ArrayState, rows: np.ndarray) -> None:
        state.reference.reset(rows)
        state.rate_mps[rows] = 0.0

    @property
    def lateral_reference_m(self) -> tuple[float, ...]:
        """The desired lateral offset of the last :meth:`predict`, one per env [m]."""
        if self._array_state is not None:
            return tuple(float(y) for y in self._array_state.reference.offset_m)
        return tuple(state.reference.offset_m for state in self._states)

    # -- control -------------------------------------------------------------------------
    def idm_time_headway(self, leader_speed_mps: float) -> float:
        """The IDM ``T`` used behind a leader at ``leader_speed_mps`` [s]."""
        t_p = float(self.headway.at(leader_speed_mps))
        if self.headway_mode == "literal":
            return t_p
        return idm_time_headway_for(t_p, leader_speed_mps, self.idm_params, mode="realised")

    def acceleration(self, obs: np.ndarray) -> float:
        """Longitudinal acceleration command [m/s^2] for one observation."""
        v = float(obs[OBS.ego_speed_mps])
        targeted = obs[OBS.leader_present] > 0.5 and \
            abs(float(obs[OBS.leader_lane_position_m])) < self._target_lane_half_width
        p = self.idm_params
        if targeted:
            v_leader = max(v + float(obs[OBS.leader_relative_speed_mps]), 0.0)
            headway = self.idm_time_headway(max(v_leader, 0.1))
            gap = float(obs[OBS.leader_gap_m])
            approach = -float(obs[OBS.leader_relative_speed_mps])
        else:
            headway = self.idm_time_headway(max(v, 0.1))
            gap, approach = math.inf, 0.0
        a_idm = float(idm_acceleration_array(v, gap, approach, p.desired_speed_mps, headway,
                                             *self._idm_fixed))
        a_cruise = min(max(_CRUISE_GAIN_PER_S * (self.cruise_speed_mps - v), -p.comfort_decel_mps2),
                       p.max_accel_mps2)
        return min(a_idm, a_cruise)

    def accelerations(self, batch: np.ndarray) -> np.ndarray:
        """:meth:`acceleration` of every row of ``(n, n_obs)`` observations, over arrays [m/s^2]."""
        column = lambda field: batch[:, field].astype(float)  # noqa: E731 - the float() of the scalar law
        v = column(OBS.ego_speed_mps)
        relative = column(OBS.leader_relative_speed_mps)
        targeted = (batch[:, OBS.leader_present] > 0.5) & \
            (np.abs(column(OBS.leader_lane_position_m)) < self._target_lane_half_width)
        stage_speed = np.where(targeted, np.maximum(np.maximum(v + relative, 0.0), 0.1), np.maximum(v, 0.1))
        headway = self.headway.at(stage_speed)
        if self.headway_mode != "literal":
            headway = idm_time_headway_array(headway, stage_speed, self.idm_params)
        gap = np.where(targeted, column(OBS.leader_gap_m), math.inf)
        approach = np.where(targeted, -relative, 0.0)
        p = self.idm_params
        a_idm = idm_acceleration_array(v, gap, approach, p.desired_speed_mps, headway, *self._idm_fixed)
        a_cruise = np.minimum(np.maximum(_CRUISE_GAIN_PER_S * (self.cruise_speed_mps - v), -p.comfort_decel_mps2),
                              p.max_accel_mps2)
        return np.minimum(a_idm, a_cruise)

    def _act_arrays(self, batch: np.ndarray, state: _ArrayState) -> np.ndarray:
        """:meth:`_act` for every row at once (the batched simulator's copies)."""
        cfg = self.scenario
        present = batch[:, OBS.leader_present] > 0.5
        settled = present & (batch[:, OBS.leader_settled] > 0.5)
        leader = np.where(present, batch[:, OBS.leader_lateral_offset_m].astype(float), np.nan)
        y_ref = state.reference.update(leader, settled)
        rate = state.reference.lateral_speed_mps
        rate_change = np.minimum(np.maximum((rate - state.rate_mps) / self._dt, -_MAX_FF_ACCEL_MPS2),
                                 _MAX_FF_ACCEL_MPS2)
        state.rate_mps = rate.copy()
        accel = self.accelerations(batch) / cfg.accel_range_mps2
        if cfg.action_mode == "reference":
            lateral = y_ref / cfg.reference_range_m
        else:
            steering = lateral_tracking_steering_array(
                batch[:, OBS.ego_lateral_offset_m].astype(float), batch[:, OBS.ego_heading_rad].astype(float),
                batch[:, OBS.ego_speed_mps].astype(float), y_ref + rate * self._dt, rate, rate_change,
                length_m=cfg.vehicle_length_m)
            lateral = steering / cfg.steering_range_rad
        actions = np.empty((batch.shape[0], 2), dtype=np.float32)
        actions[:, 0] = np.minimum(np.maximum(accel, -1.0), 1.0)
        actions[:, 1] = np.minimum(np.maximum(lateral, -1.0), 1.0)
        return actions

    def _act(self, obs: np.ndarray, state: _EnvState) -> np.ndarray:
        cfg = self.scenario
        present = obs[OBS.leader_present] > 0.5
        settled = bool(present and obs[OBS.leader_settled] > 0.5)
        y_ref = state.reference.update(float(obs[OBS.leader_lateral_offset_m]) if present else None,
                                       settled)
        rate = state.reference.lateral_speed_mps
        # The reference's lateral acceleration as feed-forward, limited: the reference has
        # kinks (start of a return to the centre, reaching the bound) whose one-sample
        # derivative would otherwise be a lateral-acceleration spike.
        rate_change = min(max((rate - state.rate_mps) / self._dt, -_MAX_FF_ACCEL_MPS2), _MAX_FF_ACCEL_MPS2)
        state.rate_mps = rate
        accel = self.acceleration(obs) / cfg.accel_range_mps2
        if cfg.action_mode == "reference":
            lateral = y_ref / cfg.reference_range_m
        else:
            steering = lateral_tracking_steering(
                float(obs[OBS.ego_lateral_offset_m]), float(obs[OBS.ego_heading_rad]),
                float(obs[OBS.ego_speed_mps]), y_ref + rate * self._dt, rate, rate_change,
                length_m=cfg.vehicle_length_m)
            lateral = steering / cfg.steering_range_rad
        return np.array([min(max(accel, -1.0), 1.0), min(max(lateral, -1.0), 1.0)], dtype=np.float32)

    def __repr__(self) -> str:
        return (f"HighwayPilot(name={self.name!r}, lateral={self.lateral}, "
                f"headway_mode={self.headway_mode!r})")
