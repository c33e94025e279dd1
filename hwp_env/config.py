"""Typed scenario configuration shared by both hwp scenarios.

:class:`ScenarioConfig` is a frozen dataclass with units in its field names. Its defaults
reproduce the paper's scenario (section 2.2: 3.75 m lanes, four following stages at 90,
100, 110 and 120 km/h, five in-lane leader offsets per stage, 50 Hz). ``gymnasium.make``
passes a plain ``config`` dict; :func:`make_config` turns it into a validated
``ScenarioConfig`` and rejects unknown keys with the closest valid name.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hwp_env.checks import check_known_keys, check_scalar
from hwp_env.errors import ConfigError
from hwp_env.units import PAPER_SPEED_BANDS_KMH

__all__ = ["ScenarioConfig", "make_config", "SAFE_BOUNDARY_MARGIN_M"]

#: The safe boundaries lie this far inside the ego lane's markings (paper Fig. 8) [m].
SAFE_BOUNDARY_MARGIN_M = 0.2

#: The allowed range of a case's hold at its offset (``offset_hold_s``, ``offset_holds_s``) [s].
OFFSET_HOLD_RANGE_S = (0.0, 60.0)

ACTION_MODES = ("control", "reference")
DIRECTIONS = ("left", "right")
#: highway-env observation types an env can return instead of the hwp vector (config key
#: ``observation``, as in highway-env: ``{"type": "Kinematics", ...}``).
HIGHWAY_ENV_OBSERVATIONS = ("Kinematics", "OccupancyGrid", "TimeToCollision")


def _check_range(name: str, value: Any, low: float, high: float, unit: str = "",
                 low_open: bool = False) -> None:
    check_scalar(value, name, min_val=low, max_val=high, include_boundaries="right" if low_open else "both",
                 unit=unit)


@dataclass(frozen=True)
class ScenarioConfig:
    """Configuration of ``hwp/FollowingDriving-v0`` and ``hwp/FreeDriving-v0``.

    Road and traffic:
        lanes_count: main lanes (2 to 4); the ego drives in the rightmost one.
        lane_width_m: lane width [m] (3.0 to 4.5; the paper uses 3.75).
        traffic_density_veh_per_km: adjacent-lane traffic density per lane [veh/km].
        traffic_speed_range_kmh: desired speeds of adjacent traffic [km/h], drawn
            uniformly per vehicle; each lane further left adds ``traffic_lane_speed_step_kmh``.
        traffic_lane_speed_step_kmh: extra desired speed per lane further left [km/h].
        traffic_window_behind_m / traffic_window_ahead_m: adjacent traffic is simulated in
            this window around the ego and replenished at its edges [m].

    Vehicles:
        ego_width_m, leader_width_m, vehicle_length_m: body sizes [m] (the paper's ego is 2.1 m wide).
        ego_initial_speed_kmh: ego speed at reset [km/h].

    Timing:
        simulation_frequency_hz: physics rate (the paper: 50 Hz, Ts = 0.02 s).
        policy_frequency_hz: action rate; must divide the simulation frequency.

    Actions:
        action_mode: ``"control"`` ([acceleration, steering]) or ``"reference"``
            ([acceleration, desired lateral offset in the lane]).
        accel_range_mps2: action 1.0 maps to this acceleration [m/s^2], -1.0 to its negative.
        steering_range_rad: action 1.0 maps to this front-wheel angle [rad].
        reference_range_m: in reference mode, action 1.0 maps to this lateral offset [m].

    Leader script (FollowingDriving):
        stage_speeds_kmh: leader speed of each stage [km/h].
        offset_magnitudes_m: the leader's in-lane offsets of each stage [m], in order (one
            *case* each; every stage repeats the same cases).
        first_offset_direction: ``"left"`` or ``"right"``; directions alternate (unless
            ``offset_signs`` gives them).
        offset_signs: each case's direction (+1 left, -1 right), one per offset; ``()``
            (the default) alternates from ``first_offset_direction``.
        offset_ramp_s: raised-cosine ramp out (and back) duration [s].
        offset_hold_s: hold at the offset [s].
        offset_holds_s: each case's hold [s], one per offset; ``()`` (the default) holds
            every offset ``offset_hold_s``.
        offset_pause_s: settling pause after each offset; the case window ends with it, so
            it must leave room for a follower reacting up to 2 s late [s].
        leader_entry_headway_s: the leader appears on the on-ramp this time headway
            (at its stage speed) ahead of the ego's front bumper [s].
        ramp_run_s: time on the acceleration lane before the merge starts [s].
        lane_change_s: duration of the merge and of the exit lane change [s].
        settle_s: time between the end of the merge and the first offset [s].
        exit_hold_s: time between the last case and the start of the exit [s].
        exit_run_s: time on the deceleration lane before the leader leaves the road [s].
        leaderless_s: leaderless stretch between stages [s].

    FreeDriving:
        duration_s: episode duration of FreeDriving [s].
        speed_limit_kmh: the posted limit (informational; reported in ``info``) [km/h].

    Observation:
        observation: ``None`` for the hwp vector (the default), or a highway-env
            observation config such as ``{"type": "Kinematics", "vehicles_count": 5}``
            (types :data:`HIGHWAY_ENV_OBSERVATIONS`; the other keys are the type's
            arguments). The env then mirrors the scene into highway-env road objects every
            step, which costs speed (``hwp bench env``). Read it back with
            :attr:`observation_config`.
    """

    lanes_count: int = 3
    lane_width_m: float = 3.75
    traffic_density_veh_per_km: float = 15.0
    traffic_speed_range_kmh: tuple[float, float] = (95.0, 120.0)
    traffic_lane_speed_step_kmh: float = 10.0
    traffic_window_behind_m: float = 250.0
    traffic_window_ahead_m: float = 400.0

    ego_width_m: float = 2.1
    leader_width_m: float = 1.9
    vehicle_length_m: float = 5.0
    ego_initial_speed_kmh: float = 90.0

    simulation_frequency_hz: int = 50
    policy_frequency_hz: int = 50

    action_mode: str = "control"
    accel_range_mps2: float = 5.0
    steering_range_rad: float = 0.05
    reference_range_m: float = 1.0

    stage_speeds_kmh: tuple[float, ...] = tuple(float(v) for v in PAPER_SPEED_BANDS_KMH)
    offset_magnitudes_m: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6)
    first_offset_direction: str = "left"
    offset_signs: tuple[int, ...] = ()
    offset_ramp_s: float = 2.0
    offset_hold_s: float = 3.0
    offset_holds_s: tuple[float, ...] = ()
    offset_pause_s: float = 5.0
    leader_entry_headway_s: float = 2.0
    ramp_run_s: float = 3.0
    lane_change_s: float = 4.0
    settle_s: float = 40.0
    exit_hold_s: float = 2.0
    exit_run_s: float = 3.0
    leaderless_s: float = 8.0

    duration_s: float = 180.0
    speed_limit_kmh: float = 120.0

    observation: str | None = None

    def __post_init__(self) -> None:
        # Normalise sequence fields to tuples of floats so the config stays hashable.
        for name in ("traffic_speed_range_kmh", "stage_speeds_kmh", "offset_magnitudes_m", "offset_holds_s",
                     "offset_signs"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__") or not all(
                    isinstance(v, numbers.Real) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{name} = {value!r} must be a sequence of numbers")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        for i, sign in enumerate(self.offset_signs):
            if sign not in (1.0, -1.0):
                raise ConfigError(f"offset_signs[{i}] = {sign:g} must be +1 (left) or -1 (right)")
        object.__setattr__(self, "offset_signs", tuple(int(v) for v in self.offset_signs))
        if self.observation is not None:
            # Kept as canonical JSON text: the config stays frozen, hashable and serialisable.
            value = json.loads(self.observation) if isinstance(self.observation, str) else self.observation
            if not isinstance(value, Mapping) or value.get("type") not in HIGHWAY_ENV_OBSERVATIONS:
                raise ConfigError(f"observation = {self.observation!r} must be None or a dict with 'type' one of "
                                  f"{HIGHWAY_ENV_OBSERVATIONS}, e.g. {{'type': 'Kinematics'}}")
            try:
                text = json.dumps(value, sort_keys=True)
            except (TypeError, ValueError):
                raise ConfigError(f"observation = {value!r} must hold only JSON values (numbers, strings, "
                                  "lists, dicts)") from None
            object.__setattr__(self, "observation", text)
        # numpy scalars become plain Python numbers, so the config stays JSON-serialisable.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(f.default, bool) or isinstance(value, bool):
                continue
            if isinstance(f.default, int) and isinstance(value, numbers.Integral):
                object.__setattr__(self, f.name, int(value))
            elif isinstance(f.default, float) and isinstance(value, numbers.Real):
                object.__setattr__(self, f.name, float(value))
        self._validate()

    def _validate(self) -> None:
        check_scalar(self.lanes_count, "lanes_count", min_val=2, max_val=4, integer=True)
        _check_range("lane_width_m", self.lane_width_m, 3.0, 4.5, "m")
        _check_range("traffic_density_veh_per_km", self.traffic_density_veh_per_km, 0.0, 60.0, "veh/km")
        speeds = self.traffic_speed_range_kmh
        if len(speeds) != 2 or not (30.0 <= speeds[0] <= speeds[1] <= 140.0):
            raise ConfigError(
                f"traffic_speed_range_kmh = {self.traffic_speed_range_kmh!r} must be (min, max) "
                "with 30 <= min <= max <= 140 km/h")
        _check_range("traffic_lane_speed_step_kmh", self.traffic_lane_speed_step_kmh, 0.0, 20.0, "km/h")
        _check_range("traffic_window_behind_m", self.traffic_window_behind_m, 50.0, 2000.0, "m")
        _check_range("traffic_window_ahead_m", self.traffic_window_ahead_m, 100.0, 2000.0, "m")
        _check_range("ego_width_m", self.ego_width_m, 1.0, 2.6, "m")
        _check_range("leader_width_m", self.leader_width_m, 1.0, 2.6, "m")
        _check_range("vehicle_length_m", self.vehicle_length_m, 2.0, 12.0, "m")
        _check_range("ego_initial_speed_kmh", self.ego_initial_speed_kmh, 0.0, 140.0, "km/h")
        for name in ("simulation_frequency_hz", "policy_frequency_hz"):
            value = getattr(self, name)
            check_scalar(value, name, min_val=1, max_val=1000, integer=True, unit="Hz")
        if self.simulation_frequency_hz % self.policy_frequency_hz:
            raise ConfigError(
                f"policy_frequency_hz = {self.policy_frequency_hz} must divide "
                f"simulation_frequency_hz = {self.simulation_frequency_hz}")
        if self.action_mode not in ACTION_MODES:
            raise ConfigError(f"action_mode = {self.action_mode!r} must be one of {ACTION_MODES}")
        _check_range("accel_range_mps2", self.accel_range_mps2, 0.0, 10.0, "m/s^2", low_open=True)
        _check_range("steering_range_rad", self.steering_range_rad, 0.0, 0.5, "rad", low_open=True)
        _check_range("reference_range_m", self.reference_range_m, 0.0, self.lane_width_m, "m", low_open=True)
        if not self.stage_speeds_kmh:
            raise ConfigError("stage_speeds_kmh = () must list at least one stage speed")
        for i, v in enumerate(self.stage_speeds_kmh):
            _check_range(f"stage_speeds_kmh[{i}]", v, 30.0, 140.0, "km/h")
        if not self.offset_magnitudes_m:
            raise ConfigError("offset_magnitudes_m = () must list at least one offset")
        max_offset = self.lane_width_m / 2.0 - self.leader_width_m / 2.0
        for i, m in enumerate(self.offset_magnitudes_m):
            _check_range(f"offset_magnitudes_m[{i}]", m, 0.0, max_offset, "m (the leader must stay in its lane)",
                         low_open=True)
        if self.first_offset_direction not in DIRECTIONS:
            raise ConfigError(
                f"first_offset_direction = {self.first_offset_direction!r} must be one of {DIRECTIONS}")
        n_offsets = len(self.offset_magnitudes_m)
        for name, fix in (("offset_signs", "() to alternate from first_offset_direction"),
                          ("offset_holds_s", "() to hold every offset offset_hold_s")):
            value = getattr(self, name)
            if value and len(value) != n_offsets:
                raise ConfigError(f"{name} = {value!r} has {len(value)} entries but offset_magnitudes_m has "
                                  f"{n_offsets}; give one per offset, or {fix}")
        _check_range("offset_ramp_s", self.offset_ramp_s, 0.2, 30.0, "s")
        _check_range("offset_hold_s", self.offset_hold_s, *OFFSET_HOLD_RANGE_S, "s")
        for i, hold in enumerate(self.offset_holds_s):
            _check_range(f"offset_holds_s[{i}]", hold, *OFFSET_HOLD_RANGE_S, "s")
        _check_range("offset_pause_s", self.offset_pause_s, 2.0, 60.0,
                     "s (the case window must cover a follower reacting up to 2 s late)")
        _check_range("leader_entry_headway_s", self.leader_entry_headway_s, 0.5, 10.0, "s")
        _check_range("ramp_run_s", self.ramp_run_s, 0.0, 60.0, "s")
        _check_range("lane_change_s", self.lane_change_s, 1.0, 20.0, "s")
        _check_range("settle_s", self.settle_s, 0.0, 300.0, "s")
        _check_range("exit_hold_s", self.exit_hold_s, 0.0, 60.0, "s")
        _check_range("exit_run_s", self.exit_run_s, 0.5, 60.0, "s")
        _check_range("leaderless_s", self.leaderless_s, 0.0, 300.0, "s")
        _check_range("duration_s", self.duration_s, 0.0, 7200.0, "s", low_open=True)
        _check_range("speed_limit_kmh", self.speed_limit_kmh, 30.0, 140.0, "km/h")

    # -- derived quantities -------------------------------------------------------------
    @property
    def case_signs(self) -> tuple[int, ...]:
        """Each case's direction (+1 left, -1 right): ``offset_signs``, or alternating from
        ``first_offset_direction``."""
        if self.offset_signs:
            return self.offset_signs
        first = 1 if self.first_offset_direction == "left" else -1
        return tuple(first * (-1) ** j for j in range(len(self.offset_magnitudes_m)))

    @property
    def case_holds_s(self) -> tuple[float, ...]:
        """Each case's hold at its offset [s]: ``offset_holds_s``, or ``offset_hold_s`` for all."""
        return self.offset_holds_s or (self.offset_hold_s,) * len(self.offset_magnitudes_m)

    @property
    def simulation_dt_s(self) -> float:
        """Physics time step [s]."""
        return 1.0 / self.simulation_frequency_hz

    @property
    def policy_dt_s(self) -> float:
        """Time between two actions [s]."""
        return 1.0 / self.policy_frequency_hz

    @property
    def frames_per_action(self) -> int:
        return self.simulation_frequency_hz // self.policy_frequency_hz

    @property
    def observation_config(self) -> dict[str, Any] | None:
        """The highway-env observation config as a dict (lists for sequences), or None."""
        return None if self.observation is None else json.loads(self.observation)

    def to_dict(self) -> dict[str, Any]:
        """The config as a JSON-serialisable dict (tuples become lists)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "observation":
                out[f.name] = self.observation_config
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


def make_config(config: ScenarioConfig | Mapping[str, Any] | None = None, **overrides: Any) -> ScenarioConfig:
    """Build a validated :class:`ScenarioConfig` from a config, a dict, or keyword overrides.

    Raises:
        ConfigError: for an unknown key (naming the closest valid key) or an invalid value.
    """
    if isinstance(config, ScenarioConfig):
        base: dict[str, Any] = config.to_dict()
    elif config is None:
        base = {}
    elif isinstance(config, Mapping):
        base = dict(config)
    else:
        raise ConfigError(f"config must be a ScenarioConfig or a dict, not {type(config).__name__}")
    base.update(overrides)
    check_known_keys(base, ScenarioConfig.field_names(), "scenario config key")
    try:
        return ScenarioConfig(**base)
    except TypeError as err:  # pragma: no cover - guarded by the key check above
        raise ConfigError(str(err)) from None
