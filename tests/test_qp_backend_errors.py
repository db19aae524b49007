"""A daqp warm start that raises fails its own tick only, and a failed tick says what raised.

The flaky "stalled (backend daqp failed: AssertionError: ) after 200 restarts" of
tests/test_qp_tasks.py (first runs with a cold Numba cache): the backend kept the warm start of
a solve that raised, so every later solve of that shape raised the same way, each descent of a
static solve failed at its first tick, and the empty message did not say which assert fired.
"""

from __future__ import annotations

import numpy as np
import pytest

from treeik import load_model
from treeik.model import RobotModel
from treeik.solvers import make_target
from treeik.solvers.qp import QPSolver
from treeik.solvers.qp_tick import _described

DT = 0.01


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def _targets(model: RobotModel, q: np.ndarray) -> list:
    T = model.fk(q, ["left_hand"])["left_hand"]
    return [make_target("left_hand", T[:3, 3] + [0.05, 0.03, -0.02])]


@pytest.mark.parametrize("jit", [False, None], ids=["python", "auto"])
def test_a_warm_start_that_raises_fails_one_tick_only(humanoid: RobotModel, jit) -> None:
    q0 = humanoid.home_q()
    targets = _targets(humanoid, q0)
    solver = QPSolver(humanoid, jit=jit)
    q1 = solver.step(q0, targets, DT)
    assert solver.last_status == "ok"
    backend = solver._backend
    (key,) = backend._warm  # one QP shape: its start for the next solve
    # A start daqp rejects (int64 flags: its ``int[:]`` argument raises ValueError), standing in
    # for any exception raised on the warm path (the flaky one was a bare AssertionError).
    backend._warm[key] = backend._warm[key].astype(np.int64)
    q_failed = solver.step(q1, targets, DT)
    assert solver.failed_ticks == 1
    assert solver.last_status.startswith("backend daqp failed: ValueError: Buffer dtype mismatch")
    np.testing.assert_array_equal(q_failed, q1)  # a failed tick returns its input
    assert key not in backend._warm  # dropped: the next solve starts cold
    q2 = solver.step(q1, targets, DT)
    assert solver.last_status == "ok" and solver.failed_ticks == 1
    fresh = QPSolver(humanoid, jit=False)  # the same tick from scratch
    np.testing.assert_allclose(q2, fresh.step(q1, targets, DT), atol=1e-9)
    for _ in range(5):
        solver.step(q2, targets, DT)
        assert solver.last_status == "ok"
    assert solver.failed_ticks == 1


def test_a_static_solve_survives_a_warm_start_that_raises(humanoid: RobotModel) -> None:
    """The flaky failure's shape: a start that raises must not stall every restart. A static
    solve starts cold (its answer must not depend on the solves before it), so a start left by
    the ticks before does not reach it at all."""
    q0 = humanoid.home_q()
    targets = _targets(humanoid, q0)
    solver = QPSolver(humanoid, jit=False)
    solver.step(q0, targets, DT)
    backend = solver._backend
    (key,) = backend._warm
    backend._warm[key] = backend._warm[key].astype(np.int64)  # the static solve's QP shape too
    res = solver.solve(targets, q0)
    assert solver.failed_ticks == 0  # cold from its first tick
    assert res.converged, res.message
    assert max(e.position for e in res.errors.values()) <= 1e-6


def _library_check() -> None:
    raise AssertionError  # what a bare ``assert`` raises (pytest rewrites the test's own)


def test_an_empty_exception_says_where_it_was_raised() -> None:
    try:
        _library_check()
    except AssertionError as exc:
        text = _described(exc)
    assert text.startswith("AssertionError: (raised at test_qp_backend_errors.py:")
    assert text.endswith(" in _library_check)")
    assert _described(ValueError("bad H")) == "ValueError: bad H"
