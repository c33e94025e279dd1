"""The hwp scenarios (:data:`SCENARIOS`) and the leader script of FollowingDriving.

Each scenario is one :class:`Scenario` entry, which the Gymnasium registration
(:mod:`hwp_env`), the env classes (:mod:`hwp_env.envs`), the world (:mod:`hwp_env.world`)
and the batched adapters (:mod:`hwp_env.vector`) all read. The leader script: stages,
merges, in-lane offsets, exits, cases.

Pure and simulator-free: from a :class:`~hwp_env.config.ScenarioConfig` it builds the
time line of every stage and the lateral reference the leader tracks, as
:class:`Segment` pieces (constant or raised-cosine), and the 20 :class:`CaseLabel` s.
Lateral positions are from the ego-lane centre, + left; the ramps lie one lane width to
the right. The stage time line and the case windows: ``docs/scenario.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hwp_env.config import ScenarioConfig
from hwp_env.dynamics import ARRAY_OPS, SCALAR_OPS
from hwp_env.errors import ConfigError
from hwp_env.units import KMH

__all__ = ["Scenario", "SCENARIOS", "FOLLOWING_DRIVING", "FREE_DRIVING", "get_scenario", "CaseLabel", "Segment", "LeaderScript", "LeaderTimeline", "PHASES", "STEADY_CASES",
           "steady_following_window", "draw_leader_script", "DRAW_MAGNITUDE_JITTER_M", "DRAW_HOLD_RANGE_S"]

#: Phases of the leader, in the order they occur in a stage.
PHASES = ("absent", "ramp", "merging", "settled", "exiting")

#: The steady car-following part of a stage is its last this many case windows: after the
#: merge (the leader enters at a 2 s headway) an IDM-type follower needs about 40 s to
#: settle on its own headway, which the default ``settle_s`` plus the first cases provide.
STEADY_CASES = 2

#: A drawn script (:func:`draw_leader_script`) moves each offset magnitude by at most this [m].
DRAW_MAGNITUDE_JITTER_M = 0.05
#: A drawn script's holds are uniform in this range [s] (the paper's hold is 3 s).
DRAW_HOLD_RANGE_S = (2.0, 5.0)


@dataclass(frozen=True)
class CaseLabel:
    """One leader offset: a *case* of the paper's Fig. 5 grid.

    Attributes:
        index: case number, ``stage_index * offsets_per_stage + offset_index`` (time order).
        stage_index: stage (column of Fig. 5), 0 = the slowest.
        offset_index: offset within the stage (row of Fig. 5).
        start_s: window start (the offset starts) [s].
        end_s: window end (the settling pause ends) [s].
        magnitude_m: offset magnitude [m].
        direction: +1 left, -1 right.
        stage_speed_kmh: the leader's speed in this stage [km/h].
        hold_s: the hold at the offset [s] (``ScenarioConfig.case_holds_s``).
    """

    index: int
    stage_index: int
    offset_index: int
    start_s: float
    end_s: float
    magnitude_m: float
    direction: int
    stage_speed_kmh: float
    hold_s: float


@dataclass(frozen=True)
class Segment:
    """A piece of the leader's lateral reference: raised cosine from ``y_start_m`` to ``y_end_m``."""

    start_s: float
    end_s: float
    y_start_m: float
    y_end_m: float
    phase: str
    stage_index: int
    case_index: int = -1

    def evaluate(self, t: float) -> tuple[float, float, float]:
        """Reference (position [m], rate [m/s], acceleration [m/s^2]) at time ``t``."""
        if self.y_end_m == self.y_start_m:
            return self.y_start_m, 0.0, 0.0
        return _raised_cosine(SCALAR_OPS, t, self.start_s, self.end_s, self.y_start_m, self.y_end_m)


def _raised_cosine(ops, t, start_s, end_s, y_start_m, y_end_m):
    """Raised cosine from ``y_start_m`` to ``y_end_m`` over ``[start_s, end_s]``: (position, rate, accel)."""
    dy = y_end_m - y_start_m
    duration = end_s - start_s
    u = ops.minimum(ops.maximum((t - start_s) / duration, 0.0), 1.0)
    w = math.pi / duration
    return (y_start_m + dy * 0.5 * (1.0 - ops.cos(math.pi * u)),
            dy * 0.5 * w * ops.sin(math.pi * u),
            dy * 0.5 * w * w * ops.cos(math.pi * u))


