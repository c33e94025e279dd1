"""The two hwp scenarios on highway-env: ``hwp/FollowingDriving-v0`` and ``hwp/FreeDriving-v0``.

Both subclass highway-env's :class:`~highway_env.envs.common.abstract.AbstractEnv` for its
road network, rendering and viewer, and replace its per-step machinery (pandas
observation, per-vehicle lane search, object-per-vehicle traffic) with a lean simulation:

* the ego and the leader are kinematic bicycles with highway-env's equations
  (``Vehicle.step``: centre of gravity at half length, Euler integration), integrated in
  the road frame of the straight highway;
* the adjacent traffic is vectorised (:mod:`hwp_env.traffic`);
* the observation is a numpy vector (:mod:`hwp_env.observation`).

highway-env ``Vehicle`` objects and lanes are built only when a frame is rendered.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from hwp_env.batched import MAX_REFERENCE_RATE_MPS
from hwp_env.dynamics import KinematicBicycle, lateral_tracking_steering
from hwp_env.units import KMH
from hwp_env.checks import check_known_keys
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.errors import ConfigError
from hwp_env.observation import (OBSERVATION_FIELDS, SENSOR_RANGE_M, observation_bounds, observation_table,
                                 pack_observation)
from hwp_env.reward import driving_reward
from hwp_env.scenario import PHASES, CaseLabel, LeaderScript
from hwp_env.scene import RampLayout, SceneState, VehiclePose
from hwp_env.traffic import AdjacentTraffic

__all__ = ["HighwayScenarioEnv", "FollowingDrivingEnv", "FreeDrivingEnv", "SAFE_BOUNDARY_MARGIN_M"]


_RENDER_CONFIG = {
    "screen_width": 1000,
    "screen_height": 180,
    "centering_position": [0.35, 0.5],
    "scaling": 6.0,
    "show_trajectories": False,
    "render_agent": True,
    "offscreen_rendering": None,
    "manual_control": False,
    "real_time_rendering": False,
}


class HighwayScenarioEnv(AbstractEnv):
    """Base class of the hwp scenarios; see :class:`FollowingDrivingEnv` for the documentation."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 50}
    #: Bumped whenever the scenario's behaviour changes (see Version History).
    SCENARIO_VERSION = "0"
    has_leader = True

    def __init__(self, config: ScenarioConfig | dict[str, Any] | None = None,
                 render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode = {render_mode!r} must be None or one of {self.metadata['render_modes']}")
        self._set_scenario_config(make_config(config))
        self._traffic: AdjacentTraffic | None = None
        self._seed: int | None = None
        super().__init__(config=dict(_RENDER_CONFIG), render_mode=render_mode)
        self.metadata = dict(self.metadata, render_fps=self.scenario_config.policy_frequency_hz)
        # highway-env's __init__ calls reset() itself; the user's first reset() starts the
        # first episode, and step() before it is an error, not an unseeded episode.
        self._episode_started = False

    # -- configuration -------------------------------------------------------------------
    def _set_scenario_config(self, config: ScenarioConfig) -> None:
        self.scenario_config = config
        self._script = LeaderScript(config) if self.has_leader else None
        self._frames = config.frames_per_action
        self._dt = config.simulation_dt_s
        self._max_steps = int(round(self.episode_duration_s / self._dt))
        # The script per frame, once per config; Python lists, read one element per frame.
        self._timeline = None
        if self._script is not None:
            tl = self._script.timeline(self._dt, self._max_steps + 2)
            self._timeline = (tl.spawn.tolist(), tl.present.tolist(), tl.segment.tolist(), tl.stage.tolist(),
                              [PHASES[p] for p in tl.phase.tolist()], [tuple(r) for r in tl.reference.tolist()],
                              tl.spawn_lateral_m.tolist(), tl.spawn_speed_mps.tolist())
        self._ego_half_safe = 0.5 * config.lane_width_m - SAFE_BOUNDARY_MARGIN_M - 0.5 * config.ego_width_m
        self._road_left_edge = (config.lanes_count - 0.5) * config.lane_width_m
        self._road_right_edge = -0.5 * config.lane_width_m

    @property
    def episode_duration_s(self) -> float:
        """Length of an episode [s]: the leader script, or ``duration_s`` for FreeDriving."""
        if self._script is not None:
            return self._script.duration_s
        return self.scenario_config.duration_s

    @property
    def cases(self) -> tuple[CaseLabel, ...]:
        """The labelled cases of an episode (20 by default; none in FreeDriving)."""
        return self._script.cases if self._script is not None else ()

    @property
    def script(self) -> LeaderScript | None:
        return self._script

    def traffic_snapshot(self) -> dict[str, np.ndarray | float]:
        """The adjacent traffic now (copies), for loggers and exporters.

        Returns:
            ``vehicle_id`` (unique within the episode: a vehicle that wraps around the
            periodic traffic window is a new vehicle), ``x_m`` (centre, along the road),
            ``lateral_m`` (centre, from the ego-lane centre, + left), ``speed_mps``,
            ``accel_mps2``, ``lane`` (1 = the lane left of the ego lane, 2 = next, ...),
            and the scalars ``length_m`` and ``width_m``.
        """
        if not getattr(self, "_episode_started", False):
            raise gym.error.ResetNeeded("call reset() before traffic_snapshot()")
        return self._traffic_snapshot()

    def _traffic_snapshot(self) -> dict[str, np.ndarray | float]:
        t = self._traffic
        return {"vehicle_id": t.vehicle_id.copy(), "x_m": t.x.copy(), "lateral_m": t.y.astype(float),
                "speed_mps": t.v.copy(), "accel_mps2": t.accel.copy(), "lane": t.lane.copy(),
                "length_m": t.length_m, "width_m": t.width_m}

    def scene(self) -> SceneState:
        """The world now, read-only: what every view draws (see :mod:`hwp_env.scene`)."""
        if not getattr(self, "_episode_started", False):
            raise gym.error.ResetNeeded("call reset() before scene()")
        return self._scene()

    def _scene(self) -> SceneState:
        cfg, ego, leader = self.scenario_config, self._ego, self._leader
        length = cfg.vehicle_length_m
        return SceneState(
            time_s=self.steps * self._dt,
            ego=VehiclePose(ego.x, ego.y, ego.psi, ego.v, length, cfg.ego_width_m),
            leader=None if leader is None else VehiclePose(leader.x, leader.y, leader.psi, leader.v, length,
                                                           cfg.leader_width_m),
            leader_stage=self._leader_stage if leader is not None else -1,
            leader_settled=leader is not None and self._phase == "settled",
            traffic=self._traffic_snapshot(),
            ramps=tuple(self._ramps),
            collision=self._collision,
            lanes_count=cfg.lanes_count,
            lane_width_m=cfg.lane_width_m,
        )

    def default_config(self) -> dict:  # type: ignore[override]
        # highway-env's own config dict holds only viewer settings here; the scenario is
        # configured by ScenarioConfig.
        config = super().default_config()
        config.update(_RENDER_CONFIG)
        return config

    def define_spaces(self) -> None:
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_type = None
        self.observation_type = _highway_env_observation(self, self.scenario_config)
        if self.observation_type is None:
            low, high = observation_bounds()
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        else:
            self.observation_space = self.observation_type.space()

    def _mirror_road(self):
        """highway-env's road objects mirroring the scene now (built on first use; see rendering)."""
        from hwp_env.rendering import RenderScene

        if self._render_scene is None:
            self._render_scene = RenderScene(self.scenario_config, self.episode_duration_s, self.np_random)
        self.road, ego = self._render_scene.sync(self._scene())
        self.controlled_vehicles = [ego]
        return ego

    # -- episode -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        gym.Env.reset(self, seed=seed)
        if seed is not None:
            self._seed = int(seed)
        if options:
            unknown = set(options) - {"config"}
            if unknown:
                raise ConfigError(f"unknown reset option {sorted(unknown)[0]!r}; the only option is 'config'")
            if "observation" in options["config"]:
                raise ConfigError("the observation cannot change at reset (it fixes the observation space); "
                                  "pass it to gymnasium.make(..., config={'observation': ...})")
            self._set_scenario_config(make_config(self.scenario_config, **options["config"]))
        cfg = self.scenario_config
        self.steps = 0
        self.time = 0.0
        self.done = False
        self._ego = KinematicBicycle(0.0, 0.0, cfg.ego_initial_speed_kmh * KMH)
        self._leader: KinematicBicycle | None = None
        self._leader_stage = -1
        self._segment = 0
        self._leader_ref = (0.0, 0.0, 0.0)
        self._phase = "absent"
        self._reference = None if cfg.action_mode == "control" else 0.0
        self._reference_rate = 0.0
        self._collision = False
        self._traffic = AdjacentTraffic(cfg, self.np_random)
        self._traffic.reset(self._ego.x)
        self._ramps: list[RampLayout] = []
        self._render_scene = None
        self.road = None
        self.controlled_vehicles = []
        self._update_leader(0)
        obs = self._observe()
        self._episode_started = True
        return obs, self._info()

    def step(self, action):
        if not getattr(self, "_episode_started", False):
            raise gym.error.ResetNeeded("call reset() before step()")
        act = np.asarray(action, dtype=np.float64).reshape(-1)
        if act.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {np.shape(action)}")
        if not np.all(np.isfinite(act)):
            raise ValueError(f"action must be finite, got {act.tolist()}")
        u_accel = min(max(float(act[0]), -1.0), 1.0)
        u_lat = min(max(float(act[1]), -1.0), 1.0)
        cfg = self.scenario_config
        accel = u_accel * cfg.accel_range_mps2
        ego = self._ego
        steer_max = cfg.steering_range_rad
        if self._reference is None:
            steering = u_lat * steer_max
        else:
            reference = u_lat * cfg.reference_range_m
            rate = (reference - self._reference) / cfg.policy_dt_s if self.steps else 0.0
            self._reference_rate = min(max(rate, -MAX_REFERENCE_RATE_MPS), MAX_REFERENCE_RATE_MPS)
            self._reference = reference
        for _ in range(self._frames):
            if self._reference is not None:
                steering = lateral_tracking_steering(
                    ego.y, ego.psi, ego.v, self._reference, self._reference_rate,
                    length_m=cfg.vehicle_length_m)
                steering = min(max(steering, -steer_max), steer_max)
            self._simulate_frame(accel, steering)
            if self._collision:
                break
        self.time = self.steps * self._dt
        obs = self._observe()
        info = self._info()
        terminated = bool(info["collision"] or info["off_road"])
        truncated = bool(not terminated and self.steps >= self._max_steps)
        reward = self._reward(info)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _simulate_frame(self, accel: float, steering: float) -> None:
        cfg, dt, ego = self.scenario_config, self._dt, self._ego
        self._ego.step(accel, steering, dt, cfg.vehicle_length_m)
        leader = self._leader
        if leader is not None:
            y_ref, rate, acc = self._leader_ref
            leader_steer = lateral_tracking_steering(
                leader.y, leader.psi, leader.v, y_ref, rate, acc, length_m=cfg.vehicle_length_m)
            leader.step(0.0, leader_steer, dt, cfg.vehicle_length_m)
        self._traffic.step(dt, ego.x, ego.y, ego.v, cfg.ego_width_m)
        self.steps += 1
        self._update_leader(self.steps)
        self._collision = self._collision or self._check_collision()

    def _update_leader(self, frame: int) -> None:
        """Advance the leader script to frame ``frame``: spawn, reference, removal."""
        if self._timeline is None:
            return
        spawn, present, segment, stage, phase, reference, spawn_y, spawn_v = self._timeline
        s = min(frame, len(spawn) - 1)
        if spawn[s]:
            cfg = self.scenario_config
            x = self._ego.x + cfg.vehicle_length_m + spawn_v[s] * cfg.leader_entry_headway_s
            self._leader = KinematicBicycle(x, spawn_y[s], spawn_v[s])
            self._leader_stage = stage[s]
            self._on_leader_spawn(stage[s])
        elif not present[s]:
            self._leader = None
        self._segment, self._leader_stage, self._phase = segment[s], stage[s], phase[s]
        self._leader_ref = reference[s]

    def _on_leader_spawn(self, stage_index: int) -> None:
        """Lay out the stage's ramps where its leader appears (a simulator trigger)."""
        stage = self._script.stages[stage_index]
        x, speed = self._leader.x, self._leader.v
        self._ramps.append(RampLayout(stage_index, x, x + speed * (stage.merge_end_s - stage.start_s),
                                      x + speed * (stage.exit_start_s - stage.start_s),
                                      x + speed * (stage.removal_s - stage.start_s)))

    def _check_collision(self) -> bool:
        cfg, ego = self.scenario_config, self._ego
        length = cfg.vehicle_length_m
        leader = self._leader
        if leader is not None and abs(leader.x - ego.x) < length and \
                abs(leader.y - ego.y) < 0.5 * (cfg.ego_width_m + cfg.leader_width_m):
            return True
        traffic = self._traffic
        if traffic.count:
            hit = (np.abs(traffic.x - ego.x) < 0.5 * (length + traffic.length_m)) & \
                  (np.abs(traffic.y - ego.y) < 0.5 * (cfg.ego_width_m + traffic.width_m))
            return bool(hit.any())
        return False

    # -- observation, info, reward ------------------------------------------------------
    def _leader_in_view(self) -> bool:
        return self._leader is not None and self._leader.x >= self._ego.x

    def _observe(self) -> np.ndarray:
        if self.observation_type is not None:
            self._mirror_road()
            return self.observation_type.observe()
        cfg, ego = self.scenario_config, self._ego
        length = cfg.vehicle_length_m
        obs = [ego.v, ego.a, ego.y, ego.psi, ego.lateral_speed]
        leader = self._leader
        if leader is not None:
            lane_y = 0.0 if leader.y > -0.5 * cfg.lane_width_m else -cfg.lane_width_m
            obs += [1.0, leader.x - ego.x - length, leader.v - ego.v, leader.y - lane_y,
                    leader.lateral_speed, float(self._phase == "settled"), leader.y]
        else:
            obs += [0.0, SENSOR_RANGE_M, 0.0, 0.0, 0.0, 0.0, 0.0]
        traffic = self._traffic
        front, rear = traffic.neighbours(1, ego.x)
        for idx, sign in ((front, 1.0), (rear, -1.0)):
            if idx >= 0:
                gap = sign * (traffic.x[idx] - ego.x) - 0.5 * (length + traffic.length_m)
                obs += [1.0, gap, traffic.v[idx] - ego.v]
            else:
                obs += [0.0, SENSOR_RANGE_M, 0.0]
        return pack_observation(obs)

    def _info(self) -> dict[str, Any]:
        cfg, ego, leader = self.scenario_config, self._ego, self._leader
        t = self.steps * self._dt
        case = self._current_case()
        info: dict[str, Any] = {
            "step": self.steps,
            "time_s": t,
            "stage_index": self._leader_stage if leader is not None else -1,
            "case_index": case.index if case else -1,
            "offset_index": case.offset_index if case else -1,
            "case": case,
            "ego_x_m": ego.x,
            "ego_lateral_offset_m": ego.y,
            "ego_speed_mps": ego.v,
            "ego_accel_mps2": ego.a,
            "ego_heading_rad": ego.psi,
            "ego_steering_rad": ego.steering,
            "ego_lateral_reference_m": self._reference,
            "leader_present": leader is not None,
            "collision": self._collision,
            "off_road": not (self._road_right_edge <= ego.y <= self._road_left_edge),
            "safe_boundary_crossed": abs(ego.y) > self._ego_half_safe,
        }
        if leader is not None:
            lane_y = 0.0 if leader.y > -0.5 * cfg.lane_width_m else -cfg.lane_width_m
            gap = leader.x - ego.x - cfg.vehicle_length_m
            info.update(
                leader_x_m=leader.x, leader_lateral_offset_m=leader.y - lane_y,
                leader_lane_position_m=leader.y, leader_speed_mps=leader.v, leader_accel_mps2=leader.a,
                leader_settled=self._phase == "settled", leader_offset_reference_m=self._leader_ref[0] - lane_y,
                gap_m=gap, time_headway_s=gap / ego.v if ego.v > 0.1 else None)
        else:
            info.update(
                leader_x_m=None, leader_lateral_offset_m=None, leader_lane_position_m=None,
                leader_speed_mps=None, leader_accel_mps2=None, leader_settled=False,
                leader_offset_reference_m=None, gap_m=None, time_headway_s=None)
        return info

    def _current_case(self) -> CaseLabel | None:
        if self._script is None or self._leader is None:
            return None
        seg = self._script.segments[self._segment]
        return self._script.cases[seg.case_index] if seg.case_index >= 0 else None

    def _reward(self, info: dict[str, Any]) -> float:
        """Generic driving reward; see the class docstring (Rewards)."""
        return driving_reward(self.scenario_config, self._ego.v, self._ego.y, info["safe_boundary_crossed"],
                              info["collision"] or info["off_road"])

    # -- rendering -----------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() was called without a render_mode; "
                            'pass render_mode="rgb_array" to gymnasium.make')
            return None
        self._mirror_road()
        return super().render()


