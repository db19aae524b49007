"""The worked examples of docs/architecture.md run: each ```python block, in order, in one
namespace (a later block may use what an earlier one defined)."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_architecture_examples_run(tmp_path, monkeypatch) -> None:
    found = blocks()
    assert len(found) >= 2  # the task example and its test, at least
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "architecture_example"}
    for code in found:
        exec(compile(code, str(DOC), "exec"), namespace)
