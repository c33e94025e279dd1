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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from controllers.human import HumanDriverBase, HumanDriverParams, HumanState, take_rows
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
    "nonlinear_response_m",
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
        return float(nonlinear_response_m(leader_offset_m, self.gain_left, self.gain_right, self.dead_band_m,
                                          self.saturation_m))


# -- drivers ---------------------------------------------------------------------------------


def nonlinear_response_m(leader_offset_m: ArrayLike, gain_left: ArrayLike, gain_right: ArrayLike,
                         dead_band_m: ArrayLike, saturation_m: ArrayLike) -> np.ndarray:
    """The nonlinear static response map over arrays (:meth:`NonlinearParams.intended_offset_m`) [m]."""
    u = np.asarray(leader_offset_m, dtype=float)
    left = np.minimum(gain_left * (u - dead_band_m), saturation_m)
    right = np.maximum(gain_right * (u + dead_band_m), -np.asarray(saturation_m))
    return np.where(u > dead_band_m, left, np.where(u < -np.asarray(dead_band_m), right, 0.0))


def _check_longitudinal_params(params: HumanDriverParams, model: str) -> None:
    if params.style != "unaffected":
        raise ConfigError(f"the {model} model has its own leader response: pass HumanDriverParams with "
                          f"style='unaffected' (alpha = tau_s = 0), got style={params.style!r}")


def _per_driver(value: Any, n: int, name: str, population: bool) -> tuple[Any, ...]:
    """``value`` once per driver: a sequence of ``n`` (a population) or one value for all."""
    if population and isinstance(value, (list, tuple)) and not (name == "gaze" and _is_one_gaze(value)):
        if len(value) != n:
            raise ConfigError(f"a population of {n} drivers needs {n} {name} values, got {len(value)}")
        return tuple(value)
    return (value,) * n


def _is_one_gaze(value: Any) -> bool:
    """Whether ``value`` is one ``(time_s, aoi)`` pair rather than a sequence of them."""
    return len(value) == 2 and all(isinstance(v, np.ndarray) and v.ndim == 1 for v in value)


def _lateral_arrays(laterals: tuple[Any, ...]) -> SimpleNamespace:
    """Every field of the lateral parameters as an ``(m,)`` float array."""
    return SimpleNamespace(**{f.name: np.array([getattr(p, f.name) for p in laterals], dtype=float)
                              for f in fields(laterals[0])})


class _LateralDriver(HumanDriverBase):
    """A human driver with a lateral model of this module (one driver or a population)."""

    lateral: Any

    def _setup(self, lateral: Any, kind: type) -> None:
        laterals = _per_driver(lateral, self.n_drivers, "lateral", self.is_population)
        for value in laterals:
            if not isinstance(value, kind):
                raise ConfigError(f"lateral must be {kind.__name__}, got {type(value).__name__}")
        for params in self.drivers:
            _check_longitudinal_params(params, self.model_name)
        self.lateral = lateral
        self.laterals = laterals
        self._lat = _lateral_arrays(laterals)

    def _delay_of(self, seconds: np.ndarray) -> np.ndarray:
        return np.array([int(round(s / self._dt)) for s in seconds], dtype=np.int64)

    @staticmethod
    def _push(buffer: np.ndarray, delay: np.ndarray, step: np.ndarray, value: np.ndarray) -> np.ndarray:
        """Fixed per-copy delay lines: store ``value`` at ``step``, return the value of ``step -
        delay`` (the first one before ``delay`` samples exist)."""
        rows = np.arange(step.size)
        size = delay + 1
        buffer[rows, step % size] = value
        delayed = step - delay
        return buffer[rows, np.where(delayed >= 0, delayed % size, 0)]


