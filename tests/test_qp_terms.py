"""The QP as a list of terms: a user's term, the one stacking loop, limited ball joints.

The oracle is mink: the same objective or rows given as a mink ``Task`` or ``Limit`` (through
``QPSolver``'s ``tasks=``/``limits=`` and through stock ``mink.solve_ik``, ``fast=False``).
"""

from __future__ import annotations

import math
from pathlib import Path

import mink
import mujoco
import numpy as np
import pytest

from treeik import load_model
from treeik.bench.problems import step_problem
from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.solvers import make_target
from treeik.solvers._qp_kernels import INF
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms import (
    BoxTerm,
    Equality,
    EqualityTerm,
    InequalityTerm,
    ObjectiveTerm,
    Rows,
    Stack,
    Tick,
)
from treeik.solvers.terms.mink_limit import MinkLimit

DT = 0.01


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


class PullJoint(ObjectiveTerm):
    """A user's term in a few lines: ‖cost · (Δq_d + (q_d − target))‖² on one hinge DoF."""

    def __init__(self, dof: int, qadr: int, target: float, cost: float):
        self.dof, self.qadr, self.target, self.cost = dof, qadr, target, cost

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        w2 = self.cost * self.cost
        H[self.dof, self.dof] += w2
        c[self.dof] += w2 * (tick.q[self.qadr] - self.target)
        return 0.0


class PullJointTask(mink.Task):
    """The same objective as a mink task: error q_d − target, Jacobian e_d."""

    def __init__(self, dof: int, qadr: int, nv: int, target: float, cost: float):
        super().__init__(cost=np.array([cost]), gain=1.0)
        self.dof, self.qadr, self.nv, self.target = dof, qadr, nv, target

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return np.array([configuration.q[self.qadr] - self.target])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        J = np.zeros((1, self.nv))
        J[0, self.dof] = 1.0
        return J


class Row(InequalityTerm):
    """A user's inequality row a · Δq ≤ h."""

    def __init__(self, a: np.ndarray, h: float):
        self.a, self.h = a, h

    def inequalities(self, tick: Tick) -> Rows:
        return Rows(self.a[None, :], np.array([-INF]), np.array([self.h]))


class RowLimit(mink.Limit):
    """The same row as a mink limit."""

    def __init__(self, a: np.ndarray, h: float):
        self.a, self.h = a, h

    def compute_qp_inequalities(self, configuration, dt):  # type: ignore[no-untyped-def]
        return mink.Constraint(G=self.a[None, :], h=np.array([self.h]))


def _humanoid_problem(model: RobotModel) -> tuple[np.ndarray, list]:
    rng = np.random.default_rng(3)
    lo, hi = model.lower_upper()
    q = model.home_q()
    limited = np.isfinite(lo) & np.isfinite(hi)
    q[limited] = rng.uniform(lo[limited] * 0.5, hi[limited] * 0.5)
    targets = [
        make_target("left_hand", [0.3, 0.35, 1.1]),
        make_target("right_foot", [0.05, -0.12, 0.05]),
    ]
    return q, targets


def test_a_users_objective_term_equals_the_same_mink_task(humanoid: RobotModel) -> None:
    """A five-line ObjectiveTerm changes Δq exactly as the same objective as a mink Task
    (fast path and stock mink.solve_ik), to 1e-9; and it does change Δq."""
    j = [x for x in humanoid.joints if x.type == "hinge" and x.range is not None][5]
    q, targets = _humanoid_problem(humanoid)
    target = 0.5 * (j.range[0] + j.range[1]) + 0.2
    term = PullJoint(j.dof_adr, j.qpos_adr, target, cost=3.0)
    task = PullJointTask(j.dof_adr, j.qpos_adr, humanoid.nv, target, cost=3.0)
    plain = QPSolver(humanoid).delta_q(q, targets, DT)
    with_term = QPSolver(humanoid, terms=[term]).delta_q(q, targets, DT)
    with_task = QPSolver(humanoid, tasks=[task]).delta_q(q, targets, DT)
    stock = QPSolver(humanoid, fast=False, tasks=[task]).delta_q(q, targets, DT)
    assert np.abs(with_term - plain).max() > 1e-3  # the term is in the QP
    assert np.abs(with_term - with_task).max() < 1e-9
    assert np.abs(with_term - stock).max() < 1e-9


