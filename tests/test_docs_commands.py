"""Every shell command the documents show runs: the fenced ``sh``, ``bash`` and ``console``
blocks of README.md and docs/*.md, each command with a timeout, as a reader would type it.

Commands run in a temporary copy of the repository's documents, models, scenarios and scripts
(so that ``--out runs/...`` and regenerated docs land there), ``make`` in the repository itself.
Long-running commands (``treeik drag``, ``make demo``) get ``--port 0`` / ``PORT=0``, must print
their URL, serve it, and stop cleanly on Ctrl-C (SIGINT). In a ``console`` block, lines starting
with ``$ `` are commands and the lines after them the output they must print. The commands this
file cannot run are listed in :data:`NOT_RUN` with the reason.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import REPO

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHELL = {"sh", "bash", "console"}
BIN = Path(sys.executable).parent
#: What is copied into the temporary tree the commands run in.
COPY = ("README.md", "docs", "models", "scenarios", "scripts")
COPY += ("tests/models", "tests/viser_client.py")

#: Commands shown but not run here, and why.
NOT_RUN = {
    "make test": "it is this test suite (CI runs it: .ci/run)",
    # 75 s and 200 s on 2 cores (5 s windows, a browser drawing with SwiftShader): too long for
    # every run of the suite. test_measure_viewer_runs_briefly runs the script in short windows;
    # tests/test_viewer_browser.py drives the same browser path.
    ".venv/bin/python scripts/measure_viewer.py": "a 75 s measurement run",
    ".venv/bin/python scripts/measure_viewer.py --screenshot docs/img/viewer.png": (
        "a 200 s measurement run with a browser"
    ),
}
#: Placeholders in the documents and the real files the test puts in their place.
PLACEHOLDERS = {"path/to/robot.xml": "models/humanoid.xml"}
#: Per command [s]; the slowest (poe_vs_mujoco.py, report_experiments.py) take 30-90 s on a
#: loaded 2-core machine.
TIMEOUT = 300.0
URL = re.compile(r"http://127\.0\.0\.1:(\d+)")


@dataclass(frozen=True)
class Command:
    where: str  # "docs/viewer.md:10"
    text: str  # as shown, continuation lines joined
    output: tuple[str, ...] | None = None  # console blocks: the lines it must print
    exit_code: int = 0  # console blocks: what an `echo $?` after it shows

    @property
    def argv(self) -> list[str]:
        return shlex.split(self.text, comments=True)


def fenced_blocks(path: Path) -> Iterator[tuple[int, str, list[str]]]:
    """(line of the opening fence, language tag, lines) of each fenced block of a Markdown file."""
    lang, start, body = None, 0, []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        fence = re.match(r"^\s*```(\S*)\s*$", line)
        if fence and lang is None:
            lang, start, body = fence.group(1), n, []
        elif fence:
            yield start, lang, body
            lang = None
        elif lang is not None:
            body.append(line)


def _split(lines: list[str], first: int) -> Iterator[tuple[int, str]]:
    """Shell lines → whole commands: ``\\`` continuations and quotes spanning lines joined."""
    buf, at = "", 0
    for n, line in enumerate(lines, first):
        if not buf:
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            at = n
        buf = f"{buf}\n{line}" if buf else line
        if buf.endswith("\\"):
            buf = buf[:-1]
            continue
        try:
            shlex.split(buf, comments=True)
        except ValueError:  # an open quote: the command goes on on the next line
            continue
        yield at, buf
        buf = ""
    assert not buf, f"unterminated command at line {at}"


def documented_commands() -> list[Command]:
    out: list[Command] = []
    for path in DOCS:
        rel = path.relative_to(REPO).as_posix()
        for start, lang, body in fenced_blocks(path):
            if lang not in SHELL:
                continue
            if lang != "console":
                out += [Command(f"{rel}:{n}", text) for n, text in _split(body, start + 1)]
                continue
            # (line, command, output lines) per "$ " line; `echo $?` sets the one before's code
            steps: list[tuple[int, str, list[str]]] = []
            for k, line in enumerate(body, start + 1):
                if line.startswith("$ "):
                    steps.append((k, line[2:], []))
                elif steps and line.strip():
                    steps[-1][2].append(line.strip())
            for i, (k, text, shown) in enumerate(steps):
                if text.strip() == "echo $?":
                    continue
                after = steps[i + 1] if i + 1 < len(steps) else None
                code = int(after[2][0]) if after and after[1].strip() == "echo $?" else 0
                out.append(Command(f"{rel}:{k}", text, tuple(shown), code))
    return out


COMMANDS = documented_commands()


def test_every_fenced_block_says_its_language() -> None:
    """An untagged block could hide a shell command from this file: each one is tagged."""
    untagged = [
        f"{p.relative_to(REPO)}:{n}" for p in DOCS for n, lang, _ in fenced_blocks(p) if not lang
    ]
    assert untagged == []


def test_the_documents_show_the_main_commands() -> None:
    shown = {c.text.split("#")[0].strip() for c in COMMANDS}
    for cmd in ("make demo", "make test", "python scenarios/report_experiments.py"):
        assert any(s == cmd or s.endswith("/" + cmd) for s in shown), cmd
    assert sum("treeik drag" in s for s in shown) >= 5
    assert set(NOT_RUN) <= {" ".join(c.argv) for c in COMMANDS}  # no stale entries


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("docs_cwd")
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, root / name)
    return root


def _resolve(argv: list[str]) -> list[str]:
    """The venv's programs for ``treeik``, ``python`` and ``.venv/bin/X``; placeholders filled."""
    argv = [PLACEHOLDERS.get(a, a) for a in argv]
    prog = argv[0]
    if prog.startswith(".venv/bin/"):
        prog = prog.removeprefix(".venv/bin/")
    if prog in ("python", "python3"):
        argv[0] = sys.executable
    elif (BIN / prog).exists():
        argv[0] = str(BIN / prog)
    return argv


