"""The package layers: which part of mocap may import which (lazy imports inside functions count too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mocap"

#: What each layer may import (besides itself). Stage packages are pure; io knows formats only.
ALLOWED = {
    "core": set(),
    "io": {"core"},
    "camera": {"core", "io"},          # io only for CameraSet.load / save
    "conditioning": {"core"},
    "robot": {"core"},
    "video": {"core", "camera"},
    "synth": {"core", "camera", "video", "io"},
    "report": {"core", "camera", "conditioning", "robot", "io"},
    "pipeline": {"core", "camera", "conditioning", "robot", "video", "synth", "report", "io"},
    "cli": {"core", "camera", "conditioning", "robot", "video", "synth", "report", "io", "pipeline"},
}
STAGES = ("camera", "conditioning", "robot", "video")


def _layer(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py") if len(rel.parts) > 1 or rel.stem == "cli" else "top"


def _imports(path: Path):
    """Every mocap module ``path`` imports, as dotted names (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    pkg = ["mocap", *path.relative_to(PACKAGE).parent.parts]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("mocap"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod == "mocap":
                yield from (f"mocap.{a.name}" for a in node.names)
            elif mod.startswith("mocap."):
                yield mod


def _graph():
    edges = {}
    for path in PACKAGE.rglob("*.py"):
        layer = _layer(path)
        for mod in _imports(path):
            target = mod.split(".")[1] if "." in mod else "top"
            if target not in ("__version__",) and target != layer:
                edges.setdefault(layer, set()).add((target, str(path.relative_to(PACKAGE)), mod))
    return edges


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_only_what_it_may(layer):
    bad = [(f, m) for t, f, m in _graph().get(layer, ()) if t not in ALLOWED[layer]]
    assert not bad, f"{layer} imports above or beside itself: {bad}"


def test_io_imports_no_stage():
    assert not [e for e in _graph().get("io", ()) if e[0] in STAGES]


def test_no_cycle_between_packages():
    edges = {k: {t for t, _, _ in v} for k, v in _graph().items()}
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in edges.get(n, ()):
            assert state.get(m) != 1, f"import cycle: {' -> '.join(stack + [n, m])}"
            if m not in state:
                visit(m, stack + [n])
        state[n] = 2

    for n in list(edges):
        if n not in state:
            visit(n, [])


def test_module_cycles_absent():
    """No two modules import each other, directly or through others (eagerly, at import time)."""
    def eager(path):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        pkg = ["mocap", *path.relative_to(PACKAGE).parent.parts]
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("mocap")):
                base = pkg[: len(pkg) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
                yield mod

    names = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        names[name] = set(eager(path))
    state = {}

    def visit(n, stack):
        state[n] = 1
        for m in names.get(n, ()):
            if m in names and m != n and not n.startswith(m + "."):
                assert state.get(m) != 1, f"module import cycle: {' -> '.join(stack + [n, m])}"
                if m not in state:
                    visit(m, stack + [n])
        state[n] = 2

    for n in list(names):
        if n not in state:
            visit(n, [])
