"""The package layers: which part of mocap may import which (lazy imports inside functions count too)."""

from __future__ import annotations

import ast
import functools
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
    "study": {"core", "robot"},        # robot only for the workspace volume (eq 5)
    "report": {"core", "camera", "conditioning", "robot", "io", "study"},
    "pipeline": {"core", "camera", "conditioning", "robot", "video", "synth", "report", "io", "study"},
    "cli": {"core", "camera", "conditioning", "robot", "video", "synth", "report", "io", "pipeline", "study"},
}
STAGES = ("camera", "conditioning", "robot", "video", "study")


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


@functools.lru_cache(maxsize=None)
def _graph():
    """Layer -> {(target layer, file, module)}; parsed once per session."""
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


def _module_name(root: Path, path: Path) -> str:
    """Dotted name of ``path`` in the package whose folder is ``root`` (a package's ``__init__`` is the package)."""
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join((root.name, *(parts[:-1] if parts[-1] == "__init__" else parts)))


def import_cycles(root: Path) -> list:
    """The import cycles between the modules inside each package under ``root`` (a package folder).

    The nodes of a package are its modules and its subpackages (a subpackage's files count as
    one node, the subpackage); an edge is an import anywhere in a file, inside functions too,
    with relative imports resolved and ``from P import m`` of a submodule ``m`` counted as an
    import of ``P.m``. A package's own ``__init__`` is not a node (it runs first whatever is
    imported). Returns the cycles a depth-first search closes (one per edge back into its
    path; empty exactly when there is no cycle), each as modules in order, the first repeated last.
    """
    files = {_module_name(root, p): p for p in sorted(root.rglob("*.py"))}
    targets = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    found.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in files else mod)
        targets[name] = found

    def child(package: str, module: str):
        """The node of ``package`` that holds ``module`` (None: the package itself, or outside it)."""
        if not module.startswith(package + "."):
            return None
        return package + "." + module[len(package) + 1:].split(".")[0]

    cycles = []
    for package in sorted(n for n, p in files.items() if p.name == "__init__.py"):
        edges = {}
        for src, found in targets.items():
            a = child(package, src)
            for t in found:
                b = child(package, t)
                if a and b and a != b:
                    edges.setdefault(a, set()).add(b)
        state = {}

        def visit(n, stack):
            state[n] = 1
            for m in sorted(edges.get(n, ())):
                if state.get(m) == 1:
                    cycle = stack[stack.index(m):] + [n] if m in stack else [n]
                    cycles.append(cycle + [m])
                elif m not in state:
                    visit(m, stack + [n])
            state[n] = 2

        for n in sorted(edges):
            if n not in state:
                visit(n, [])
    return cycles


def test_no_import_cycle_inside_a_package():
    """No module of a package imports another that imports it back, directly or through
    others of the package, lazy imports (inside functions) included: the modules of a
    package have an order (docs/architecture.md shows the pipeline package's)."""
    cycles = import_cycles(PACKAGE)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_import_cycles_finds_a_lazy_cycle(tmp_path):
    """The detector of the test above, on a fake package: a cycle closed by an import inside
    a function (also in a subpackage, and through ``from . import m``) is found; a package
    whose modules import one way only is clean."""
    pkg = tmp_path / "fake"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from .a import A\n",
        "a.py": "from . import b\n\nA = 1\n",
        "b.py": "def f():\n    from fake.c import C\n    return C\n",
        "c.py": "def g():\n    from .a import A\n    return A\n",
        "d.py": "import fake.a\n",                       # imports into the cycle, not part of it
        "sub/__init__.py": "",
        "sub/x.py": "from fake.sub import y\n",
        "sub/y.py": "def h():\n    import fake.sub.x\n",
    }
    for rel, text in files.items():
        (pkg / rel).write_text(text, encoding="utf-8")
    cycles = import_cycles(pkg)
    assert sorted(map(tuple, cycles)) == [("fake.a", "fake.b", "fake.c", "fake.a"),
                                          ("fake.sub.x", "fake.sub.y", "fake.sub.x")]
    (pkg / "c.py").write_text("C = 2\n", encoding="utf-8")        # b -> c only now
    (pkg / "sub" / "y.py").write_text("Y = 3\n", encoding="utf-8")
    assert import_cycles(pkg) == []
