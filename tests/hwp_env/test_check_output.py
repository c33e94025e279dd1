"""hwp_env.io.check_output: no command writes onto an input or over a file it did not create."""

from __future__ import annotations

import json
import os
import re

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
