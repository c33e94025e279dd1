"""Human lateral models that are not Eq. 5: two-point steering, intermittent and nonlinear response.

Each is a :class:`controllers.human.HumanDriverBase` subclass: it shares the longitudinal
Human Driver Model and the lane keeping (own lane centre plus wander) of the paper-analog
:class:`controllers.human.HumanDriver` and differs only in how it steers and responds to
the leader's lateral motion:

* :class:`TwoPointDriver`: two-point visual steering (Salvucci and Gray 2004) with the
  leader as the far point (Salvucci 2006); a response emerges from gains and delay.
* :class:`IntermittentDriver`: corrects towards the leader only while the gaze is on the
  ``front`` AOI.
* :class:`NonlinearDriver`: dead band, saturation, left/right asymmetry.

:data:`LATERAL_MODELS` maps each name to its parameter and driver classes. Equations,
distributions and sources: ``docs/human-driver-model.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from controllers.human import HumanDriverBase, HumanDriverParams, HumanState
from hwp_env.checks import check_known_keys, check_scalar
from hwp_env.config import ScenarioConfig
from hwp_env.errors import ConfigError
from hwp_env.logs import GAZE_AOIS
from hwp_env.observation import OBS

__all__ = [
    "HUMAN_MODELS",
    "TWO_POINT_GAIN_SCALE",
    "TwoPointParams",
    "IntermittentParams",
    "NonlinearParams",
    "TwoPointDriver",
    "IntermittentDriver",
    "NonlinearDriver",
    "LATERAL_MODELS",
    "lateral_params_from_dict",
]

#: Every human lateral model by name: the paper's Eq. 5 first, then the models of this module.
HUMAN_MODELS: tuple[str, ...] = ("eq5", "two-point", "intermittent", "nonlinear")

#: Front-wheel angle per unit of Salvucci's steering angle: Salvucci's gains (16, 4, 3)
#: times this scale are the defaults of :class:`TwoPointParams`. 1/16 would be a 16:1
#: steering ratio; a further factor 4 keeps the loop stable with a perception delay of up
#: to 0.3 s at 130 km/h on this project's kinematic bicycle (docs/human-driver-model.md).
TWO_POINT_GAIN_SCALE = 1.0 / 64.0

_FRONT = GAZE_AOIS.index("front")


def _check_fields(obj: Any, ranges: Mapping[str, tuple[float, float, str, bool]]) -> None:
    """Validate and store every field of a frozen dataclass: ``name -> (low, high, unit, low_open)``."""
    for name, (low, high, unit, low_open) in ranges.items():
        value = check_scalar(getattr(obj, name), name, min_val=low, max_val=high,
                             include_boundaries="right" if low_open else "both", unit=unit)
        object.__setattr__(obj, name, value)


class _LateralParams:
    """Shared ``to_dict``/``from_dict`` of the lateral parameter classes."""

    model: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict, with the model name under ``"model"``."""
        return {"model": self.model, **{f.name: getattr(self, f.name) for f in fields(self)}}  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Any:
        """Inverse of :meth:`to_dict`; unknown keys or another model name are an error."""
        values = dict(data)
        model = values.pop("model", cls.model)
        if model != cls.model:
            raise ConfigError(f"model = {model!r}: these are {cls.model!r} parameters")
        check_known_keys(values, [f.name for f in fields(cls)], f"{cls.model} parameter")  # type: ignore[arg-type]
        return cls(**values)

    @property
    def responds(self) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def nominal_alpha_tau(self) -> tuple[float, float]:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class TwoPointParams(_LateralParams):
    """Two-point visual steering (Salvucci and Gray 2004; car following: Salvucci 2006).

    The steering rate law ``d(delta) = k_far d(theta_far) + k_near d(theta_near) +
    k_I theta_near dt`` on the visual angles (relative to the heading) of a near point on
    the driver's path and of a far point: the path ``far_preview_s`` ahead, blended with
    the leader by ``leader_weight`` once the leader has settled in the ego lane. Both
    angles are perceived ``perception_delay_s`` late.

    Attributes:
        leader_weight: Share of the leader in the far point [-], [0, 1]; 0 = the road
            ahead only (the driver does not respond to the leader).
        perception_delay_s: Delay of the perceived visual angles [s], [0, 0.5].
        near_distance_m: Distance of the near point ahead [m], [2, 30].
        far_preview_s: Time headway of the far point of the road [s], (0, 5].
        k_far: Far-point gain [rad front wheel / rad], (0, 2].
        k_near: Near-point gain [rad / rad], [0, 2].
        k_integral_per_s: Integral gain on the near-point angle [1/s], [0, 2].
        leader_blend_in_s: The leader's weight ramps in over this time once it has settled
            in the ego lane [s], (0, 20] (no steering jump when the far point changes).
        leader_blend_out_s: ... and out over this time when it starts to leave [s], (0, 20].
    """

    leader_weight: float = 0.0
    perception_delay_s: float = 0.2
    near_distance_m: float = 9.0
    far_preview_s: float = 0.9
    k_far: float = 16.0 * TWO_POINT_GAIN_SCALE
    k_near: float = 4.0 * TWO_POINT_GAIN_SCALE
    k_integral_per_s: float = 3.0 * TWO_POINT_GAIN_SCALE
    leader_blend_in_s: float = 2.0
    leader_blend_out_s: float = 0.5

    model: ClassVar[str] = "two-point"

    def __post_init__(self) -> None:
        _check_fields(self, {
            "leader_weight": (0.0, 1.0, "", False),
            "perception_delay_s": (0.0, 0.5, "s", False),
            "near_distance_m": (2.0, 30.0, "m", False),
            "far_preview_s": (0.0, 5.0, "s", True),
            "k_far": (0.0, 2.0, "rad/rad", True),
            "k_near": (0.0, 2.0, "rad/rad", False),
            "k_integral_per_s": (0.0, 2.0, "1/s", False),
            "leader_blend_in_s": (0.0, 20.0, "s", True),
            "leader_blend_out_s": (0.0, 20.0, "s", True),
        })

    @property
    def responds(self) -> bool:
        """Whether the leader enters the far point at all."""
        return self.leader_weight > 0.0

    @property
    def nominal_alpha_tau(self) -> tuple[float, float]:
        """``(leader_weight, perception_delay_s)``: labels for a profile, not Eq. 5 values."""
        return self.leader_weight, self.perception_delay_s


