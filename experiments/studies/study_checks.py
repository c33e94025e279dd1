"""The checks of ``hwp study``'s arguments and recordings, all before anything is recorded.

:mod:`experiments.studies.study` calls :func:`check_arguments` first (the arguments alone,
the files they name: heart recordings analysed as ``hwp analyse-study`` would, the
questionnaire file read and validated) and :func:`check_participant` once it knows who takes
part (given now, or recorded in ``session.json``), so every refusal is one line before
``session.json`` is written or a drive starts. Rules and messages: ``docs/study.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from controllers.profiles import get_profile, load_profiles
from experiments.analysis.ecg import load_heart_recording, recording_kind, workload_table
from experiments.analysis.questionnaire import ALGORITHMS, read_responses
from experiments.analysis.workload import HrvSettings
from experiments.studies.population import make_population
from hwp_env.errors import ConfigError, DataFormatError, HwpError

__all__ = ["DRIVES", "HEART_SUFFIXES", "MANUAL", "PILOTS", "StudyInputs", "check_arguments",
           "check_heart_recording", "check_participant"]

PILOTS = ALGORITHMS
MANUAL = ("free", "following")
DRIVES = (*MANUAL, "heldout", *PILOTS)
#: File suffixes of a heart recording (the ones ``hwp analyse-study`` reads).
HEART_SUFFIXES = (".edf", ".bdf", ".csv", ".txt", ".npy")


class StudyInputs(Protocol):
    """What the checks read of :class:`~experiments.studies.study.StudyArgs`."""

    participant: str
    virtual_participant: str | None
    profiles: str | None
    questionnaire: str | None
    ecg: dict[str, str]
    gaze: dict[str, str]
    replace: dict[str, str]


def check_heart_recording(option: str, drive: str, path: str) -> None:
    """Refuse a heart recording ``hwp analyse-study`` could not analyse, when it is attached.

    The file is read and its HRV computed as ``hwp analyse-study`` does (its range checks:
    :mod:`experiments.analysis.workload`); a recording that passes only with its artefacts
    removed is accepted (``analyse-study --artefacts remove``). A raw-ECG CSV needs the rate
    that only ``analyse-study --sampling-rate-hz`` gives, so only its header is checked here.
    """
    source = Path(path)
    if source.suffix.lower() not in HEART_SUFFIXES:
        raise ConfigError(f"{option} {drive}={path}: a heart recording must end in {'/'.join(HEART_SUFFIXES)} "
                          "(EDF/EDF+, BDF, R-R CSV or text, .npy; docs/recordings.md)")
    try:
        if recording_kind(source) == "ecg-csv":
            return
        recording = load_heart_recording(source)
        try:
            workload_table([recording], HrvSettings())
        except DataFormatError as strict:
            try:
                workload_table([recording], HrvSettings(artefacts="remove"))
            except DataFormatError:
                raise strict from None
    except HwpError as err:
        raise ConfigError(f"{option} {drive}: {err}; nothing was recorded: fix the file and rerun") from None


def check_arguments(args: StudyInputs) -> None:
    """Every check of the arguments alone, before anything is written."""
    if not args.participant or not all(c.isalnum() or c in "_.-" for c in args.participant) \
            or args.participant.startswith("."):
        raise ConfigError(f"--participant {args.participant!r} must be letters, digits, '_', '.' or '-'")
    for option, mapping in (("--ecg", args.ecg), ("--gaze", args.gaze), ("--replace", args.replace)):
        for drive, path in mapping.items():
            if drive not in DRIVES:
                raise ConfigError(f"{option} {drive}={path}: the drive must be one of {', '.join(DRIVES)}")
            if Path(path).is_dir():
                raise ConfigError(f"{option} {drive}={path}: is a folder; give the recording's file")
            if not Path(path).is_file():
                raise ConfigError(f"{option} {drive}={path}: no such file")
    for path, what in ((args.profiles, "--profiles"), (args.questionnaire, "--questionnaire")):
        if path is not None and Path(path).is_dir():
            raise ConfigError(f"{what} {path}: is a folder; give a file")
        if path is not None and not Path(path).is_file():
            raise ConfigError(f"{what} {path}: no such file")
    if args.profiles and args.virtual_participant is None:
        raise ConfigError("--profiles needs --virtual-participant: they are the virtual participant's truth profiles")
    for drive in sorted(set(args.ecg) & set(args.replace)):
        raise ConfigError(f"--ecg {drive} and --replace {drive}: give one (--ecg attaches a drive's first "
                          "recording, --replace replaces a recorded one)")
    for drive, path in args.gaze.items():
        if not (path.endswith(".gaze.parquet") or Path(path).suffix.lower() == ".csv"):
            raise ConfigError(f"--gaze {drive}={path}: give the eye tracker's CSV (.csv) or a hwp.gaze/1 log "
                              "(.gaze.parquet)")
    for option, mapping in (("--ecg", args.ecg), ("--replace", args.replace)):
        for drive, path in mapping.items():
            check_heart_recording(option, drive, path)
    if args.questionnaire is not None:
        try:
            read_responses(args.questionnaire)
        except DataFormatError as err:
            raise ConfigError(f"--questionnaire: {err}; nothing was recorded: fix the file and rerun") from None


def check_participant(args: StudyInputs, virtual: str | None, profiles: str | None) -> None:
    """The checks that need the participant (given now or recorded), before anything is written."""
    if virtual is None:
        return
    if args.gaze:
        drive = min(args.gaze)
        raise ConfigError(f"--gaze {drive}={args.gaze[drive]}: the virtual participant {virtual}'s gaze is "
                          "simulated; leave --gaze out")
    if args.questionnaire is not None:
        raise ConfigError(f"--questionnaire {args.questionnaire}: the virtual participant {virtual} answers "
                          "itself (synthetic grades); leave --questionnaire out")
    try:
        population = load_profiles(profiles) if profiles else make_population("table2", 0)
    except HwpError as err:
        raise ConfigError(f"--profiles: {err}; nothing was recorded: fix the file and rerun") from None
    try:
        get_profile(population, virtual)
    except HwpError as err:
        where = f"--profiles {profiles}" if profiles else "hwp manual's table2 population (seed 0)"
        raise ConfigError(f"--virtual-participant {virtual}: not a driver of {where} ({err}); give one of its "
                          "driver ids") from None
