"""hwp_env.io.check_output: no command writes onto an input or over a file it did not create."""

from __future__ import annotations

import json
import os
import re
import tempfile

import pytest

from hwp_env.io import OutputError, OwnManifest, check_output

MANIFEST = OwnManifest("manifest.json", "hwp.manifest/1", "validation")


def _snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "truth.json").write_text("{}")
    (tmp_path / "in.csv").write_text("a\n1\n")
    return tmp_path


def test_a_new_file_outside_the_inputs_is_accepted_and_nothing_is_created(tree):
    before = _snapshot(tree)
    out = tree / "new" / "p.json"
    assert check_output(out, inputs=(tree / "logs", tree / "in.csv", None)) == out
    assert check_output(str(out)) == out
    assert not (tree / "new").exists() and _snapshot(tree) == before


def test_the_input_itself_is_refused(tree):
    with pytest.raises(OutputError, match=r"^--out (\S+)in\.csv is the input \S+in\.csv; writing it would destroy "
                                          r"the input: choose another path$"):
        check_output(tree / "in.csv", inputs=[tree / "in.csv"], force=True)


def test_a_file_inside_an_input_folder_is_refused_even_when_new(tree):
    for out in (tree / "logs" / "truth.json", tree / "logs" / "new.json", tree / "logs" / "sub" / "x.json"):
        with pytest.raises(OutputError, match=f"^--out {re.escape(str(out))} is inside the input folder "
                                              f"{re.escape(str(tree / 'logs'))}; choose a path outside the inputs$"):
            check_output(out, inputs=[tree / "logs"], force=True)


def test_dotdot_and_symlinks_are_resolved(tree):
    sneaky = tree / "logs" / ".." / "in.csv"
    with pytest.raises(OutputError, match="is the input"):
        check_output(sneaky, inputs=[tree / "in.csv"])
    os.symlink(tree / "logs", tree / "alias")
    with pytest.raises(OutputError, match="is inside the input folder"):
        check_output(tree / "alias" / "p.json", inputs=[tree / "logs"])
    os.symlink(tree / "in.csv", tree / "link.csv")  # an output that is a link to the input
    with pytest.raises(OutputError, match="is the input"):
        check_output(tree / "link.csv", inputs=[tree / "in.csv"], force=True)
    with pytest.raises(OutputError, match="is the input"):  # the input given through a link
        check_output(tree / "in.csv", inputs=[tree / "link.csv"], force=True)


def test_an_output_folder_that_holds_an_input_is_refused(tree):
    with pytest.raises(OutputError, match=f"^--results {re.escape(str(tree))} holds the input "
                                          f"{re.escape(str(tree / 'in.csv'))}; choose a folder that holds no input$"):
        check_output(tree, inputs=[tree / "in.csv"], kind="folder", force=True, option="--results")


def test_an_existing_file_is_refused_unless_forced(tree):
    path = tree / "old.csv"
    path.write_text("x")
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(path))} exists already; choose another name$"):
        check_output(path)
    with pytest.raises(OutputError, match=r"exists already; choose another name, or pass --force to replace it$"):
        check_output(path, force_flag="--force")
    assert check_output(path, force=True) == path
    assert path.read_text() == "x"
    os.symlink(tree / "nowhere", tree / "dangling")  # a dangling link exists too
    with pytest.raises(OutputError, match="exists already"):
        check_output(tree / "dangling")


def test_the_wrong_kind_is_one_line(tree):
    with pytest.raises(OutputError, match=f"^cannot write {re.escape(str(tree / 'logs'))}: it is a folder; "
                                          "give a file name$"):
        check_output(tree / "logs", force=True)
    with pytest.raises(OutputError, match=f"^cannot create {re.escape(str(tree / 'in.csv'))}: it is a file, "
                                          "not a folder; choose another path$"):
        check_output(tree / "in.csv", kind="folder", force=True)
    with pytest.raises(OutputError, match=r"in\.csv is a file, not a folder"):
        check_output(tree / "in.csv" / "x.json")
    with pytest.raises(ValueError, match=r"^kind = 'dir' must be 'file' or 'folder'$"):
        check_output(tree / "x", kind="dir")  # type: ignore[arg-type]


def test_a_new_or_empty_folder_is_accepted(tree):
    assert check_output(tree / "new" / "deep", kind="folder") == tree / "new" / "deep"
    assert not (tree / "new").exists()
    (tree / "empty").mkdir()
    (tree / "empty" / ".hwp.lock").write_text("1\n")  # hidden files are hwp's locks and temporaries
    assert check_output(tree / "empty", kind="folder") == tree / "empty"


