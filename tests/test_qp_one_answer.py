"""One answer per tick: ``jit=True``, ``jit=False`` and the stock path give the same Δq.

Two causes made them differ (measured on main before the fix, bundled and gymnasium's
humanoids, 30 ticks per start):

* daqp's default primal tolerance (1e-6) ends a solve with a bound violated by up to 1e-6, so
  the answer depended on where its active set started: 9.3e-7 rad from the exact minimiser on
  gymnasium's humanoid, on every path. The oracle here is mink's own ``solve_ik`` at a tight
  tolerance (1e-12): the exact minimiser, not another daqp start.
* with ``posture_cost=0`` the Hessian has eigenvalues of 1e-12 (the damping alone) in the
  directions no frame task sees: the minimiser is numerically not unique, and only the compiled
  path held the active bounds (a different route through daqp) — Δq 2.3e-2 rad apart per tick
  from the same bits of H, c, G and bounds. Both paths now take the same route.

One build and one solve serve every tick: ``step``, ``delta_q`` and the collision guard's
re-solves with added rows, on every path. Before, the fast path's ``_tick`` called the assembly
and the backend directly beside ``_build`` and ``_solve`` (which ``delta_q`` and the guard use):
two spellings of one sequence, so a change to one would not have reached the other.
"""

from __future__ import annotations

from pathlib import Path

import mink
import numpy as np
import pytest

from mink_oracle import mink_dq
from treeik import load_model
from treeik.bench.problems import step_problem
from treeik.model import RobotModel
from treeik.solvers.base import Target
from treeik.solvers.jit import available as jit_available
from treeik.solvers.qp import QPSolver

FRAMES = {
    "humanoid": ("pelvis", "left_foot", "right_foot", "left_hand", "right_hand"),
    "gymnasium": ("pelvis", "left_foot", "right_foot", "left_lower_arm", "right_lower_arm"),
}


@pytest.fixture(scope="module", params=["humanoid", "gymnasium"])
def robot(request) -> tuple[RobotModel, tuple[str, ...]]:
    if request.param == "humanoid":
        return load_model("humanoid"), FRAMES["humanoid"]
    gymnasium = pytest.importorskip("gymnasium")
    path = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "humanoid.xml"
    return load_model(path), FRAMES["gymnasium"]


def problem(model: RobotModel, frames, seed: int, position_only: bool):
    """The bench's tick problem (a random in-limit start, the frames' poses at a configuration
    0.3 rad and m away, the floating base's too: limits active), position-only if asked."""
    q, poses = step_problem(model, np.random.default_rng(seed), frames)
    targets = [
        Target(t.frame, t.T_world_target, position_only=position_only and t.frame != frames[0])
        for t in poses
    ]
    return q, targets


def resolution(solver: QPSolver, q, targets, dt: float, dq: np.ndarray) -> float:
    """How closely floating point determines the minimiser: 1e-9, or 10 ε κ(H) ‖Δq‖∞ where
    that is more (a static tick of Δq ~ π rad with the posture's eigenvalue 1e-6 next to the
    frames' ~10: κ 1e7; measured 3.6e-9 between two feasible answers whose objectives agree
    to 7e-17)."""
    eig = np.linalg.eigvalsh(solver.build_qp(q, targets, dt).H)
    cond = eig[-1] / eig[0]
    return max(1e-9, 10.0 * np.finfo(float).eps * cond * float(np.abs(dq).max()))


@pytest.mark.parametrize("position_only", [False, True])
def test_every_path_gives_the_exact_minimiser_each_tick(robot, position_only):
    model, frames = robot
    worst = {"jit": 0.0, "python": 0.0, "stock": 0.0}  # error / resolution
    for seed, dt in ((1, 1.0), (3, 1.0), (5, 0.2), (7, 0.01)):
        q, targets = problem(model, frames, seed, position_only)
        solvers = {
            "jit": QPSolver(model, jit=True),
            "python": QPSolver(model, jit=False),
            "stock": QPSolver(model, fast=False),
        }
        for _ in range(20):
            jit = solvers["jit"]
            ref = mink_dq(model, q, targets, dt, posture_cost=jit.posture_cost, damping=jit.damping)
            tol = resolution(solvers["python"], q, targets, dt, ref)
            for name, s in solvers.items():
                err = float(np.abs(s.delta_q(q, targets, dt) - ref).max())
                worst[name] = max(worst[name], err / tol)
            q_next = solvers["python"].step(q, targets, dt)
            for name in ("jit", "stock"):  # the same q for all: their warm starts follow it
                solvers[name].step(q, targets, dt)
            q = q_next
    assert max(worst.values()) <= 1.0, worst


