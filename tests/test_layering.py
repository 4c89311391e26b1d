"""The one-way import rule: mocap <- stages <- pipeline. Stages never import each other."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mocap", "estimate", "retarget", "simulate", "pipeline")
# Which first-party packages each package may import.
ALLOWED: dict[str, set[str]] = {
    "mocap": {"mocap"},
    "estimate": {"mocap", "estimate"},
    "retarget": {"mocap", "retarget"},
    "simulate": {"mocap", "simulate"},
    "pipeline": set(PACKAGES),
}


def imported_packages(path: Path) -> set[str]:
    """First-party top-level packages imported anywhere in a module (incl. lazy imports)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


def module_files() -> list[tuple[str, Path]]:
    return [(pkg, p) for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


@pytest.mark.parametrize(("package", "path"), module_files(),
                         ids=lambda v: str(v.relative_to(ROOT)) if isinstance(v, Path) else v)
def test_imports_flow_one_way(package: str, path: Path) -> None:
    wrong = imported_packages(path) - ALLOWED[package]
    assert not wrong, f"{path.relative_to(ROOT)} ({package}) imports {sorted(wrong)}"


def test_checker_sees_a_wrong_way_edge(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from simulate import run\n    import pipeline.cli\n")
    assert imported_packages(bad) == {"simulate", "pipeline"}


def test_stages_use_no_file_readers() -> None:
    """Stages take vocabulary objects; only pure conversions (mocap.io.artifact) are allowed."""
    offenders = []
    for pkg in ("estimate", "retarget", "simulate"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.module and \
                        node.module.startswith("mocap.io") and node.module != "mocap.io.artifact":
                    offenders.append(f"{path.relative_to(ROOT)}: from {node.module}")
    assert not offenders, offenders


# --- no import cycles -------------------------------------------------------------------------

def module_name(root: Path, path: Path) -> str:
    """The dotted name of a module file under `root` (a package's `__init__.py` is the
    package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_modules(tree: ast.AST, name: str, is_package: bool, known: set[str]) -> set[str]:
    """First-party modules a module imports anywhere (lazy imports inside functions too, and
    `importlib.import_module("literal")`). `from P import x` names the module `P.x` when that
    is a module, else `P` itself; relative imports are resolved against the module."""
    package = name if is_package else name.rpartition(".")[0]
    found: set[str] = set()

    def add(module: str) -> None:
        while module and module not in known:  # `import a.b.c` of a name inside a.b
            module = module.rpartition(".")[0]
        if module:
            found.add(module)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(p for p in [*base_parts, node.module or ""] if p)
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if sub in known else base)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                node.func.attr == "import_module" and node.args and \
                isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            add(node.args[0].value)
    found.discard(name)
    return found


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """module -> the first-party modules it imports, for every module of `packages`."""
    files = {module_name(root, p): p
             for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}
    known = set(files)
    return {name: _imported_modules(ast.parse(path.read_text(encoding="utf-8"),
                                              filename=str(path)),
                                    name, path.name == "__init__.py", known)
            for name, path in files.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of a graph, one per strongly connected component of more than one
    module (or a module importing itself), each as a path `a -> b -> ... -> a`."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for component in components:
        members = set(component)
        start = component[0]
        path, seen = [start], {start}
        while True:  # walk inside the component until a module repeats
            nxt = sorted(graph[path[-1]] & members)
            step = next((m for m in nxt if m == start), None) or \
                next((m for m in nxt if m not in seen), nxt[0])
            path.append(step)
            if step in seen:
                cycles.append(path[path.index(step):])
                break
            seen.add(step)
    return cycles


def test_the_first_party_import_graph_has_no_cycles() -> None:
    graph = import_graph(ROOT)
    assert "pipeline.cli" in graph and "pipeline.batch.worker" in graph["pipeline.batch"]
    cycles = find_cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_cycle_finder_sees_a_planted_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pkg.a import f\n")
    (pkg / "a.py").write_text("import os\nfrom pkg import b\n\ndef f():\n    return b\n")
    (pkg / "b.py").write_text("def g():\n    from .sub import c\n    return c\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "c.py").write_text("import importlib\nM = importlib.import_module('pkg.a')\n")
    (pkg / "d.py").write_text("from pkg.sub import c\n")  # imports into the cycle: not in it
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.a"] == {"pkg.b"} and graph["pkg.b"] == {"pkg.sub.c"}
    assert graph["pkg.sub.c"] == {"pkg.a"} and graph["pkg"] == {"pkg.a"}
    assert find_cycles(graph) == [["pkg.a", "pkg.b", "pkg.sub.c", "pkg.a"]]
    (pkg / "b.py").write_text("X = 1\n")  # break it
    assert find_cycles(import_graph(tmp_path, ("pkg",))) == []