def test_a_folder_with_other_files_is_refused_unless_forced(tree):
    folder = tree / "logs"
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(folder))} exists and holds files \\(e.g. "
                                          r"truth\.json\); choose a new or empty folder$"):
        check_output(folder, kind="folder")
    with pytest.raises(OutputError, match=r"choose a new or empty folder, or pass --force to write into it$"):
        check_output(folder, kind="folder", force_flag="--force")
    with pytest.raises(OutputError, match=r"holds files and no hwp\.manifest/1 manifest\.json of a 'validation' "
                                          r"run \(e\.g\. truth\.json\)"):
        check_output(folder, kind="folder", resumable=[MANIFEST])
    assert check_output(folder, kind="folder", force=True) == folder


def _manifest(folder, document):
    folder.mkdir(exist_ok=True)
    (folder / "manifest.json").write_text(json.dumps(document))
    (folder / "metrics.csv").write_text("x")


def test_a_folder_is_recognised_by_its_manifest_not_by_its_names(tree):
    own = tree / "own"
    _manifest(own, {"schema": "hwp.manifest/1", "run": {"experiment": "validation"}})
    assert check_output(own, kind="folder", resumable=[MANIFEST]) == own
    top = tree / "top"
    _manifest(top, {"schema": "hwp.manifest/1", "experiment": "validation"})
    assert check_output(top, kind="folder", resumable=[MANIFEST]) == top
    other = tree / "other"
    _manifest(other, {"schema": "hwp.manifest/1", "run": {"experiment": "sweep"}})
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(other))} holds a 'sweep' run, not a "
                                          r"hwp\.manifest/1 manifest\.json of a 'validation' run; "
                                          "choose another folder$"):
        check_output(other, kind="folder", resumable=[MANIFEST], force=True)
    both = OwnManifest("heldout-manifest.json", "hwp.manifest/1", "heldout-validation")
    assert check_output(other, kind="folder", resumable=[both, OwnManifest("manifest.json", "hwp.manifest/1",
                                                                           "sweep")]) == other
    for i, document in enumerate(({"schema": "hwp.other/1", "run": {"experiment": "validation"}},
                                  {"schema": "hwp.manifest/1", "run": {}}, ["hwp.manifest/1"], "not json")):
        folder = tree / f"bad{i}"
        folder.mkdir()
        (folder / "manifest.json").write_text(document if isinstance(document, str) else json.dumps(document))
        with pytest.raises(OutputError, match=r"exists and holds files and no .* \(e\.g\. manifest\.json\)"):
            check_output(folder, kind="folder", resumable=[MANIFEST])
    (tree / "bad4").mkdir()
    (tree / "bad4" / "manifest.json").write_bytes(b"\xff\xfe")
    with pytest.raises(OutputError, match="exists and holds files and no"):
        check_output(tree / "bad4", kind="folder", resumable=[MANIFEST])


def test_the_option_is_named(tree):
    with pytest.raises(OutputError, match=r"^--work-dir \S+ exists already"):
        check_output(tree / "in.csv", option="--work-dir")


def test_an_unwritable_place_is_reported_before_any_work(tree):
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    locked = tree / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="permission denied"):
            check_output(locked / "x.json")
        with pytest.raises(OutputError, match="permission denied"):
            check_output(locked, kind="folder")
        with pytest.raises(OutputError, match=r"^cannot create \S+: permission denied"):
            check_output(locked / "sub", kind="folder")
    finally:
        locked.chmod(0o700)


def test_a_schema_of_its_own_recognises_the_folder_without_an_experiment(tree):
    power = OwnManifest("power-manifest.json", "hwp.power/1")
    assert power.describe() == "hwp.power/1 power-manifest.json" and power.run_name == "hwp.power/1"
    assert MANIFEST.run_name == "validation"
    own = tree / "own"
    own.mkdir()
    (own / "power-manifest.json").write_text(json.dumps({"schema": "hwp.power/1", "population": "random"}))
    (own / "power.csv").write_text("x")
    assert check_output(own, kind="folder", resumable=[power]) == own
    assert check_output(own, kind="folder", resumable=[MANIFEST, power]) == own
    (own / "power-manifest.json").write_text(json.dumps({"schema": "hwp.power/2"}))
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(own))} exists and holds files and no "
                                          r"hwp\.power/1 power-manifest\.json \(e\.g\. power-manifest\.json\); "
                                          "choose a new or empty folder$"):
        check_output(own, kind="folder", resumable=[power])


