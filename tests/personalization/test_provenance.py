"""personalization.provenance: what profiles were fitted on, and held-out logs that are held out."""

from __future__ import annotations

import hashlib
import json
import re
import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from controllers.profiles import DriverProfile, load_profiles, save_profiles
from hwp_env.errors import DataFormatError
from hwp_env.io import file_sha256
from hwp_env.logs import encode_metadata
from personalization.discovery import find_driver_logs
from personalization.provenance import (
    HeldoutError,
    check_heldout,
    fitted_provenance,
    population_fingerprint,
    read_provenance,
    truth_digest,
)


def _log(path, metadata, value=0.0):
    """A file with hwp metadata only (discovery and provenance read nothing else)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.table({"x": [value]}).replace_schema_metadata({b"hwp": encode_metadata(metadata)})
    pq.write_table(table, path)


def _session(folder, drivers=("1", "2"), *, session=None, truth="T", noise=0.0, free=True):
    for i, driver in enumerate(drivers):
        extra = {} if session is None else {"session": session}
        base = folder / "logs" / f"driver-{driver}"
        _log(base / "following.parquet", {"schema": "hwp.episode/1", "driver_id": driver, "cases": [{"index": 0}],
                                          **extra}, value=noise + i)
        _log(base / "following.gaze.parquet", {"schema": "hwp.gaze/1", "driver_id": driver, "scenario": "following",
                                               "episode_file": "following.parquet"}, value=noise + i)
        if free:
            _log(base / "free.parquet", {"schema": "hwp.episode/1", "driver_id": driver, "cases": [], **extra},
                 value=noise + 10 + i)
    if truth is not None:
        (folder / "truth.json").write_text(json.dumps({"schema": "hwp.profiles/1", "drivers": [
            {"driver_id": d, "note": truth} for d in reversed(drivers)]}))
    return folder


def _fit(folder, out):
    files = find_driver_logs(folder)
    profiles = [DriverProfile(f.driver_id, "unaffected", {90: 1.5}, 0.0, 0.0) for f in files]
    save_profiles(profiles, out, provenance=fitted_provenance(files, folder))
    return out


@pytest.fixture
def study(tmp_path):
    a = _session(tmp_path / "M" / "session-a", session="a", noise=0.0)
    b = _session(tmp_path / "M" / "session-b", session="b", noise=100.0)
    return tmp_path, a, b, _fit(a, tmp_path / "A.json")


def test_the_profiles_record_the_population_the_logs_and_their_sessions(study):
    root, a, _, profiles = study
    block = read_provenance(profiles)
    truth = truth_digest(a)
    assert block["driver_ids"] == ["1", "2"] and block["truth_sha256"] == truth
    assert block["population"] == population_fingerprint(["2", "1"], truth) == population_fingerprint(["1", "2"], truth)
    assert block["log_dir"] == str(a.resolve())
    following = a / "logs" / "driver-1" / "following.parquet"
    assert block["logs"][0] == {"driver_id": "1", "role": "following", "path": "logs/driver-1/following.parquet",
                                "sha256": file_sha256(following), "session": "a", "session_dir": str(a.resolve())}
    assert [e["role"] for e in block["logs"][:3]] == ["following", "following_gaze", "free"]
    assert len(block["logs"]) == 6
    assert [p.driver_id for p in load_profiles(profiles)] == ["1", "2"]  # still an hwp.profiles/1 file


def test_fingerprints_and_truth_digests_in_closed_form(tmp_path):
    text = json.dumps({"driver_ids": ["1", "10", "2"], "truth_sha256": None}, sort_keys=True)
    assert population_fingerprint(["2", "10", "1"], None) == hashlib.sha256(text.encode()).hexdigest()
    assert population_fingerprint(["1"], "x") != population_fingerprint(["1"], None)
    (tmp_path / "truth.json").write_text(json.dumps({"drivers": [{"driver_id": "b", "v": 1}, {"driver_id": "a"}]}))
    expected = json.dumps([{"driver_id": "a"}, {"driver_id": "b", "v": 1}], sort_keys=True)
    assert truth_digest(tmp_path) == hashlib.sha256(expected.encode()).hexdigest()
    for bad in ("not json", "[]", '{"drivers": [{"x": 1}]}', '{"drivers": 3}'):
        (tmp_path / "truth.json").write_text(bad)
        assert truth_digest(tmp_path) is None
    (tmp_path / "truth.json").write_bytes(b"\xff")
    assert truth_digest(tmp_path) is None
    assert truth_digest(tmp_path / "nowhere") is None


def test_the_other_session_of_the_same_population_passes(study):
    _, _, b, profiles = study
    assert check_heldout(profiles, b) is None


def test_the_fitted_session_is_refused(study):
    _, a, _, profiles = study
    with pytest.raises(HeldoutError, match=rf"^held-out log {re.escape(str(a))}/logs/driver-1/following\.parquet is "
                                           rf"one {re.escape(str(profiles))} was fitted on \(same SHA-256 as "
                                           rf"logs/driver-1/following\.parquet in {re.escape(str(a.resolve()))}\); "
                                           r"pass another session's folder \(e\.g\. session-b\)$"):
        check_heldout(profiles, a)


def test_a_copy_of_a_fitted_log_is_refused_by_its_checksum(study):
    root, _, b, profiles = study
    copy = root / "copy"
    shutil.copytree(b, copy)
    shutil.copy(root / "M" / "session-a" / "logs" / "driver-2" / "free.parquet",
                copy / "logs" / "driver-2" / "free.parquet")
    with pytest.raises(HeldoutError, match=r"copy/logs/driver-2/free\.parquet is one .* \(same SHA-256 as "
                                           r"logs/driver-2/free\.parquet in "):
        check_heldout(profiles, copy)


def test_new_logs_in_the_fitted_session_folder_are_refused(study):
    root, a, _, profiles = study
    _session(a, session="a", noise=50.0)  # the fitted session driven again in place: new bytes, same folder
    with pytest.raises(HeldoutError, match=rf"^held-out log {re.escape(str(a))}/logs/driver-1/following\.parquet is "
                                           rf"in {re.escape(str(a.resolve()))}, the session {re.escape(str(profiles))} "
                                           r"was fitted on; pass another session's folder \(e\.g\. session-b\)$"):
        check_heldout(profiles, a)
    with pytest.raises(HeldoutError, match=r"is in \S+session-a, the session"):  # a sub-folder of it
        check_heldout(profiles, a / "logs")


def test_sessions_are_found_from_the_folder_when_the_logs_do_not_name_one(tmp_path):
    a = _session(tmp_path / "S" / "session-a", noise=0.0)
    block = fitted_provenance(find_driver_logs(a), a)
    assert {e["session"] for e in block["logs"]} == {"a"}
    single = _session(tmp_path / "single", noise=0.0, truth=None, free=False)
    block = fitted_provenance(find_driver_logs(single), single)
    assert {(e["session"], e["session_dir"]) for e in block["logs"]} == {(None, str(single.resolve()))}
    assert block["truth_sha256"] is None and len(block["logs"]) == 4
    profiles = _fit(single, tmp_path / "single.json")
    other = _session(tmp_path / "other", noise=7.0, truth=None)
    assert check_heldout(profiles, other) is None  # no truth on either side: the driver ids decide


def test_another_population_is_refused(study):
    root, _, _, profiles = study
    fewer = _session(root / "fewer", ("1",), noise=300.0)
    with pytest.raises(HeldoutError, match=rf"^{re.escape(str(profiles))} was fitted on another population "
                                           rf"\(2 drivers; drivers '2' are not in {re.escape(str(fewer))}\); "
                                           r"pass the profiles fitted on these drivers' other session$"):
        check_heldout(profiles, fewer)
    more = _session(root / "more", ("1", "2", "3", "4", "5", "6", "7", "8"), noise=400.0)
    with pytest.raises(HeldoutError, match=r"\(2 drivers; \S+more holds drivers '3', '4', '5', '6', '7' and 1 more "
                                           r"the profiles were not fitted on\)"):
        check_heldout(profiles, more)
    other = _session(root / "other", noise=500.0, truth="other")
    with pytest.raises(HeldoutError, match=rf"^{re.escape(str(profiles))} was fitted on another population \(the "
                                           r"true preferences in \S+session-a/truth\.json differ from "
                                           rf"{re.escape(str(other))}/truth\.json\); pass the profiles fitted"):
        check_heldout(profiles, other)
    untruthed = _session(root / "untruthed", noise=600.0, truth=None)
    assert check_heldout(profiles, untruthed) is None  # no truth beside the held-out logs: ids only


def test_profiles_without_provenance_are_accepted_with_a_warning(study):
    root, _, b, _ = study
    old = root / "old.json"
    save_profiles([DriverProfile("1", "unaffected", {90: 1.5}, 0.0, 0.0)], old)
    assert "provenance" not in json.loads(old.read_text())
    assert read_provenance(old) is None
    assert check_heldout(old, b) == (f"{old} records no provenance (written by an older hwp or by hand): cannot "
                                     f"check that {b} was held out from the fit; refit with hwp personalize to "
                                     "have it checked")


@pytest.mark.parametrize("block, why", [
    ([], "is not a JSON object"),
    ({"population": "x"}, "lacks 'driver_ids'"),
    ({"population": "x", "driver_ids": [], "truth_sha256": None, "log_dir": "/"}, "lacks 'logs'"),
    ({"population": "x", "driver_ids": "1", "truth_sha256": None, "log_dir": "/", "logs": []}, "has a malformed"),
    ({"population": "x", "driver_ids": [], "truth_sha256": None, "log_dir": "/", "logs": {}}, "has a malformed"),
    ({"population": "x", "driver_ids": [], "truth_sha256": None, "log_dir": "/", "logs": [1]}, "has a malformed"),
    ({"population": "x", "driver_ids": [], "truth_sha256": None, "log_dir": "/",
      "logs": [{"driver_id": "1", "role": "following", "path": "p", "sha256": "s", "session": None}]},
     "has a malformed"),
])
def test_a_malformed_provenance_is_one_line(tmp_path, block, why):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"schema": "hwp.profiles/1", "drivers": [], "provenance": block}))
    with pytest.raises(DataFormatError, match=rf"^{re.escape(str(path))}: its provenance block {why}.*; refit with "
                                              r"hwp personalize or delete the block \(the held-out check is then "
                                              r"skipped\)$"):
        read_provenance(path)


def test_unreadable_profiles_are_one_line(tmp_path):
    with pytest.raises(DataFormatError, match=r"^\S+nope\.json: profile file not found$"):
        read_provenance(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(DataFormatError, match=r"^\S+bad\.json: cannot read profile file \("):
        read_provenance(tmp_path / "bad.json")
    (tmp_path / "list.json").write_text("[]")
    assert read_provenance(tmp_path / "list.json") is None


def test_a_logs_session_metadata_comes_before_its_folder_name(tmp_path):
    folder = _session(tmp_path / "session-a", session="z", noise=0.0)
    block = fitted_provenance(find_driver_logs(folder), folder)
    following = [e for e in block["logs"] if e["role"] in ("following", "free")]
    assert {e["session"] for e in following} == {"z"}  # the gaze logs carry none: their folder's
    assert {e["session"] for e in block["logs"] if e["role"] == "following_gaze"} == {"a"}
    plain = _session(tmp_path / "plain", session="q", noise=1.0)
    assert {e["session"] for e in fitted_provenance(find_driver_logs(plain), plain)["logs"]
            if e["role"] == "following"} == {"q"}
