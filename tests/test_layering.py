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
