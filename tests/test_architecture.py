"""The layering of docs/architecture.md, enforced: imports point down (function-local ones
included), no module imports itself round a circle, no private name crosses a module, the
maths loads alone."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Packages bottom-up: a package may import only those before it.
LAYERS = ("hwp_env", "controllers", "personalization", "experiments")
#: experiments/ subpackages bottom-up (same rule). Modules directly in experiments/ are
#: shared infrastructure, and ``cli.options`` (the options every command shares) sits just
#: above the runner whose options it parses; the dispatcher ``cli`` is on top.
ROOMS = ("runner", "cli.options", "analysis", "data", "studies", "rl", "bench", "cli")


#: Known exceptions to the private-name rule (none: keep it empty).
KNOWN_PRIVATE_USES: set[tuple[str, str]] = set()
#: Standard-library names that are private by spelling only (argparse documents the type).
STDLIB_PRIVATE = {"argparse._SubParsersAction", "os._exit"}


def _module_name(path: Path) -> str:
    if not path.is_relative_to(REPO):
        return path.stem
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _modules() -> dict[str, Path]:
    return {_module_name(path): path for package in LAYERS for path in sorted((REPO / package).rglob("*.py"))}


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


def _absolute(node: ast.ImportFrom, path: Path) -> str:
    """The module an ``from ... import`` names, relative imports resolved."""
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    package = package[: len(package) - (node.level - 1)]
    return ".".join(package + ([node.module] if node.module else []))


def _import_nodes(path: Path) -> Iterator[tuple[ast.Import | ast.ImportFrom, str, list[str]]]:
    """Every import of a file, function-local ones included: (node, module, imported names)."""
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name, []
        elif isinstance(node, ast.ImportFrom):
            yield node, _absolute(node, path), [alias.name for alias in node.names]


def _imports(path: Path) -> list[tuple[int, str]]:
    return [(node.lineno, module) for node, module, _ in _import_nodes(path) if module]


def _project_targets(module: str, names: list[str]) -> set[str]:
    """The project modules an import loads: ``from pkg import mod`` loads ``pkg.mod``."""
    modules = _modules()
    targets = set()
    for name in names or [None]:
        target = f"{module}.{name}" if name and f"{module}.{name}" in modules else module
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target:
            targets.add(target)
    return targets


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


def test_the_direction_test_sees_function_local_and_relative_imports(tmp_path):
    tree = ast.parse("def f():\n    from experiments import bench\n")
    assert [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)] == ["experiments"]
    path = REPO / "experiments" / "studies" / "drive" / "command.py"
    node = ast.parse("from ..manual import x").body[0]
    assert _absolute(node, path) == "experiments.studies.manual"
    local = [line for line, module in _imports(REPO / "experiments" / "bench.py")
             if line > 60 and module == "hwp_env.rendering"]
    assert local, "the function-local import of hwp_env.rendering in bench.py is not seen"


def _import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name, path in _modules().items():
        edges = graph.setdefault(name, set())
        for _, module, names in _import_nodes(path):
            if module.split(".")[0] in LAYERS:
                edges |= _project_targets(module, names) - {name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_module_imports_itself_round_a_circle():
    """Function-local imports count: a circle hidden inside a function is still a circle."""
    assert _cycles(_import_graph()) == []


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def _private_uses(path: Path) -> list[tuple[int, str]]:
    """Private names reached from outside their module: imported, or read off another object."""
    uses = []
    own = _module_name(path)
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.ImportFrom):
            module = _absolute(node, path)
            if module.split(".")[0] in LAYERS and module != own:
                uses += [(node.lineno, a.name) for a in node.names if a.name.startswith("_")
                         and not a.name.startswith("__")]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            base = node.value
            if isinstance(base, ast.Name) and base.id in ("self", "cls", "other"):
                continue  # the class's own state (``other``: the same class, in __eq__)
            if isinstance(base, ast.Call) and isinstance(base.func, ast.Name) and base.func.id == "super":
                continue
            if node.attr in ("_replace", "_asdict", "_fields", "_make"):
                continue  # namedtuple's public API
            text = ast.unparse(node)
            if text not in STDLIB_PRIVATE:
                uses.append((node.lineno, text))
    return uses


def test_no_private_name_crosses_a_module():
    """``from m import _x``, ``obj._x`` on something not ``self``: give the owner a public name."""
    found = []
    for name, path in _modules().items():
        rel = path.relative_to(REPO).as_posix()
        for line, text in _private_uses(path):
            if (rel, text) not in KNOWN_PRIVATE_USES and (rel, text.rpartition(".")[2]) not in KNOWN_PRIVATE_USES:
                found.append(f"{rel}:{line} uses {text}")
    assert found == []


def _project_objects(path: Path) -> set[str]:
    """Names bound at a module's top level by importing a project module or a class from one."""
    names = set()
    for node in _tree(path).body:
        if isinstance(node, ast.Import):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names if a.name.split(".")[0] in LAYERS}
        elif isinstance(node, ast.ImportFrom) and _absolute(node, path).split(".")[0] in LAYERS:
            names |= {a.asname or a.name for a in node.names}
    return names


def _monkeypatches(path: Path) -> list[str]:
    imported = _project_objects(path)
    found = []
    for node in ast.walk(_tree(path)):
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
        for target in targets:
            if isinstance(target, ast.Attribute):
                root = target.value
                while isinstance(root, ast.Attribute):
                    root = root.value
                if isinstance(root, ast.Name) and root.id in imported:
                    found.append(f"{path.name}:{node.lineno} assigns {ast.unparse(target)}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr" \
                and node.args and isinstance(node.args[0], ast.Name) and node.args[0].id in imported:
            found.append(f"{path.name}:{node.lineno} setattr on {node.args[0].id}")
    return found


def test_no_module_patches_a_project_class_or_module():
    """Assigning onto an imported project class or module changes it for everyone."""
    found = [hit for path in _modules().values() for hit in _monkeypatches(path)]
    assert found == []


def test_the_patch_finder_sees_a_patch(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from controllers.human import HumanDriverBase\nHumanDriverBase._track = None\n"
                     "import hwp_env\nsetattr(hwp_env, 'x', 1)\nfrom hwp_env.logs import _json_default\n",
                     encoding="utf-8")
    assert _monkeypatches(probe) == ["probe.py:2 assigns HumanDriverBase._track", "probe.py:4 setattr on hwp_env"]
    assert sorted(text for _, text in _private_uses(probe)) == ["HumanDriverBase._track", "_json_default"]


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