def _highway_env_observation(env: HighwayScenarioEnv, config: ScenarioConfig):
    """highway-env's observation type named by ``config.observation`` (None for the hwp vector).

    Its arguments are checked against the type's signature (highway-env itself would
    ignore a misspelt one). The env's highway-env config gets the scenario's rates, which
    ``TimeToCollision`` reads.
    """
    obs_config = config.observation_config
    if obs_config is None:
        return None
    import inspect

    from highway_env.envs.common import observation as hw_obs

    cls = {"Kinematics": hw_obs.KinematicObservation, "OccupancyGrid": hw_obs.OccupancyGridObservation,
           "TimeToCollision": hw_obs.TimeToCollisionObservation}[obs_config["type"]]
    known = [name for name in inspect.signature(cls.__init__).parameters if name not in ("self", "env", "kwargs")]
    check_known_keys([k for k in obs_config if k != "type"], known, f"{obs_config['type']} observation key")
    env.config.update(observation=obs_config, simulation_frequency=config.simulation_frequency_hz,
                      policy_frequency=config.policy_frequency_hz)
    return hw_obs.observation_factory(env, obs_config)


_DOC_SECTIONS = """

    ## Description
    {description}

    The road is a straight highway of ``lanes_count`` lanes (3 by default, 3.75 m wide);
    the ego starts in the rightmost lane at ``ego_initial_speed_kmh``. The lanes to its
    left carry random IDM traffic at ``traffic_density_veh_per_km`` per lane, seeded by
    ``reset(seed=...)``, replenished around the ego, never changing lanes. No lane speed
    limit caps any vehicle (highway-env's lane ``speed_limit`` is not used).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``. ``action_mode="control"`` (default): [longitudinal
    acceleration, front-wheel steering], scaled to ``+-accel_range_mps2`` (5 m/s^2) and
    ``+-steering_range_rad`` (0.05 rad). ``action_mode="reference"``: [acceleration,
    desired lateral offset in the ego lane], the offset scaled to ``+-reference_range_m``
    (1 m) and tracked by the env's lateral controller
    (:func:`hwp_env.dynamics.lateral_tracking_steering`, feed-forward of the offset's
    rate of change, capped at 1.5 m/s). Actions are clipped to [-1, 1]; speed stays in
    [0, 40] m/s (no reversing).

    ## Observation Space
    ``Box(low, high, ({n_obs},), float32)``, clipped to its bounds. Lateral values are ISO
    8855 (+ left) from the ego-lane centre. An absent vehicle reads flag 0, gap 300 m
    (the sensor range) and 0 elsewhere.

{table}

    With ``config={{"observation": {{"type": "Kinematics" | "OccupancyGrid" |
    "TimeToCollision", ...}}}}`` the env returns highway-env's observation of that type
    (its space and shape) instead, computed on highway-env road objects that mirror the
    scene each step (slower; ``docs/batched.md``).

    ## Rewards
    A generic driving reward per step: ``0.1 * min(v / speed_limit, 1)`` (progress)
    ``- 0.05 * min((y / (lane_width / 2))^2, 4)`` (lane centring) ``- 0.05`` while the
    safe boundary is crossed, and ``-10`` on collision or leaving the road. Task-specific
    rewards (personalised headway and lateral behaviour) are wrappers, not part of the env.

    ## Starting State
    Ego at x = 0 in the centre of the rightmost lane, heading along the road, at
    ``ego_initial_speed_kmh`` (90 km/h); traffic on a jittered grid over the window
    around the ego, each vehicle at its own desired speed.

    ## Episode End
    ``terminated`` on a collision (ego body overlapping the leader or a traffic vehicle)
    or when the ego's centre leaves the main carriageway. ``truncated`` {truncation}.

    ## Info
    Per step (Python scalars; ``None`` where a quantity does not exist, e.g. no leader):
    ``step``, ``time_s``, ``stage_index``, ``case_index``, ``offset_index``, ``case``
    (a :class:`~hwp_env.scenario.CaseLabel` or ``None``), ego road-frame state
    (``ego_x_m``, ``ego_lateral_offset_m``, ``ego_speed_mps``, ``ego_accel_mps2``,
    ``ego_heading_rad``, ``ego_steering_rad``, ``ego_lateral_reference_m``), leader state
    (``leader_present``, ``leader_x_m``, ``leader_lateral_offset_m`` in its own lane,
    ``leader_lane_position_m`` from the ego-lane centre, ``leader_speed_mps``,
    ``leader_accel_mps2``, ``leader_settled``, ``leader_offset_reference_m``), ``gap_m``
    (net), ``time_headway_s`` (net gap / ego speed), and the safety flags ``collision``,
    ``off_road`` and ``safe_boundary_crossed`` (an ego body edge beyond the line 0.2 m
    inside the ego lane's markings, paper Fig. 8).

    ## Arguments
    ``gymnasium.make(ENV_ID, config={{...}}, render_mode=None | "rgb_array" | "human")``;
    ``config`` keys are the fields of :class:`hwp_env.config.ScenarioConfig`; an unknown
    key raises :class:`~hwp_env.errors.ConfigError` naming the closest valid key.
    ``reset(seed=..., options={{"config": {{...}}}})`` may change the config (not its
    ``observation``). ``hwp_env.make_batched(n, config, seed)`` runs n copies in numpy.

    ## Version History
    * v0: initial release.
"""


