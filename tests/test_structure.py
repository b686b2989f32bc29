"""The package's shape: imports flow one way, every import is declared, exported names import."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "maze_mujoco"

LAYERS: list[tuple[str, set[str]]] = [
    ("data", {"maze_mujoco.atomic", "maze_mujoco.layout", "maze_mujoco.gl", "maze_mujoco.runs"}),
    ("observations", {"maze_mujoco.observations"}),
    ("scene", {"maze_mujoco.scene"}),
    ("physics", {"maze_mujoco.env", "maze_mujoco.ideal"}),
    ("moves", {"maze_mujoco.grid"}),
    ("registry", {"maze_mujoco.envs", "maze_mujoco"}),
    ("episodes", {"maze_mujoco.rollout", "maze_mujoco.vector"}),
    ("agent", {"maze_mujoco.networks", "maze_mujoco.agent", "maze_mujoco.checkpoint"}),
    ("config", {"maze_mujoco.config"}),
    ("policy", {"maze_mujoco.policy"}),
    ("evaluation", {"maze_mujoco.evaluation"}),
    ("training", {"maze_mujoco.trainer"}),
    ("leaves", {"maze_mujoco.video", "maze_mujoco.recording"}),
    ("experiment", {"maze_mujoco.experiment"}),
    ("sweep", {"maze_mujoco.sweep"}),
    ("cli", {"maze_mujoco.cli"}),  # and every maze_mujoco.cli.* module
]
"""The pipeline, bottom first: a module may import only from its own layer or below."""

DISTRIBUTIONS = {
    "PIL": "pillow",
    "rerun": "rerun-sdk",
    "imageio_ffmpeg": "imageio-ffmpeg",
    "stable_baselines3": "stable-baselines3",
    "pyarrow": "pyarrow",
}
"""Import names whose distribution is named otherwise (the rest are named as imported)."""


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> int:
    if module.startswith("maze_mujoco.cli"):
        return len(LAYERS) - 1
    for i, (_, members) in enumerate(LAYERS):
        if module in members:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS: place it in the pipeline")


def imports_of(path: Path) -> list[tuple[str, int]]:
    """Every module ``path`` imports, at the top or inside a function, with its line."""
    found: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.module, node.lineno))
            # `from maze_mujoco import recording` imports the submodule
            found += [
                (f"{node.module}.{alias.name}", node.lineno)
                for alias in node.names
                if f"{node.module}.{alias.name}" in MODULES
            ]
    return found


def package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in MODULES}
    for name, path in MODULES.items():
        for imported, _ in imports_of(path):
            if imported in MODULES and imported != name:
                graph[name].add(imported)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_package_imports_have_no_cycle():
    assert find_cycle(package_graph()) is None


def test_every_module_has_a_place_in_the_pipeline():
    for name in MODULES:
        layer_of(name)


def test_imports_flow_down_the_pipeline():
    upward = []
    for name, path in MODULES.items():
        for imported, line in imports_of(path):
            if imported in MODULES and layer_of(imported) > layer_of(name):
                upward.append(f"{path.relative_to(ROOT)}:{line} imports {imported}")
    assert upward == []


def test_nothing_imports_the_command_line():
    offenders = [
        f"{path.relative_to(ROOT)}:{line}"
        for name, path in MODULES.items()
        if not name.startswith("maze_mujoco.cli")
        for imported, line in imports_of(path)
        if imported.startswith("maze_mujoco.cli")
    ]
    assert offenders == []


def test_no_private_attribute_is_reached_across_modules():
    """``obj._name`` only on ``self`` (or ``cls``): another module's privates stay private."""
    offenders = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
            ):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} .{node.attr}")
    assert offenders == []


OPTIONAL = {"ray": "sweep", "matplotlib": "sweep"}
"""Imports the package makes only in the modules of an extra (a sweep): never for train.py."""


def _declared(extra: str | None = None) -> set[str]:
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    specs = list(project["dependencies"])
    pending = [extra] if extra else []
    while pending:  # an extra may name others: "maze-mujoco[sweep]"
        for spec in extras[pending.pop()]:
            if spec.startswith("maze-mujoco["):
                pending += spec[len("maze-mujoco[") : -1].split(",")
            else:
                specs.append(spec)
    names = set()
    for spec in specs:
        name = spec.split(";")[0]
        for sep in "<>=~![ ":
            name = name.split(sep)[0]
        names.add(name.strip().lower())
    return names


def third_party_imports(folder: Path) -> dict[str, str]:
    """Top-level third-party imports under ``folder``: distribution -> where first seen."""
    local = {"maze_mujoco", *(p.stem for p in folder.glob("*.py"))}
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*.py")):
        for imported, line in imports_of(path):
            top = imported.split(".")[0]
            if top in sys.stdlib_module_names or top in local:
                continue
            dist = DISTRIBUTIONS.get(top, top).lower().replace("_", "-")
            found.setdefault(dist, f"{path.relative_to(ROOT)}:{line}")
    return found


@pytest.mark.parametrize(
    ("folder", "extra"), [("maze_mujoco", None), ("tests", "test"), ("benchmarks", "bench")]
)
def test_every_import_is_declared_in_pyproject(folder, extra):
    declared = _declared(extra) | ({*OPTIONAL} if folder == "maze_mujoco" else set())
    assert {*OPTIONAL} <= _declared("sweep")
    missing = {d: where for d, where in third_party_imports(ROOT / folder).items()
               if d not in declared}  # fmt: skip
    assert missing == {}


def test_the_exported_names_import():
    code = "from maze_mujoco import *; from maze_mujoco import Layout, load_layout, parse_layout"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    import maze_mujoco

    for name in maze_mujoco.__all__:
        assert hasattr(maze_mujoco, name), name


def test_optional_packages_stay_in_their_modules_and_out_of_train_py():
    for name, path in MODULES.items():
        for imported, line in imports_of(path):
            if imported.split(".")[0] in OPTIONAL:
                assert name in ("maze_mujoco.sweep", "maze_mujoco.cli.sweep"), f"{name}:{line}"
    code = "import sys, maze_mujoco.cli.train; assert 'ray' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