class TwoPointDriver(_LateralDriver):
    """A human driver steering by Salvucci and Gray's two-point law (leader as far point).

    Per sample: the visual angles, relative to the heading, of the near point (on the
    driver's path, ``near_distance_m`` ahead) and of the far point (the path
    ``far_preview_s`` ahead, blended with the leader's rear by the leader weight once the
    leader has settled in the ego lane), each ``atan2(lateral distance, distance) - psi``,
    go through the perception delay; then ``delta += k_far d(theta_far) + k_near
    d(theta_near) + k_I theta_near dt``, clipped to the steering range (no wind-up).

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``: the Eq. 5
            response is off); a sequence of them for a population.
        lateral: The two-point parameters (one per driver for a population, or one for all).
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from (one per driver).

    Raises:
        ConfigError: Bad arguments.
    """

    model_name = "two-point"

    def __init__(self, params: HumanDriverParams | Sequence[HumanDriverParams],
                 lateral: TwoPointParams | Sequence[TwoPointParams],
                 scenario: ScenarioConfig | Mapping | None = None, *,
                 random_state: np.random.Generator | Sequence[np.random.Generator]) -> None:
        super().__init__(params, scenario, random_state=random_state)
        self._setup(lateral, TwoPointParams)
        self._perception_delay = self._delay_of(self._lat.perception_delay_s)
        self._steer_max = self.scenario.steering_range_rad

    def _extend_state(self, state: HumanState, index: np.ndarray) -> None:
        n = index.size
        state.lat = take_rows(self._lat, index)
        state.perception_delay = self._perception_delay[index]
        state.seen_buffer = np.zeros((n, int(state.perception_delay.max()) + 1, 2))
        state.steering_rad, state.blend = np.zeros(n), np.zeros(n)
        state.seen, state.has_seen = np.zeros((n, 2)), np.zeros(n, dtype=bool)

    def _reset_rows(self, state: HumanState, rows: np.ndarray) -> None:
        state.steering_rad[rows] = 0.0
        state.blend[rows] = 0.0
        state.has_seen[rows] = False

    def _steering(self, obs: np.ndarray, state: HumanState, noise: np.ndarray, step: np.ndarray) -> np.ndarray:
        lat, dt = state.lat, self._dt
        y = obs[:, OBS.ego_lateral_offset_m]
        psi = obs[:, OBS.ego_heading_rad]
        v = np.maximum(obs[:, OBS.ego_speed_mps], 1.0)
        bound = self.desired_bound_m
        path = np.minimum(np.maximum(self._path_offset(state, noise), -bound), bound)
        theta_near = np.arctan2(path - y, lat.near_distance_m) - psi
        theta_far = np.arctan2(path - y, np.maximum(v * lat.far_preview_s, lat.near_distance_m)) - psi
        settled = (obs[:, OBS.leader_present] > 0.5) & (obs[:, OBS.leader_settled] > 0.5)
        state.blend = np.where(settled, np.minimum(state.blend + dt / lat.leader_blend_in_s, 1.0),
                               np.maximum(state.blend - dt / lat.leader_blend_out_s, 0.0))
        weight = lat.leader_weight * state.blend
        # The leader's rear seen from the ego's centre (the driver's eye, to the metre).
        distance = np.maximum(obs[:, OBS.leader_gap_m] + 0.5 * self.scenario.vehicle_length_m,
                              lat.near_distance_m)
        theta_leader = np.arctan2(obs[:, OBS.leader_lane_position_m] - y, distance) - psi
        theta_far = np.where(weight > 0.0, weight * theta_leader + (1.0 - weight) * theta_far, theta_far)
        seen = self._push(state.seen_buffer, state.perception_delay, step, np.stack([theta_near, theta_far], 1))
        near, far = seen[:, 0], seen[:, 1]
        prev_near, prev_far = state.seen[:, 0], state.seen[:, 1]
        delta = (state.steering_rad + lat.k_far * (far - prev_far) + lat.k_near * (near - prev_near)
                 + lat.k_integral_per_s * near * dt)
        delta = np.minimum(np.maximum(delta, -self._steer_max), self._steer_max)
        state.steering_rad = np.where(state.has_seen, delta, state.steering_rad)
        state.seen, state.has_seen = seen, np.ones_like(state.has_seen)
        return state.steering_rad

    def __repr__(self) -> str:
        if self.n_drivers > 1:
            return f"TwoPointDriver(population of {self.n_drivers})"
        lat = self.laterals[0]
        return f"TwoPointDriver(leader_weight={lat.leader_weight:g}, perception_delay_s={lat.perception_delay_s:g})"


