"""``hwp study``'s checks, without a drive: every refusal one exact line, the accepted inputs accepted."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from controllers.profiles import save_profiles
from experiments.studies.population import make_population
from experiments.studies.study_checks import (
    DRIVES,
    HEART_SUFFIXES,
    PILOTS,
    check_arguments,
    check_heart_recording,
    check_participant,
)
from hwp_env.errors import ConfigError


@dataclass
class Inputs:
    participant: str = "p1"
    virtual_participant: str | None = None
    profiles: str | None = None
    questionnaire: str | None = None
    ecg: dict[str, str] = field(default_factory=dict)
    gaze: dict[str, str] = field(default_factory=dict)
    replace: dict[str, str] = field(default_factory=dict)


def _rr(path: Path, values: list[float] | None = None) -> str:
    values = values if values is not None else [880.0 + k % 7 for k in range(400)]
    path.write_text("rr_ms\n" + "\n".join(f"{v:g}" for v in values) + "\n")
    return str(path)


def test_the_constants():
    assert PILOTS == ("P", "C1", "C2") and DRIVES == ("free", "following", "heldout", "P", "C1", "C2")
    assert HEART_SUFFIXES == (".edf", ".bdf", ".csv", ".txt", ".npy")


@pytest.mark.parametrize("participant", ["", ".hidden", "a b", "a/b", "ü" * 0 + "x*"])
def test_a_participant_id_is_a_file_name(participant):
    with pytest.raises(ConfigError, match=r"^--participant .* must be letters, digits, '_', '.' or '-'$"):
        check_arguments(Inputs(participant=participant))


@pytest.mark.parametrize("participant", ["p1", "P_07", "a.b-c", "7"])
def test_good_participant_ids(participant):
    check_arguments(Inputs(participant=participant))


def test_files_must_exist_and_drives_be_known(tmp_path):
    rr = _rr(tmp_path / "rr.csv")
    for option, name in (("--ecg", "ecg"), ("--gaze", "gaze"), ("--replace", "replace")):
        with pytest.raises(ConfigError, match=rf"^{option} X={rr}: the drive must be one of free, following, "
                                              r"heldout, P, C1, C2$"):
            check_arguments(Inputs(**{name: {"X": rr}}))
        with pytest.raises(ConfigError, match=rf"^{option} P={tmp_path}/none.csv: no such file$"):
            check_arguments(Inputs(**{name: {"P": str(tmp_path / "none.csv")}}))
    for option, name in (("--ecg", "ecg"), ("--gaze", "gaze"), ("--replace", "replace")):
        with pytest.raises(ConfigError, match=rf"^{option} P={tmp_path}: is a folder; give the recording's file$"):
            check_arguments(Inputs(**{name: {"P": str(tmp_path)}}))
    for option, name in (("--profiles", "profiles"), ("--questionnaire", "questionnaire")):
        with pytest.raises(ConfigError, match=rf"^{option} {tmp_path}: is a folder; give a file$"):
            check_arguments(Inputs(**{name: str(tmp_path)}))
    for option, name in (("--profiles", "profiles"), ("--questionnaire", "questionnaire")):
        with pytest.raises(ConfigError, match=rf"^{option} {tmp_path}/x: no such file$"):
            check_arguments(Inputs(**{name: str(tmp_path / "x")}))


def test_profiles_need_a_virtual_participant(tmp_path):
    profiles = tmp_path / "truth.json"
    profiles.write_text("{}")
    with pytest.raises(ConfigError, match=r"^--profiles needs --virtual-participant: they are the virtual "
                                          r"participant's truth profiles$"):
        check_arguments(Inputs(profiles=str(profiles)))
    check_arguments(Inputs(profiles=str(profiles), virtual_participant="1"))


def test_one_of_ecg_and_replace_per_drive(tmp_path):
    rr = _rr(tmp_path / "rr.csv")
    with pytest.raises(ConfigError, match=r"^--ecg C1 and --replace C1: give one \(--ecg attaches a drive's first "
                                          r"recording, --replace replaces a recorded one\)$"):
        check_arguments(Inputs(ecg={"C1": rr, "P": rr}, replace={"C1": rr}))
    check_arguments(Inputs(ecg={"P": rr}, replace={"C1": rr}))


@pytest.mark.parametrize(("name", "ok"), [("g.csv", True), ("g.CSV", True), ("d.gaze.parquet", True),
                                          ("d.parquet", False), ("g.xlsx", False), ("gaze", False)])
def test_gaze_files_are_a_csv_or_a_gaze_log(tmp_path, name, ok):
    (tmp_path / name).write_text("x")
    inputs = Inputs(gaze={"following": str(tmp_path / name)})
    if ok:
        check_arguments(inputs)
    else:
        with pytest.raises(ConfigError, match=rf"^--gaze following={tmp_path}/{name}: give the eye tracker's CSV "
                                              r"\(\.csv\) or a hwp\.gaze/1 log \(\.gaze\.parquet\)$"):
            check_arguments(inputs)


@pytest.mark.parametrize("name", ["ecg.xdf", "ecg", "ecg.edf.gz", "ecg.json"])
def test_heart_recordings_need_a_known_suffix(tmp_path, name):
    (tmp_path / name).write_text("rr_ms\n900\n")
    for option, name_ in (("--ecg", "ecg"), ("--replace", "replace")):
        with pytest.raises(ConfigError, match=rf"^{option} P={tmp_path}/{name}: a heart recording must end in "
                                              r"\.edf/\.bdf/\.csv/\.txt/\.npy \(EDF/EDF\+, BDF, R-R CSV or text, "
                                              r"\.npy; docs/recordings\.md\)$"):
            check_arguments(Inputs(**{name_: {"P": str(tmp_path / name)}}))


def test_heart_recordings_are_analysed_when_attached(tmp_path):
    check_heart_recording("--ecg", "P", _rr(tmp_path / "ok.csv"))
    check_heart_recording("--ecg", "P", _rr(tmp_path / "OK.CSV"))
    artefact = _rr(tmp_path / "artefact.csv", [880.0 + k % 7 for k in range(400)] + [3100.0])
    check_heart_recording("--ecg", "P", artefact)  # analysable with --artefacts remove
    seconds = _rr(tmp_path / "s.csv", [0.859 + 0.001 * (k % 5) for k in range(400)])
    with pytest.raises(ConfigError, match=rf"^--replace C1: {seconds}: column 'rr_ms': the median 0\.861 ms is "
                                          r"outside the plausible 250 to 2500 ms; the column looks like s: multiply "
                                          r"it by 1000 to get ms; nothing was recorded: fix the file and rerun$"):
        check_heart_recording("--replace", "C1", seconds)
    with pytest.raises(ConfigError, match=r"^--ecg P: .*two.csv: need at least 3 valid R-R intervals, got 2; "):
        check_heart_recording("--ecg", "P", _rr(tmp_path / "two.csv", [900.0, 910.0]))
    (tmp_path / "no-column.csv").write_text("time,value\n1,2\n")
    with pytest.raises(ConfigError, match=r"^--ecg P: .*no-column.csv: no column 'rr_ms'"):
        check_heart_recording("--ecg", "P", str(tmp_path / "no-column.csv"))
    (tmp_path / "bad.edf").write_bytes(b"not an edf")
    with pytest.raises(ConfigError, match=r"^--ecg free: .*bad.edf: not a readable EDF/EDF\+ file"):
        check_heart_recording("--ecg", "free", str(tmp_path / "bad.edf"))
    raw = tmp_path / "raw.csv"
    raw.write_text("ecg\n0.1\n")  # a raw ECG needs analyse-study's --sampling-rate-hz: its header only
    check_heart_recording("--ecg", "P", str(raw))


def test_check_arguments_analyses_every_given_recording(tmp_path):
    good, seconds = _rr(tmp_path / "good.csv"), _rr(tmp_path / "s.csv", [0.9] * 400)
    check_arguments(Inputs(ecg={"P": good, "C1": good}, replace={"C2": good}))
    for option, name in (("--ecg", "ecg"), ("--replace", "replace")):
        with pytest.raises(ConfigError, match=rf"^{option} C2: {seconds}: column 'rr_ms': the median 0\.9 ms is outside"):
            check_arguments(Inputs(**{name: {"P": good, "C2": seconds}}))


def test_a_questionnaire_file_is_validated(tmp_path):
    header = "driver_id,algorithm,item_1,item_2,item_3,item_4,item_5\n"
    good, bad = tmp_path / "good.csv", tmp_path / "bad.csv"
    good.write_text(header + "p1,c1,5,4,3,2,1\n")
    check_arguments(Inputs(questionnaire=str(good)))
    bad.write_text(header + "p1,P,5,9,3,2,1\n")
    with pytest.raises(ConfigError, match=rf"^--questionnaire: {bad}: column 'item_2', row 2: 9 is invalid; use an "
                                          r"integer 1-5; nothing was recorded: fix the file and rerun$"):
        check_arguments(Inputs(questionnaire=str(bad)))
    bad.write_text(header + "p1,C3,5,4,3,2,1\n")
    with pytest.raises(ConfigError, match=r"row 2: 'C3' is not a pilot; use one of P, C1, C2 \(any case\)"):
        check_arguments(Inputs(questionnaire=str(bad)))


def test_a_person_has_no_participant_checks(tmp_path):
    check_participant(Inputs(gaze={"following": "g.csv"}, questionnaire="q.csv"), None, None)


def test_a_virtual_participant_has_simulated_gaze_and_answers(tmp_path):
    with pytest.raises(ConfigError, match=r"^--gaze following=b.csv: the virtual participant 3's gaze is simulated; "
                                          r"leave --gaze out$"):
        check_participant(Inputs(gaze={"following": "b.csv", "free": "a.csv"}), "3", None)
    with pytest.raises(ConfigError, match=r"^--questionnaire q.csv: the virtual participant 3 answers itself "
                                          r"\(synthetic grades\); leave --questionnaire out$"):
        check_participant(Inputs(questionnaire="q.csv"), "3", None)
    check_participant(Inputs(ecg={"P": "x.csv"}), "3", None)  # a virtual participant may get a real recording


def test_the_virtual_participant_is_a_driver_of_its_population(tmp_path):
    check_participant(Inputs(), "0", None)
    check_participant(Inputs(), "15", None)
    with pytest.raises(ConfigError, match=r"^--virtual-participant 99: not a driver of hwp manual's table2 "
                                          r"population \(seed 0\) \(unknown driver_id '99'; available: '0', '1', "
                                          r".*'15'\); give one of its driver ids$"):
        check_participant(Inputs(), "99", None)
    truth = tmp_path / "truth.json"
    population = make_population("random:2", 5)
    save_profiles(population, truth)
    check_participant(Inputs(), population[1].driver_id, str(truth))
    with pytest.raises(ConfigError, match=rf"^--virtual-participant 19: not a driver of --profiles {truth} "
                                          r"\(unknown driver_id '19'; available: .*\); give one of its driver ids$"):
        check_participant(Inputs(), "19", str(truth))
    truth.write_text("{broken")
    with pytest.raises(ConfigError, match=rf"^--profiles: {truth}: not valid JSON \(.*\); nothing was recorded: "
                                          r"fix the file and rerun$"):
        check_participant(Inputs(), "0", str(truth))
