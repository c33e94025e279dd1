"""The leader script's pure parts: the steady-following window of a stage."""

from __future__ import annotations

import dataclasses

import pytest

from hwp_env.config import make_config
from hwp_env.scenario import STEADY_CASES, LeaderScript, steady_following_window


def test_the_steady_window_is_the_last_cases_of_its_stage_only():
    script = LeaderScript(make_config())
    for stage in range(4):
        cases = [c for c in script.cases if c.stage_index == stage]
        start, end = steady_following_window(script.cases, stage)
        assert (start, end) == (cases[-STEADY_CASES].start_s, cases[-1].end_s)
        assert start > cases[0].start_s  # not the first cases, right after the merge
    # Given as the dicts of a log's metadata, in any order, the answer is the same.
    as_dicts = [dataclasses.asdict(c) for c in reversed(script.cases)]
    assert steady_following_window(as_dicts, 2) == steady_following_window(script.cases, 2)
    assert steady_following_window(script.cases, 1, n_cases=1) == (script.cases[9].start_s, script.cases[9].end_s)


def test_a_stage_without_cases_is_an_error():
    with pytest.raises(ValueError, match="no case of stage 7"):
        steady_following_window(LeaderScript(make_config()).cases, 7)


def test_every_registry_entry_is_a_registered_env_of_its_class():
    import gymnasium as gym

    import hwp_env  # noqa: F401
    from hwp_env import envs
    from hwp_env.scenario import SCENARIOS

    for env_id, scenario in SCENARIOS.items():
        env = gym.make(env_id)
        assert type(env.unwrapped) is getattr(envs, scenario.class_name)
        assert env.unwrapped.scenario is scenario
        assert type(env.unwrapped).__doc__.startswith(scenario.title)
        assert (env.unwrapped.script is not None) == scenario.has_leader
        env.close()


def test_an_unknown_scenario_id_names_the_known_ones():
    import pytest

    from hwp_env.errors import ConfigError
    from hwp_env.scenario import get_scenario

    with pytest.raises(ConfigError, match=r"env_id = 'hwp/Nope-v0' must be one of \['hwp/FollowingDriving-v0', "
                                          r"'hwp/FreeDriving-v0'\]"):
        get_scenario("hwp/Nope-v0")


def test_a_world_on_floats_holds_one_copy():
    import numpy as np
    import pytest

    from hwp_env.config import make_config
    from hwp_env.dynamics import SCALAR_OPS
    from hwp_env.scenario import FREE_DRIVING
    from hwp_env.world import World

    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    with pytest.raises(ValueError, match="a world on Python floats holds one copy, got 2 generators"):
        World(make_config({}), FREE_DRIVING, rngs, SCALAR_OPS)


# -- per-case leader motions and drawn scripts ----------------------------------------------

import hashlib
import json

import numpy as np

from hwp_env.config import ScenarioConfig
from hwp_env.errors import ConfigError
from hwp_env.scenario import draw_leader_script

#: Two stages, three cases each: quick scripts with distinct per-case motions.
TWO_STAGES = {"stage_speeds_kmh": (90.0, 110.0), "offset_magnitudes_m": (0.3, 0.5, 0.6), "settle_s": 5.0}


def _script_digest(script: LeaderScript) -> str:
    """The digest of a script's segments, cases (without ``hold_s``), stages and length,
    as computed before per-case motions existed."""
    cases = [(c.index, c.stage_index, c.offset_index, c.start_s, c.end_s, c.magnitude_m, c.direction,
              c.stage_speed_kmh) for c in script.cases]
    return hashlib.sha256(repr((script.segments, cases, script.stages, script.duration_s)).encode()).hexdigest()


def test_without_per_case_keys_the_script_is_the_one_before_them():
    # Digests saved from the code before offset_signs / offset_holds_s (commit a6ea20f).
    assert _script_digest(LeaderScript(make_config())) == \
        "4b949c93874c73f7999c263da5acd44542bc8547d77b7647a1b854684abed2ca"
    old = {"stage_speeds_kmh": [90.0, 110.0], "offset_magnitudes_m": [0.3, 0.5, 0.6], "settle_s": 5.0,
           "first_offset_direction": "right"}
    assert _script_digest(LeaderScript(make_config(old))) == \
        "d6b601e8eeade4ff02313c75eded579e1bc45a2803d1491f08f89f802f062f75"
    # Spelling the default out per case is the same script.
    explicit = make_config(offset_signs=(1, -1, 1, -1, 1), offset_holds_s=(3.0,) * 5)
    assert LeaderScript(explicit).segments == LeaderScript(make_config()).segments
    assert [c.hold_s for c in LeaderScript(make_config()).cases] == [3.0] * 20