def test_a_users_inequality_row_equals_the_same_mink_limit(humanoid: RobotModel) -> None:
    """An InequalityTerm row binds Δq exactly as the same row as a mink Limit does."""
    q, targets = _humanoid_problem(humanoid)
    free = QPSolver(humanoid).delta_q(q, targets, DT)
    a = np.zeros(humanoid.nv)
    k = int(np.argmax(np.abs(free[6:]))) + 6  # the hinge DoF that moves most
    a[k] = math.copysign(1.0, free[k])
    h = 0.5 * abs(free[k])  # half the free motion: the row is active
    with_term = QPSolver(humanoid, terms=[Row(a, h)]).delta_q(q, targets, DT)
    with_limit = QPSolver(humanoid, limits=[RowLimit(a, h)]).delta_q(q, targets, DT)
    stock = QPSolver(humanoid, fast=False, limits=[RowLimit(a, h)]).delta_q(q, targets, DT)
    assert abs(a @ with_term - h) < 1e-9  # active
    assert np.abs(with_term - with_limit).max() < 1e-9
    assert np.abs(with_term - stock).max() < 1e-9


class Obj(ObjectiveTerm):
    def __init__(self, d: np.ndarray, mu: float):
        self.d, self.mu = d, mu

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        H[np.diag_indices(len(self.d))] += self.d
        c += self.d
        return self.mu


class Box(BoxTerm):
    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.lo, self.hi = lo, hi

    def bound(self, tick: Tick, lb: np.ndarray, ub: np.ndarray) -> None:
        np.maximum(lb, self.lo, out=lb)
        np.minimum(ub, self.hi, out=ub)


class Eq(EqualityTerm):
    def __init__(self, A: np.ndarray, b: np.ndarray):
        self.A, self.b = A, b

    def equalities(self, tick: Tick) -> Equality:
        return Equality(self.A, self.b)


def test_the_stack_adds_objectives_intersects_boxes_and_orders_rows() -> None:
    """One loop: objectives summed (μ once on the diagonal), boxes intersected, inequality
    rows in the terms' order, then the equality rows (flagged), whatever order terms came."""
    nv = 3
    tick = Tick(None, np.zeros(nv), DT, None, 1.0)  # type: ignore[arg-type]
    rows_a = Rows(np.arange(6.0).reshape(2, 3), np.array([-1.0, -2.0]), np.array([1.0, 2.0]))
    rows_b = Rows(np.ones((1, 3)), np.array([-INF]), np.array([5.0]))
    eq = Eq(np.array([[0.0, 0.0, 1.0]]), np.array([0.25]))

    class A(InequalityTerm):
        def inequalities(self, tick: Tick) -> Rows:
            return rows_a

    class B(InequalityTerm):
        def inequalities(self, tick: Tick) -> Rows:
            return rows_b

    terms = [
        eq,
        B(),
        Obj(np.array([1.0, 2.0, 3.0]), 0.5),
        Box(np.array([-1.0, -2.0, -3.0]), np.array([3.0, 2.0, 1.0])),
        A(),
        Obj(np.array([10.0, 0.0, 0.0]), 0.25),
        Box(np.array([-0.5, -5.0, -5.0]), np.array([5.0, 0.5, 5.0])),
    ]
    qp = Stack(nv, terms).build(tick)
    assert np.array_equal(np.diag(qp.H), [11.75, 2.75, 3.75])
    assert np.array_equal(qp.c, [11.0, 2.0, 3.0])
    assert np.array_equal(qp.lb, [-0.5, -2.0, -3.0])
    assert np.array_equal(qp.ub, [3.0, 0.5, 1.0])
    assert np.array_equal(qp.G, np.vstack([rows_b.G, rows_a.G, eq.A]))
    assert np.array_equal(qp.lo, [-INF, -1.0, -2.0, 0.25])
    assert np.array_equal(qp.hi, [5.0, 1.0, 2.0, 0.25])
    assert qp.equality.tolist() == [False, False, False, True]
    # One block of rows is used as it is (no copy); a second build starts from zero.
    single = Stack(nv, [A(), Obj(np.ones(nv), 0.0)])
    qp = single.build(tick)
    qp = single.build(tick)
    assert qp.G is rows_a.G and np.array_equal(np.diag(qp.H), np.ones(nv))
    with pytest.raises(SolverError, match=r"QP term 0 \(object\) is of no kind"):
        Stack(nv, [object()])  # type: ignore[list-item]


