"""Shared fixtures: the bundled models and the test-only MJCF files."""

from __future__ import annotations

import queue
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from poe_vs_mujoco import random_q  # noqa: F401  (scripts/; the tests' random configurations)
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


def assert_one_line_error(cls: type[Exception], fn: Any, *words: str) -> None:
    """``fn()`` raises ``cls`` with a one-line message containing every word."""
    with pytest.raises(cls) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def start_cli(*args: str) -> tuple[subprocess.Popen[str], queue.Queue[str]]:
    """Start ``treeik ARGS...`` as a user would; its output lines arrive in the queue."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "treeik", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=REPO,
    )
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return proc, lines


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
