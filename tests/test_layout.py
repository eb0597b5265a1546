"""The package layout (docs/architecture.md): dependencies run one way, downwards, with no
import cycle; the control layers import nothing from the simulated world, the experiments or
the viewer; the module paths before the subpackages still import the same objects."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from mobman._legacy import MOVED

PACKAGE = Path(__file__).resolve().parents[1] / "mobman"

#: Each layer may import those before it (and itself), never those after it.
LAYERS = ["base", "robots", "control", "world", "viz", "experiments", "deployment", "cli"]
BASE = {"errors", "checks", "files", "jit", "_annotations", "_legacy", "boundary"}


def layer_of(module: str) -> str:
    parts = module.split(".")
    if parts == ["mobman"]:
        return "top"
    head = parts[1]
    if head in BASE:
        return "base"
    if head in ("cli", "__main__"):
        return "cli"
    return head


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    return (PACKAGE / f"{name}.py").is_file() or (PACKAGE / name / "__init__.py").is_file()


def imports(path: Path) -> list[tuple[str, str]]:
    """(imported mobman module, enclosing function name or '') of every import in a file, but
    those under ``if TYPE_CHECKING:`` (annotations only, never run)."""
    tree = ast.parse(path.read_text())
    found: list[tuple[str, str]] = []

    def visit(node: ast.AST, func: str) -> None:
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                continue
            name = func
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = child.name
            if isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                if child.module == "mobman":
                    found.extend((f"mobman.{a.name}" if is_module(a.name) else "mobman", name)
                                 for a in child.names)
                elif child.module.startswith("mobman."):
                    found.append((child.module, name))
            elif isinstance(child, ast.Import):
                found.extend((a.name, name) for a in child.names if a.name.startswith("mobman."))
            visit(child, name)

    visit(tree, "")
    return found


FILES = sorted(PACKAGE.rglob("*.py"))


def test_no_relative_imports_and_no_legacy_paths_inside_the_package():
    for path in FILES:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path}: relative import"
                assert node.module not in MOVED, f"{path}: imports the old path {node.module}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: module_name(p))
def test_imports_run_downwards(path: Path):
    me = module_name(path)
    mine = layer_of(me)
    if mine == "top":
        return
    for target, func in imports(path):
        theirs = layer_of(target)
        if theirs in ("top",):
            assert target == "mobman" or mine == "base", f"{me} imports {target}"
            continue
        if me.startswith("mobman.control.team") and func == "from_scenario":
            continue  # a call-time crossing, documented in TeamController.from_scenario
        if (me == "mobman.experiments.runner" and target.startswith("mobman.deployment.")
                and func in ("run_scenario", "_run")):  # _run: run_scenario's body
            continue  # the other: run_scenario hands a deployment.mode = "zenoh" run over
        assert LAYERS.index(theirs) <= LAYERS.index(mine), (
            f"{me} ({mine}) imports {target} ({theirs}), a layer above it")


def test_no_import_cycle_between_modules():
    """At import time: the imports at module level (a function's own import runs later)."""
    graph = {module_name(p): {t for t, f in imports(p) if t != module_name(p) and not f}
             for p in FILES}
    graph = {m: {t for t in ts if t in graph} for m, ts in graph.items()}
    state: dict[str, int] = {}

    def dfs(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                dfs(t, stack + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m, [m])


def test_importing_the_control_layers_loads_no_simulation_experiment_or_viewer_module():
    code = ("import sys, mobman.control.team, mobman.control.kinematic.qp; "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('mobman.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    assert out, "nothing imported"
    assert not [m for m in out if layer_of(m) in ("world", "viz", "experiments", "cli")], out


@pytest.mark.parametrize("old", sorted(MOVED))
def test_the_old_module_paths_are_the_new_modules(old: str):
    assert importlib.import_module(old) is importlib.import_module(MOVED[old])
    assert sys.modules[old] is sys.modules[MOVED[old]]