@dataclass(frozen=True)
class LeaderTimeline:
    """The leader script sampled at every simulation frame ``s`` (time ``s * dt``).

    What an env needs after frame ``s`` (the single env indexes it with its step count,
    the batched simulator with an array of step counts): the segment and stage in force
    (held after the script's end), the leader's phase (an index into :data:`PHASES`),
    whether a leader is on the road, whether one appears at this frame (at
    ``spawn_lateral_m`` and ``spawn_speed_mps``), and the lateral reference
    (position, rate, acceleration) it tracks until the next frame, evaluated one frame
    ahead. Built once per config by :meth:`LeaderScript.timeline`.
    """

    segment: np.ndarray
    stage: np.ndarray
    phase: np.ndarray
    present: np.ndarray
    spawn: np.ndarray
    spawn_lateral_m: np.ndarray
    spawn_speed_mps: np.ndarray
    reference: np.ndarray

    @property
    def size(self) -> int:
        return int(self.segment.size)


@dataclass(frozen=True)
class StageTimes:
    """Absolute times of one stage [s]."""

    index: int
    speed_kmh: float
    start_s: float
    merge_start_s: float
    merge_end_s: float
    exit_start_s: float
    exit_end_s: float
    removal_s: float


class LeaderScript:
    """The complete leader time line of one FollowingDriving episode.

    Args:
        config: the scenario configuration.
    """

    def __init__(self, config: ScenarioConfig) -> None:
        self.config = config
        w = config.lane_width_m
        ramp_y = -w
        segments: list[Segment] = []
        cases: list[CaseLabel] = []
        stages: list[StageTimes] = []
        n_offsets = len(config.offset_magnitudes_m)
        t = 0.0
        for k, speed in enumerate(config.stage_speeds_kmh):
            start = t
            merge_start = start + config.ramp_run_s
            merge_end = merge_start + config.lane_change_s
            segments.append(Segment(start, merge_start, ramp_y, ramp_y, "ramp", k))
            segments.append(Segment(merge_start, merge_end, ramp_y, 0.0, "merging", k))
            offset_start = merge_end + config.settle_s
            segments.append(Segment(merge_end, offset_start, 0.0, 0.0, "settled", k))
            t = offset_start
            for j, (magnitude, sign, hold) in enumerate(zip(config.offset_magnitudes_m, config.case_signs,
                                                            config.case_holds_s)):
                case_index = k * n_offsets + j
                y = sign * magnitude
                out_end = t + config.offset_ramp_s
                hold_end = out_end + hold
                back_end = hold_end + config.offset_ramp_s
                pause_end = back_end + config.offset_pause_s
                segments += [
                    Segment(t, out_end, 0.0, y, "settled", k, case_index),
                    Segment(out_end, hold_end, y, y, "settled", k, case_index),
                    Segment(hold_end, back_end, y, 0.0, "settled", k, case_index),
                    Segment(back_end, pause_end, 0.0, 0.0, "settled", k, case_index),
                ]
                cases.append(CaseLabel(case_index, k, j, t, pause_end, magnitude, sign, speed, hold))
                t = pause_end
            exit_start = t + config.exit_hold_s
            exit_end = exit_start + config.lane_change_s
            removal = exit_end + config.exit_run_s
            segments += [
                Segment(t, exit_start, 0.0, 0.0, "settled", k),
                Segment(exit_start, exit_end, 0.0, ramp_y, "exiting", k),
                Segment(exit_end, removal, ramp_y, ramp_y, "exiting", k),
            ]
            stages.append(StageTimes(k, speed, start, merge_start, merge_end, exit_start, exit_end, removal))
            t = removal
            if k < len(config.stage_speeds_kmh) - 1:
                segments.append(Segment(t, t + config.leaderless_s, 0.0, 0.0, "absent", -1))
                t += config.leaderless_s
        self.segments: tuple[Segment, ...] = tuple(segments)
        self.cases: tuple[CaseLabel, ...] = tuple(cases)
        self.stages: tuple[StageTimes, ...] = tuple(stages)
        #: End of the script: the last leader leaves the road [s].
        self.duration_s: float = t

    def timeline(self, dt: float, n_frames: int) -> LeaderTimeline:
        """The script at frames ``0 .. n_frames - 1`` (see :class:`LeaderTimeline`).

        At each frame the segment in force is the first whose end lies after ``s * dt``
        (:meth:`segment_index_at`); the leader is removed when its stage changes or its
        phase is ``"absent"`` and appears when a new stage begins on its ramp.
        """
        segs = self.segments
        ends = np.array([g.end_s for g in segs])
        t = np.arange(n_frames) * dt
        index = np.searchsorted(ends, t, side="right")
        valid = index < len(segs)
        # After the script's end the env keeps the last segment, stage and reference.
        last = np.maximum.accumulate(np.where(valid, np.arange(n_frames), 0))
        segment = np.minimum(index, len(segs) - 1)[last]
        stage_of = np.array([g.stage_index for g in segs])
        phase_of = np.array([PHASES.index(g.phase) for g in segs])
        stage = stage_of[segment]
        changed = valid & (stage != np.concatenate([[-1], stage[:-1]]))
        spawn = changed & (phase_of[segment] == PHASES.index("ramp"))
        run = np.cumsum(changed)
        run_spawned = np.concatenate([[False], spawn[changed]])[run]
        phase = np.where(valid, phase_of[segment], PHASES.index("absent"))
        present = valid & run_spawned & (phase != PHASES.index("absent"))
        start = np.array([g.start_s for g in segs])[segment]
        end = np.array([g.end_s for g in segs])[segment]
        y0 = np.array([g.y_start_m for g in segs])[segment]
        y1 = np.array([g.y_end_m for g in segs])[segment]
        moving = y1 != y0
        # One frame of look-ahead compensates the explicit-Euler delay of the bicycle.
        ref = _raised_cosine(ARRAY_OPS, t[last] + dt, start, np.where(moving, end, start + 1.0), y0, y1)
        reference = np.stack([np.where(moving, ref[0], y0), np.where(moving, ref[1], 0.0),
                              np.where(moving, ref[2], 0.0)], axis=1)
        speeds = np.array([st.speed_kmh * KMH for st in self.stages])
        return LeaderTimeline(segment=segment, stage=stage, phase=phase, present=present, spawn=spawn,
                              spawn_lateral_m=y0, spawn_speed_mps=speeds[np.maximum(stage, 0)],
                              reference=reference)

    def segment_index_at(self, t: float, hint: int = 0) -> int:
        """Index of the segment containing ``t`` (searching forward from ``hint``); -1 after the end."""
        segments = self.segments
        i = max(0, min(hint, len(segments) - 1))
        if t < segments[i].start_s:
            i = 0
        while i < len(segments) and t >= segments[i].end_s:
            i += 1
        return i if i < len(segments) else -1


