"""The collision modules share only public names (issue 26: no private name read across modules).

``collision*.py`` import each other's classes and constants; a leading underscore means "this
module's own", so no such name may be imported or read from another treeik module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SOLVERS = Path(__file__).resolve().parents[1] / "src" / "treeik" / "solvers"
COLLISION_MODULES = sorted(SOLVERS.glob("collision*.py"))


def _private_reads(path: Path) -> list[str]:
    """``module.name`` of every private name ``path`` imports or reads from a treeik module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules: dict[str, str] = {}  # local alias -> treeik module imported as a module
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("treeik"):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if a.name.startswith("_") and not (SOLVERS / f"{a.name}.py").is_file():
                    found.append(full)  # a private name (a private *module* is its own file)
                modules[a.asname or a.name] = full
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
        ):
            found.append(f"{modules[node.value.id]}.{node.attr}")
    return found


def test_there_are_collision_modules() -> None:
    assert len(COLLISION_MODULES) >= 5


@pytest.mark.parametrize("path", COLLISION_MODULES, ids=lambda p: p.name)
def test_no_private_name_across_modules(path: Path) -> None:
    assert _private_reads(path) == []


def test_the_check_sees_a_private_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from treeik.solvers.collision_reach import _Reach\n"
        "from treeik.solvers import collision_limit\n"
        "x = collision_limit._kept3\n",
        encoding="utf-8",
    )
    assert _private_reads(bad) == [
        "treeik.solvers.collision_reach._Reach",
        "treeik.solvers.collision_limit._kept3",
    ]