def test_a_manifest_in_a_subfolder_and_empty_folders_left_by_a_killed_run(tree):
    """What a run killed before its first manifest leaves (its lock, empty folders) is no data;
    a manifest may be named by its path in the folder (a multi-session run's session-a/)."""
    out = tree / "killed"
    (out / "session-a" / "logs").mkdir(parents=True)
    (out / "session-a" / ".hwp.lock").write_text("1\n")
    (out / "tables").mkdir()
    assert check_output(out, kind="folder", resumable=[MANIFEST]) == out
    session = OwnManifest("session-a/manifest.json", "hwp.manifest/1", "validation")
    (out / "session-a" / "logs" / "x.parquet").write_text("x")
    with pytest.raises(OutputError, match=r"\(e\.g\. session-a\); choose a new or empty folder$"):
        check_output(out, kind="folder", resumable=[session])
    (out / "session-a" / "manifest.json").write_text(json.dumps({"schema": "hwp.manifest/1",
                                                                 "run": {"experiment": "validation"}}))
    assert check_output(out, kind="folder", resumable=[session]) == out
    link = tree / "link"  # a symlink to a folder is an entry of its own, never followed
    (link / "sub").mkdir(parents=True)
    (link / "sub" / "to-empty").symlink_to(tree / "killed" / "tables")
    with pytest.raises(OutputError, match=r"\(e\.g\. sub\); choose a new or empty folder$"):
        check_output(link, kind="folder")


def test_a_parent_that_is_a_file_names_the_output_and_what_it_would_do(tree):
    parent = tree / "in.csv"
    with pytest.raises(OutputError, match=f"^cannot write {re.escape(str(parent / 'p.json'))}: "
                                          f"{re.escape(str(parent))} is a file, not a folder; choose another path$"):
        check_output(parent / "p.json")
    with pytest.raises(OutputError, match=f"^cannot create {re.escape(str(parent / 'out'))}: "
                                          f"{re.escape(str(parent))} is a file, not a folder; choose another path$"):
        check_output(parent / "out", kind="folder")


def test_an_unwritable_folder_is_probed_with_a_hidden_file(tree, monkeypatch):
    """The probe is the one check that sees read-only mounts (also as root): a hidden
    ``.hwp-probe-`` file, removed at once; a refusal says whether the folder is new."""
    prefixes = []
    real_mkstemp = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        prefixes.append(kwargs.get("prefix"))
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    assert check_output(tree / "logs", kind="folder", force=True) == tree / "logs"
    assert prefixes == [".hwp-probe-"] and sorted(p.name for p in (tree / "logs").iterdir()) == ["truth.json"]

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    hint = "permission denied; choose a folder you can write to$"
    with pytest.raises(OutputError, match=f"^cannot write into {re.escape(str(tree / 'logs'))}: {hint}"):
        check_output(tree / "logs", kind="folder", force=True)
    with pytest.raises(OutputError, match=f"^cannot create {re.escape(str(tree / 'new'))}: {hint}"):
        check_output(tree / "new", kind="folder")
    with pytest.raises(OutputError, match=f"^cannot write {re.escape(str(tree / 'p.json'))}: {hint}"):
        check_output(tree / "p.json")


def test_none_inputs_are_skipped_not_the_end_of_the_list(tree):
    with pytest.raises(OutputError, match="is the input"):
        check_output(tree / "in.csv", inputs=[None, tree / "in.csv"])


def test_two_manifests_are_named_in_both_refusals(tree):
    own = [MANIFEST, OwnManifest("heldout-manifest.json", "hwp.manifest/1", "heldout-validation")]
    names = ("hwp.manifest/1 manifest.json of a 'validation' run or hwp.manifest/1 heldout-manifest.json of a "
             "'heldout-validation' run")
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(tree / 'logs'))} exists and holds files and no "
                                          f"{re.escape(names)} \\(e\\.g\\. truth\\.json\\); choose a new or empty "
                                          "folder$"):
        check_output(tree / "logs", kind="folder", resumable=own)
    two = tree / "two"
    _manifest(two, {"schema": "hwp.manifest/1", "run": {"experiment": "sweep"}})
    (two / "heldout-manifest.json").write_text(json.dumps({"schema": "hwp.manifest/1", "experiment": "manual"}))
    with pytest.raises(OutputError, match=f"^--out {re.escape(str(two))} holds a 'manual' / 'sweep' run, not a "
                                          f"{re.escape(names)}; choose another folder$"):
        check_output(two, kind="folder", resumable=own)


def test_an_unreadable_subfolder_counts_as_data(tree, monkeypatch):
    out = tree / "out"
    (out / "locked").mkdir(parents=True)
    real_scandir = os.scandir

    def scandir(path):
        if os.fspath(path).endswith("locked"):
            raise PermissionError(13, "Permission denied")
        return real_scandir(path)

    monkeypatch.setattr(os, "scandir", scandir)
    with pytest.raises(OutputError, match=r"exists and holds files \(e\.g\. locked\); choose a new or empty folder$"):
        check_output(out, kind="folder")
