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