def test_two_blocks_of_rows_fill_the_stacks_buffers_each_build() -> None:
    """Two inequality blocks and no equality (a floating base's speed rows and the collision
    rows, every tick): the rows are the blocks' one after the other, bit for bit, written into
    the stack's buffers, the same arrays on every build with as many rows or fewer (no new
    arrays a tick), grown for more."""
    nv = 4
    tick = Tick(None, np.zeros(nv), DT, None, 1.0)  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    blocks: list[Rows] = []

    class Block(InequalityTerm):
        def __init__(self, i: int):
            self.i = i

        def inequalities(self, tick: Tick) -> Rows:
            return blocks[self.i]

    def new_blocks(n_a: int, n_b: int) -> list[Rows]:
        return [Rows(rng.normal(size=(n, nv)), -rng.random(n), rng.random(n)) for n in (n_a, n_b)]

    stack = Stack(nv, [Block(0), Obj(np.ones(nv), 0.0), Block(1)])
    seen = []
    for n_a, n_b in ((3, 5), (3, 2), (3, 0), (3, 20)):
        blocks[:] = new_blocks(n_a, n_b)
        qp = stack.build(tick)
        assert np.array_equal(qp.G, np.vstack([b.G for b in blocks]))
        assert np.array_equal(qp.lo, np.concatenate([b.lo for b in blocks]))
        assert np.array_equal(qp.hi, np.concatenate([b.hi for b in blocks]))
        assert qp.equality.tolist() == [False] * (n_a + n_b)
        seen.append(qp)
    first, fewer, none, more = seen
    assert np.shares_memory(first.G, fewer.G) and np.shares_memory(first.G, none.G)
    assert np.shares_memory(first.hi, fewer.hi) and np.shares_memory(first.lo, none.lo)
    assert not np.shares_memory(first.G, more.G)  # 23 rows: more than the buffers held


