"""The open QP core: every mink task and limit class enters the QP, checked against stock mink.

The oracle (tests/mink_oracle.py) is built by hand from the targets' numbers
(``mink.FrameTask``, ``ComTask``, ``PostureTask``, the limits and ``mink.solve_ik``), not with
the solver's code.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable
from pathlib import Path

import mink
import mujoco
import numpy as np
import pytest

from mink_oracle import mink_dq
from treeik import load_model
from treeik.errors import SolverError
from treeik.model import RobotModel, equalities, equality_residual
from treeik.solvers import Target, make_solver, make_target
from treeik.solvers.qp import QPSolver

MODELS = Path(__file__).parent / "models"
DT = 0.01


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def in_limits_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    q = model.home_q()
    for j in model.joints:
        if j.type in ("hinge", "slide") and j.range:
            lo, hi = j.range
            q[j.qpos_adr] = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
    return q


# ---------------------------------------------------------------------- task kinds alone and mixed
KINDS = ("full", "position", "orientation", "com")


def _kind_target(model: RobotModel, kind: str, frame: str, q: np.ndarray) -> Target:
    """A target of one kind, reachable-ish: the frame's pose at q, moved a little."""
    if kind == "com":
        data = mujoco.MjData(model.mj)
        data.qpos[:] = q
        mujoco.mj_kinematics(model.mj, data)
        mujoco.mj_comPos(model.mj, data)
        return make_target("com", data.subtree_com[1] + [0.02, -0.01, -0.03])
    T = model.fk(q, [frame])[frame]
    p = T[:3, 3] + [0.03, 0.02, -0.02]
    wxyz = np.zeros(4)
    R = T[:3, :3] @ mink.SO3.from_rpy_radians(0.1, -0.05, 0.08).as_matrix()
    mujoco.mju_mat2Quat(wxyz, R.reshape(9))
    if kind == "position":
        return make_target(frame, p)
    if kind == "orientation":
        return make_target(frame, p, wxyz, position_cost=0.0)
    return make_target(frame, p, wxyz)


COMBOS = [c for r in range(1, 5) for c in itertools.combinations(KINDS, r)]
FRAMES = {"full": "left_hand", "position": "right_hand", "orientation": "pelvis", "com": "com"}


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "stock"])
@pytest.mark.parametrize("combo", COMBOS, ids=["+".join(c) for c in COMBOS])
def test_every_task_kind_alone_and_combined(humanoid, combo, fast) -> None:
    """Each kind of target, alone and in every combination, on both assembly paths: Δq equals
    stock mink's, 50 ticks converge toward it, and a static solve converges."""
    q0 = humanoid.keyframe("stand") if "stand" in _keys(humanoid) else humanoid.home_q()
    targets = [_kind_target(humanoid, k, FRAMES[k], q0) for k in combo]
    solver = QPSolver(humanoid, fast=fast)
    np.testing.assert_allclose(
        solver.delta_q(q0, targets, DT), mink_dq(humanoid, q0, targets, DT), atol=1e-9
    )
    res = solver.solve(targets, q0)
    assert res.converged, res.message
    for e in res.errors.values():
        assert e.position <= 1e-6 and e.rotation <= 1e-6
    q = q0
    for _ in range(50):
        q = solver.step(q, targets, DT)
        assert solver.last_status == "ok"
    assert not np.allclose(q, q0)  # it moved
    assert solver.failed_ticks == 0


def _keys(model: RobotModel) -> list[str]:
    return [model.mj.key(i).name for i in range(model.mj.nkey)]


# ---------------------------------------------------------------------- each mink class
def _relative(model: RobotModel, a: str, b: str) -> mink.RelativeFrameTask:
    fa, fb = model.frame(a), model.frame(b)
    task = mink.RelativeFrameTask(fa.name, fa.kind, fb.name, fb.kind, 1.0, 0.5)
    task.set_target(mink.SE3.from_translation(np.array([0.1, 0.2, 0.3])))
    return task


def _axis(model: RobotModel, a: str) -> mink.AxisAlignTask:
    fa = model.frame(a)
    task = mink.AxisAlignTask(fa.name, fa.kind, axis=(0.0, 0.0, 1.0), cost=2.0)
    task.set_target(np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0]))
    return task