def steady_following_window(cases, stage_index: int, n_cases: int = STEADY_CASES) -> tuple[float, float]:
    """``(start_s, end_s)`` of the steady following of a stage: its last ``n_cases`` case windows.

    Args:
        cases: the episode's case labels (:class:`CaseLabel` objects or their dicts, as
            stored in a log's ``metadata["cases"]``).
        stage_index: the stage.
        n_cases: how many of the stage's last cases count as steady.
    """
    def get(case, key):
        return case[key] if isinstance(case, dict) else getattr(case, key)

    stage_cases = sorted((c for c in cases if get(c, "stage_index") == stage_index),
                         key=lambda c: get(c, "start_s"))
    if not stage_cases:
        raise ValueError(f"no case of stage {stage_index} in the case labels")
    window = stage_cases[-n_cases:]
    return float(get(window[0], "start_s")), float(get(window[-1], "end_s"))


def draw_leader_script(config: ScenarioConfig, rng: np.random.Generator) -> ScenarioConfig:
    """``config`` with another leader script drawn around it: a second protocol of the same study.

    The cases (one per offset, repeated by every stage) become: the config's magnitudes in
    a random order, each moved by U[-0.05, 0.05] m (clipped into ``(0, lane bound]``,
    rounded to mm); each direction +1 or -1 with p = 0.5, redrawn until a stage has both
    (with two or more offsets); each hold U[2, 5] s, rounded to 0.1 s. Ramps, pauses,
    stages and the rest of the config are kept. A pure function of ``rng``'s state. The
    distribution and why: ``docs/scenario.md``.
    """
    n = len(config.offset_magnitudes_m)
    order = rng.permutation(n)
    jitter = rng.uniform(-DRAW_MAGNITUDE_JITTER_M, DRAW_MAGNITUDE_JITTER_M, n)
    bound_mm = math.floor((config.lane_width_m - config.leader_width_m) / 2.0 * 1000.0 + 1e-9)
    magnitudes = tuple(min(max(round((config.offset_magnitudes_m[i] + d) * 1000.0), 1), bound_mm) / 1000.0
                       for i, d in zip(order, jitter))
    signs = 2 * rng.integers(0, 2, n) - 1
    while n > 1 and abs(int(signs.sum())) == n:  # every case to one side: draw again
        signs = 2 * rng.integers(0, 2, n) - 1
    holds = tuple(round(float(h), 1) for h in rng.uniform(*DRAW_HOLD_RANGE_S, n))
    return dataclasses.replace(config, offset_magnitudes_m=magnitudes, offset_signs=tuple(int(v) for v in signs),
                               offset_holds_s=holds)


