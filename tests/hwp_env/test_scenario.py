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
