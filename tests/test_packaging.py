"""hwp as a real package: the sdist and wheel build, and the installed wheel runs on its own.

The wheel is built from a copy of the checkout (no ``build/`` or ``*.egg-info`` left in the
checkout), installed into a fresh virtual environment outside it, and ``hwp reproduce
--quick`` runs there. No network is needed: the build runs without isolation, with the
setuptools of this environment (the ``test`` extra pins what it needs), and the fresh
environment reuses this environment's installed dependencies through a ``.pth`` line instead
of downloading them. A directory named in a ``.pth`` file goes on ``sys.path`` but its own
``.pth`` files are not processed, so the editable install of hwp (a ``.pth`` hook in this
environment's site-packages) stays out, and only the wheel can provide hwp there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("hwp_env", "controllers", "personalization", "experiments")
#: Copied when the checkout is not a git work tree (then the listing comes from git).
_NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__",
                                      ".pytest_cache", ".hypothesis", "results")


def _clean_env() -> dict[str, str]:
    """This process's environment without anything that points Python at the checkout."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PYTHONSAFEPATH")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _run(args: list[str | Path], cwd: Path, timeout_s: float) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([str(a) for a in args], cwd=cwd, env=_clean_env(), capture_output=True,
                          text=True, timeout=timeout_s)
    assert done.returncode == 0, f"{args} exited {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def _copy_sources(dest: Path) -> None:
    """The checkout's files as git sees them (tracked and untracked, less the ignored)."""
    listing = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], capture_output=True, text=True)
    if listing.returncode != 0:  # not a git work tree (an unpacked sdist, say)
        shutil.copytree(REPO, dest, ignore=_NOT_SOURCES)
        return
    for name in filter(None, listing.stdout.split("\0")):
        source = REPO / name
        if source.is_file():  # a tracked file deleted in the work tree is not a source
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)


def _package_data(root: Path) -> set[str]:
    """Every non-Python file under the packages of ``root``, relative to it."""
    return {path.relative_to(root).as_posix()
            for package in PACKAGES for path in (root / package).rglob("*")
            if path.is_file() and path.suffix not in (".py", ".pyc") and "__pycache__" not in path.parts}


@pytest.fixture(scope="module")
def dists(tmp_path_factory):
    """(wheel, sdist, source copy): ``python -m build`` makes the sdist, then the wheel from it."""
    tmp = tmp_path_factory.mktemp("packaging")
    assert REPO not in tmp.resolve().parents
    src = tmp / "src"
    _copy_sources(src)
    out = tmp / "dist"
    built = _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", out, src], cwd=tmp, timeout_s=300)
    assert "project.license" not in built.stdout + built.stderr  # the TOML-table licence warning
    wheels, sdists = sorted(out.glob("hwp-*.whl")), sorted(out.glob("hwp-*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in out.iterdir())
    return wheels[0], sdists[0], src


def test_the_wheel_holds_the_packages_their_data_and_the_licence(dists):
    wheel, _, src = dists
    names = set(zipfile.ZipFile(wheel).namelist())
    data = _package_data(src)
    assert {f"{p}/py.typed" for p in PACKAGES} | {"controllers/data/table2_profiles.json"} <= data
    assert data - names == set()
    assert {f"{p}/__init__.py" for p in PACKAGES} <= names
    assert {n.split("/")[0] for n in names} == set(PACKAGES) | {"hwp-0.1.0.dist-info"}  # no tests/, docs/
    info = zipfile.ZipFile(wheel)
    metadata = info.read("hwp-0.1.0.dist-info/METADATA").decode()
    assert "License-Expression: MIT" in metadata
    assert "hwp-0.1.0.dist-info/licenses/LICENSE" in names
    assert "hwp = experiments.cli:main" in info.read("hwp-0.1.0.dist-info/entry_points.txt").decode()


def test_the_sdist_holds_what_the_wheel_is_built_from(dists):
    _, sdist, src = dists
    with tarfile.open(sdist) as archive:
        names = {n.split("/", 1)[1] for n in archive.getnames() if "/" in n}
    assert {"pyproject.toml", "README.md", "LICENSE", *_package_data(src)} <= names


def test_the_installed_wheel_reproduces_outside_the_checkout(dists, tmp_path):
    wheel, _, _ = dists
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path, timeout_s=120)
    python = venv / "bin" / "python"
    site_packages = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                              cwd=tmp_path, timeout_s=60).stdout.strip())
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site_packages / "reuse-installed-dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    # hwp 0.1.0 is visible (editable) through the .pth line: --ignore-installed installs the
    # wheel into the fresh environment and leaves this environment's hwp alone.
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index",
          "--ignore-installed", "--disable-pip-version-check", "--quiet", wheel], cwd=tmp_path, timeout_s=300)

    work = tmp_path / "work"
    work.mkdir()
    where = _run([python, "-c", "import sys, hwp_env, controllers, personalization, experiments; "
                  "print('\\n'.join(m.__file__ for m in (hwp_env, controllers, personalization, experiments)))"],
                 cwd=work, timeout_s=120).stdout.split()
    assert len(where) == len(PACKAGES)
    for file in where:
        assert Path(file).resolve().is_relative_to(site_packages.resolve()), file

    out = tmp_path / "out"
    _run([venv / "bin" / "hwp", "reproduce", "--quick", "--out", out, "--workers", "1", "--no-progress"],
         cwd=work, timeout_s=900)
    for name in ("report.md", "profiles.json", "truth.json", "tables/statistics.csv"):
        assert (out / name).is_file(), name