@dataclass(frozen=True)
class IntermittentParams(_LateralParams):
    """Gaze-contingent, intermittent response to the leader.

    The intended response offset is set to ``gain`` times the leader's offset, seen
    ``delay_s`` earlier, only from samples at which the gaze was on the ``front`` AOI (the
    leader); between front glances it is held. The executed response follows the
    intended offset through a critically damped second-order lag of ``time_constant_s``.

    Attributes:
        gain: Response per metre of leader offset [-], [0, 1]; 0 = no response.
        delay_s: From the front glance to the start of the correction [s], [0, 2].
        time_constant_s: Time constant of the executed correction [s], [0.1, 5].
    """

    gain: float = 0.0
    delay_s: float = 0.3
    time_constant_s: float = 0.6

    model: ClassVar[str] = "intermittent"

    def __post_init__(self) -> None:
        _check_fields(self, {
            "gain": (0.0, 1.0, "", False),
            "delay_s": (0.0, 2.0, "s", False),
            "time_constant_s": (0.1, 5.0, "s", False),
        })

    @property
    def responds(self) -> bool:
        """Whether the driver corrects towards the leader at all."""
        return self.gain > 0.0

    @property
    def nominal_alpha_tau(self) -> tuple[float, float]:
        """``(gain, delay_s)``: labels for a profile, not Eq. 5 values."""
        return self.gain, self.delay_s


@dataclass(frozen=True)
class NonlinearParams(_LateralParams):
    """Nonlinear response to the leader's offset: dead band, saturation, left/right asymmetry.

    The intended response to a leader offset ``u`` (seen ``delay_s`` earlier, + left) is
    ``min(gain_left (u - b), s)`` for ``u > b``, ``max(gain_right (u + b), -s)`` for
    ``u < -b`` and 0 inside the dead band ``|u| <= b``, ``b = dead_band_m``,
    ``s = saturation_m``; the executed response follows it through a critically damped
    second-order lag of ``time_constant_s``.

    Attributes:
        gain_left: Gain for leader offsets to the left [-], [0, 1].
        gain_right: Gain for leader offsets to the right [-], [0, 1].
        dead_band_m: Leader offsets up to this size are ignored [m], [0, 1].
        saturation_m: Largest response [m], (0, 1].
        delay_s: Response delay [s], [0, 2].
        time_constant_s: Time constant of the executed response [s], [0.1, 5].
    """

    gain_left: float = 0.0
    gain_right: float = 0.0
    dead_band_m: float = 0.2
    saturation_m: float = 0.3
    delay_s: float = 0.4
    time_constant_s: float = 0.6

    model: ClassVar[str] = "nonlinear"

    def __post_init__(self) -> None:
        _check_fields(self, {
            "gain_left": (0.0, 1.0, "", False),
            "gain_right": (0.0, 1.0, "", False),
            "dead_band_m": (0.0, 1.0, "m", False),
            "saturation_m": (0.0, 1.0, "m", True),
            "delay_s": (0.0, 2.0, "s", False),
            "time_constant_s": (0.1, 5.0, "s", False),
        })

    @property
    def responds(self) -> bool:
        """Whether any leader offset beyond the dead band moves the driver."""
        return max(self.gain_left, self.gain_right) > 0.0

    @property
    def nominal_alpha_tau(self) -> tuple[float, float]:
        """``(mean of the two gains, delay_s)``: labels for a profile, not Eq. 5 values."""
        return 0.5 * (self.gain_left + self.gain_right), self.delay_s

    def intended_offset_m(self, leader_offset_m: float) -> float:
        """The static response map: dead band, side gain, saturation [m]."""
        u, band = leader_offset_m, self.dead_band_m
        if u > band:
            return min(self.gain_left * (u - band), self.saturation_m)
        if u < -band:
            return max(self.gain_right * (u + band), -self.saturation_m)
        return 0.0