def test_the_solvers_qp_stacks_its_terms_in_order(humanoid: RobotModel) -> None:
    """On the humanoid: the floating base's rows Rᵀ first, the user's row, then the
    equality rows of a frozen DoF last; the box holds velocity and position limits."""
    q, targets = _humanoid_problem(humanoid)
    a = np.zeros(humanoid.nv)
    a[7] = 1.0
    frozen = mink.DofFreezingTask(humanoid.mj, dof_indices=[9])
    solver = QPSolver(humanoid, terms=[Row(a, 0.01)], constraints=[frozen])
    kinds = [t.kind for t in solver.terms]
    assert kinds[:4] == ["objective", "box", "box", "inequality"]
    qp = solver.build_qp(q, targets, DT)
    data = mujoco.MjData(humanoid.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(humanoid.mj, data)
    base = humanoid.mj.jnt_bodyid[0]
    assert np.abs(qp.G[:3, :3] - data.xmat[base].reshape(3, 3).T).max() < 1e-15
    assert np.array_equal(qp.hi[:3], np.full(3, DT * solver.free_linear_velocity))
    assert np.array_equal(qp.G[3], a) and qp.hi[3] == 0.01 and qp.lo[3] == -INF
    assert qp.G.shape == (5, humanoid.nv) and qp.equality.tolist() == [False] * 4 + [True]
    assert qp.G[4, 9] == 1.0 and qp.lo[4] == qp.hi[4] == 0.0
    assert np.all(qp.ub[6:] <= DT * math.pi + 1e-15) and np.all(qp.lb <= qp.ub)


def test_terms_are_checked_and_need_the_fast_path(humanoid: RobotModel) -> None:
    with pytest.raises(SolverError, match=r"terms\[1\] must be an ObjectiveTerm"):
        QPSolver(humanoid, terms=[PullJoint(6, 7, 0.0, 1.0), "row"])
    with pytest.raises(SolverError, match="terms needs fast=True"):
        QPSolver(humanoid, fast=False, terms=[PullJoint(6, 7, 0.0, 1.0)])


BALL_ARM = """<mujoco model="ball_arm"><compiler angle="radian"/><worldbody>
<body name="upper" pos="0 0 1"><joint name="shoulder" type="ball" range="0 0.6"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03"/>
<body name="lower" pos="0 0 -0.4"><joint name="elbow" type="hinge" axis="0 1 0" range="-2 0"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.4" size="0.03"/><site name="hand" pos="0 0 -0.4"/>
</body></body></worldbody></mujoco>"""


def test_a_limited_ball_joint_goes_through_the_term_loop(tmp_path) -> None:
    """A limited ball joint no longer sends the QP to stock mink.solve_ik: the fast path
    holds its limit with mink's ConfigurationLimit rows as a term, Δq equal to stock mink's
    to 1e-9 tick after tick while the limit becomes active, and the angle stays within it
    (to second order, as mink's)."""
    path = tmp_path / "ball_arm.xml"
    path.write_text(BALL_ARM)
    model = load_model(path)
    fast, stock = QPSolver(model), QPSolver(model, fast=False)
    assert fast.fast and not stock.fast
    assert any(isinstance(t, MinkLimit) for t in fast.terms)
    targets = [make_target("hand", [0.7, 0.0, 0.6])]  # out of reach past the ball's 0.6 rad
    q = model.home_q()
    worst = angle = 0.0
    for _ in range(50):
        dq = fast.delta_q(q, targets, DT)
        worst = max(worst, float(np.abs(dq - stock.delta_q(q, targets, DT)).max()))
        q = fast.step(q, targets, DT)
        phi = np.zeros(3)
        mujoco.mju_quat2Vel(phi, q[:4], 1.0)
        angle = float(np.linalg.norm(phi))
        # mink's ball row bounds the angle to first order in Δq: measured 1.0e-3 past the
        # limit with steps of π·0.01 rad (stock mink the same), 2.4e-2 with five times that.
        assert angle <= 0.6 + 2e-3
    assert angle > 0.6 - 1e-3  # the limit was reached and held
    assert worst < 1e-9


def _third_party_humanoid(package: str) -> tuple[Path, list[str]]:
    mod = pytest.importorskip(package, reason=f"{package} is not installed")
    if package == "gymnasium":
        path = Path(mod.__file__).parent / "envs/mujoco/assets/humanoid.xml"
        return path, ["pelvis", "left_foot", "right_foot", "left_lower_arm", "right_lower_arm"]
    path = Path(mod.__file__).parent / "locomotion/walkers/assets/humanoid_CMU_V2020.xml"
    return path, ["root", "lfoot", "rfoot", "lhand", "rhand"]


@pytest.mark.parametrize("package", ["gymnasium", "dm_control"])
def test_the_term_loop_equals_stock_mink_on_third_party_humanoids(package: str) -> None:
    """gymnasium's humanoid (floating base) and dm_control's CMU humanoid (56 hinges): the
    stacked terms' Δq equals stock mink.solve_ik's to 1e-9 from random starts with limits
    active, at a control tick (and gymnasium's at a static one, 1 s: dm_control's then
    differs by up to 1.8e-8 rad on steps of 1.3 rad, on main's assembly as on this one)."""
    path, frames = _third_party_humanoid(package)
    model = load_model(path)
    fast, stock = QPSolver(model), QPSolver(model, fast=False)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(6):
        q, targets = step_problem(model, rng, frames)
        for dt in (DT, 1.0) if package == "gymnasium" else (DT,):
            dq = fast.delta_q(q, targets, dt)
            worst = max(worst, float(np.abs(dq - stock.delta_q(q, targets, dt)).max()))
    assert worst < 1e-9, worst
