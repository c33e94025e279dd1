"""The simulated world of an hwp scenario, written once: one env on Python floats, N copies on arrays.

:class:`World` holds the ego and the leader (kinematic bicycles), the leader script's
position, the adjacent traffic (a :class:`~hwp_env.traffic.TrafficBatch`) and the ramps
laid out so far, and runs the step of a scenario: the action's scaling and reference-mode
tracking, the frames-per-action loop that stops at a collision, the leader's script and
appearance, the collision test, the road-edge flags, the observation, the reward and the
info. Every line of it is evaluated on an ``ops`` namespace (:mod:`hwp_env.dynamics`):
``SCALAR_OPS`` with Python floats for :class:`~hwp_env.envs.HighwayScenarioEnv`, ``ARRAY_OPS``
with ``(n,)`` arrays for :class:`~hwp_env.batched.BatchedScenario`, so the two are the same
code by construction. Only the state's containers differ (:class:`_FloatPair`,
:class:`_ArrayPair`). No Gymnasium here. Design and measurements: ``docs/batched.md``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig
from hwp_env.dynamics import (
    SCALAR_OPS,
    KinematicBicycle,
    bicycle_step_array,
    lateral_tracking_steering,
    lateral_tracking_steering_array,
)
from hwp_env.errors import ConfigError
from hwp_env.observation import OBSERVATION_FIELDS, SENSOR_RANGE_M, pack_observation
from hwp_env.reward import driving_reward
from hwp_env.scenario import PHASES, LeaderScript, Scenario
from hwp_env.scene import RampLayout
from hwp_env.traffic import TrafficBatch
from hwp_env.units import KMH

__all__ = ["World", "MAX_REFERENCE_RATE_MPS", "INFO_KEYS"]

#: In reference mode the feed-forward lateral speed of the commanded offset is capped [m/s].
MAX_REFERENCE_RATE_MPS = 1.5
_SETTLED = PHASES.index("settled")
_N_OBS = len(OBSERVATION_FIELDS)
#: What the observation reads for an absent leader (its fields 6-11) and vehicle (gap, speed).
_ABSENT_LEADER = (SENSOR_RANGE_M, 0.0, 0.0, 0.0, 0.0, 0.0)
_ABSENT_VEHICLE = (SENSOR_RANGE_M, 0.0)
_STATE = ("x", "y", "psi", "v", "a", "beta", "steering")  # of a bicycle, and its input
#: The info keys, in the order of the single env's dict (``case`` is the CaseLabel of ``case_index``).
INFO_KEYS = ("step", "time_s", "stage_index", "case_index", "offset_index", "case", "ego_x_m",
             "ego_lateral_offset_m", "ego_speed_mps", "ego_accel_mps2", "ego_heading_rad", "ego_steering_rad",
             "ego_lateral_reference_m", "leader_present", "collision", "off_road", "safe_boundary_crossed",
             "leader_x_m", "leader_lateral_offset_m", "leader_lane_position_m", "leader_speed_mps",
             "leader_accel_mps2", "leader_settled", "leader_offset_reference_m", "gap_m", "time_headway_s")


class _FloatPair:
    """The ego and the leader of one env: two :class:`~hwp_env.dynamics.KinematicBicycle`."""

    def __init__(self, n: int) -> None:
        self.rows = (KinematicBicycle(), KinematicBicycle())

    def step(self, accel: float, steering: float, leader_steering: float, dt: float, length: float,
             active: None, leader_moves: bool) -> None:
        ego, leader = self.rows
        ego.step(accel, steering, dt, length)
        if leader_moves:  # an absent leader's state is unused until it appears again
            leader.step(0.0, leader_steering, dt, length)

    def lateral_speeds(self) -> tuple[float, float]:
        return self.rows[0].lateral_speed, self.rows[1].lateral_speed

    def place(self, row: int, copies: Any, x: float, y: float, v: float) -> None:
        """Vehicle ``row`` (0 ego, 1 leader) at rest on its course at ``x``, ``y``, speed ``v``."""
        vehicle = self.rows[row]
        vehicle.psi = vehicle.a = vehicle.beta = vehicle.steering = 0.0
        vehicle.x, vehicle.y, vehicle.v = x, y, v


class _ArrayPair:
    """Kinematic-bicycle states of the egos (row 0) and the leaders (row 1) as ``(2, n)`` arrays.

    Both rows step in one numpy pass; ``rows`` gives each row the attribute names of a
    :class:`~hwp_env.dynamics.KinematicBicycle` as ``(n,)`` views (:class:`_Row`).
    """

    def __init__(self, n: int) -> None:
        self.rows = (_Row(), _Row())
        for name in _STATE:
            self._set(name, np.zeros((2, n)))
        self._accel = np.zeros((2, n))  # row 1, the leaders' acceleration, stays 0
        self._steering = np.zeros((2, n))

    def _set(self, name: str, value: np.ndarray) -> None:
        # The rows' views are plain attributes, rebound here: a step reads them about 30
        # times, and a property making the view on each read cost more than the rebinding.
        setattr(self, name, value)
        ego, leader = self.rows
        setattr(ego, name, value[0])
        setattr(leader, name, value[1])

    def step(self, accel: np.ndarray, steering: np.ndarray, leader_steering: np.ndarray | float, dt: float,
             length: float, active: np.ndarray | None, leader_moves: bool) -> None:
        """One step of every bicycle (of the copies in ``active``, if given; the others keep their state).

        Every copy's leader bicycle moves with the egos (where none exists its state is
        unused and reset when the next one appears): one pass instead of two.
        """
        self._accel[0] = accel
        self._steering[0] = steering
        self._steering[1] = leader_steering
        steering = self._steering.copy()
        new = bicycle_step_array(self.x, self.y, self.psi, self.v, self._accel, steering, dt, length) + (steering,)
        if active is None:
            for name, value in zip(_STATE, new):
                self._set(name, value)
        else:
            for name, value in zip(_STATE, new):
                self._set(name, np.where(active, value, getattr(self, name)))

    def lateral_speeds(self) -> np.ndarray:
        return self.v * np.sin(self.psi + self.beta)

    def place(self, row: int, copies: np.ndarray, x, y, v) -> None:
        """Vehicle ``row`` (0 ego, 1 leader) of ``copies`` (indices) at rest at ``x``, ``y``, speed ``v``."""
        for name in _STATE:
            getattr(self, name)[row, copies] = 0.0
        self.x[row, copies], self.y[row, copies], self.v[row, copies] = x, y, v


class _Row:
    """One row of an :class:`_ArrayPair`: ``x``, ``y``, ``psi``, ``v``, ``a``, ``beta``, ``steering`` views."""


class World:
    """The state and the step of ``len(rngs)`` copies of one scenario.

    Args:
        config: the scenario configuration (shared by every copy).
        scenario: which scenario (:data:`hwp_env.scenario.SCENARIOS`).
        rngs: one generator per copy; copy ``k`` draws from ``rngs[k]``. The list itself is
            kept: replace ``rngs[k]`` to reseed a copy.
        ops: ``SCALAR_OPS`` (one copy, state in Python floats: the single env) or
            ``ARRAY_OPS`` (state in ``(n,)`` arrays: the batched simulator).
    """

    def __init__(self, config: ScenarioConfig, scenario: Scenario, rngs: list[np.random.Generator], ops) -> None:
        if not rngs:
            raise ConfigError("n_envs must be at least 1")
        self.scalar = ops is SCALAR_OPS
        if self.scalar and len(rngs) != 1:
            raise ValueError(f"a world on Python floats holds one copy, got {len(rngs)} generators")
        self.config, self.scenario, self.rngs, self.n, self.ops = config, scenario, rngs, len(rngs), ops
        self.script = LeaderScript(config) if scenario.has_leader else None
        self.dt = config.simulation_dt_s
        self.max_steps = int(round(scenario.episode_duration_s(config, self.script) / self.dt))
        self.timeline = self.script.timeline(self.dt, self.max_steps + 2) if self.script is not None else None
        # Per-frame tables of the script: Python lists read one element per frame (floats), or
        # contiguous arrays read with ``take`` (cheaper than gathering rows of a stacked table).
        table = (lambda a: a.tolist()) if self.scalar else np.ascontiguousarray
        if self.timeline is not None:
            tl = self.timeline
            self._last_frame = tl.size - 1
            self._tables = tuple(table(a) for a in (tl.stage, tl.phase, tl.segment, tl.spawn, tl.present))
            self._spawn_y, self._spawn_v = table(tl.spawn_lateral_m), table(tl.spawn_speed_mps)
            # (offset, rate, acceleration): a tuple per frame, or a (3, frames) array.
            self._reference_table = [tuple(r) for r in tl.reference.tolist()] if self.scalar else \
                np.ascontiguousarray(tl.reference.T)
            self._case_of_segment = table(np.array([g.case_index for g in self.script.segments]))
            self._offset_of_case = table(np.array([c.offset_index for c in self.script.cases] + [-1]))
        self._half_safe = 0.5 * config.lane_width_m - SAFE_BOUNDARY_MARGIN_M - 0.5 * config.ego_width_m
        self._left_edge = (config.lanes_count - 0.5) * config.lane_width_m
        self._right_edge = -0.5 * config.lane_width_m
        # The leader's lane: the ego lane (centre 0) left of this line, else the ramp lane.
        self._lane_split = -0.5 * config.lane_width_m
        self._lane_centres = np.array([-config.lane_width_m, 0.0])
        self._reference_mode = config.action_mode != "control"
        self._steer = lateral_tracking_steering if self.scalar else lateral_tracking_steering_array
        self.traffic = TrafficBatch(config, rngs)
        self.vehicles = (_FloatPair if self.scalar else _ArrayPair)(self.n)
        self.ego, self.leader = self.vehicles.rows
        self.steps = self._full(0, np.int64)
        self.collision = self._full(False, bool)
        self.reference = self._full(0.0, float)
        self.reference_rate = self._full(0.0, float)
        self._minus_one = self._full(-1, np.int64)
        self._nan = self._full(math.nan, float)
        #: Per copy, the ramps of every stage whose leader has appeared (for the renderer).
        self.ramps: list[list[RampLayout]] = [[] for _ in range(self.n)]
        self._frame_script()

    def _full(self, value, dtype):
        return value if self.scalar else np.full(self.n, value, dtype=dtype)

    # -- episode -------------------------------------------------------------------------
    def reset(self, rows: np.ndarray | None = None) -> None:
        """Start a new episode in ``rows`` (indices; default every copy), drawing from their generators."""
        cfg = self.config
        if self.scalar:
            copies, mask = 0, None
            self.steps, self.collision, self.reference, self.reference_rate = 0, False, 0.0, 0.0
        else:
            copies = np.arange(self.n) if rows is None else np.asarray(rows)
            mask = np.zeros(self.n, dtype=bool)
            mask[copies] = True
            for name, value in (("steps", 0), ("collision", False), ("reference", 0.0), ("reference_rate", 0.0)):
                getattr(self, name)[copies] = value
        self.vehicles.place(0, copies, 0.0, 0.0, cfg.ego_initial_speed_kmh * KMH)
        for k in np.atleast_1d(copies).tolist():
            self.ramps[k] = []
        self.traffic.reset(np.atleast_1d(self.ego.x), None if self.scalar else copies.tolist())
        self._update_leader(mask)

    def step_controls(self, u_accel, u_lateral, rows: np.ndarray | None = None):
        """One action per copy, already clipped to [-1, 1]: ``(obs, reward, terminated, truncated)``.

        Args:
            u_accel, u_lateral: the action's two components (floats, or ``(n,)`` arrays).
            rows: a bool mask of the copies that move (arrays only; default all); the others
                keep their vehicles, traffic and frame (a copy whose episode ended inside a
                held action).
        """
        ops, cfg = self.ops, self.config
        accel = u_accel * cfg.accel_range_mps2
        steer_max = cfg.steering_range_rad
        steering = u_lateral * steer_max
        if self._reference_mode:
            reference = u_lateral * cfg.reference_range_m
            rate = ops.where(self.steps > 0, (reference - self.reference) / cfg.policy_dt_s, 0.0)
            self.reference_rate = ops.minimum(ops.maximum(rate, -MAX_REFERENCE_RATE_MPS), MAX_REFERENCE_RATE_MPS)
            self.reference = reference
        active = None if rows is None or ops.all(rows) else np.asarray(rows, dtype=bool).copy()
        ego = self.ego
        for _ in range(cfg.frames_per_action):
            if self._reference_mode:
                steering = self._steer(ego.y, ego.psi, ego.v, self.reference, self.reference_rate,
                                       length_m=cfg.vehicle_length_m)
                steering = ops.minimum(ops.maximum(steering, -steer_max), steer_max)
            self._simulate_frame(accel, steering, active)
            # A copy stops simulating the rest of an action on a collision.
            if ops.any(self.collision):
                active = ops.not_(self.collision) if active is None else active & ~self.collision
                if not ops.any(active):
                    break
        obs = self.observe()
        crashed = self.collision | self.off_road
        truncated = ops.not_(crashed) & (self.steps >= self.max_steps)
        reward = driving_reward(ops, cfg, ego.v, ego.y, self.safe_boundary_crossed, crashed)
        return obs, reward, crashed, truncated

    def _simulate_frame(self, accel, steering, active: np.ndarray | None) -> None:
        cfg, ops = self.config, self.ops
        length = cfg.vehicle_length_m
        leader_moves = ops.any(self.leader_present)
        leader_steering = 0.0
        if leader_moves:
            leader, ref = self.leader, self._leader_ref
            leader_steering = self._steer(leader.y, leader.psi, leader.v, ref[0], ref[1], ref[2], length_m=length)
        self.vehicles.step(accel, steering, leader_steering, self.dt, length, active, leader_moves)
        ego = self.ego
        self.traffic.step(self.dt, ego.x, ego.y, ego.v, cfg.ego_width_m, active)
        if active is None:
            self.steps += 1
        else:
            self.steps += active
        self._update_leader(active)
        hit = self._check_collision()
        self.collision |= hit if active is None else hit & active

    def _frame_script(self) -> None:
        """Script quantities of the copies' current frames (stage, phase, segment, reference)."""
        if self.timeline is None:
            self.stage, self.phase, self.segment = self._full(-1, np.int64), self._full(0, np.int64), \
                self._full(0, np.int64)
            self._leader_ref = (0.0, 0.0, 0.0) if self.scalar else np.zeros((3, self.n))
            self._spawn = self.leader_present = self._full(False, bool)
            return
        take = self.ops.take
        self._frame = s = self.ops.minimum(self.steps, self._last_frame)
        stage, phase, segment, spawn, present = self._tables
        self.stage, self.phase, self.segment = take(stage, s), take(phase, s), take(segment, s)
        self._spawn, self.leader_present = take(spawn, s), take(present, s)
        self._leader_ref = take(self._reference_table, s)  # offset, rate, acceleration

    def _update_leader(self, active: np.ndarray | None) -> None:
        """The leader script at each copy's frame: appearance (``active`` copies only) and removal."""
        self._frame_script()
        if self.timeline is None:
            return
        ops = self.ops
        spawn = self._spawn
        if active is not None:
            spawn = spawn & active
        if not ops.any(spawn):
            return
        cfg, s = self.config, self._frame
        speed, y = ops.take(self._spawn_v, s), ops.take(self._spawn_y, s)
        x = self.ego.x + cfg.vehicle_length_m + speed * cfg.leader_entry_headway_s
        stages = self.script.stages
        for k, x_k, y_k, v_k, stage_k in ops.select(spawn, x, y, speed, self.stage):
            self.vehicles.place(1, k, x_k, y_k, v_k)
            # The stage's ramps lie where its leader appears (a simulator trigger).
            stage = stages[stage_k]
            self.ramps[k].append(RampLayout(stage_k, x_k, x_k + v_k * (stage.merge_end_s - stage.start_s),
                                            x_k + v_k * (stage.exit_start_s - stage.start_s),
                                            x_k + v_k * (stage.removal_s - stage.start_s)))

    def _check_collision(self):
        cfg, ego, leader = self.config, self.ego, self.leader
        length = cfg.vehicle_length_m
        hit = self.leader_present & (abs(leader.x - ego.x) < length) & \
            (abs(leader.y - ego.y) < 0.5 * (cfg.ego_width_m + cfg.leader_width_m))
        if self.traffic.count:
            near = self.traffic.hits_ego(ego.x, ego.y, cfg.ego_width_m)
            if near is not None:
                hit = hit | self.ops.of_batch(near)
        return hit

    # -- flags, observation and info ------------------------------------------------------
    @property
    def off_road(self):
        y = self.ego.y  # never NaN: the same as not (right <= y <= left)
        return (y < self._right_edge) | (y > self._left_edge)

    @property
    def safe_boundary_crossed(self):
        return abs(self.ego.y) > self._half_safe

    def _leader_lane_y(self):
        y = self.leader.y
        if self.scalar:
            return 0.0 if y > self._lane_split else self._lane_centres[0].item()
        # np.where(y > -w / 2, 0.0, -w) as a lookup (NaN included), without where's broadcasting.
        return self._lane_centres.take((y > self._lane_split).view(np.int8))

    def observe(self) -> np.ndarray:
        """The hwp observation (:mod:`hwp_env.observation`): ``(18,)`` float32, or ``(n, 18)``."""
        ops, cfg, ego, leader = self.ops, self.config, self.ego, self.leader
        length = cfg.vehicle_length_m
        present = self.leader_present
        out = [0.0] * _N_OBS if self.scalar else np.empty((_N_OBS, self.n))
        ego_lateral_speed, leader_lateral_speed = self.vehicles.lateral_speeds()
        out[0], out[1], out[2], out[3], out[4] = ego.v, ego.a, ego.y, ego.psi, ego_lateral_speed
        out[5] = present
        out[6] = leader.x - ego.x - length
        out[7] = leader.v - ego.v
        out[8] = leader.y - self._leader_lane_y()
        out[9] = leader_lateral_speed
        out[10] = self.phase == _SETTLED
        out[11] = leader.y
        if not ops.all(present):
            ops.blank(out, 6, 12, present, _ABSENT_LEADER)
        traffic = self.traffic
        found_front, col_front, found_rear, col_rear = map(ops.of_batch, traffic.neighbour_columns(1, ego.x))
        half = 0.5 * (length + traffic.length_m)
        ego_x, ego_v = ego.x, ego.v
        for row, found, col, ahead in ((12, found_front, col_front, True), (15, found_rear, col_rear, False)):
            out[row] = found
            if traffic.count:
                # A flat index into the (copies, vehicles) arrays: a Python int for one copy.
                x = traffic.x.take(col)
                # (x - ego) ahead and (ego - x) behind: -(a - b) is b - a exactly in IEEE.
                out[row + 1] = (x - ego_x if ahead else ego_x - x) - half
                out[row + 2] = traffic.v.take(col) - ego_v
            if not ops.all(found):
                ops.blank(out, row + 1, row + 3, found, _ABSENT_VEHICLE)
        return pack_observation(out)

    def info_values(self) -> dict[str, Any]:
        """The info keys but ``case``: Python values (floats) or arrays over the copies; NaN for None."""
        ops, cfg, ego, leader = self.ops, self.config, self.ego, self.leader
        present = self.leader_present
        case_index = offset_index = ops.copy(self._minus_one)
        if self.script is not None:
            case_index = ops.where(present, ops.take(self._case_of_segment, self.segment), -1)
            offset_index = ops.take(self._offset_of_case, case_index)
        nan, copy = math.nan, ops.copy
        lane_y = self._leader_lane_y()
        gap = leader.x - ego.x - cfg.vehicle_length_m
        # gap / max(v, 0.1) is gap / v wherever it is used, and never divides by zero.
        headway = ops.where(present & (ego.v > 0.1), gap / ops.maximum(ego.v, 0.1), nan)
        return {
            "step": copy(self.steps), "time_s": self.steps * self.dt,
            "stage_index": ops.where(present, self.stage, -1), "case_index": case_index,
            "offset_index": offset_index,
            "ego_x_m": copy(ego.x), "ego_lateral_offset_m": copy(ego.y), "ego_speed_mps": copy(ego.v),
            "ego_accel_mps2": copy(ego.a), "ego_heading_rad": copy(ego.psi), "ego_steering_rad": copy(ego.steering),
            "ego_lateral_reference_m": copy(self.reference if self._reference_mode else self._nan),
            "leader_present": copy(present), "collision": copy(self.collision), "off_road": self.off_road,
            "safe_boundary_crossed": self.safe_boundary_crossed,
            "leader_x_m": ops.where(present, leader.x, nan),
            "leader_lateral_offset_m": ops.where(present, leader.y - lane_y, nan),
            "leader_lane_position_m": ops.where(present, leader.y, nan),
            "leader_speed_mps": ops.where(present, leader.v, nan),
            "leader_accel_mps2": ops.where(present, leader.a, nan),
            "leader_settled": present & (self.phase == _SETTLED),
            "leader_offset_reference_m": ops.where(present, self._leader_ref[0] - lane_y, nan),
            "gap_m": ops.where(present, gap, nan), "time_headway_s": headway,
        }

    def info_dict(self, values: dict[str, Any]) -> dict[str, Any]:
        """One copy's info dict from its Python values (NaN -> None), with its :class:`CaseLabel`."""
        out: dict[str, Any] = {}
        for key in INFO_KEYS:
            if key == "case":
                case = values["case_index"]
                out[key] = self.script.cases[case] if case >= 0 else None
            else:
                value = values[key]
                out[key] = None if value != value else value
        return out