def _long_running(argv: list[str]) -> bool:
    """Serves until stopped: make demo, treeik drag, and treeik run --viz (it waits for a
    browser unless --no-wait)."""
    treeik = Path(argv[0]).name == "treeik"
    viz = treeik and argv[1:2] == ["run"] and "--viz" in argv and "--no-wait" not in argv
    return argv[:2] == ["make", "demo"] or (treeik and "drag" in argv[1:2]) or viz


def _on_port_0(argv: list[str]) -> list[str]:
    if argv[0] == "make":
        return [*argv, "PORT=0"]
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--port":
            skip = True
        elif not a.startswith("--port="):
            out.append(a)
    return [*out, "--port", "0"]


@contextmanager
def _port_held(port: int) -> Iterator[None]:
    """Port ``port`` on 127.0.0.1 in use: bound here, or already by someone else."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
        s.listen()
    except OSError:
        pass  # already in use: just as good
    try:
        yield
    finally:
        s.close()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"  # `treeik` in make's recipes too
    env["MPLBACKEND"] = "Agg"
    return env


def _as_in_a_terminal() -> None:
    """A foreground job's signals: its own group (Ctrl-C reaches all of it), SIGINT not ignored
    (a test run started in the background, ``make test &``, would pass SIG_IGN on)."""
    os.setsid()
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run_until_url(argv: list[str], cwd: Path, where: str) -> None:
    proc = subprocess.Popen(
        argv,
        cwd=cwd,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=_as_in_a_terminal,
    )
    assert proc.stdout is not None
    seen: list[str] = []
    deadline = time.monotonic() + TIMEOUT
    url = None
    try:
        for line in proc.stdout:
            seen.append(line)
            m = URL.search(line)
            if m and int(m.group(1)) != 0:
                url = m.group(0)
                break
            if time.monotonic() > deadline:
                break
        assert url, f"{where}: no URL printed:\n{''.join(seen)}"
        with urllib.request.urlopen(url, timeout=30) as page:  # the viewer's page is served
            assert page.status == 200
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
        try:
            rest, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            rest, _ = proc.communicate()
    output = "".join(seen) + rest
    assert "Traceback" not in output, f"{where}:\n{output}"
    if argv[0] != "make":  # make reports the interrupt itself; treeik drag exits 0 on Ctrl-C
        # treeik run --viz, stopped while it waits for a browser, exits 130 and writes nothing.
        expected = 130 if argv[1:2] == ["run"] else 0
        assert proc.returncode == expected, f"{where}: exit {proc.returncode}\n{output}"


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c.where for c in COMMANDS])
def test_documented_command_runs(cmd: Command, tree: Path) -> None:
    argv = cmd.argv
    if " ".join(argv) in NOT_RUN:
        pytest.skip(f"{cmd.text!r}: {NOT_RUN[' '.join(argv)]}")
    argv = _resolve(argv)
    # make and pytest act on the repository itself (its Makefile, its tests); the rest on a copy
    cwd = REPO if argv[0] == "make" or "pytest" in argv else tree
    if _long_running(argv) and cmd.output is None:
        _run_until_url(_on_port_0(argv), cwd, cmd.where)
        return
    held = _port_held(8080) if "--port 8080" in cmd.text else nullcontext()
    with held:
        proc = subprocess.run(
            argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT
        )
    output = proc.stdout + proc.stderr
    assert "Traceback" not in output, f"{cmd.where}:\n{output}"
    assert proc.returncode == cmd.exit_code, f"{cmd.where}: exit {proc.returncode}\n{output}"
    got = [line.strip() for line in output.splitlines()]
    for line in cmd.output or ():  # a console transcript: the lines it shows are printed
        assert line in got, f"{cmd.where}: {line!r} not in\n{output}"


def test_measure_viewer_runs_briefly(tree: Path) -> None:
    """The documented measurement script, in 1 s windows and without the browser."""
    argv = [sys.executable, "scripts/measure_viewer.py", "--no-browser", "--seconds", "1"]
    proc = subprocess.run(
        [*argv, "--samples", "5"], cwd=tree, capture_output=True, text=True, timeout=TIMEOUT
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "drag message → first robot pose update" in proc.stdout


def test_report_experiments_markdown_is_what_the_script_writes(tree: Path) -> None:
    """``python scenarios/report_experiments.py`` rewrites docs/report_experiments.md: the
    committed page is its output (plots aside)."""
    regenerated = tree / "docs" / "report_experiments.md"
    if regenerated.stat().st_mtime <= (REPO / "docs" / "report_experiments.md").stat().st_mtime:
        subprocess.run(
            [sys.executable, "scenarios/report_experiments.py"],
            cwd=tree,
            check=True,
            capture_output=True,
            timeout=TIMEOUT,
        )
    assert regenerated.read_text() == (REPO / "docs" / "report_experiments.md").read_text()


def _recipe(target: str, venv: Path) -> str:
    """What ``make TARGET`` would run with a venv that does not exist yet (``make -n``)."""
    proc = subprocess.run(
        ["make", "-n", target, f"VENV={venv}"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_make_demo_installs_the_runtime_only_and_make_test_the_dev_extras(tmp_path: Path) -> None:
    demo, test, lint = (_recipe(t, tmp_path / "venv") for t in ("demo", "test", "lint"))
    assert "pip install --quiet -e '.'" in demo and "[dev]" not in demo
    assert "pip install --quiet -e '.[dev]'" in test
    assert ".installed-runtime" in demo and ".installed-dev" in test
    for folder in ("src", "tests", "scripts", "scenarios"):  # ruff check and ruff format
        assert re.search(rf"ruff check .*\b{folder}\b", lint), folder
        assert re.search(rf"ruff format --check .*\b{folder}\b", lint), folder


def test_readme_layout_lists_every_module() -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    layout = readme[readme.index("## Layout") :]
    layout = layout[: layout.index("\n## ", 4)]
    modules = {p.name for p in (REPO / "src" / "treeik").rglob("*.py")} - {"__init__.py"}
    assert {m for m in modules if m not in layout} == set()
    for folder in ("models/", "scenarios/", "scripts/", "tests/", "tests/models/", "docs/"):
        assert f"\n{folder}" in layout, folder


def test_readme_poe_vs_mujoco_table_is_what_the_script_prints(tree: Path) -> None:
    """The README's output of ``scripts/poe_vs_mujoco.py`` (the block after its command) is
    the script's: the same models, frame and configuration counts, and worst differences
    within a factor 4 (round-off of order 1e-15 may differ between machines)."""
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    at = readme.index(".venv/bin/python scripts/poe_vs_mujoco.py\n```")
    shown = readme[readme.index("```text\n", at) + 8 :]
    shown = shown[: shown.index("```")].splitlines()
    proc = subprocess.run(
        [sys.executable, "scripts/poe_vs_mujoco.py"],
        cwd=tree,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert proc.returncode == 0, proc.stderr
    printed = proc.stdout.splitlines()
    assert len(printed) == len(shown) and printed[0] == shown[0]
    for got, doc in zip(printed[1:], shown[1:], strict=True):
        g, d = got.split(), doc.split()
        assert len(g) == len(d), (got, doc)
        for a, b in zip(g, d, strict=True):
            if re.fullmatch(r"\d\.\de-\d\d", b):  # a measured difference, like 8.9e-15
                assert 0.25 <= float(a) / float(b) <= 4.0, (got, doc)
            else:  # names, counts, the bound
                assert a == b, (got, doc)
