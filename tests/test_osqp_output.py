"""osqp's own output (solvers/qp_backends.py): kept off stdout without touching file
descriptors, so another thread's stdout stays stdout while osqp solves, and its "Polishing
not needed" notice (printed at every polished solve without an active set, verbose off or
not) reaches neither stream. Real osqp solves in real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from treeik.solvers.qp_backends import OSQP_POLISH_NOTICE

pytest.importorskip("osqp")

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"

#: A script whose every osqp solve starts a thread that prints one line to stdout while the
#: solve's window is open (qpsolvers.solve_problem wrapped: called inside it), then solves.
OTHER_THREAD = """
import sys, threading
import qpsolvers
from treeik.cli import main

solve_problem = qpsolvers.solve_problem
calls = []


def solve_with_a_printing_thread(*args, **kwargs):
    calls.append(1)
    other = threading.Thread(target=lambda: print("another thread's line", flush=True))
    other.start()
    other.join()
    return solve_problem(*args, **kwargs)


qpsolvers.solve_problem = solve_with_a_printing_thread
code = main(["solve", "planar_2r", "--target", "tool=3,1,0", "--backend", "osqp", "--json"])
print(len(calls), file=sys.stderr)
sys.exit(code)
"""


def test_another_threads_stdout_stays_on_stdout_while_osqp_solves() -> None:
    """Before: file descriptor 1 pointed at 2 during each solve, so each of the other
    thread's lines went to stderr, beside osqp's notice."""
    proc = subprocess.run(
        [sys.executable, "-c", OTHER_THREAD], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    solves = int(proc.stderr.strip().splitlines()[-1])
    assert solves >= 2
    assert proc.stderr.strip() == str(solves)  # nothing else on stderr: no notice either
    lines = proc.stdout.splitlines()
    assert lines[:-1] == ["another thread's line"] * solves
    assert json.loads(lines[-1])["converged"] is True


def test_treeik_run_with_osqp_prints_one_object_and_no_notice(tmp_path: Path) -> None:
    """`treeik run --backend osqp --json`: one JSON object on stdout, stderr empty. Before:
    one notice line on stderr per tick (20 on this run); the answers are osqp's own."""
    argv = [sys.executable, "-m", "treeik", "run", str(SCENARIOS / "tree_three_effectors.toml"),
            "--solver", "qp", "--backend", "osqp", "--duration", "0.2", "--no-plots", "--json",
            "--out", str(tmp_path / "run")]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    metrics = json.loads(proc.stdout)
    assert metrics["settings"]["backend"] == "osqp" and metrics["failed_ticks"] == 0
    assert OSQP_POLISH_NOTICE.strip() not in proc.stdout


def test_the_notice_is_the_one_osqp_prints() -> None:
    """The text dropped is exactly what this osqp prints (a polished solve without an active
    set, through Python's stdout): if osqp changes it, this fails rather than the notice
    coming back unnoticed."""
    script = (
        "import numpy as np, scipy.sparse as sp, osqp\n"
        "s = osqp.OSQP()\n"
        "s.setup(sp.csc_matrix(np.eye(2)), np.ones(2), sp.csc_matrix(np.eye(2)),\n"
        "        -10 * np.ones(2), 10 * np.ones(2), verbose=False, polishing=True)\n"
        "assert s.solve().info.status == 'solved'\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == OSQP_POLISH_NOTICE
