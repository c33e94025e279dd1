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

import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
from scipy.signal import lfilter

from controllers.idm import (
    PILOT_DESIRED_SPEED_MPS,
    IDMParams,
    PersonalHeadway,
    idm_acceleration_array,
    idm_time_headway_array,
)
from controllers.lateral import ALPHA_RANGE, TAU_RANGE_S, LateralReference, safe_lateral_bound_m
from controllers.profiles import MAX_TIME_HEADWAY_S, STYLES, FrozenMapping
from controllers.policy import PerEnvPolicy
from hwp_env.dynamics import LateralTrackingGains, lateral_tracking_steering_array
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
    "DriverPopulation",
    "take_rows",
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


def _param_arrays(params: Sequence[HumanDriverParams]) -> SimpleNamespace:
    """Every scalar field of ``params`` as an ``(m,)`` float array (``affected`` as bool)."""
    out = {f.name: np.array([getattr(p, f.name) for p in params], dtype=float)
           for f in fields(HumanDriverParams) if f.name not in ("time_headway_s", "style")}
    out["affected"] = np.array([p.style == "affected" for p in params])
    return SimpleNamespace(**out)


def take_rows(table: SimpleNamespace, index: np.ndarray) -> SimpleNamespace:
    """The rows ``index`` of every array of ``table`` (per-copy parameters of a batch)."""
    return SimpleNamespace(**{k: v[index] for k, v in vars(table).items()})


class _Noise:
    """Four unit-variance OU processes per copy (gap error, relative-speed error, wander,
    cruise), each copy from its own generator in blocks of :data:`_BLOCK` samples.

    Copy k's stream is what one driver with that generator draws: a stationary start,
    then blocks of ``(4, _BLOCK)`` normals filtered by ``lfilter``.
    """

    def __init__(self, correlation_s: np.ndarray, dt: float) -> None:
        n = correlation_s.shape[0]
        self.phi = np.exp(-dt / correlation_s)  # (n, 4)
        self.gain = np.sqrt(1.0 - self.phi ** 2)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.last = np.zeros((n, 4))
        self.block = np.empty((n, _BLOCK, 4))
        self.index = np.full(n, _BLOCK)

    def restart(self, row: int, rng: np.random.Generator) -> None:
        self.rngs[row] = rng
        self.last[row] = rng.standard_normal(4)  # stationary start
        self.index[row] = _BLOCK

    def next(self) -> np.ndarray:
        """The next sample of every copy, ``(n, 4)``."""
        for row in np.flatnonzero(self.index >= _BLOCK):
            eps = self.rngs[row].standard_normal((4, _BLOCK))
            for k in range(4):
                phi = self.phi[row, k]
                self.block[row, :, k], _ = lfilter([self.gain[row, k]], [1.0, -phi], eps[k],
                                                   zi=[phi * self.last[row, k]])
            self.last[row] = self.block[row, -1]
            self.index[row] = 0
        out = self.block[np.arange(self.index.size), self.index]
        self.index += 1
        return out


@dataclass
class HumanState:
    """Episode state of ``n`` copies, shared by every human-driver model (arrays over copies).

    Attributes:
        p: Per-copy parameters, the :class:`HumanDriverParams` fields as ``(n,)`` arrays.
        noise: The copies' OU processes.
        rngs: Each copy's model generator (eq5: the per-trial draws).
        history: ``(n, max delay + 1, 5)`` ring buffer of what each copy saw (targeted,
            gap, relative speed, speed, acceleration), for the HDM reaction time.
        delay: Reaction delay per copy [samples].
        count: Samples seen so far per copy.
        response_rate_mps: Rate of the leader response of the last sample [m/s].
        tracking_target_m: Offset steered to at the last sample, path plus response [m].
    """

    p: SimpleNamespace
    noise: _Noise
    rngs: list[np.random.Generator | None]
    history: np.ndarray
    delay: np.ndarray
    count: np.ndarray
    gains: SimpleNamespace
    headway: PersonalHeadway
    response_rate_mps: np.ndarray
    tracking_target_m: np.ndarray


