"""The layering of docs/architecture.md, enforced: imports point down, the maths loads alone."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Packages bottom-up: a package may import only those before it.
LAYERS = ("hwp_env", "controllers", "personalization", "experiments")
#: experiments/ subpackages bottom-up (same rule). Modules directly in experiments/ are
#: shared infrastructure, and ``cli.options`` (the options every command shares) sits just
#: above the runner whose options it parses; the dispatcher ``cli`` is on top.
ROOMS = ("runner", "cli.options", "analysis", "studies", "data", "rl", "bench", "cli")


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "experiments" or len(parts) < 2:
        return None
    if parts[1:3] == ["cli", "options"]:
        return "cli.options"
    return parts[1] if parts[1] in ROOMS else None


def test_imports_point_down_the_layers():
    upward = []
    for package in LAYERS:
        for path in sorted((REPO / package).rglob("*.py")):
            own_room = _room(".".join(path.relative_to(REPO).with_suffix("").parts))
            for line, module in _imports(path):
                top = module.split(".")[0]
                if top in LAYERS and LAYERS.index(top) > LAYERS.index(package):
                    upward.append(f"{path.relative_to(REPO)}:{line} imports {module}")
                room = _room(module)
                if own_room and room and ROOMS.index(room) > ROOMS.index(own_room):
                    upward.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert upward == []


@pytest.mark.parametrize("module", ["controllers.idm", "controllers", "hwp_env.dynamics", "hwp_env.logs",
                                    "hwp_env.batched", "personalization"])
def test_the_maths_and_the_log_format_load_without_the_simulator(module):
    code = (f"import sys, {module}; heavy = [m for m in ('gymnasium', 'highway_env', 'pygame', 'torch', 'stable_baselines3') "
            "if m in sys.modules]; print(','.join(heavy))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                            cwd=REPO).stdout.strip()
    assert loaded == ""


@pytest.mark.parametrize("order", ["import hwp_env; import gymnasium as gym",
                                   "import gymnasium as gym; import hwp_env"])
def test_the_envs_are_registered_in_either_import_order(order):
    code = f"{order}; env = gym.make('hwp/FollowingDriving-v0'); print(env.spec.id)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "hwp/FollowingDriving-v0"
