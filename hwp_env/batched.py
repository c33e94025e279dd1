"""N copies of an hwp scenario stepped together in numpy: the core of the batched simulator.

:class:`BatchedScenario` holds the state of every copy in arrays (ego and leader bicycles,
the leader script position, the adjacent traffic as a :class:`~hwp_env.traffic.TrafficBatch`)
and advances them with the laws the single env uses (:mod:`hwp_env.dynamics`,
:class:`~hwp_env.scenario.LeaderTimeline`, :mod:`hwp_env.reward`), so copy ``k`` seeded
like ``gymnasium.make(...).reset(seed=...)`` and given the same actions reproduces it bit
for bit (``tests/hwp_env/test_batched.py``). No Gymnasium here: the SB3 ``VecEnv`` and the
Gymnasium ``VectorEnv`` around it are in :mod:`hwp_env.vector`. Design: ``docs/batched.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig
from hwp_env.dynamics import (
    ARRAY_OPS,
    bicycle_step_array,
    lateral_tracking_steering_array,
)
from hwp_env.errors import ConfigError
from hwp_env.observation import SENSOR_RANGE_M, pack_observation
from hwp_env.reward import driving_reward_array
from hwp_env.scenario import PHASES, LeaderScript
from hwp_env.traffic import TrafficBatch
from hwp_env.units import KMH

__all__ = ["BatchedScenario", "MAX_REFERENCE_RATE_MPS"]

#: In reference mode the feed-forward lateral speed of the commanded offset is capped [m/s].
MAX_REFERENCE_RATE_MPS = 1.5
_SETTLED = PHASES.index("settled")
#: What the observation reads for an absent leader (its fields 6-11) and vehicle (gap, speed).
_ABSENT_LEADER = np.array([[SENSOR_RANGE_M], [0.0], [0.0], [0.0], [0.0], [0.0]])
_ABSENT_VEHICLE = np.array([[SENSOR_RANGE_M], [0.0]])
_STATE = ("x", "y", "psi", "v", "a", "beta", "steering")  # of a bicycle, and its input
_any, _all = np.logical_or.reduce, np.logical_and.reduce  # ndarray.any/all without their wrappers


class _Bicycles:
    """Kinematic-bicycle states of the egos (row 0) and the leaders (row 1): ``(2, n)`` arrays.

    Both rows step in one numpy pass (one call per law instead of two); ``rows`` gives each
    row the single env's attribute names (:class:`_Vehicle`).
    """

    def __init__(self, n: int) -> None:
        self.rows = (_Vehicle(self, 0), _Vehicle(self, 1))
        for name in _STATE:
            self._set(name, np.zeros((2, n)))

    def _set(self, name: str, value: np.ndarray) -> None:
        # The rows' views are plain attributes, rebound here: a step reads them about 30
        # times, and a property making the view on each read cost more than the rebinding.
        setattr(self, name, value)
        ego, leader = self.rows
        setattr(ego, name, value[0])
        setattr(leader, name, value[1])

    def step(self, accel: np.ndarray, steering: np.ndarray, dt: float, length: float,
             mask: np.ndarray | None) -> None:
        """One step of every bicycle (of the copies in ``mask``, if given; the others keep their state)."""
        new = bicycle_step_array(self.x, self.y, self.psi, self.v, accel, steering, dt, length) + (steering,)
        if mask is None:
            for name, value in zip(_STATE, new):
                self._set(name, value)
        else:
            for name, value in zip(_STATE, new):
                self._set(name, np.where(mask, value, getattr(self, name)))

    @property
    def lateral_speed(self) -> np.ndarray:
        return self.v * ARRAY_OPS.sin(self.psi + self.beta)


class _Vehicle:
    """One row of a :class:`_Bicycles` (every copy's ego, or every copy's leader) as ``(n,)`` views:
    ``x``, ``y``, ``psi``, ``v``, ``a``, ``beta``, ``steering``, set by the pair."""

    def __init__(self, pair: _Bicycles, row: int) -> None:
        self.pair, self.row = pair, row

    def place(self, rows, x, y, v) -> None:
        """A vehicle at rest on its course: ``x``, ``y``, speed ``v``, heading and inputs 0."""
        pair, i = self.pair, self.row
        for name in _STATE:
            getattr(pair, name)[i, rows] = 0.0
        pair.x[i, rows], pair.y[i, rows], pair.v[i, rows] = x, y, v


class BatchedScenario:
    """The state and dynamics of ``len(rngs)`` copies of one scenario.

    Args:
        config: the scenario configuration (shared by every copy).
        rngs: one generator per copy; copy ``k`` draws from ``rngs[k]`` exactly what a
            single env with that ``np_random`` draws. Replace ``rngs[k]`` to reseed a copy.
        has_leader: FollowingDriving (True) or FreeDriving (False).
    """

    def __init__(self, config: ScenarioConfig, rngs: list[np.random.Generator], has_leader: bool = True) -> None:
        if not rngs:
            raise ConfigError("n_envs must be at least 1")
        if config.observation is not None:
            raise ConfigError("the batched simulator returns the hwp observation vector only; drop the config "
                              "key 'observation' (highway-env observations need gymnasium.make)")
        self.config, self.rngs, self.n = config, rngs, len(rngs)
        self.script = LeaderScript(config) if has_leader else None
        self.dt = config.simulation_dt_s
        duration = self.script.duration_s if self.script is not None else config.duration_s
        self.max_steps = int(round(duration / self.dt))
        self.timeline = self.script.timeline(self.dt, self.max_steps + 2) if self.script is not None else None
        if self.script is not None:
            self._case_of_segment = np.array([g.case_index for g in self.script.segments])
            self._offset_of_case = np.array([c.offset_index for c in self.script.cases] + [-1])
            tl = self.timeline
            # Contiguous per-frame tables: ``take`` from each is cheaper than one gather of rows
            # from a stacked table (and its rows come out contiguous).
            self._script_tables = tuple(np.ascontiguousarray(a) for a in (tl.stage, tl.phase, tl.segment,
                                                                          tl.spawn, tl.present))
            self._reference_table = np.ascontiguousarray(tl.reference.T)  # (3, frames)
        self._half_safe = 0.5 * config.lane_width_m - SAFE_BOUNDARY_MARGIN_M - 0.5 * config.ego_width_m
        self._left_edge = (config.lanes_count - 0.5) * config.lane_width_m
        self._right_edge = -0.5 * config.lane_width_m
        # The leader's lane: the ego lane (centre 0) left of this line, else the ramp lane.
        self._lane_split = -0.5 * config.lane_width_m
        self._lane_centres = np.array([-config.lane_width_m, 0.0])
        self.traffic = TrafficBatch(config, rngs)
        n = self.n
        self.vehicles = _Bicycles(n)
        self.ego, self.leader = self.vehicles.rows
        self._accel = np.zeros((2, n))  # row 1, the leaders' acceleration, stays 0
        self._steering = np.zeros((2, n))
        self.steps = np.zeros(n, dtype=np.int64)
        self.collision = np.zeros(n, dtype=bool)
        self.reference = np.zeros(n)
        self.reference_rate = np.zeros(n)
        self._frame_script()

    # -- episode -------------------------------------------------------------------------
    def reset(self, rows: np.ndarray | None = None) -> None:
        """Start a new episode in ``rows`` (default: every copy), drawing from their generators."""
        rows = np.arange(self.n) if rows is None else np.asarray(rows)
        cfg = self.config
        self.ego.place(rows, 0.0, 0.0, cfg.ego_initial_speed_kmh * KMH)
        self.steps[rows] = 0
        self.collision[rows] = False
        self.reference[rows] = 0.0
        self.reference_rate[rows] = 0.0
        self.traffic.reset(self.ego.x, rows.tolist())
        mask = np.zeros(self.n, dtype=bool)
        mask[rows] = True
        self._update_leader(mask)

    def step(self, actions: np.ndarray, rows: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One action per copy: ``(obs, reward, terminated, truncated)``, no auto-reset.

        Args:
            actions: ``(n, 2)`` in [-1, 1] (clipped), as the single env's action.
            rows: a bool mask of the copies that move (default: all); the others keep their
                vehicles, traffic and frame (a copy whose episode ended inside a held action).
        """
        act = np.asarray(actions, dtype=np.float64).reshape(self.n, 2)
        if not _all(np.isfinite(act), axis=None):
            raise ValueError("actions must be finite")
        u = np.minimum(np.maximum(act, -1.0), 1.0)
        cfg = self.config
        accel = u[:, 0] * cfg.accel_range_mps2
        steer_max = cfg.steering_range_rad
        reference_mode = cfg.action_mode != "control"
        steering = u[:, 1] * steer_max
        if reference_mode:
            reference = u[:, 1] * cfg.reference_range_m
            rate = np.where(self.steps > 0, (reference - self.reference) / cfg.policy_dt_s, 0.0)
            self.reference_rate = np.minimum(np.maximum(rate, -MAX_REFERENCE_RATE_MPS), MAX_REFERENCE_RATE_MPS)
            self.reference = reference
        active = None if rows is None or _all(rows) else np.asarray(rows, dtype=bool).copy()
        for _ in range(cfg.frames_per_action):
            if reference_mode:
                ego = self.ego
                steering = lateral_tracking_steering_array(ego.y, ego.psi, ego.v, self.reference,
                                                           self.reference_rate, length_m=cfg.vehicle_length_m)
                steering = np.minimum(np.maximum(steering, -steer_max), steer_max)
            self._simulate_frame(accel, steering, active)
            # As the single env, a copy stops simulating the rest of an action on a collision.
            if _any(self.collision):
                active = ~self.collision if active is None else active & ~self.collision
                if not active.any():
                    break
        obs = self.observe()
        crashed = self.collision | self.off_road
        truncated = ~crashed & (self.steps >= self.max_steps)
        reward = driving_reward_array(cfg, self.ego.v, self.ego.y, self.safe_boundary_crossed, crashed)
        return obs, reward, crashed, truncated

    def _simulate_frame(self, accel: np.ndarray, steering: np.ndarray, active: np.ndarray | None) -> None:
        cfg, dt = self.config, self.dt
        length = cfg.vehicle_length_m
        self._accel[0] = accel
        self._steering[0] = steering
        if _any(self.leader_present):
            leader = self.leader
            ref = self._leader_ref
            self._steering[1] = lateral_tracking_steering_array(leader.y, leader.psi, leader.v, ref[0],
                                                                ref[1], ref[2], length_m=length)
        else:
            self._steering[1] = 0.0
        # Every copy's leader bicycle moves with the egos (exactly as the single env's where one
        # exists); where none exists its state is unused and reset when the next one appears.
        self.vehicles.step(self._accel, self._steering.copy(), dt, length, active)
        ego = self.ego
        self.traffic.step(dt, ego.x, ego.y, ego.v, cfg.ego_width_m, active)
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
            self.stage = np.full(self.n, -1)
            self.phase = np.zeros(self.n, dtype=np.int64)
            self.segment = np.zeros(self.n, dtype=np.int64)
            self._leader_ref = np.zeros((3, self.n))
            self._spawn = self.leader_present = np.zeros(self.n, dtype=bool)
            return
        self._frame = s = np.minimum(self.steps, self.timeline.size - 1)
        stage, phase, segment, spawn, present = self._script_tables
        self.stage, self.phase, self.segment = stage.take(s), phase.take(s), segment.take(s)
        self._spawn, self.leader_present = spawn.take(s), present.take(s)
        self._leader_ref = self._reference_table.take(s, axis=1)  # offset, rate, acceleration: (3, n)

    def _update_leader(self, active: np.ndarray | None) -> None:
        """The leader script at each copy's frame: spawn (``active`` copies only) and removal."""
        self._frame_script()
        if self.timeline is None:
            return
        tl, s = self.timeline, self._frame
        spawn = self._spawn
        if active is not None:
            spawn &= active
        if _any(spawn):
            cfg = self.config
            rows = np.flatnonzero(spawn)
            speed = tl.spawn_speed_mps[s[rows]]
            x = self.ego.x[rows] + cfg.vehicle_length_m + speed * cfg.leader_entry_headway_s
            self.leader.place(rows, x, tl.spawn_lateral_m[s[rows]], speed)

    def _check_collision(self) -> np.ndarray:
        cfg, ego, leader = self.config, self.ego, self.leader
        length = cfg.vehicle_length_m
        hit = self.leader_present & (np.abs(leader.x - ego.x) < length) & \
            (np.abs(leader.y - ego.y) < 0.5 * (cfg.ego_width_m + cfg.leader_width_m))
        traffic = self.traffic
        if traffic.count:
            # The lateral overlap depends on the lane only: test the lanes, then their vehicles.
            lanes = traffic.lanes_overlapping(ego.y, cfg.ego_width_m)
            if lanes is not None:
                near = (np.abs(traffic.x - ego.x[:, None]) < 0.5 * (length + traffic.length_m)) & \
                       np.repeat(lanes, traffic.per_lane, axis=1)
                hit = hit | near.any(axis=1)
        return hit

    # -- observation and info -------------------------------------------------------------
    @property
    def off_road(self) -> np.ndarray:
        y = self.ego.y  # never NaN: the same as not (right <= y <= left)
        return (y < self._right_edge) | (y > self._left_edge)

    @property
    def safe_boundary_crossed(self) -> np.ndarray:
        return np.abs(self.ego.y) > self._half_safe

    def _leader_lane_y(self) -> np.ndarray:
        # np.where(y > -w / 2, 0.0, -w) as a lookup (NaN included), without where's broadcasting.
        return self._lane_centres.take((self.leader.y > self._lane_split).view(np.int8))

    def observe(self) -> np.ndarray:
        """``(n, 18)`` float32 observations, each the single env's (:mod:`hwp_env.observation`)."""
        cfg, ego, leader = self.config, self.ego, self.leader
        length = cfg.vehicle_length_m
        present = self.leader_present
        out = np.empty((18, self.n))
        lateral_speed = self.vehicles.lateral_speed
        out[0], out[1], out[2], out[3], out[4] = ego.v, ego.a, ego.y, ego.psi, lateral_speed[0]
        out[5] = present
        out[6] = leader.x - ego.x - length
        out[7] = leader.v - ego.v
        out[8] = leader.y - self._leader_lane_y()
        out[9] = lateral_speed[1]
        out[10] = self.phase == _SETTLED
        out[11] = leader.y
        if not _all(present):
            out[6:12, ~present] = _ABSENT_LEADER
        traffic = self.traffic
        found_front, col_front, found_rear, col_rear = traffic.neighbour_columns(1, ego.x)
        half = 0.5 * (length + traffic.length_m)
        ego_x, ego_v = ego.x, ego.v
        for row, found, col, ahead in ((12, found_front, col_front, True), (15, found_rear, col_rear, False)):
            out[row] = found
            if traffic.count:
                x = traffic.x.take(col)
                # (x - ego) ahead and (ego - x) behind: -(a - b) is b - a exactly in IEEE.
                out[row + 1] = (x - ego_x if ahead else ego_x - x) - half
                out[row + 2] = traffic.v.take(col) - ego_v
            if not _all(found):
                out[row + 1:row + 3, ~found] = _ABSENT_VEHICLE
        return pack_observation(out)

    def info_arrays(self) -> dict[str, np.ndarray]:
        """The single env's ``info`` keys as arrays over the copies (NaN where the env says None)."""
        cfg, ego, leader = self.config, self.ego, self.leader
        present = self.leader_present
        case_index = np.full(self.n, -1)
        offset_index = np.full(self.n, -1)
        if self.script is not None:
            case_index = np.where(present, self._case_of_segment[self.segment], -1)
            offset_index = self._offset_of_case[case_index]
        nan = np.nan
        lane_y = self._leader_lane_y()
        gap = leader.x - ego.x - cfg.vehicle_length_m
        with np.errstate(divide="ignore", invalid="ignore"):
            headway = np.where(present & (ego.v > 0.1), gap / ego.v, nan)
        info: dict[str, np.ndarray] = {
            "step": self.steps.copy(), "time_s": self.steps * self.dt,
            "stage_index": np.where(present, self.stage, -1), "case_index": case_index,
            "offset_index": offset_index,
            "ego_x_m": ego.x.copy(), "ego_lateral_offset_m": ego.y.copy(), "ego_speed_mps": ego.v.copy(),
            "ego_accel_mps2": ego.a.copy(), "ego_heading_rad": ego.psi.copy(), "ego_steering_rad": ego.steering.copy(),
            "ego_lateral_reference_m": self.reference.copy() if cfg.action_mode != "control" else np.full(self.n, nan),
            "leader_present": present.copy(), "collision": self.collision.copy(), "off_road": self.off_road,
            "safe_boundary_crossed": self.safe_boundary_crossed,
            "leader_x_m": np.where(present, leader.x, nan),
            "leader_lateral_offset_m": np.where(present, leader.y - lane_y, nan),
            "leader_lane_position_m": np.where(present, leader.y, nan),
            "leader_speed_mps": np.where(present, leader.v, nan),
            "leader_accel_mps2": np.where(present, leader.a, nan),
            "leader_settled": present & (self.phase == _SETTLED),
            "leader_offset_reference_m": np.where(present, self._leader_ref[0] - lane_y, nan),
            "gap_m": np.where(present, gap, nan), "time_headway_s": headway,
        }
        return info

    def info(self, k: int, arrays: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
        """Copy ``k``'s info dict, as the single env's (Python scalars, None, the CaseLabel)."""
        arrays = self.info_arrays() if arrays is None else arrays
        out: dict[str, Any] = {}
        for key, values in arrays.items():
            value = values[k].item()
            out[key] = None if isinstance(value, float) and value != value else value
        case = out["case_index"]
        out["case"] = self.script.cases[case] if case >= 0 else None
        return out