@dataclass(frozen=True)
class Scenario:
    """One hwp scenario: a registry entry (:data:`SCENARIOS`).

    Attributes:
        name: short name (``"following"``, ``"free"``).
        env_id: the Gymnasium id, ``hwp/<Name>-v<version>``.
        class_name: the env class :mod:`hwp_env.envs` makes for it (the id's entry point).
        has_leader: whether the leader script (:class:`LeaderScript`) runs; without it an
            episode lasts ``duration_s``.
        title: the first line of the env class docstring.
        description: its Description section (the scenario's behaviour, for readers).
        truncation: when ``truncated`` ends an episode (its Episode End section).
    """

    name: str
    env_id: str
    class_name: str
    has_leader: bool
    title: str
    description: str
    truncation: str

    @property
    def entry_point(self) -> str:
        return f"hwp_env.envs:{self.class_name}"

    def episode_duration_s(self, config: ScenarioConfig, script: LeaderScript | None = None) -> float:
        """Length of an episode [s]: the leader script's (``script``, if built already), or
        ``config.duration_s`` without a leader."""
        if not self.has_leader:
            return config.duration_s
        return (script if script is not None else LeaderScript(config)).duration_s


FOLLOWING_DRIVING = Scenario(
    name="following", env_id="hwp/FollowingDriving-v0", class_name="FollowingDrivingEnv", has_leader=True,
    title="Following driving: the paper's four-stage car-following scenario.",
    description=(
        "Four stages with the leader at 90, 100, 110 and 120 km/h (``stage_speeds_kmh``).\n"
        "    In each stage a leader appears on an on-ramp ahead of the ego (at\n"
        "    ``leader_entry_headway_s`` time headway), merges into the ego lane, settles, makes\n"
        "    five in-lane lateral offsets (0.2, 0.3, 0.4, 0.5, 0.6 m, alternating left/right;\n"
        "    raised-cosine ramp out, hold, ramp back, settling pause) and leaves by an\n"
        "    off-ramp; a leaderless stretch separates the stages. Each offset is a labelled\n"
        "    *case* (``env.unwrapped.cases``): 20 per episode, in the order of the paper's\n"
        "    Fig. 5 grid. The leader tracks its offset reference with feed-forward."),
    truncation="when the last leader has left the road (the end of the leader script)")

FREE_DRIVING = Scenario(
    name="free", env_id="hwp/FreeDriving-v0", class_name="FreeDrivingEnv", has_leader=False,
    title="Free driving: the same road and traffic without a leader.",
    description=("No leading vehicle; a 120 km/h speed limit (``speed_limit_kmh``,\n"
                 "    reported in the reward's progress term)."),
    truncation="after ``duration_s`` (180 s by default)")

#: Every hwp scenario by its Gymnasium id: adding a scenario is one entry here (and its behaviour).
SCENARIOS: dict[str, Scenario] = {s.env_id: s for s in (FOLLOWING_DRIVING, FREE_DRIVING)}


def get_scenario(env_id: str) -> Scenario:
    """The scenario registered as ``env_id``; a :class:`~hwp_env.errors.ConfigError` naming the ids otherwise."""
    try:
        return SCENARIOS[env_id]
    except (KeyError, TypeError):
        raise ConfigError(f"env_id = {env_id!r} must be one of {sorted(SCENARIOS)}") from None
