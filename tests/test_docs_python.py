"""Every Python example the documents show runs: the fenced ``python`` blocks of README.md and
docs/*.md, as a reader would paste them.

A document's blocks run in order in one fresh interpreter (a subprocess per document, with a
timeout, in a temporary folder that holds only the documents, as a ``pip install`` user's
would), as a reader pasting them one after the other into one Python session: later blocks use
the names earlier ones define (README's second example uses the first's ``model``). Each block
is its own test; a block fails on its own exception, with the traceback pointing at the
document's line. A block that needs a
file the document's shell commands make gets those commands first (:data:`SETUP`, each checked
to be one the document shows). Servers in the examples listen on port 0 (:data:`REPLACE`).
The blocks this file cannot run are listed in :data:`NOT_RUN` with the reason.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from conftest import REPO
from test_docs_architecture import named_files
from test_docs_commands import COMMANDS, DOCS, fenced_blocks

#: What is copied into the otherwise empty folder a document's examples run in: the documents
#: only (for the tracebacks' lines), no models or scenarios, as for a user of ``pip install``.
COPY = ("README.md", "docs")
#: Shell commands of a document run before its Python blocks (files its examples read).
SETUP = {
    "docs/retargeting.md": [
        ".venv/bin/python -m treeik.retarget.synth --dialect cmu --motion walk --out walk.bvh"
    ],
}
#: Text replaced in a block before it runs, and why.
REPLACE = {
    # the documented port may be taken on a test machine; the example is the same on any port
    "port=8080": "port=0",
}
#: Blocks (document:line of the fence) shown but not run here, and why.
NOT_RUN: dict[str, str] = {}
#: Per document [s]: the slowest (architecture.md: three solvers, a scenario run) take ~60 s on
#: a loaded 2-core machine.
TIMEOUT = 300.0

# Runs a document's blocks in one namespace; one JSON line per block: its line and its error.
DRIVER = r"""
import json, sys, traceback

def main():
    blocks = json.load(open(sys.argv[1], encoding="utf-8"))
    ns = {"__name__": "__main__", "__builtins__": __builtins__}
    for b in blocks:
        # padded so that the traceback shows the document's own line numbers and text
        code = compile("\n" * (b["line"] - 1) + b["code"], b["doc"], "exec")
        try:
            exec(code, ns)
            err = None
        except BaseException:
            err = traceback.format_exc()
        print("@@block " + json.dumps({"line": b["line"], "error": err}), flush=True)

if __name__ == "__main__":  # the batch pool's workers import this file again
    main()
"""


def python_blocks() -> list[tuple[str, int, str]]:
    """(document, first line of code, code) of each ``python`` block."""
    out = []
    for path in DOCS:
        rel = path.relative_to(REPO).as_posix()
        for start, lang, body in fenced_blocks(path):
            if lang == "python":
                out.append((rel, start + 1, "\n".join(body) + "\n"))
    return out


BLOCKS = python_blocks()


def _prepared(code: str) -> str:
    for old, new in REPLACE.items():
        code = code.replace(old, new)
    return code


def _argv(text: str) -> list[str]:
    argv = shlex.split(text)
    prog = argv[0].removeprefix(".venv/bin/")
    python = prog in ("python", "python3")
    argv[0] = sys.executable if python else str(Path(sys.executable).parent / prog)
    return argv


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["MPLBACKEND"] = "Agg"
    env.pop("PYTHONPATH", None)  # the package as installed, not the tests' scripts/ path
    return env


@pytest.fixture(scope="module")
def results(
    tmp_path_factory: pytest.TempPathFactory,
) -> Callable[[str], dict[int, str | None]]:
    """doc → the first code line of each block that ran → its traceback (None: it ran); each
    document's examples run once, when the first of its blocks is tested."""
    cache: dict[str, dict[int, str | None]] = {}

    def run(doc: str) -> dict[int, str | None]:
        if doc in cache:
            return cache[doc]
        root = tmp_path_factory.mktemp("docs_python")
        for name in COPY:
            src = REPO / name
            if src.is_dir():
                shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy2(src, root / name)
        for name, code in named_files(REPO / doc).items():  # "# NAME.py" blocks, saved
            (root / name).write_text(code, encoding="utf-8")
        for text in SETUP.get(doc, []):
            proc = subprocess.run(
                _argv(text), cwd=root, env=_env(), capture_output=True, text=True, timeout=TIMEOUT
            )
            assert proc.returncode == 0, f"{doc}: setup {text!r}:\n{proc.stdout}{proc.stderr}"
        blocks = [
            {"doc": doc, "line": line, "code": _prepared(code)}
            for d, line, code in BLOCKS
            if d == doc and f"{d}:{line - 1}" not in NOT_RUN
        ]
        (root / "_blocks.json").write_text(json.dumps(blocks), encoding="utf-8")
        (root / "_driver.py").write_text(DRIVER, encoding="utf-8")
        proc = subprocess.run(
            [sys.executable, "_driver.py", "_blocks.json"],
            cwd=root,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=TIMEOUT,
        )
        done = {}
        for line in proc.stdout.splitlines():
            if line.startswith("@@block "):
                rec = json.loads(line.removeprefix("@@block "))
                done[rec["line"]] = rec["error"]
        assert proc.returncode == 0 and len(done) == len(blocks), (
            f"{doc}: the examples' interpreter exited {proc.returncode}\n{proc.stdout}{proc.stderr}"
        )
        assert "Traceback" not in proc.stderr, f"{doc}:\n{proc.stderr}"
        cache[doc] = done
        return done

    return run


def test_the_documents_have_python_examples() -> None:
    docs = {doc for doc, _, _ in BLOCKS}
    assert len(BLOCKS) >= 20 and {"README.md", "docs/viewer.md", "docs/humanoid.md"} <= docs
    shown = {c.text for c in COMMANDS}
    for doc, commands in SETUP.items():  # no stale setup: the document shows each command
        assert doc in docs
        assert set(commands) <= shown, doc
    where = {f"{doc}:{line - 1}" for doc, line, _ in BLOCKS}
    assert set(NOT_RUN) <= where  # no stale entries
    for old in REPLACE:
        assert any(old in code for _, _, code in BLOCKS), old


@pytest.mark.parametrize(
    ("doc", "line", "code"), BLOCKS, ids=[f"{d}:{n - 1}" for d, n, _ in BLOCKS]
)
def test_documented_python_runs(
    doc: str, line: int, code: str, results: Callable[[str], dict[int, str | None]]
) -> None:
    if f"{doc}:{line - 1}" in NOT_RUN:
        pytest.skip(NOT_RUN[f"{doc}:{line - 1}"])
    error = results(doc)[line]
    assert error is None, f"{doc}:{line - 1}:\n{error}"
