"""Shared fixtures: the bundled models and the test-only MJCF files."""

from __future__ import annotations

import contextlib
import queue
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from poe_vs_mujoco import random_q  # noqa: F401  (scripts/; the tests' random configurations)
from treeik.cli import main
from treeik.model import RobotModel, load_model

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
TEST_MODELS = TESTS / "models"


@pytest.fixture(scope="session")
def seed_tree() -> RobotModel:
    return load_model("seed_tree")


@pytest.fixture(scope="session")
def planar_2r() -> RobotModel:
    return load_model("planar_2r")


@pytest.fixture(scope="session")
def offsets_model() -> RobotModel:
    return load_model(TEST_MODELS / "offsets.xml")


@pytest.fixture(scope="session")
def chain() -> RobotModel:
    """A five-bar closed loop and a finger coupling, as MJCF equality constraints."""
    return load_model(TEST_MODELS / "closed_chain.xml")


class DeepTreeSolves:
    """poe-lm from home on the bench's static problems of its 60-joint, 8-frame tree (the bench's
    draws, in its order; bench/scaling.py), each judged by MuJoCo FK at 1e-6 m and 1e-6 rad.

    Solved once a session, in order, by one solver: the first ``n`` are what a fresh solver
    finds on the first ``n`` (problems and solves are drawn one after another), so
    tests/test_search_tree.py's 400 and tests/test_solver_newton.py's first 100 share them.
    """

    FRAMES = tuple(f"tip{b}" for b in range(8))

    def __init__(self) -> None:
        import numpy as np

        from treeik.bench.problems import scaling_tree, step_problem
        from treeik.solvers.registry import make_solver

        self.model = scaling_tree(60, 8)
        self._rng = np.random.default_rng([0, 4, 60, 8])  # the bench's stream
        step_problem(self.model, self._rng, list(self.FRAMES))
        self._solver = make_solver("poe-lm", self.model)
        self._solved: list[bool] = []

    def first(self, n: int) -> list[bool]:
        """Whether each of the first ``n`` problems was solved (solving those not solved yet)."""
        from treeik.bench.problems import static_problems
        from treeik.solvers.base import pose_errors

        more = static_problems(self.model, max(0, n - len(self._solved)), self._rng, self.FRAMES)
        for targets, _ in more:
            res = self._solver.solve(targets, self.model.home_q())
            errors = pose_errors(self.model, res.q, targets)
            self._solved.append(
                all(e.position <= 1e-6 and e.rotation <= 1e-6 for e in errors.values())
            )
        return self._solved[:n]


@pytest.fixture(scope="session")
def deep_tree_solves() -> DeepTreeSolves:
    return DeepTreeSolves()


def assert_one_line_error(cls: type[Exception], fn: Any, *words: str) -> None:
    """``fn()`` raises ``cls`` with a one-line message containing every word."""
    with pytest.raises(cls) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


class Lines(queue.Queue):  # type: ignore[type-arg]
    """A command's output lines as they come; ``ended`` once its stream is closed."""

    def __init__(self) -> None:
        super().__init__()
        self.ended = threading.Event()

    def rest(self, timeout: float = 10.0) -> str:
        """The lines not taken yet, up to the stream's end (or ``timeout`` [s]): what a
        failure message shows of the process's output."""
        self.ended.wait(timeout)
        out = []
        while not self.empty():
            out.append(self.get_nowait())
        return "".join(out)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(*args: str, stderr_only: bool = False) -> tuple[subprocess.Popen[str], Lines]:
    """Start ``treeik ARGS...`` as a user would; its output lines arrive in the queue.

    ``stderr_only``: the queue gets stderr and stdout stays a pipe of its own (for ``--json``).
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "treeik", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE if stderr_only else subprocess.STDOUT,
        text=True,
        cwd=REPO,
        # Ctrl-C as a user's terminal delivers it: a shell starts background jobs (`pytest &`,
        # nohup) with SIGINT ignored, which children inherit, and Python then installs no
        # KeyboardInterrupt handler; the Ctrl-C tests would see a process that cannot be stopped.
        preexec_fn=_default_sigint,
    )
    lines = Lines()
    stream = proc.stderr if stderr_only else proc.stdout

    def pump() -> None:
        assert stream is not None
        try:
            for line in stream:
                lines.put(line)
        finally:
            lines.ended.set()

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines


@contextlib.contextmanager
def running_cli(
    *args: str, stderr_only: bool = False
) -> Iterator[tuple[subprocess.Popen[str], Lines]]:
    """``start_cli`` whose process is killed on the way out if the test left it running."""
    proc, lines = start_cli(*args, stderr_only=stderr_only)
    try:
        yield proc, lines
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def interrupt(
    proc: subprocess.Popen[str], code: int = 0, timeout: float = 20.0, lines: Lines | None = None
) -> None:
    """Ctrl-C as a user would; the process exits with ``code`` within ``timeout`` [s] (else
    the failure shows the rest of ``lines``, its output)."""
    proc.send_signal(signal.SIGINT)
    got = proc.wait(timeout=timeout)
    assert got == code, (got, lines.rest() if lines is not None else "")


def wait_line(lines: queue.Queue[str], pattern: str, timeout: float = 60.0) -> re.Match[str]:
    """The first output line matching ``pattern`` (AssertionError after ``timeout`` [s])."""
    seen = []
    while True:
        try:
            line = lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"no line matching {pattern!r}; got {seen}") from None
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m


def run_cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str, str]:
    """``treeik argv`` in this process: exit code (2 for argparse's exits), stdout, stderr."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    cap = capsys.readouterr()
    return int(code), cap.out, cap.err