# -- drivers ---------------------------------------------------------------------------------


def _check_longitudinal_params(params: HumanDriverParams, model: str) -> None:
    if params.style != "unaffected":
        raise ConfigError(f"the {model} model has its own leader response: pass HumanDriverParams with "
                          f"style='unaffected' (alpha = tau_s = 0), got style={params.style!r}")


class _DelayLine:
    """Fixed delay of ``n`` samples; before ``n`` samples exist it returns the first one."""

    __slots__ = ("_buffer", "_n", "_count")

    def __init__(self, n: int) -> None:
        self._buffer: list[Any] = [None] * (n + 1)
        self._n = n
        self._count = 0

    def push(self, value: Any) -> Any:
        size = self._n + 1
        self._buffer[self._count % size] = value
        delayed = self._count - self._n
        self._count += 1
        return self._buffer[delayed % size] if delayed >= 0 else self._buffer[0]


@dataclass
class _TwoPointState(HumanState):
    delay: _DelayLine | None = None
    steering_rad: float = 0.0
    seen: tuple[float, float] | None = None
    blend: float = 0.0


class TwoPointDriver(HumanDriverBase):
    """A human driver steering by Salvucci and Gray's two-point law (leader as far point).

    Per sample: the visual angles, relative to the heading, of the near point (on the
    driver's path, ``near_distance_m`` ahead) and of the far point (the path
    ``far_preview_s`` ahead, blended with the leader's rear by the leader weight once the
    leader has settled in the ego lane), each ``atan2(lateral distance, distance) - psi``,
    go through the perception delay; then ``delta += k_far d(theta_far) + k_near
    d(theta_near) + k_I theta_near dt``, clipped to the steering range (no wind-up).

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``: the Eq. 5
            response is off).
        lateral: The two-point parameters.
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from.

    Raises:
        ConfigError: Bad arguments.
    """

    model_name = "two-point"

    def __init__(self, params: HumanDriverParams, lateral: TwoPointParams,
                 scenario: ScenarioConfig | Mapping | None = None, *, random_state: np.random.Generator) -> None:
        super().__init__(params, scenario, random_state=random_state)
        if not isinstance(lateral, TwoPointParams):
            raise ConfigError(f"lateral must be TwoPointParams, got {type(lateral).__name__}")
        _check_longitudinal_params(params, self.model_name)
        self.lateral = lateral
        self._perception_delay = int(round(lateral.perception_delay_s / self._dt))
        self._steer_max = self.scenario.steering_range_rad

    def _make_state(self, **common: Any) -> _TwoPointState:
        return _TwoPointState(**common, delay=_DelayLine(self._perception_delay))

    def _steering(self, obs: np.ndarray, state: _TwoPointState, noise: tuple[float, ...], step: int) -> float:
        lat, dt = self.lateral, self._dt
        y = float(obs[OBS.ego_lateral_offset_m])
        psi = float(obs[OBS.ego_heading_rad])
        v = max(float(obs[OBS.ego_speed_mps]), 1.0)
        bound = self.desired_bound_m
        path = min(max(self._path_offset(noise), -bound), bound)
        theta_near = math.atan2(path - y, lat.near_distance_m) - psi
        theta_far = math.atan2(path - y, max(v * lat.far_preview_s, lat.near_distance_m)) - psi
        settled = bool(obs[OBS.leader_present] > 0.5 and obs[OBS.leader_settled] > 0.5)
        if settled:
            state.blend = min(state.blend + dt / lat.leader_blend_in_s, 1.0)
        else:
            state.blend = max(state.blend - dt / lat.leader_blend_out_s, 0.0)
        weight = lat.leader_weight * state.blend
        if weight > 0.0:
            # The leader's rear seen from the ego's centre (the driver's eye, to the metre).
            distance = max(float(obs[OBS.leader_gap_m]) + 0.5 * self.scenario.vehicle_length_m,
                           lat.near_distance_m)
            theta_leader = math.atan2(float(obs[OBS.leader_lane_position_m]) - y, distance) - psi
            theta_far = weight * theta_leader + (1.0 - weight) * theta_far
        assert state.delay is not None
        near, far = state.delay.push((theta_near, theta_far))
        if state.seen is not None:
            prev_near, prev_far = state.seen
            delta = (state.steering_rad + lat.k_far * (far - prev_far) + lat.k_near * (near - prev_near)
                     + lat.k_integral_per_s * near * dt)
            state.steering_rad = min(max(delta, -self._steer_max), self._steer_max)
        state.seen = (near, far)
        return state.steering_rad

    def __repr__(self) -> str:
        lat = self.lateral
        return f"TwoPointDriver(leader_weight={lat.leader_weight:g}, perception_delay_s={lat.perception_delay_s:g})"


