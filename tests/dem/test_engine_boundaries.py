"""The engine has no back doors (issue 14 item 3): no module outside ``demcal.dem.simulation`` touches a
private attribute of a ``Simulation``, and the engine's modules import each other without a circle."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import demcal
from demcal.dem import Simulation

SRC = Path(demcal.__file__).resolve().parent
SIMULATION = SRC / "dem" / "simulation.py"


def _simulation_private_names() -> set[str]:
    """Every private attribute a Simulation sets on itself (``self._name = ...``)."""
    tree = ast.parse(SIMULATION.read_text())
    names = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self"
                and node.attr.startswith("_") and not node.attr.startswith("__")):
            names.add(node.attr)
    return names


def test_no_module_outside_the_simulation_touches_its_private_attributes():
    names = _simulation_private_names()
    assert {"_wall_base", "_launch_cache", "_bond_damping_ratio"} <= names   # the scan sees them
    pattern = re.compile(r"(?<!self)\.(" + "|".join(sorted(map(re.escape, names))) + r")\b")
    offenders = []
    for path in SRC.rglob("*.py"):
        if path == SIMULATION:
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line):
                offenders.append(f"{path.relative_to(SRC)}:{k}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
    # the checkpoint goes through public methods (plain data), not through the module's internals
    assert callable(Simulation.checkpoint) and callable(Simulation.from_checkpoint)


def _engine_imports() -> dict[str, set[str]]:
    graph = {}
    for path in (SRC / "dem").glob("*.py"):
        mod = "demcal.dem." + path.stem if path.stem != "__init__" else "demcal.dem"
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("demcal.dem"):
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("demcal.dem"))
        graph[mod] = deps
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def test_the_engine_modules_import_each_other_without_a_circle():
    graph = _engine_imports()
    graph.pop("demcal.dem")   # the package re-exports its modules' names
    graph = {m: deps - {"demcal.dem"} for m, deps in graph.items()}
    assert "demcal.dem.simulation" not in graph["demcal.dem.output"]
    state, seen, stack = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in graph[m]:
            if state.get(d) == "open":
                seen.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m)
    assert not seen, seen
