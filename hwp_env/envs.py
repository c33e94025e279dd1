"""The hwp scenarios on highway-env: one env class per :data:`hwp_env.scenario.SCENARIOS` entry.

Each subclasses highway-env's :class:`~highway_env.envs.common.abstract.AbstractEnv` for its
road network, rendering and viewer, and replaces its per-step machinery (pandas
observation, per-vehicle lane search, object-per-vehicle traffic) with the hwp world
(:mod:`hwp_env.world`) on Python floats, the code the batched simulator runs on arrays:

* the ego and the leader are kinematic bicycles with highway-env's equations
  (``Vehicle.step``: centre of gravity at half length, Euler integration), integrated in
  the road frame of the straight highway;
* the adjacent traffic is vectorised (:mod:`hwp_env.traffic`);
* the observation is a numpy vector (:mod:`hwp_env.observation`).

highway-env ``Vehicle`` objects and lanes are built only when a frame is rendered.
"""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.envs.common import observation as hw_obs
from highway_env.envs.common.abstract import AbstractEnv

from hwp_env.checks import check_known_keys
from hwp_env.config import SAFE_BOUNDARY_MARGIN_M, ScenarioConfig, make_config
from hwp_env.dynamics import SCALAR_OPS
from hwp_env.errors import ConfigError
from hwp_env.observation import OBSERVATION_FIELDS, observation_bounds, observation_table
from hwp_env.rendering import RenderScene
from hwp_env.scenario import FOLLOWING_DRIVING, PHASES, SCENARIOS, CaseLabel, LeaderScript, Scenario
from hwp_env.scene import SceneState, VehiclePose
from hwp_env.traffic import AdjacentTraffic
from hwp_env.world import World

__all__ = ["HighwayScenarioEnv", "ENV_CLASSES", "SAFE_BOUNDARY_MARGIN_M",
           *(s.class_name for s in SCENARIOS.values())]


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
    """Base class of the hwp scenarios; see :class:`FollowingDrivingEnv` for the documentation.

    The simulation is a :class:`~hwp_env.world.World` on Python floats (the batched
    simulator's code on one copy); this class adds Gymnasium's contract, highway-env's
    observation types and rendering.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 50}
    #: Bumped whenever the scenario's behaviour changes (see Version History).
    SCENARIO_VERSION = "0"
    #: The registry entry this class runs (set per subclass by :func:`_env_class`).
    scenario: Scenario = FOLLOWING_DRIVING

    def __init__(self, config: ScenarioConfig | dict[str, Any] | None = None,
                 render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode = {render_mode!r} must be None or one of {self.metadata['render_modes']}")
        # The world's generator list: reset() puts this episode's np_random in it.
        self._rngs: list[np.random.Generator | None] = [None]
        self._set_scenario_config(make_config(config))
        self._seed: int | None = None
        super().__init__(config=dict(_RENDER_CONFIG), render_mode=render_mode)
        self.metadata = dict(self.metadata, render_fps=self.scenario_config.policy_frequency_hz)
        # highway-env's __init__ calls reset() itself; the user's first reset() starts the
        # first episode, and step() before it is an error, not an unseeded episode.
        self._episode_started = False

    # -- configuration -------------------------------------------------------------------
    def _set_scenario_config(self, config: ScenarioConfig) -> None:
        self.scenario_config = config
        self._world = World(config, self.scenario, self._rngs, SCALAR_OPS)
        self._traffic = AdjacentTraffic(self._world.traffic)
        self._dt = config.simulation_dt_s

    @property
    def episode_duration_s(self) -> float:
        """Length of an episode [s]: the leader script, or ``duration_s`` for FreeDriving."""
        return self._world.scenario.episode_duration_s(self.scenario_config, self._world.script)

    @property
    def cases(self) -> tuple[CaseLabel, ...]:
        """The labelled cases of an episode (20 by default; none in FreeDriving)."""
        return self._world.script.cases if self._world.script is not None else ()

    @property
    def script(self) -> LeaderScript | None:
        return self._world.script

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
        cfg, world = self.scenario_config, self._world
        ego, leader, present = world.ego, world.leader, world.leader_present
        length = cfg.vehicle_length_m
        return SceneState(
            time_s=world.steps * self._dt,
            ego=VehiclePose(ego.x, ego.y, ego.psi, ego.v, length, cfg.ego_width_m),
            leader=VehiclePose(leader.x, leader.y, leader.psi, leader.v, length, cfg.leader_width_m)
            if present else None,
            leader_stage=world.stage if present else -1,
            leader_settled=present and PHASES[world.phase] == "settled",
            traffic=self._traffic_snapshot(),
            ramps=tuple(world.ramps[0]),
            collision=world.collision,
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
        self._rngs[0] = self.np_random
        self._world.reset()
        self.steps = 0
        self.time = 0.0
        self.done = False
        self._render_scene = None
        self.road = None
        self.controlled_vehicles = []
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
        u_accel, u_lateral = act.tolist()
        world = self._world
        obs, reward, terminated, truncated = world.step_controls(
            min(max(u_accel, -1.0), 1.0), min(max(u_lateral, -1.0), 1.0))
        self.steps = world.steps
        self.time = self.steps * self._dt
        if self.observation_type is not None:
            obs = self._observe()
        info = self._info()
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # -- observation, info ---------------------------------------------------------------
    def _observe(self) -> np.ndarray:
        if self.observation_type is not None:
            self._mirror_road()
            return self.observation_type.observe()
        return self._world.observe()

    def _info(self) -> dict[str, Any]:
        return self._world.info_dict(self._world.info_values())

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


def _env_class(scenario: Scenario) -> type[HighwayScenarioEnv]:
    """The env class of a registry entry: its name, its scenario and its docstring."""
    doc = scenario.title + _DOC_SECTIONS.format(description=scenario.description, table=_TABLE,
                                                n_obs=len(OBSERVATION_FIELDS), truncation=scenario.truncation)
    return type(scenario.class_name, (HighwayScenarioEnv,),
                {"scenario": scenario, "__doc__": doc, "__module__": __name__, "__qualname__": scenario.class_name})


#: The env class of every registered scenario, by id; each is also a module attribute
#: (``hwp_env.envs.FollowingDrivingEnv``), the entry point of its Gymnasium id.
ENV_CLASSES: dict[str, type[HighwayScenarioEnv]] = {env_id: _env_class(s) for env_id, s in SCENARIOS.items()}
globals().update({cls.__name__: cls for cls in ENV_CLASSES.values()})