def test_jit_and_python_agree_on_a_degenerate_qp(robot):
    if not jit_available():
        pytest.skip("Numba unavailable: jit=True would run Python too")
    model, frames = robot
    seen_singular = 0.0
    worst = 0.0
    for seed, dt in ((0, 0.01), (2, 0.2), (4, 0.05)):
        q, targets = problem(model, frames, 200 + seed, position_only=seed == 2)
        jit = QPSolver(model, jit=True, posture_cost=0.0)
        python = QPSolver(model, jit=False, posture_cost=0.0)
        for _ in range(30):
            worst = max(
                worst,
                float(np.abs(jit.delta_q(q, targets, dt) - python.delta_q(q, targets, dt)).max()),
            )
            H = python.build_qp(q, targets, dt).H
            seen_singular = max(seen_singular, float(np.linalg.eigvalsh(H)[0] < 1e-9))
            q_next = python.step(q, targets, dt)
            jit.step(q, targets, dt)
            q = q_next
    assert seen_singular == 1.0  # the QP is degenerate: damping 1e-12 alone in some directions
    assert worst <= 1e-12, worst


PATHS = {"jit": {"jit": True}, "python": {"jit": False}, "stock": {"fast": False}}


def _counting(solver: QPSolver) -> list[int]:
    """Count the QPs ``solver`` builds through its one build (``_build``)."""
    built = [0]
    build = solver._build

    def counted(*args):  # type: ignore[no-untyped-def]
        built[0] += 1
        return build(*args)

    solver._build = counted  # type: ignore[method-assign]
    return built


@pytest.mark.parametrize("path", sorted(PATHS))
def test_step_and_delta_q_build_through_one_build_and_equal_mink(robot, path) -> None:
    model, frames = robot
    worst = 0.0
    for seed, dt in ((1, 0.01), (2, 0.2), (3, 0.01)):
        q, targets = step_problem(model, np.random.default_rng(seed), frames)
        solver = QPSolver(model, **PATHS[path])
        built = _counting(solver)
        for tick in range(6):
            ref = mink_dq(model, q, targets, dt, posture_cost=solver.posture_cost)
            dq = solver.delta_q(q, targets, dt)
            q_next = solver.step(q, targets, dt)
            assert solver.last_status == "ok"
            assert built[0] == 2 * (tick + 1), "step and delta_q each build one QP through _build"
            assert solver.last_dq is not None
            worst = max(worst, float(np.abs(dq - ref).max()))
            worst = max(worst, float(np.abs(solver.last_dq - ref).max()))
            q = q_next
    assert worst <= 1e-9, worst


class _Rows(mink.Limit):
    """Fixed rows ``G Δq ≤ h``, as mink's limits give them (the oracle of added rows)."""

    def __init__(self, G: np.ndarray, h: np.ndarray):
        self.G, self.h = G, h

    def compute_qp_inequalities(self, configuration, dt):  # type: ignore[no-untyped-def]
        return mink.limits.Constraint(G=self.G, h=self.h)


@pytest.mark.parametrize("path", sorted(PATHS))
def test_a_resolve_with_added_rows_equals_mink_with_those_rows(robot, path) -> None:
    """The guard's re-solve (``_solve`` with rows): the QP just built, two rows added that cut
    the step (half of it along each of two directions), is mink's QP with a limit of them."""
    model, frames = robot
    rng = np.random.default_rng(11)
    worst, cut = 0.0, 0.0
    for seed in (4, 5):
        q, targets = step_problem(model, np.random.default_rng(seed), frames)
        solver = QPSolver(model, **PATHS[path])
        dt = 0.05
        dq = solver.delta_q(q, targets, dt)  # builds solver._qp
        G = rng.normal(size=(2, model.nv))
        G *= np.sign(G @ dq)[:, None]  # each row along the step: G Δq > 0
        h = 0.5 * (G @ dq)
        with_rows = solver._solve(solver._qp, (G, h))
        ref = mink_dq(model, q, targets, dt, posture_cost=solver.posture_cost, limits=[_Rows(G, h)])
        assert np.all(G @ with_rows <= h + 1e-9)
        cut = max(cut, float(np.abs(with_rows - dq).max()))
        worst = max(worst, float(np.abs(with_rows - ref).max()))
    assert cut > 1e-3  # the rows moved the answer
    assert worst <= 1e-9, worst
