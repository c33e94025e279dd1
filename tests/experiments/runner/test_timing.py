"""Every run's wall time beside the manifest: a resumed run reports the original and the resumed time."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.runner import UnitResult, WorkUnit, run_units
from experiments.runner.timing import TIMING_SCHEMA, describe_runs, load_runs, record_run, timing_path

UNITS = [WorkUnit(str(d), d, "free", "toy", 7) for d in range(3)]


def _toy(unit: WorkUnit, out_dir: Path) -> UnitResult:
    (out_dir / f"{unit.driver_id}.txt").write_text(unit.key)
    return UnitResult((f"{unit.driver_id}.txt",))


def test_timing_path_sits_beside_the_manifest():
    assert timing_path(Path("/r/manifest.json")) == Path("/r/manifest.timing.json")
    assert timing_path("pair-manifest.json") == Path("pair-manifest.timing.json")
    assert timing_path("runs") == Path("runs.timing.json")


@pytest.mark.parametrize(("seconds", "lost", "line"), [
    ([251.2], False, "251 s"),
    ([251.2, 6.4], False, "258 s in 2 runs (first 251 s, resumed 6 s)"),
    ([100.0, 6.0, 0.4], False, "106 s in 3 runs (first 100 s, resumed 6 s, 0 s)"),
    ([5.0], True, "5 s (earlier runs' times lost)"),
    ([5.0, 1.0], True, "6 s in 2 runs (first 5 s, resumed 1 s; earlier runs' times lost)"),
    ([], False, "unknown time"),
])
def test_describe_runs(seconds, lost, line):
    assert describe_runs([{"elapsed_s": s} for s in seconds], lost) == line


def test_a_resumed_run_keeps_the_original_time(tmp_path):
    first = run_units(UNITS, _toy, tmp_path, run_info={"n": 3}, progress=False)
    assert len(first.runs) == 1 and first.runs[0]["executed"] == 3
    assert first.time_line() == f"{first.runs[0]['elapsed_s']:.0f} s"
    (tmp_path / "1.txt").unlink()
    second = run_units(UNITS, _toy, tmp_path, run_info={"n": 3}, progress=False)
    assert [(r["executed"], r["skipped"], r["failed"]) for r in second.runs] == [(3, 0, 0), (1, 2, 0)]
    assert second.total_elapsed_s == pytest.approx(first.runs[0]["elapsed_s"] + second.runs[1]["elapsed_s"])
    assert second.time_line().endswith(" in 2 runs (first 0 s, resumed 0 s)")
    document = json.loads((tmp_path / "manifest.timing.json").read_text())
    assert document["schema"] == TIMING_SCHEMA and document["runs"] == second.runs
    assert "elapsed" not in (tmp_path / "manifest.json").read_text()  # the manifest stays free of timings


@pytest.mark.parametrize("text", ["{not json", '{"schema": "other", "runs": []}', '{"schema": "hwp.timing/1"}',
                                  '{"schema": "hwp.timing/1", "runs": [{"elapsed_s": -1}]}',
                                  '{"schema": "hwp.timing/1", "runs": [{"elapsed_s": true}]}',
                                  '{"schema": "hwp.timing/1", "runs": [3]}', '[1, 2]'])
def test_an_unreadable_timing_file_is_replaced_and_says_so(tmp_path, text):
    path = tmp_path / "t.json"
    path.write_text(text)
    assert load_runs(path) == ([], True)
    runs = record_run(path, 2.5, note="x")
    assert [(r["elapsed_s"], r["note"]) for r in runs] == [(2.5, "x")]
    assert load_runs(path) == (runs, True)
    assert json.loads(path.read_text())["earlier_runs_lost"] is True


def test_a_good_timing_file_is_appended_to(tmp_path):
    path = tmp_path / "t.json"
    assert load_runs(path) == ([], False)
    record_run(path, 1.0)
    runs = record_run(path, 2.0)
    assert [r["elapsed_s"] for r in runs] == [1.0, 2.0] and load_runs(path) == (runs, False)
    assert runs[0]["ended_utc"].endswith("Z") and "earlier_runs_lost" not in json.loads(path.read_text())
    record_run(path, 0)
    assert load_runs(path)[0][-1]["elapsed_s"] == 0.0


# -- progress (issue 27 item 8) ---------------------------------------------------------------
def test_progress_modes():
    import io

    from experiments.runner.progress import progress_mode

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    class Closed(io.StringIO):
        def isatty(self):
            raise ValueError("I/O operation on closed file")

    assert progress_mode(False, Terminal()) == "off"
    assert progress_mode(True, Terminal()) == "bar"
    assert progress_mode(True, io.StringIO()) == "lines"
    assert progress_mode(True, Closed()) == "lines" and progress_mode(True, object()) == "lines"


def test_without_a_terminal_a_run_prints_one_line_at_its_start_and_one_at_its_end(tmp_path, capsys):
    run_units(UNITS, _toy, tmp_path, run_info={"n": 3}, description="hwp toy")
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 2
    assert lines[0] == "hwp toy: 3 of 3 units to run (0 already complete; local, 1 worker(s))"
    assert lines[1].startswith("hwp toy: done in ") and lines[1].endswith(
        "; 3 units: 3 run now (0 failed), 0 already complete, 0 remaining; " + lines[1].split("remaining; ")[1])
    run_units(UNITS, _toy, tmp_path, run_info={"n": 3}, description="hwp toy", progress=False)
    assert capsys.readouterr().err == ""


def test_the_heartbeat_redraws_a_bar_while_a_chunk_runs():
    import threading
    import time

    from experiments.runner.progress import heartbeat

    class Bar:
        lock = threading.Lock()
        refreshed = 0

        def get_lock(self):
            return self.lock

        def refresh(self):
            Bar.refreshed += 1

    with heartbeat(Bar(), "bar", interval_s=0.01):
        deadline = time.monotonic() + 5.0
        while Bar.refreshed < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert Bar.refreshed >= 3
    count = Bar.refreshed
    time.sleep(0.05)
    assert Bar.refreshed == count  # stopped with the block
    with heartbeat(Bar(), "lines", interval_s=0.01):
        time.sleep(0.05)
    assert Bar.refreshed == count  # no bar, no redraw


def test_progress_goes_to_stderr_by_default(monkeypatch, capsys):
    import io

    from experiments.runner.progress import progress_mode, stage_line

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stderr", Terminal())
    assert progress_mode(True) == "bar"
    monkeypatch.undo()
    stage_line("lines", "hwp x: stage 1")
    stage_line("bar", "hwp x: stage 2")
    stage_line("off", "hwp x: hidden")
    captured = capsys.readouterr()
    assert captured.err == "hwp x: stage 1\nhwp x: stage 2\n" and captured.out == ""
    stream = io.StringIO()
    stage_line("lines", "to the stream", stream)
    assert stream.getvalue() == "to the stream\n" and capsys.readouterr().err == ""


def test_the_timing_file_format(tmp_path):
    path = tmp_path / "t.json"
    record_run(path, 1.23456, executed=2)
    text = path.read_text()
    assert text.startswith('{\n "schema": "hwp.timing/1",\n "runs": [\n  {\n   "ended_utc": ')
    assert json.loads(text)["runs"][0]["elapsed_s"] == 1.235
    assert describe_runs([{"elapsed_s": None}, {"elapsed_s": 2}]) == "2 s in 2 runs (first 0 s, resumed 2 s)"


def test_a_stage_line_is_flushed_at_once_and_runs_are_stamped_in_utc(tmp_path):
    import io
    import re

    from experiments.runner.progress import stage_line

    class Tracked(io.StringIO):
        flushed = 0

        def flush(self):
            Tracked.flushed += 1
            super().flush()

    stage_line("lines", "now", Tracked())
    assert Tracked.flushed >= 1  # a pipe to a log file shows the stage when it starts
    stamp = record_run(tmp_path / "t.json", 1.0)[0]["ended_utc"]
    assert re.fullmatch(r"20\d\d-[01]\d-[0-3]\dT[0-2]\d:[0-5]\d:[0-5]\dZ", stamp)