@dataclass
class _ResponseState(HumanState):
    delay: _DelayLine | None = None
    intended_m: float = 0.0
    response_m: float = 0.0
    response_speed_mps: float = 0.0


class _FilteredResponseDriver(HumanDriverBase):
    """A leader response built from delayed samples and executed by a critically damped lag.

    Subclasses define :meth:`_intended` (the intended response from one delayed sample
    and the previous intention). The executed response ``x`` obeys ``x'' = (u - x) / T^2
    - 2 x' / T`` (semi-implicit Euler), so it is smooth even where the intention jumps;
    without a settled leader the intention is 0 (back to the driver's own path).
    """

    lateral: IntermittentParams | NonlinearParams

    def _setup(self, lateral: Any, kind: type) -> None:
        if not isinstance(lateral, kind):
            raise ConfigError(f"lateral must be {kind.__name__}, got {type(lateral).__name__}")
        _check_longitudinal_params(self.params, self.model_name)
        self.lateral = lateral
        self._response_delay = int(round(lateral.delay_s / self._dt))

    def _make_state(self, **common: Any) -> _ResponseState:
        return _ResponseState(**common, delay=_DelayLine(self._response_delay))

    def _sample(self, obs: np.ndarray, step: int) -> tuple[Any, ...]:
        """What the driver perceives now: ``(leader settled, its offset in its lane [m])``."""
        settled = bool(obs[OBS.leader_present] > 0.5 and obs[OBS.leader_settled] > 0.5)
        return settled, float(obs[OBS.leader_lateral_offset_m]) if settled else 0.0

    def _intended(self, seen: tuple[Any, ...], previous_m: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _steering(self, obs: np.ndarray, state: _ResponseState, noise: tuple[float, ...], step: int) -> float:
        assert state.delay is not None
        seen = state.delay.push(self._sample(obs, step))
        bound = self.response_bound_m
        intended = self._intended(seen, state.intended_m) if seen[0] else 0.0
        state.intended_m = min(max(intended, -bound), bound)
        tc, dt = self.lateral.time_constant_s, self._dt
        accel = (state.intended_m - state.response_m) / (tc * tc) - 2.0 * state.response_speed_mps / tc
        state.response_speed_mps += accel * dt
        state.response_m += state.response_speed_mps * dt
        return self._track(obs, state, self._path_offset(noise), state.response_m, state.response_speed_mps)


class IntermittentDriver(_FilteredResponseDriver):
    """A driver who corrects towards the leader only from what a front glance showed.

    ``gaze`` is the driver's gaze over the episode, ``(time_s, aoi)`` as written by
    ``hwp manual`` (25 Hz, AOI codes indexing :data:`hwp_env.logs.GAZE_AOIS`); at policy
    sample ``k`` the driver looks at the AOI of the last gaze sample at or before
    ``k * dt`` (sample-and-hold; the last sample holds beyond the end). A sample taken
    while looking at ``front`` sets the intended response to ``gain`` times the leader's
    offset after ``delay_s``; other samples leave the intention as it was. Every env of a
    batch sees the same gaze (one driver, one gaze sequence).

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``).
        lateral: The intermittent-response parameters.
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from.
        gaze: ``(time_s, aoi)``: increasing sample times [s] starting at 0 and AOI codes.

    Raises:
        ConfigError: Bad arguments or a malformed gaze sequence.
    """

    model_name = "intermittent"

    def __init__(self, params: HumanDriverParams, lateral: IntermittentParams,
                 scenario: ScenarioConfig | Mapping | None = None, *, random_state: np.random.Generator,
                 gaze: tuple[np.ndarray, np.ndarray]) -> None:
        super().__init__(params, scenario, random_state=random_state)
        self._setup(lateral, IntermittentParams)
        self._gaze_time, self._gaze_front = _check_gaze(gaze)

    def looking_at_front(self, step: int) -> bool:
        """Whether the gaze is on the ``front`` AOI at policy sample ``step``."""
        t = step * self._dt
        i = int(np.searchsorted(self._gaze_time, t + 1e-9, side="right")) - 1
        return bool(self._gaze_front[max(i, 0)])

    def _sample(self, obs: np.ndarray, step: int) -> tuple[Any, ...]:
        return (*super()._sample(obs, step), self.looking_at_front(step))

    def _intended(self, seen: tuple[Any, ...], previous_m: float) -> float:
        _, offset, looking = seen
        return self.lateral.gain * offset if looking else previous_m

    def __repr__(self) -> str:
        return f"IntermittentDriver(gain={self.lateral.gain:g}, delay_s={self.lateral.delay_s:g})"


class NonlinearDriver(_FilteredResponseDriver):
    """A driver whose response to the leader has a dead band, a saturation and side gains.

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``).
        lateral: The nonlinear-response parameters (:meth:`NonlinearParams.intended_offset_m`).
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from.

    Raises:
        ConfigError: Bad arguments.
    """

    model_name = "nonlinear"

    def __init__(self, params: HumanDriverParams, lateral: NonlinearParams,
                 scenario: ScenarioConfig | Mapping | None = None, *, random_state: np.random.Generator) -> None:
        super().__init__(params, scenario, random_state=random_state)
        self._setup(lateral, NonlinearParams)

    def _intended(self, seen: tuple[Any, ...], previous_m: float) -> float:
        return self.lateral.intended_offset_m(seen[1])

    def __repr__(self) -> str:
        lat = self.lateral
        return (f"NonlinearDriver(gain_left={lat.gain_left:g}, gain_right={lat.gain_right:g}, "
                f"dead_band_m={lat.dead_band_m:g})")


def _check_gaze(gaze: Any) -> tuple[np.ndarray, np.ndarray]:
    try:
        time_s, aoi = gaze
        time_s = np.asarray(time_s, dtype=float)
        aoi = np.asarray(aoi)
    except (TypeError, ValueError):
        raise ConfigError("gaze must be a pair (time_s, aoi) of arrays, e.g. from "
                          "controllers.gaze.gaze_sequence") from None
    if time_s.ndim != 1 or aoi.shape != time_s.shape or time_s.size == 0:
        raise ConfigError(f"gaze time_s and aoi must be 1-D arrays of one non-zero length, got shapes "
                          f"{time_s.shape} and {aoi.shape}")
    if not np.all(np.isfinite(time_s)) or np.any(np.diff(time_s) <= 0.0):
        raise ConfigError("gaze time_s must be finite and strictly increasing")
    if not np.issubdtype(aoi.dtype, np.integer) or aoi.min() < 0 or aoi.max() >= len(GAZE_AOIS):
        raise ConfigError(f"gaze aoi must be integer codes in [0, {len(GAZE_AOIS) - 1}] (indices into {GAZE_AOIS})")
    return time_s, aoi == _FRONT


#: Model name -> (parameter class, driver class).
LATERAL_MODELS: dict[str, tuple[type, type]] = {
    "two-point": (TwoPointParams, TwoPointDriver),
    "intermittent": (IntermittentParams, IntermittentDriver),
    "nonlinear": (NonlinearParams, NonlinearDriver),
}


def lateral_params_from_dict(data: Mapping[str, Any]) -> TwoPointParams | IntermittentParams | NonlinearParams:
    """The parameters written by ``to_dict`` (the ``"model"`` key selects the class).

    Raises:
        ConfigError: No or an unknown ``"model"``, or a bad parameter.
    """
    model = data.get("model") if isinstance(data, Mapping) else None
    if model not in LATERAL_MODELS:
        raise ConfigError(f"lateral parameters need a 'model' in {tuple(LATERAL_MODELS)}, got {model!r}")
    return LATERAL_MODELS[model][0].from_dict(data)