def test_a_rollout_without_per_case_keys_is_the_one_before_them():
    import gymnasium as gym

    import hwp_env  # noqa: F401

    env = gym.make("hwp/FollowingDriving-v0",
                   config={"stage_speeds_kmh": [90.0], "offset_magnitudes_m": [0.3, 0.6], "settle_s": 5.0})
    obs, _ = env.reset(seed=5)
    digest = hashlib.sha256(obs.tobytes())
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(np.array([0.01, 0.0], dtype=np.float32))
        digest.update(obs.tobytes())
        done = terminated or truncated
    env.close()
    # Saved from the code before offset_signs / offset_holds_s (commit a6ea20f).
    assert digest.hexdigest() == "d1e09582bdd8bd715c55069ae26e32c3e118d27dde70acbcf84325db92eac981"


def test_per_case_signs_and_holds_give_the_hold_plateaus_in_closed_form():
    config = make_config(TWO_STAGES, offset_signs=(-1, -1, 1), offset_holds_s=(1.0, 4.5, 0.0))
    script = LeaderScript(config)
    dt = config.simulation_dt_s
    timeline = script.timeline(dt, int(round(script.duration_s / dt)) + 1)
    ramp, pause = config.offset_ramp_s, config.offset_pause_s
    for case in script.cases:
        j = case.offset_index
        assert (case.magnitude_m, case.direction, case.hold_s) == ((0.3, 0.5, 0.6)[j], (-1, -1, 1)[j],
                                                                   (1.0, 4.5, 0.0)[j])
        assert case.end_s - case.start_s == pytest.approx(2 * ramp + case.hold_s + pause)
        # The reference sits at sign * magnitude for exactly hold_s (the frames strictly inside).
        hold_start, hold_end = case.start_s + ramp, case.start_s + ramp + case.hold_s
        t = np.arange(timeline.size) * dt
        inside = (t > hold_start + 1e-9) & (t < hold_end - dt - 1e-9)
        np.testing.assert_allclose(timeline.reference[inside, 0], case.direction * case.magnitude_m, atol=1e-12)
        # Half-way up the ramp out: half the offset; after the ramp back: the lane centre.
        mid = int(round((case.start_s + ramp / 2) / dt)) - 1  # evaluated one frame ahead
        assert timeline.reference[mid, 0] == pytest.approx(case.direction * case.magnitude_m / 2)
        after = int(round((hold_end + ramp) / dt))
        assert timeline.reference[after, 0] == pytest.approx(0.0, abs=1e-12)
    # Stage 1's case j is stage 0's case j, shifted in time.
    assert [(c.magnitude_m, c.direction, c.hold_s) for c in script.cases[:3]] == \
        [(c.magnitude_m, c.direction, c.hold_s) for c in script.cases[3:]]
    assert script.duration_s == pytest.approx(LeaderScript(make_config(TWO_STAGES)).duration_s + 2 * (5.5 - 9.0))


def test_the_leader_drives_the_per_case_offsets():
    import gymnasium as gym

    import hwp_env  # noqa: F401

    config = {"stage_speeds_kmh": [100.0], "offset_magnitudes_m": [0.3, 0.5], "settle_s": 5.0,
              "offset_signs": [-1, -1], "offset_holds_s": [1.0, 4.0]}
    env = gym.make("hwp/FollowingDriving-v0", config=config)
    env.reset(seed=0)
    cases = env.unwrapped.cases
    assert env.unwrapped.episode_duration_s == pytest.approx(LeaderScript(make_config(config)).duration_s)
    held = {0: [], 1: []}
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        done = terminated or truncated
        case = info["case"]
        if case is not None and case.start_s + 2.5 <= info["time_s"] <= case.start_s + 2.0 + case.hold_s:
            held[case.offset_index].append(info["leader_lateral_offset_m"])
    env.close()
    assert [c.hold_s for c in cases] == [1.0, 4.0]
    for j, magnitude in enumerate((0.3, 0.5)):
        assert held[j] and np.allclose(held[j], -magnitude, atol=0.03)


@pytest.mark.parametrize(("overrides", "message"), [
    ({"offset_signs": (1, -1)},
     r"^offset_signs = \(1, -1\) has 2 entries but offset_magnitudes_m has 5; give one per offset, or \(\) to "
     r"alternate from first_offset_direction$"),
    ({"offset_holds_s": (3.0,)},
     r"^offset_holds_s = \(3.0,\) has 1 entries but offset_magnitudes_m has 5; give one per offset, or \(\) to "
     r"hold every offset offset_hold_s$"),
    ({"offset_magnitudes_m": (0.3, 0.5), "offset_signs": (1, 0)},
     r"^offset_signs\[1\] = 0 must be \+1 \(left\) or -1 \(right\)$"),
    ({"offset_magnitudes_m": (0.3, 0.5), "offset_signs": (2, -1)},
     r"^offset_signs\[0\] = 2 must be \+1 \(left\) or -1 \(right\)$"),
    ({"offset_magnitudes_m": (0.3, 0.5), "offset_signs": (1, True)},
     r"^offset_signs = \(1, True\) must be a sequence of numbers$"),
    ({"offset_magnitudes_m": (0.3, 0.5), "offset_holds_s": (1.0, 61.0)},
     r"^offset_holds_s\[1\] = 61.0 is out of range \[0, 60\] s$"),
    ({"offset_magnitudes_m": (0.3, 0.5), "offset_holds_s": (-0.5, 1.0)},
     r"^offset_holds_s\[0\] = -0.5 is out of range \[0, 60\] s$"),
])
def test_per_case_keys_are_checked(overrides, message):
    with pytest.raises(ConfigError, match=message):
        make_config(overrides)


