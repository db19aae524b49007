"""The Python in README.md and docs/architecture.md runs: each ```python block of a document,
in order, in one namespace (a later block may use what an earlier one defined). A block whose
first line is ``# NAME.py`` or ``# NAME.toml`` is also written to that file in the folder the
blocks run in (on ``sys.path``), as the reader would save it: a scenario can name its module."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from treeik import cli, scenario
from treeik.retarget import sources
from treeik.solvers import registry, task_specs

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docs" / "architecture.md"]
#: A block's first line naming the file it is: ``# floor_limit.py`` or ``# jt_solver.py: ...``.
FILE_LINE = re.compile(r"# ([\w-]+\.(?:py|toml))(?::.*)?$")


def blocks(doc: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", doc.read_text(encoding="utf-8"), flags=re.S)


def named_files(doc: Path) -> dict[str, str]:
    """The ``python`` and ``toml`` blocks of ``doc`` that name their file, by file name."""
    found = re.findall(r"```(?:python|toml)\n(.*?)```", doc.read_text(encoding="utf-8"), re.S)
    out = {}
    for code in found:
        m = FILE_LINE.match(code.split("\n", 1)[0])
        if m:
            out[m.group(1)] = code
    return out


@pytest.fixture
def registries():
    """The examples register a solver, a trajectory shape, a limit, a motion format and a
    command, and import their modules: forget them afterwards."""
    regs = (registry.SOLVERS, registry._CLASSES, scenario.SHAPES, task_specs.TASK_KINDS,
            task_specs.LIMIT_KINDS, sources._REGISTERED, cli.COMMANDS)  # fmt: skip
    saved = [(reg, dict(reg)) for reg in regs]
    modules = set(sys.modules)
    yield
    for reg, before in saved:
        reg.clear()
        reg.update(before)
    for name in set(sys.modules) - modules:
        if not name.startswith(("treeik", "mink", "mujoco", "numpy", "scipy")):
            del sys.modules[name]  # the examples' own modules (floor_limit, ...)


@pytest.mark.parametrize("doc", DOCS, ids=[d.name for d in DOCS])
def test_python_blocks_run(doc, tmp_path, monkeypatch, registries) -> None:
    found = blocks(doc)
    assert len(found) >= 2, f"{doc.name}: expected its Python examples"
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name, code in named_files(doc).items():
        (tmp_path / name).write_text(code, encoding="utf-8")
    namespace: dict[str, object] = {"__name__": f"docs_{doc.stem}"}
    for code in found:
        exec(compile(code, str(doc), "exec"), namespace)


def test_the_worked_examples_are_all_there() -> None:
    """The six of issue 26: a task, a solver, a trajectory shape, a limit, a motion format and
    a command, each with a file the example saves."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    heads = re.findall(r"^### (Add an? [\w ]+?):", text, flags=re.M)
    assert heads == ["Add a task", "Add a solver", "Add a trajectory shape", "Add a limit",
                     "Add a motion format", "Add a command"]  # fmt: skip
    files = named_files(ROOT / "docs" / "architecture.md")
    assert {"floor_limit.py", "floor.toml", "pts_source.py", "treeik_where.py"} <= set(files)