def _look(model: RobotModel, a: str) -> mink.LookAtTask:
    fa = model.frame(a)
    task = mink.LookAtTask(fa.name, fa.kind, axis=(1.0, 0.0, 0.0), cost=1.0)
    task.set_target(np.array([2.0, 1.0, 0.5]))
    return task


def _kinetic(model: RobotModel) -> mink.KineticEnergyRegularizationTask:
    task = mink.KineticEnergyRegularizationTask(cost=1e-4)
    task.set_dt(DT)
    return task


class HeightTask(mink.Task):
    """A user's own task: hold a frame's origin at height z* [m] (1 row)."""

    def __init__(self, model: RobotModel, frame: str, z: float, cost: float = 3.0):
        super().__init__(cost=np.array([cost]), gain=1.0)
        self.fr, self.z, self.mj = model.frame(frame), z, model.mj

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        T = configuration.get_transform_frame_to_world(self.fr.name, self.fr.kind)
        return np.array([T.translation()[2] - self.z])

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        jac = np.zeros((3, self.mj.nv))
        fn = {"site": mujoco.mj_jacSite, "body": mujoco.mj_jacBody, "geom": mujoco.mj_jacGeom}
        fn[self.fr.kind](self.mj, configuration.data, jac, None, self.fr.id)
        return jac[2:3]


# (name, model fixture, frame targets, builder → (tasks, limits, constraints))
Builder = Callable[[RobotModel], tuple[list, list, list]]
CASES: list[tuple[str, str, list[str], Builder]] = [
    ("targets only", "seed_tree", ["E1", "E3"], lambda m: ([], [], [])),
    ("RelativeFrameTask", "seed_tree", ["E1"], lambda m: ([_relative(m, "E2", "E3")], [], [])),
    ("DampingTask", "seed_tree", ["E1", "E2"], lambda m: ([mink.DampingTask(m.mj, 0.3)], [], [])),
    ("AxisAlignTask", "seed_tree", ["E1"], lambda m: ([_axis(m, "E3")], [], [])),
    ("LookAtTask", "seed_tree", ["E2"], lambda m: ([_look(m, "E1")], [], [])),
    ("KineticEnergy", "seed_tree", ["E1"], lambda m: ([_kinetic(m)], [], [])),
    ("user Task subclass", "seed_tree", ["E2"], lambda m: ([HeightTask(m, "E1", 5.0)], [], [])),
    (
        "DofFreezingTask constraint",
        "seed_tree",
        ["E1", "E3"],
        lambda m: ([], [], [mink.DofFreezingTask(m.mj, dof_indices=[0, 4])]),
    ),
    (
        "user ConfigurationLimit",
        "seed_tree",
        ["E1"],
        lambda m: ([], [mink.ConfigurationLimit(m.mj, gain=0.5)], []),
    ),
    (
        "user VelocityLimit",
        "seed_tree",
        ["E1", "E2"],
        lambda m: ([], [mink.VelocityLimit(m.mj, {m.joints[0].name: 0.2})], []),
    ),
    (
        "mixed",
        "seed_tree",
        ["E1", "E2", "E3"],
        lambda m: (
            [_relative(m, "E2", "E1"), mink.DampingTask(m.mj, 0.1), HeightTask(m, "E3", 4.0)],
            [mink.VelocityLimit(m.mj, {m.joints[1].name: 0.5})],
            [mink.DofFreezingTask(m.mj, dof_indices=[2])],
        ),
    ),
    (
        "humanoid mixed",
        "humanoid",
        ["left_hand", "right_foot", "com"],
        lambda m: (
            [_relative(m, "left_hand", "right_hand"), _look(m, "head"), _kinetic(m)],
            [],
            [mink.DofFreezingTask(m.mj, dof_indices=[8])],
        ),
    ),
    ("closed chain targets", "closed_chain", ["tip"], lambda m: ([], [], [])),
    (
        "closed chain EqualityConstraintTask (soft)",
        "closed_chain",
        ["finger_l_site"],
        lambda m: ([mink.EqualityConstraintTask(m.mj, cost=10.0)], [], []),
    ),
    (
        "closed chain CollisionAvoidanceLimit",
        "closed_chain",
        ["tip"],
        lambda m: (
            [],
            [
                mink.CollisionAvoidanceLimit(
                    m.mj, [(["l2_geom", "l1_geom"], ["obstacle"])], collision_detection_distance=2
                )
            ],
            [],
        ),
    ),
]