def test_per_case_keys_survive_the_json_round_trip_and_old_configs_read_as_before():
    config = make_config(TWO_STAGES, offset_signs=[-1.0, 1, -1], offset_holds_s=[2, 3.5, 4])
    assert config.offset_signs == (-1, 1, -1) and all(type(v) is int for v in config.offset_signs)
    assert config.offset_holds_s == (2.0, 3.5, 4.0)
    text = json.dumps(config.to_dict())
    assert make_config(json.loads(text)) == config
    assert json.loads(text)["offset_signs"] == [-1, 1, -1]
    # A log written before these keys existed holds a config without them.
    old = {k: v for k, v in make_config(TWO_STAGES).to_dict().items() if k not in ("offset_signs", "offset_holds_s")}
    assert make_config(old) == make_config(TWO_STAGES)
    assert make_config(old).case_signs == (1, -1, 1) and make_config(old).case_holds_s == (3.0, 3.0, 3.0)
    assert make_config(old, first_offset_direction="right").case_signs == (-1, 1, -1)


def test_a_drawn_script_is_a_pure_function_of_the_generator():
    base = make_config()
    a = draw_leader_script(base, np.random.default_rng(7))
    assert a == draw_leader_script(base, np.random.default_rng(7))
    assert a != draw_leader_script(base, np.random.default_rng(8))
    assert a.offset_signs and a.offset_holds_s and a.offset_magnitudes_m != base.offset_magnitudes_m
    # Only the cases change; the result is a valid config that survives JSON.
    changed = {k for k, v in a.to_dict().items() if v != base.to_dict()[k]}
    assert changed == {"offset_magnitudes_m", "offset_signs", "offset_holds_s"}
    assert make_config(json.loads(json.dumps(a.to_dict()))) == a
    assert isinstance(a, ScenarioConfig)


def test_drawn_scripts_stay_in_their_documented_bounds():
    base = make_config(offset_magnitudes_m=(0.2, 0.3, 0.4, 0.5, 0.9))  # 0.9 m + 0.05 m passes the lane bound
    bound = (base.lane_width_m - base.leader_width_m) / 2.0  # 0.925 m
    rng = np.random.default_rng(0)
    holds, signs, clipped, smallest_at = [], [], 0, np.zeros(5, int)
    for _ in range(300):
        drawn = draw_leader_script(base, rng)
        magnitudes = np.array(drawn.offset_magnitudes_m)
        smallest_at[np.argmin(magnitudes)] += 1
        assert np.all(np.abs(np.sort(magnitudes) - np.sort(base.offset_magnitudes_m)) <= 0.05 + 5e-4)
        assert np.all(magnitudes <= bound) and np.all(magnitudes > 0)
        np.testing.assert_allclose(magnitudes * 1000, np.round(magnitudes * 1000), atol=1e-9)  # whole mm
        clipped += int(magnitudes.max() == 0.925)
        assert set(drawn.offset_signs) == {-1, 1}  # both directions in every stage
        assert all(2.0 <= h <= 5.0 for h in drawn.offset_holds_s)
        np.testing.assert_allclose(np.array(drawn.offset_holds_s) * 10, np.round(np.array(drawn.offset_holds_s) * 10),
                                   atol=1e-9)  # 0.1 s steps
        holds += drawn.offset_holds_s
        signs += drawn.offset_signs
    assert clipped > 50  # about half of the 0.9 m offsets are pushed to the bound
    assert np.mean(holds) == pytest.approx(3.5, abs=0.1)
    assert np.mean(np.array(signs) == 1) == pytest.approx(0.5, abs=0.05)
    # The drawn order: the smallest offset comes at every position about equally often (60 of 300).
    assert np.all((smallest_at > 30) & (smallest_at < 90)), smallest_at
    one = draw_leader_script(make_config(offset_magnitudes_m=(0.3,)), np.random.default_rng(1))
    assert len(one.offset_signs) == 1 and abs(one.offset_magnitudes_m[0] - 0.3) <= 0.05


def test_every_stage_of_a_drawn_script_repeats_its_cases():
    drawn = draw_leader_script(make_config(), np.random.default_rng(3))
    script = LeaderScript(drawn)
    motions = [(c.magnitude_m, c.direction, c.hold_s) for c in script.cases]
    assert motions[:5] == motions[5:10] == motions[10:15] == motions[15:]
    assert motions[:5] == list(zip(drawn.offset_magnitudes_m, drawn.offset_signs, drawn.offset_holds_s))
    assert script.duration_s == pytest.approx(LeaderScript(make_config()).duration_s
                                              + 4 * (sum(drawn.offset_holds_s) - 15.0))
