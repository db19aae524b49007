"""The Python in README.md and docs/architecture.md runs: each ```python block of a document,
in order, in one namespace (a later block may use what an earlier one defined)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from treeik import scenario
from treeik.solvers import registry

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docs" / "architecture.md"]


def blocks(doc: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", doc.read_text(encoding="utf-8"), flags=re.S)


@pytest.fixture
def registries():
    """The examples register a solver and a trajectory shape: forget them afterwards."""
    saved = [(reg, dict(reg)) for reg in (registry.SOLVERS, registry._CLASSES, scenario.SHAPES)]
    yield
    for reg, before in saved:
        reg.clear()
        reg.update(before)


@pytest.mark.parametrize("doc", DOCS, ids=[d.name for d in DOCS])
def test_python_blocks_run(doc, tmp_path, monkeypatch, registries) -> None:
    found = blocks(doc)
    assert len(found) >= 2, f"{doc.name}: expected its Python examples"
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": f"docs_{doc.stem}"}
    for code in found:
        exec(compile(code, str(doc), "exec"), namespace)