@pytest.mark.parametrize("name,model_name,frames,build", CASES, ids=[c[0] for c in CASES])
def test_mink_classes_match_stock(request, name, model_name, frames, build) -> None:
    model = (
        request.getfixturevalue("chain") if model_name == "closed_chain" else load_model(model_name)
    )
    rng = np.random.default_rng(7)
    for trial in range(3):
        if equalities(model):  # a random q would break the loop: start where it holds
            q = goal = model.home_q()
            q[0] += 0.01 * trial  # the next tick closes a small gap (a feasible step)
        else:
            q = in_limits_q(model, rng)
            goal = in_limits_q(model, rng)
        targets = [
            _kind_target(model, "com", "com", goal)
            if f == "com"
            else _kind_target(model, "full" if trial != 1 else "position", f, goal)
            for f in frames
        ]
        tasks, limits, constraints = build(model)
        ref = mink_dq(
            model,
            q,
            targets,
            DT,
            tasks=tasks or (),
            limits=limits or (),
            constraints=constraints or (),
        )
        for fast in (True, False):
            solver = make_solver(
                "qp", model, fast=fast, tasks=tasks, limits=limits, constraints=constraints
            )
            np.testing.assert_allclose(solver.delta_q(q, targets, DT), ref, atol=1e-9)


def test_user_tasks_enter_every_tick_and_solve(seed_tree) -> None:
    """A task's target is the user's: changing it between ticks changes the next Δq."""
    task = HeightTask(seed_tree, "E1", 5.0, cost=10.0)
    solver = make_solver("qp", seed_tree, tasks=[task])
    q = seed_tree.home_q()
    for _ in range(100):
        q = solver.step(q, [], 0.05)  # the user's task alone drives the robot
    assert seed_tree.fk(q, ["E1"])["E1"][2, 3] == pytest.approx(5.0, abs=1e-4)
    task.z = 4.0
    for _ in range(100):
        q = solver.step(q, [], 0.05)
    assert seed_tree.fk(q, ["E1"])["E1"][2, 3] == pytest.approx(4.0, abs=1e-4)
    # In a static solve it shapes the answer: E2 reached, E1 held at 4 m.
    goal = make_target("E2", seed_tree.fk(q, ["E2"])["E2"][:3, 3] + [0.2, 0.1, 0.0])
    res = solver.solve([goal], q)
    assert res.converged, res.message
    assert seed_tree.fk(res.q, ["E1"])["E1"][2, 3] == pytest.approx(4.0, abs=1e-3)


def test_bad_task_objects_are_refused_by_name(seed_tree) -> None:
    with pytest.raises(SolverError, match=r"tasks\[0\] must be a mink task"):
        make_solver("qp", seed_tree, tasks=["FrameTask"])
    with pytest.raises(SolverError, match=r"limits\[1\] must be a mink limit"):
        make_solver("qp", seed_tree, limits=[mink.ConfigurationLimit(seed_tree.mj), 3])
    with pytest.raises(SolverError, match="constraints must be a list"):
        make_solver("qp", seed_tree, constraints=5)
    solver = make_solver("qp", seed_tree)
    with pytest.raises(Exception, match="empty target set"):
        solver.step(seed_tree.home_q(), [], DT)  # no tasks: an empty target set is an error