_TABLE = "\n".join("    " + line for line in observation_table().splitlines())


class FollowingDrivingEnv(HighwayScenarioEnv):
    has_leader = True


class FreeDrivingEnv(HighwayScenarioEnv):
    has_leader = False


FollowingDrivingEnv.__doc__ = "Following driving: the paper's four-stage car-following scenario." + \
    _DOC_SECTIONS.format(
        description=(
            "Four stages with the leader at 90, 100, 110 and 120 km/h (``stage_speeds_kmh``).\n"
            "    In each stage a leader appears on an on-ramp ahead of the ego (at\n"
            "    ``leader_entry_headway_s`` time headway), merges into the ego lane, settles, makes\n"
            "    five in-lane lateral offsets (0.2, 0.3, 0.4, 0.5, 0.6 m, alternating left/right;\n"
            "    raised-cosine ramp out, hold, ramp back, settling pause) and leaves by an\n"
            "    off-ramp; a leaderless stretch separates the stages. Each offset is a labelled\n"
            "    *case* (``env.unwrapped.cases``): 20 per episode, in the order of the paper's\n"
            "    Fig. 5 grid. The leader tracks its offset reference with feed-forward."),
        table=_TABLE, n_obs=len(OBSERVATION_FIELDS),
        truncation="when the last leader has left the road (the end of the leader script)")

FreeDrivingEnv.__doc__ = "Free driving: the same road and traffic without a leader." + \
    _DOC_SECTIONS.format(
        description=("No leading vehicle; a 120 km/h speed limit (``speed_limit_kmh``,\n"
                     "    reported in the reward's progress term)."),
        table=_TABLE, n_obs=len(OBSERVATION_FIELDS),
        truncation="after ``duration_s`` (180 s by default)")

