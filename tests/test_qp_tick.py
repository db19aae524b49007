"""A failed QP tick is what the backend and the numerics raise, named by its stage; a bug in a
term propagates instead of passing for an infeasible QP.

Before, ``_tick`` caught every exception as a failed tick: a term raising ``ValueError`` while
the QP was built returned the input unchanged with the status "backend daqp failed", as if the
backend had found no solution.
"""

from __future__ import annotations

import numpy as np
import pytest

from treeik import load_model
from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.solvers import make_solver, make_target
from treeik.solvers.terms import BoxTerm, InequalityTerm, ObjectiveTerm
from treeik.solvers.terms.base import Rows

DT = 0.01


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


class _BrokenObjective(ObjectiveTerm):
    def add_objective(self, tick, H, c):  # type: ignore[no-untyped-def]
        raise ValueError("operands could not be broadcast together")  # a bug in the term


class _BrokenBox(BoxTerm):
    def bound(self, tick, lb, ub):  # type: ignore[no-untyped-def]
        lb[: tick.q.size + 1] = np.zeros(tick.q.size + 1)  # shapes wrong: numpy's ValueError


class _BrokenRows(InequalityTerm):
    def inequalities(self, tick):  # type: ignore[no-untyped-def]
        raise ValueError("a bug in the rows")


class _RefusingRows(InequalityTerm):
    """A term that refuses its input in its own words (a TreeikError): a failed tick."""

    def inequalities(self, tick):  # type: ignore[no-untyped-def]
        raise SolverError("rows refused: the tick's target is out of this term's range")


class _InfeasibleRows(InequalityTerm):
    """1 ≤ Δq₀ and Δq₀ ≤ −1 at once: no QP solution (the backend's failure, not a bug)."""

    def inequalities(self, tick):  # type: ignore[no-untyped-def]
        G = np.zeros((2, tick.configuration.model.nv))
        G[:, 0] = 1.0
        return Rows(G, np.array([1.0, -np.inf]), np.array([np.inf, -1.0]))


def _target(model: RobotModel, q: np.ndarray) -> list:
    T = model.fk(q, ["left_hand"])["left_hand"]
    return [make_target("left_hand", T[:3, 3] + [0.05, 0.03, -0.02])]


@pytest.mark.parametrize("term", [_BrokenObjective, _BrokenBox, _BrokenRows])
def test_a_term_raising_value_error_propagates(humanoid: RobotModel, term: type) -> None:
    """A ValueError while the QP is built (a bug in the term) reaches the caller; the tick is
    not counted as failed and the solver keeps working once the term is gone."""
    q0 = humanoid.home_q()
    solver = make_solver("qp", humanoid, terms=[term()])
    with pytest.raises(ValueError):
        solver.step(q0, _target(humanoid, q0), DT)
    assert solver.failed_ticks == 0
    plain = make_solver("qp", humanoid)
    q1 = plain.step(q0, _target(humanoid, q0), DT)
    assert plain.last_status == "ok" and np.abs(q1 - q0).max() > 1e-4


def test_a_term_refusing_its_input_fails_the_tick_in_the_build_stage(humanoid: RobotModel) -> None:
    q0 = humanoid.home_q().copy()
    solver = make_solver("qp", humanoid, terms=[_RefusingRows()])
    q1 = solver.step(q0, _target(humanoid, q0), DT)
    np.testing.assert_array_equal(q1, q0)  # its input, unchanged
    assert solver.failed_ticks == 1
    assert solver.last_status == (
        "QP build failed: SolverError: rows refused: the tick's target is out of this term's range"
    )


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "stock"])
def test_a_backend_failure_is_still_a_failed_tick_returning_its_input(
    humanoid: RobotModel, fast: bool
) -> None:
    """An infeasible QP (the backend finds no solution) fails the tick in the solve stage,
    on the fast path and through stock mink, and the next feasible tick works."""
    q0 = humanoid.home_q().copy()
    targets = _target(humanoid, q0)
    if fast:
        solver = make_solver("qp", humanoid, terms=[_InfeasibleRows()])
    else:  # the stock path has no terms: the same rows as a mink limit
        import mink

        class Infeasible(mink.Limit):
            def compute_qp_inequalities(self, configuration, dt):  # type: ignore[no-untyped-def]
                G = np.zeros((2, configuration.model.nv))
                G[0, 0], G[1, 0] = -1.0, 1.0
                return mink.Constraint(G=G, h=np.array([-1.0, -1.0]))

        solver = make_solver("qp", humanoid, fast=False, limits=[Infeasible()])
    for _ in range(3):
        q1 = solver.step(q0, targets, DT)
        np.testing.assert_array_equal(q1, q0)
    assert solver.failed_ticks == 3 and solver.last_dq is None
    assert solver.last_status.startswith("no solution: "), solver.last_status
    assert "daqp" in solver.last_status


def test_a_stock_task_raising_value_error_propagates(humanoid: RobotModel) -> None:
    """Stock mink's path builds with ``mink.build_ik`` before it solves: a mink task whose
    error raises ValueError is a bug that reaches the caller."""
    import mink

    class Broken(mink.PostureTask):
        def compute_error(self, configuration):  # type: ignore[no-untyped-def]
            raise ValueError("a bug in the task")

    task = Broken(humanoid.mj, cost=1.0)
    task.set_target(humanoid.home_q())
    q0 = humanoid.home_q()
    for fast in (True, False):
        solver = make_solver("qp", humanoid, fast=fast, tasks=[task])
        with pytest.raises(ValueError, match="a bug in the task"):
            solver.step(q0, _target(humanoid, q0), DT)
        assert solver.failed_ticks == 0


def test_follow_ignores_numpys_errors_once_not_per_tick(
    humanoid: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A QP with an extra term ignores NumPy's floating-point errors in each tick (an overflow
    shows as a non-finite step): ``follow`` enters that error state once for its 40 ticks, with
    the same configurations as 40 ``step`` calls (which enter it each), and leaves it after."""
    from treeik.solvers.base import pose_track
    from treeik.solvers.terms.acceleration import AccelerationTerm

    entered = []
    errstate = np.errstate

    def counted(**kwargs):  # type: ignore[no-untyped-def]
        if kwargs == {"all": "ignore"}:  # the ticks' (another caller ignores only some once)
            entered.append(kwargs)
        return errstate(**kwargs)

    def solver():  # type: ignore[no-untyped-def]
        return make_solver("qp", humanoid, terms=[AccelerationTerm(humanoid, 0.1, DT)])

    q = humanoid.home_q()
    frames = ["left_hand", "right_foot"]
    rng = np.random.default_rng(4)
    poses = np.tile([1.0, 0.0, 0.0, 0.0, 0.3, 0.3, 1.0], (40, 2, 1))
    poses[..., 4:] += rng.normal(scale=0.05, size=(40, 2, 3))
    monkeypatch.setattr(np, "errstate", counted)
    followed = solver().follow(pose_track(humanoid, frames, poses), q, DT)
    assert len(entered) == 1 and np.geterr()["over"] == "warn"
    entered.clear()
    stepper, qs, q_t = solver(), [], q
    for t in range(40):
        targets = [make_target(f, poses[t, i, 4:], poses[t, i, :4]) for i, f in enumerate(frames)]
        q_t = stepper.step(q_t, targets, DT)
        qs.append(q_t)
    assert len(entered) == 40
    np.testing.assert_array_equal(followed, np.array(qs))