# ---------------------------------------------------------------------- MJCF equality constraints
def test_equality_constraints_are_held_by_default(chain) -> None:
    data = mujoco.MjData(chain.mj)
    ids = [e.id for e in equalities(chain)]
    assert [(e.name, e.type) for e in equalities(chain)] == [
        ("loop", "connect"),
        ("fingers", "joint"),
    ]
    target = [make_target("tip", [1.6, 0.6, 0.0])]
    held = make_solver("qp", chain).solve(target)
    free = make_solver("qp", chain, equality_constraints=False).solve(target)
    assert held.converged and free.converged
    assert held.constraint_residual is not None and held.constraint_residual <= 1e-6
    data.qpos[:] = held.q
    assert equality_residual(chain, data, ids) <= 1e-6  # by MuJoCo, not the solver's word
    data.qpos[:] = free.q
    assert equality_residual(chain, data, ids) > 0.1  # ignored: the loop comes apart
    assert free.constraint_residual is None
    # The coupling finger2 = finger1 holds when one finger is driven.
    grip = [make_target("finger_l_site", [2.0, 0.03, 0.0])]
    names = [j.name for j in chain.joints]
    i1, i2 = names.index("finger1"), names.index("finger2")
    res = make_solver("qp", chain).solve(grip)
    assert res.converged, res.message
    assert res.q[i1] > 0.01 and abs(res.q[i1] - res.q[i2]) <= 1e-6
    loose = make_solver("qp", chain, equality_constraints=False).solve(grip)
    assert abs(loose.q[i1] - loose.q[i2]) > 0.01
    # Control ticks hold it too.
    solver = make_solver("qp", chain)
    q = chain.home_q()
    for k in range(200):
        q = solver.step(q, [make_target("tip", [2.0 - 0.002 * k, 0.002 * k, 0.0])], DT)
    data.qpos[:] = q
    # Each tick holds the linearised constraint and corrects the last tick's second-order
    # drift (≈ |Δq|², 2.8 mm steps here): it stays at that level instead of growing.
    assert equality_residual(chain, data, ids) <= 2e-5


# ---------------------------------------------------------------------- failures and the clip
def test_failed_tick_is_counted_and_logged_once_per_change(seed_tree, caplog) -> None:
    q = seed_tree.home_q()
    q[0] = seed_tree.lower_upper()[1][0]
    targets = [make_target("E1", [0.0, 4.0, 6.0])]
    solver = QPSolver(seed_tree, min_distance_from_limits=0.1)
    with caplog.at_level(logging.WARNING, logger="treeik"):
        for _ in range(3):
            assert np.array_equal(solver.step(q, targets, 1e-9), q)  # infeasible: held
        assert solver.failed_ticks == 3 and solver.last_status.startswith("no solution")
        solver.step(q, targets, 0.1)  # feasible again
        assert solver.last_status == "ok"
        solver.step(q, targets, 1e-9)
    warned = [r for r in caplog.records if "QP tick failed" in r.getMessage()]
    assert len(warned) == 2  # once per change from ok to failing
    assert solver.failed_ticks == 4


def test_qp_keeps_q_plus_dq_in_limits_before_any_clip(seed_tree) -> None:
    """The limits are the QP's doing: Δq itself keeps q ⊕ Δq in range, and the final clip
    never changes a tick beyond rounding."""
    rng = np.random.default_rng(3)
    lo, hi = seed_tree.lower_upper()
    solver = QPSolver(seed_tree)
    q = seed_tree.home_q()
    worst = 0.0
    for _ in range(400):
        far = rng.uniform(-12, 12, size=3)  # mostly unreachable: pushes joints to limits
        targets = [make_target("E1", far), make_target("E3", -far)]
        dq = solver.delta_q(q, targets, 0.05)
        q_next = q.copy()
        mujoco.mj_integratePos(seed_tree.mj, q_next, dq, 1.0)
        worst = max(worst, float(np.max(q_next - hi)), float(np.max(lo - q_next)))
        q = solver.step(q, targets, 0.05)
    assert worst <= 1e-9
    assert solver.clipped_ticks == 0


@pytest.mark.parametrize("fast", [True, False], ids=["fast", "stock"])
def test_targets_near_float_range_warn_nothing(seed_tree, fast, recwarn) -> None:
    """A 1e308 target overflows inside the QP: no RuntimeWarning escapes, the tick fails
    cleanly, the static solve reports it, and q stays finite and in range."""
    import warnings

    far = [make_target("E1", [1e308, -1e308, 1e308], [1, 0, 0, 0])]
    solver = QPSolver(seed_tree, fast=fast)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        q = solver.step(seed_tree.home_q(), far, DT)
        res = solver.solve(far, restarts=1)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(res.q))
    assert "non-finite" in solver.last_status and not res.converged
    assert len(recwarn) == 0
