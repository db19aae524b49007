"""The first QP use after an install: Numba compiles the assembly in the background while the
ticks run in Python, after one line on stderr (issue 25, item 8: a 13-16 s freeze before)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from treeik.solvers import jit

pytestmark = pytest.mark.skipif(not jit.available(), reason=jit.unavailable_reason() or "")

MESSAGE = "treeik: compiling the QP assembly once (~15-30 s; cached afterwards)"

TICKS = """
import json, sys, time
from treeik.model import load_model
from treeik.solvers import make_target, qp_jit
from treeik.solvers.qp import QPSolver

seconds = float(sys.argv[1])
# "started": tick on until the background compile has started (past the Python budget, however
# fast this host's Python ticks are), and at least 2,000 ticks
until_started = sys.argv[2:] == ["started"]
model = load_model("seed_tree")
solver = QPSolver(model)  # auto mode, as the CLI and the viewer run it
q = model.home_q()
start = time.perf_counter()
worst, ticks, python_ticks, during = 0.0, 0, 0, 0
starter_returned_first = None  # the tick that started the compile returned before its end
while (
    time.perf_counter() - start < seconds and qp_jit.KERNEL.compiled is None
    or ticks < 2000
    or until_started and qp_jit.KERNEL.job is None and ticks < 1_000_000
):
    job = qp_jit.KERNEL.job
    t0 = time.perf_counter()
    q = solver.step(q, [make_target("E1", [0.3, 0.2, 0.9 + 0.001 * (ticks % 100)])])
    worst = max(worst, time.perf_counter() - t0)
    ticks += 1
    python_ticks += qp_jit.KERNEL.compiled is None
    now = qp_jit.KERNEL.job
    if now is not None:
        during += now.is_alive()  # a tick that returned while the compile thread ran
        if job is None:
            starter_returned_first = now.is_alive()
print(json.dumps({"worst_s": worst, "ticks": ticks, "python_ticks": python_ticks,
                  "during_compile": during, "starter_returned_first": starter_returned_first,
                  "compiled": qp_jit.KERNEL.compiled is not None,
                  "background": getattr(qp_jit.KERNEL, "job", None) is not None}))
"""


def _run(cache, seconds: float, *flags: str) -> tuple[dict, list[str]]:
    # A first use without the build ahead of time (a wheel without a compiler, or before
    # `make`): with one the assembly runs built from the first tick and never compiles.
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "TREEIK_NO_AOT": "1"}
    env.pop("TREEIK_NO_JIT", None)
    out = subprocess.run(
        [sys.executable, "-c", TICKS, str(seconds), *flags],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout), out.stderr.splitlines()


def test_first_qp_use_compiles_in_the_background_and_says_so_once(tmp_path):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    first, err = _run(cache, 300.0)
    assert err == [MESSAGE]
    # Judged by the compile thread's own state, not by the clock: the tick that started the
    # compile returned while it ran (it blocked for the whole compile before, 13-21 s), and
    # thousands more returned before it ended; then the compiled assembly took over.
    assert first["starter_returned_first"] is True, first
    assert first["during_compile"] > 2000, first
    assert first["background"] and first["compiled"], first
    assert first["python_ticks"] > 2000, first
    # A coarse guard that cannot flake: 10x the ~1 s worst tick seen on a loaded host (the
    # figure itself is the bench's, not a test's).
    assert first["worst_s"] < 10.0, first
    # The next process finds the cache: no message, no background compile.
    second, err = _run(cache, 2.0)
    assert err == [] and second["compiled"] and not second["background"], second


def test_a_process_that_ends_first_waits_for_the_compile_and_caches_it(tmp_path):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    # Ticks until the compile has started (past the Python budget: 2,000 seed-tree ticks were,
    # until the Python tick got faster and a quiet host ran them inside it), then it ends.
    first, err = _run(cache, 0.0, "started")
    assert err == [MESSAGE] and first["background"] and not first["compiled"], first
    second, err = _run(cache, 2.0)
    assert err == [] and second["compiled"] and not second["background"], second