class _FilteredResponseDriver(_LateralDriver):
    """A leader response built from delayed samples and executed by a critically damped lag.

    Subclasses define :meth:`_intended` (the intended responses from the delayed samples
    and the previous intentions). The executed response ``x`` obeys ``x'' = (u - x) / T^2
    - 2 x' / T`` (semi-implicit Euler), so it is smooth even where the intention jumps;
    without a settled leader the intention is 0 (back to the driver's own path).
    """

    def _setup(self, lateral: Any, kind: type) -> None:
        super()._setup(lateral, kind)
        self._response_delay = self._delay_of(self._lat.delay_s)

    def _extend_state(self, state: HumanState, index: np.ndarray) -> None:
        n = index.size
        state.lat = take_rows(self._lat, index)
        state.response_delay = self._response_delay[index]
        state.sample_buffer = np.zeros((n, int(state.response_delay.max()) + 1, 3))
        state.intended_m, state.response_m, state.response_speed_mps = np.zeros(n), np.zeros(n), np.zeros(n)

    def _reset_rows(self, state: HumanState, rows: np.ndarray) -> None:
        state.intended_m[rows] = 0.0
        state.response_m[rows] = 0.0
        state.response_speed_mps[rows] = 0.0

    def _looking(self, state: HumanState, step: np.ndarray) -> np.ndarray:
        """Whether each copy looks at the leader at ``step`` (the non-gaze models: always)."""
        return np.ones(step.size, dtype=bool)

    def _intended(self, state: HumanState, seen: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _steering(self, obs: np.ndarray, state: HumanState, noise: np.ndarray, step: np.ndarray) -> np.ndarray:
        # What each copy perceives now: (leader settled, its offset in its lane [m], looking).
        settled = (obs[:, OBS.leader_present] > 0.5) & (obs[:, OBS.leader_settled] > 0.5)
        sample = np.stack([settled, np.where(settled, obs[:, OBS.leader_lateral_offset_m], 0.0),
                           self._looking(state, step)], axis=1)
        seen = self._push(state.sample_buffer, state.response_delay, step, sample)
        bound = self.response_bound_m
        intended = np.where(seen[:, 0] > 0.5, self._intended(state, seen), 0.0)
        state.intended_m = np.minimum(np.maximum(intended, -bound), bound)
        tc, dt = state.lat.time_constant_s, self._dt
        accel = (state.intended_m - state.response_m) / (tc * tc) - 2.0 * state.response_speed_mps / tc
        state.response_speed_mps = state.response_speed_mps + accel * dt
        state.response_m = state.response_m + state.response_speed_mps * dt
        return self._track(obs, state, self._path_offset(state, noise), state.response_m, state.response_speed_mps)


class IntermittentDriver(_FilteredResponseDriver):
    """A driver who corrects towards the leader only from what a front glance showed.

    ``gaze`` is the driver's gaze over the episode, ``(time_s, aoi)`` as written by
    ``hwp manual`` (25 Hz, AOI codes indexing :data:`hwp_env.logs.GAZE_AOIS`); at policy
    sample ``k`` the driver looks at the AOI of the last gaze sample at or before
    ``k * dt`` (sample-and-hold; the last sample holds beyond the end). A sample taken
    while looking at ``front`` sets the intended response to ``gain`` times the leader's
    offset after ``delay_s``; other samples leave the intention as it was. Every env of
    one driver sees its gaze; in a population each copy has its own.

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``); a
            sequence of them for a population.
        lateral: The intermittent-response parameters (one per driver, or one for all).
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from (one per driver).
        gaze: ``(time_s, aoi)``: increasing sample times [s] starting at 0 and AOI codes;
            a sequence of such pairs, one per driver, for a population.

    Raises:
        ConfigError: Bad arguments or a malformed gaze sequence.
    """

    model_name = "intermittent"

    def __init__(self, params: HumanDriverParams | Sequence[HumanDriverParams],
                 lateral: IntermittentParams | Sequence[IntermittentParams],
                 scenario: ScenarioConfig | Mapping | None = None, *,
                 random_state: np.random.Generator | Sequence[np.random.Generator],
                 gaze: tuple[np.ndarray, np.ndarray] | Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        super().__init__(params, scenario, random_state=random_state)
        self._setup(lateral, IntermittentParams)
        gazes = [_check_gaze(g) for g in _per_driver(gaze, self.n_drivers, "gaze", self.is_population)]
        # Sample-and-hold per policy sample, up to the first sample past each gaze's end.
        tables = []
        for time_s, front in gazes:
            steps = np.arange(int(time_s[-1] / self._dt) + 2)
            i = np.searchsorted(time_s, steps * self._dt + 1e-9, side="right") - 1
            tables.append(front[np.maximum(i, 0)])
        self._gaze_last = np.array([t.size - 1 for t in tables])
        self._gaze_front = np.zeros((len(tables), int(self._gaze_last.max()) + 1), dtype=bool)
        for k, table in enumerate(tables):
            self._gaze_front[k, :table.size] = table

    def looking_at_front(self, step: int, driver: int = 0) -> bool:
        """Whether driver ``driver``'s gaze is on the ``front`` AOI at policy sample ``step``."""
        return bool(self._gaze_front[driver, min(step, self._gaze_last[driver])])

    def _extend_state(self, state: HumanState, index: np.ndarray) -> None:
        super()._extend_state(state, index)
        state.gaze_driver = index

    def _looking(self, state: HumanState, step: np.ndarray) -> np.ndarray:
        driver = state.gaze_driver
        return self._gaze_front[driver, np.minimum(step, self._gaze_last[driver])]

    def _intended(self, state: HumanState, seen: np.ndarray) -> np.ndarray:
        return np.where(seen[:, 2] > 0.5, state.lat.gain * seen[:, 1], state.intended_m)

    def __repr__(self) -> str:
        if self.n_drivers > 1:
            return f"IntermittentDriver(population of {self.n_drivers})"
        lat = self.laterals[0]
        return f"IntermittentDriver(gain={lat.gain:g}, delay_s={lat.delay_s:g})"


class NonlinearDriver(_FilteredResponseDriver):
    """A driver whose response to the leader has a dead band, a saturation and side gains.

    Args:
        params: Longitudinal and lane-keeping parameters (``style="unaffected"``); a
            sequence of them for a population.
        lateral: The nonlinear-response parameters (:func:`nonlinear_response_m`), one per
            driver or one for all.
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from (one per driver).

    Raises:
        ConfigError: Bad arguments.
    """

    model_name = "nonlinear"

    def __init__(self, params: HumanDriverParams | Sequence[HumanDriverParams],
                 lateral: NonlinearParams | Sequence[NonlinearParams],
                 scenario: ScenarioConfig | Mapping | None = None, *,
                 random_state: np.random.Generator | Sequence[np.random.Generator]) -> None:
        super().__init__(params, scenario, random_state=random_state)
        self._setup(lateral, NonlinearParams)

    def _intended(self, state: HumanState, seen: np.ndarray) -> np.ndarray:
        lat = state.lat
        return nonlinear_response_m(seen[:, 1], lat.gain_left, lat.gain_right, lat.dead_band_m, lat.saturation_m)

    def __repr__(self) -> str:
        if self.n_drivers > 1:
            return f"NonlinearDriver(population of {self.n_drivers})"
        lat = self.laterals[0]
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