class HumanDriverBase(PerEnvPolicy):
    """What every simulated human driver shares; subclasses add a lateral model.

    Longitudinally the IDM with the driver's T_p and the Human Driver Model's
    imperfections (reaction time with anticipation, gap and relative-speed errors);
    laterally the driver's own path, ``lane_bias_m`` plus an OU wander of SD
    ``wander_sd_m``, and :meth:`_track` to follow a desired offset with the human steering
    gains. One implementation over arrays of copies: a subclass implements
    :meth:`_steering` (front-wheel angles of one sample of every copy) and, for more
    per-copy state, :meth:`_extend_state` / :meth:`_reset_rows`.

    One driver or a population: ``params`` is one :class:`HumanDriverParams` (every env
    of a batch is that driver, all drawing from ``random_state`` in env order) or a
    sequence of them with a sequence of generators of the same length (copy k is driver
    k and draws only from ``random_state[k]``, exactly what the single driver k with that
    generator draws). A population acts on batches of exactly ``len(params)`` envs.

    Args:
        params: The driver's (or each copy's) longitudinal and lane-keeping parameters.
        scenario: The env's scenario config (lane width, ego size, rates, action scaling);
            only ``action_mode="control"`` is supported: a human steers.
        random_state: Generator all of the driver's randomness comes from (a sequence of
            them, one per driver, for a population).

    Raises:
        ConfigError: Bad arguments, or the scenario is not in control mode.
    """

    #: Name of the lateral model (``--human-model``).
    model_name = "base"

    def __init__(self, params: HumanDriverParams | Sequence[HumanDriverParams],
                 scenario: ScenarioConfig | Mapping | None = None, *,
                 random_state: np.random.Generator | Sequence[np.random.Generator]) -> None:
        population = not isinstance(params, HumanDriverParams)
        drivers = tuple(params) if population and isinstance(params, Sequence) else (params,)
        if not drivers or not all(isinstance(p, HumanDriverParams) for p in drivers):
            raise ConfigError(f"params must be HumanDriverParams or a non-empty sequence of them, got "
                              f"{type(params).__name__}")
        rngs = tuple(random_state) if population and isinstance(random_state, Sequence) else (random_state,)
        if not all(isinstance(r, np.random.Generator) for r in rngs):
            raise ConfigError("random_state must be a numpy.random.Generator, e.g. numpy.random.default_rng(seed)"
                              + (", one per driver" if population else ""))
        if len(rngs) != len(drivers):
            raise ConfigError(f"a population of {len(drivers)} drivers needs {len(drivers)} generators, "
                              f"got {len(rngs)}")
        self.params = params if not population else drivers
        #: Whether the driver was built from sequences (copy k = driver k).
        self.is_population = population
        self.drivers = drivers
        self.random_state = random_state
        self.scenario = make_config(scenario)
        cfg = self.scenario
        if cfg.action_mode != "control":
            raise ConfigError(f"{type(self).__name__} steers: use action_mode='control', not {cfg.action_mode!r}")
        self._rngs = rngs
        self._dt = cfg.policy_dt_s
        self._p = _param_arrays(drivers)
        self._delays = np.array([int(round(p.reaction_time_s / self._dt)) for p in drivers])
        self._headway = PersonalHeadway.from_kph([p.time_headway_s for p in drivers])
        safe = safe_lateral_bound_m(cfg.lane_width_m, cfg.ego_width_m, SAFE_BOUNDARY_MARGIN_M)
        self.response_bound_m = safe - RESPONSE_TRACKING_MARGIN_M
        self.desired_bound_m = 0.5 * cfg.lane_width_m - 0.5 * cfg.ego_width_m - HUMAN_EDGE_MARGIN_M
        self._half_lane = 0.5 * cfg.lane_width_m
        self._speed_limit = min(cfg.speed_limit_kmh * KMH, MAX_CRUISE_SPEED_MPS)
        # v0, delta, s0 and s1 are the pilot's for every driver; a and b are per copy.
        self.idm_params = drivers[0].idm_params
        p = self.idm_params
        self._idm_shared = (p.accel_exponent, p.jam_distance_m, p.jam_distance_nonlinear_m)
        self._v_leader_max = 0.95 * p.desired_speed_mps
        self._max_lateral_accel = drivers[0].tracking_gains.max_lateral_accel_mps2
        self._array_state: HumanState | None = None

    @property
    def n_drivers(self) -> int:
        """Number of drivers (1: one driver for any number of envs)."""
        return len(self.drivers)

    # -- state -----------------------------------------------------------------------------
    def _rows_of(self, n: int) -> np.ndarray:
        """Driver index of each of ``n`` envs."""
        if self.n_drivers == 1:
            return np.zeros(n, dtype=np.int64)
        if n != self.n_drivers:
            raise ValueError(f"this population of {self.n_drivers} drivers acts on batches of "
                             f"{self.n_drivers} envs (copy k = driver k), got {n}")
        return np.arange(n)

    def _new_array_state(self, n: int) -> HumanState:
        index = self._rows_of(n)
        p = take_rows(self._p, index)
        delay = self._delays[index]
        state = HumanState(
            p=p,
            noise=_Noise(np.stack([p.perception_correlation_s, p.perception_correlation_s,
                                   p.wander_correlation_s, p.cruise_speed_correlation_s], axis=1), self._dt),
            rngs=[None] * n, history=np.zeros((n, int(delay.max()) + 1, 5)), delay=delay,
            count=np.zeros(n, dtype=np.int64),
            gains=SimpleNamespace(lateral_gain_per_s=p.lateral_gain_per_s, heading_gain_per_s=p.heading_gain_per_s,
                                  max_lateral_accel_mps2=self._max_lateral_accel),
            headway=self._headway.rows(index),
            response_rate_mps=np.zeros(n), tracking_target_m=np.zeros(n))
        self._extend_state(state, index)
        self._reset_array_rows(state, np.arange(n))
        return state

    def _extend_state(self, state: HumanState, index: np.ndarray) -> None:
        """Add a model's own per-copy arrays to ``state`` (copy k is driver ``index[k]``)."""

    def _reset_array_rows(self, state: HumanState, rows: np.ndarray) -> None:
        index = self._rows_of(len(state.count))
        for row in rows:
            # Two child seeds per episode from the copy's generator: noise, then model.
            seeds = self._rngs[index[row]].integers(0, 2**63, size=2)
            noise_rng, model_rng = (np.random.default_rng(s) for s in seeds)
            state.noise.restart(row, noise_rng)
            state.rngs[row] = model_rng
        state.count[rows] = 0
        state.response_rate_mps[rows] = 0.0
        state.tracking_target_m[rows] = 0.0
        self._reset_rows(state, rows)

    def _reset_rows(self, state: HumanState, rows: np.ndarray) -> None:
        """Start the model's own state of the copies ``rows`` afresh (a new episode)."""

    def trial_log(self, env_index: int = 0) -> list[dict[str, float]]:
        """Per-trial draws of the current episode of one env (Eq. 5 only; empty otherwise).

        Each entry: ``time_s`` (episode time of the draw), ``alpha`` and ``tau_s``.
        """
        state = self._array_state
        trials = getattr(state, "trials", None)
        if trials is None or env_index >= len(trials):
            return []
        return list(trials[env_index])

    @property
    def tracking_target_m(self) -> np.ndarray:
        """The offset each env's driver steered to at the last sample: its path plus its
        leader response [m], ``(n_envs,)``, before the rate feed-forward and the bound
        (what DAgger's demonstrator labels as the reference)."""
        if self._array_state is None:
            return np.zeros(0)
        return self._array_state.tracking_target_m.copy()

    # -- longitudinal ------------------------------------------------------------------------
    def _acceleration(self, obs: np.ndarray, state: HumanState, noise: np.ndarray) -> np.ndarray:
        p = state.p
        n = obs.shape[0]
        rows = np.arange(n)
        v_now = obs[:, OBS.ego_speed_mps]
        targeted = (obs[:, OBS.leader_present] > 0.5) & (np.abs(obs[:, OBS.leader_lane_position_m])
                                                         < self._half_lane)
        size = state.delay + 1
        count = state.count
        state.history[rows, count % size] = np.stack(
            [targeted, obs[:, OBS.leader_gap_m], obs[:, OBS.leader_relative_speed_mps], v_now,
             obs[:, OBS.ego_accel_mps2]], axis=1)
        delayed_index = count - state.delay
        seen = state.history[rows, np.where(delayed_index >= 0, delayed_index % size, 0)]
        state.count = count + 1
        seen_targeted = seen[:, 0] > 0.5
        gap, rel, v_seen, a_seen = seen[:, 1], seen[:, 2], seen[:, 3], seen[:, 4]
        lead = state.delay * self._dt
        v_est = np.maximum(v_seen + lead * a_seen, 0.0)
        w_gap, w_rate, w_cruise = noise[:, 0], noise[:, 1], noise[:, 3]
        s_hat = gap + lead * rel
        v_leader = np.minimum(np.maximum(v_seen + rel, 0.1), self._v_leader_max)
        rel_hat = v_leader - v_est
        vs = p.gap_estimation_error
        s_est = s_hat * np.exp(vs * w_gap + 0.5 * vs * vs)
        rel_est = rel_hat + np.maximum(s_hat, 0.0) * p.relative_speed_error_per_s * w_rate
        t_idm = idm_time_headway_array(state.headway.at(v_leader), v_leader, self.idm_params)
        a_idm = idm_acceleration_array(v_est, s_est, -rel_est, self.idm_params.desired_speed_mps, t_idm,
                                       p.max_accel_mps2, p.comfort_decel_mps2, *self._idm_shared)
        a_idm = np.where(seen_targeted, a_idm, np.inf)
        v_cruise = np.minimum(p.cruise_speed_mps + p.cruise_speed_sd_mps * w_cruise, self._speed_limit)
        v_set = np.where(seen_targeted, p.following_max_speed_mps, v_cruise)
        a_set = np.minimum(np.maximum(_CRUISE_GAIN_PER_S * (v_set - v_est), -p.comfort_decel_mps2),
                           p.max_accel_mps2)
        return np.minimum(a_idm, a_set)

    # -- lateral -----------------------------------------------------------------------------
    def _path_offset(self, state: HumanState, noise: np.ndarray) -> np.ndarray:
        """The offset each copy keeps without a leader response: own lane centre plus wander [m]."""
        return state.p.lane_bias_m + state.p.wander_sd_m * noise[:, 2]

    def _track(self, obs: np.ndarray, state: HumanState, path_m: np.ndarray, response_m: np.ndarray,
               rate_mps: np.ndarray) -> np.ndarray:
        """Front-wheel angles [rad] tracking ``path + response`` with the response rate as feed-forward."""
        rate_change = (rate_mps - state.response_rate_mps) / self._dt
        state.response_rate_mps = rate_mps
        state.tracking_target_m = path_m + response_m
        desired = path_m + response_m + rate_mps * self._dt
        bound = self.desired_bound_m
        desired = np.minimum(np.maximum(desired, -bound), bound)
        # The gains are per copy: the law reads only the two gains and the limit from ``gains``.
        return lateral_tracking_steering_array(
            obs[:, OBS.ego_lateral_offset_m], obs[:, OBS.ego_heading_rad], obs[:, OBS.ego_speed_mps], desired,
            rate_mps, rate_change, length_m=self.scenario.vehicle_length_m, gains=state.gains)

    def _steering(self, obs: np.ndarray, state: HumanState, noise: np.ndarray,
                  step: np.ndarray) -> np.ndarray:
        """Front-wheel angles [rad] of sample ``step`` of every copy (0 at its episode's first observation)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _act_arrays(self, batch: np.ndarray, state: HumanState) -> np.ndarray:
        cfg = self.scenario
        obs = batch.astype(np.float64)
        step = state.count.copy()
        noise = state.noise.next()
        accel = self._acceleration(obs, state, noise)
        steering = self._steering(obs, state, noise, step)
        actions = np.stack([accel / cfg.accel_range_mps2, steering / cfg.steering_range_rad], axis=1)
        return np.minimum(np.maximum(actions, -1.0), 1.0).astype(np.float32)


class HumanDriver(HumanDriverBase):
    """The paper-analog driver: Eq. 5 response (affected drivers) with trial-to-trial variation.

    The ``predict`` protocol of stable-baselines3; longitudinal model and lane keeping as
    in :class:`HumanDriverBase` (one driver or a population). An affected driver's desired
    offset adds the Eq. 5 response to the leader (the pilot's own Eq. 5 reference, one
    copy per env), with a new gain and delay drawn per leader manoeuvre from the copy's
    model generator.

    Args:
        params: The driver's (or each copy's) true parameters.
        scenario: The env's scenario config; only ``action_mode="control"``.
        random_state: Generator all of the driver's randomness comes from (one per
            driver for a population).

    Raises:
        ConfigError: Bad arguments, or the scenario is not in control mode.
    """

    model_name = "eq5"

    def _extend_state(self, state: HumanState, index: np.ndarray) -> None:
        n = index.size
        state.reference = LateralReference(0.0, 0.0, self._dt, bound_m=self.response_bound_m, n=n)
        state.has_reference = np.zeros(n, dtype=bool)
        state.leader_moved = np.zeros(n, dtype=bool)
        state.leader_still_s = np.zeros(n)
        state.trials = [[] for _ in range(n)]

    def _reset_rows(self, state: HumanState, rows: np.ndarray) -> None:
        state.has_reference[rows] = False
        for row in rows:
            state.trials[row] = []

    def _new_trials(self, state: HumanState, rows: np.ndarray) -> None:
        """Draw a gain and a delay for each copy of ``rows`` and restart its reference."""
        p, ref = state.p, state.reference
        alphas, taus = [], []
        for row in rows:
            z_alpha, z_tau = state.rngs[row].standard_normal(2)
            alpha = min(max(float(p.alpha[row]) * (1.0 + float(p.alpha_case_cv[row]) * z_alpha), 0.0),
                        ALPHA_RANGE[1])
            tau = min(max(float(p.tau_s[row]) + float(p.tau_case_sd_s[row]) * z_tau, TAU_RANGE_S[0]),
                      TAU_RANGE_S[1])
            alphas.append(alpha)
            taus.append(tau)
            state.trials[row].append({"time_s": float((state.count[row] - 1) * self._dt), "alpha": float(alpha),
                                      "tau_s": float(tau)})
        start = np.where(state.has_reference[rows], ref.offset_m[rows], 0.0)
        ref.restart(rows, np.array(alphas), np.array(taus), start)
        state.has_reference[rows] = True
        state.leader_moved[rows] = False
        state.leader_still_s[rows] = 0.0

    def _response(self, obs: np.ndarray, state: HumanState) -> tuple[np.ndarray, np.ndarray]:
        """The Eq. 5 part of the desired offset [m] and its rate [m/s], per copy."""
        affected = state.p.affected
        present = obs[:, OBS.leader_present] > 0.5
        settled = present & (obs[:, OBS.leader_settled] > 0.5)
        watch = affected & settled
        if watch.any():
            speed = np.abs(obs[:, OBS.leader_lateral_speed_mps])
            moving = watch & (speed > _MOVE_SPEED_MPS)
            still = watch & ~moving & (speed < _STILL_SPEED_MPS)
            state.leader_moved |= moving
            state.leader_still_s = np.where(moving, 0.0, np.where(still, state.leader_still_s + self._dt,
                                                                  state.leader_still_s))
            back = np.abs(obs[:, OBS.leader_lateral_offset_m]) < _CENTRED_M
            due = state.leader_moved & back & (state.leader_still_s >= state.reference.tau_s + _TRIAL_STILL_S)
            new = np.flatnonzero(watch & (~state.has_reference | due))
            if new.size:
                self._new_trials(state, new)
        live = affected & state.has_reference
        if not live.any():
            return np.zeros(obs.shape[0]), np.zeros(obs.shape[0])
        ref = state.reference
        leader = np.where(present, obs[:, OBS.leader_lateral_offset_m], np.nan)
        ref.update(leader, settled, rows=live)
        return np.where(live, ref.offset_m, 0.0), np.where(live, ref.lateral_speed_mps, 0.0)

    def _steering(self, obs: np.ndarray, state: HumanState, noise: np.ndarray, step: np.ndarray) -> np.ndarray:
        response, rate = self._response(obs, state)
        return self._track(obs, state, self._path_offset(state, noise), response, rate)

    def __repr__(self) -> str:
        if self.n_drivers > 1:
            return f"HumanDriver(population of {self.n_drivers})"
        p = self.drivers[0]
        return f"HumanDriver(style={p.style!r}, alpha={p.alpha:g}, tau_s={p.tau_s:g})"


class DriverPopulation:
    """Drivers of several model families in one batch, behind one ``predict``.

    Each group is a driver object (one family, usually a population) and the batch rows
    it drives; ``predict`` hands each group its rows and assembles the actions, so copy
    k of the batch is driven by the group owning row k exactly as that group alone would
    drive it.

    Args:
        groups: ``(driver, rows)`` pairs whose rows partition ``0 .. n - 1``.

    Raises:
        ConfigError: The rows are not a partition of ``0 .. n - 1``.
    """

    def __init__(self, groups: Sequence[tuple[HumanDriverBase, Sequence[int]]]) -> None:
        self.groups = [(driver, np.asarray(rows, dtype=np.int64)) for driver, rows in groups]
        every = np.sort(np.concatenate([rows for _, rows in self.groups])) if self.groups else np.zeros(0)
        if every.size == 0 or not np.array_equal(every, np.arange(every.size)):
            raise ConfigError("DriverPopulation groups' rows must partition 0 .. n - 1 (each row in one group)")
        self.n_drivers = int(every.size)
        self._where = {int(r): (g, i) for g, (_, rows) in enumerate(self.groups) for i, r in enumerate(rows)}

    def reset(self) -> None:
        """Forget every group's per-episode state."""
        for driver, _ in self.groups:
            driver.reset()

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Actions ``(n, 2)`` for a batch of ``n`` observations (stable-baselines3's protocol)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[0] != self.n_drivers:
            raise ValueError(f"this population of {self.n_drivers} drivers acts on batches of shape "
                             f"({self.n_drivers}, n_obs), got {obs.shape}")
        starts = None if episode_start is None else np.broadcast_to(
            np.asarray(episode_start, dtype=bool), (self.n_drivers,))
        actions = np.empty((self.n_drivers, 2), dtype=np.float32)
        for driver, rows in self.groups:
            actions[rows], _ = driver.predict(obs[rows], episode_start=None if starts is None else starts[rows])
        return actions, None

    def trial_log(self, env_index: int = 0) -> list[dict[str, float]]:
        """:meth:`HumanDriverBase.trial_log` of the copy ``env_index``."""
        group, local = self._where[env_index]
        return self.groups[group][0].trial_log(local)

    @property
    def tracking_target_m(self) -> np.ndarray:
        """:attr:`HumanDriverBase.tracking_target_m` of every copy, ``(n,)``."""
        out = np.zeros(self.n_drivers)
        for driver, rows in self.groups:
            target = driver.tracking_target_m
            if target.size:
                out[rows] = target
        return out
