"""The layers of src/treeik: no module imports from a layer above its own.

The order is the data's: errors → model → poe → solvers → trajectories → scenario → runner →
plots → viewer, bench → cli. docs/architecture.md describes each layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "treeik"

#: Layer of each top-level module or package of treeik (lower may not import higher).
LAYERS: dict[str, int] = {
    "errors": 0,
    "jsonio": 0,
    "lazy": 0,
    "atomic": 0,
    "npzio": 0,  # the one .npz writer (through atomic)
    "tomlio": 0,
    "progress": 0,  # the one progress-bar policy (tqdm)
    "thread_stdout": 0,  # one thread's sys.stdout routed elsewhere
    "rotations": 0,  # the one quaternion ↔ matrix conversion (MuJoCo, scipy)
    "resources": 1,
    "model": 1,
    "poe": 2,
    "solvers": 3,
    "trajectories": 4,
    "scenario": 5,
    "runner": 6,
    "plots": 6,  # runner writes its plots; plots read run results
    "retarget": 7,
    "batch": 8,
    "viewer": 9,
    "bench": 9,
    "cli": 10,
    "__main__": 11,
}
#: The package's __init__ re-exports its lowest layers only.
ROOT_LAYER = 2


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "treeik":
                found.update(f"treeik.{a.name}" for a in node.names)
            elif node.module.startswith("treeik."):
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("treeik"))
    return found


MODULES = sorted(p for p in SRC.rglob("*.py"))


def test_every_top_level_module_has_a_layer() -> None:
    tops = {p.relative_to(SRC).parts[0].removesuffix(".py") for p in MODULES}
    tops -= {"__init__"}
    assert tops <= set(LAYERS), f"give these a layer in LAYERS: {sorted(tops - set(LAYERS))}"


@pytest.mark.parametrize("path", MODULES, ids=[str(p.relative_to(SRC)) for p in MODULES])
def test_no_module_imports_upward(path: Path) -> None:
    rel = path.relative_to(SRC)
    top = rel.parts[0].removesuffix(".py")
    own = ROOT_LAYER if top == "__init__" else LAYERS[top]
    upward = []
    for module in _imports(path):
        target = _top(module)
        level = ROOT_LAYER if target in ("", "__init__") else LAYERS.get(target, ROOT_LAYER)
        if level > own:
            upward.append(module)
    assert not upward, f"{rel} (layer {own}) imports from above: {sorted(upward)}"
