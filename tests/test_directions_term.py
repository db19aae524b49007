"""The segment-direction term (issue 23 item 3: limb angles): its Jacobian against finite
differences, its objective against the closed form, and ticks that point limbs where asked."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from treeik import load_model
from treeik.model import RobotModel
from treeik.solvers import make_target
from treeik.solvers.jit import available as jit_available
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.base import Tick
from treeik.solvers.terms.directions import DirectionsTerm

#: (start, end) bodies of the bundled humanoid's limbs.
SEGMENTS = [
    ("body:left_thigh", "body:left_shin"),
    ("body:left_shin", "body:left_foot"),
    ("body:right_upper_arm", "body:right_forearm"),
    ("body:right_forearm", "body:right_hand"),
]


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def _random_q(model: RobotModel, seed: int) -> np.ndarray:
    """A pose inside the ranges, the floating base turned."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_upper()
    q = model.home_q()
    limited = np.isfinite(lo) & np.isfinite(hi)
    q[limited] = rng.uniform(lo[limited], hi[limited])
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    return q


def _directions(model: RobotModel, q: np.ndarray) -> np.ndarray:
    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    d = np.array([data.xpos[model.frame(b).id] - data.xpos[model.frame(a).id] for a, b in SEGMENTS])
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _tick(model: RobotModel, q: np.ndarray) -> Tick:
    class Holder:  # what a term reads of the configuration: its data
        data = mujoco.MjData(model.mj)

    Holder.data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, Holder.data)
    mujoco.mj_comPos(model.mj, Holder.data)
    return Tick(Holder, q, 0.01, None, 0.0)


def _objective(term: DirectionsTerm, tick: Tick, nv: int) -> tuple[np.ndarray, np.ndarray]:
    H, c = np.zeros((nv, nv)), np.zeros(nv)
    assert term.add_objective(tick, H, c) == 0.0
    return H, c


def _closed_form(model: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u (L, 3), J_u (3L, nv)) from MuJoCo's own Jacobians (mj_jacBody) of the ends."""
    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_forward(model.mj, data)
    u, rows = [], []
    for a, b in SEGMENTS:
        jac = []
        for f in (a, b):
            jp = np.zeros((3, model.nv))
            mujoco.mj_jacBody(model.mj, data, jp, None, model.frame(f).id)
            jac.append(jp)
        d = data.xpos[model.frame(b).id] - data.xpos[model.frame(a).id]
        n = np.linalg.norm(d)
        u.append(d / n)
        rows.append((np.eye(3) - np.outer(d, d) / n**2) @ (jac[1] - jac[0]) / n)
    return np.array(u), np.vstack(rows)


JITS = [False, True] if jit_available() else [False]


@pytest.mark.parametrize("jit", JITS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_objective_matches_finite_differences(
    humanoid: RobotModel, seed: int, jit: bool
) -> None:
    """H = w² J_uᵀ J_u and c = w² α J_uᵀ e with J_u from central differences of the segments'
    directions over every tangent column (the free joint's turn included)."""
    q = _random_q(humanoid, seed)
    want = _directions(humanoid, _random_q(humanoid, seed + 10))
    w, gain = 0.7, 0.5
    term = DirectionsTerm(humanoid, SEGMENTS, cost=w, gain=gain, jit=jit)
    term.set_directions(want)
    H, c = _objective(term, _tick(humanoid, q), humanoid.nv)
    eps = 1e-6
    fd = np.zeros((3 * len(SEGMENTS), humanoid.nv))
    for k in range(humanoid.nv):
        dq = np.zeros(humanoid.nv)
        dq[k] = eps
        qp, qm = q.copy(), q.copy()
        mujoco.mj_integratePos(humanoid.mj, qp, dq, 1.0)
        mujoco.mj_integratePos(humanoid.mj, qm, -dq, 1.0)
        fd[:, k] = ((_directions(humanoid, qp) - _directions(humanoid, qm)) / (2 * eps)).ravel()
    e = (_directions(humanoid, q) - want).ravel()
    assert np.abs(H).max() > 0.1
    assert np.allclose(H, w * w * fd.T @ fd, atol=1e-6)
    assert np.allclose(c, w * w * gain * fd.T @ e, atol=1e-6)


@pytest.mark.parametrize("jit", JITS)
def test_the_objective_is_the_weighted_least_squares_of_the_error(
    humanoid: RobotModel, jit: bool
) -> None:
    """H = w² J_uᵀ J_u and c = w² α J_uᵀ (u − û) to 1e-12, J_u from mj_jacBody: the minimiser
    of ‖w (J_u Δq + α e)‖², one w for every segment or one each."""
    q = _random_q(humanoid, 5)
    want = _directions(humanoid, _random_q(humanoid, 6))
    w, gain = 0.7, 0.5
    term = DirectionsTerm(humanoid, SEGMENTS, cost=w, gain=gain, jit=jit)
    term.set_directions(3.0 * want)  # any length: normalised
    tick = _tick(humanoid, q)
    H, c = _objective(term, tick, humanoid.nv)
    u, A = _closed_form(humanoid, q)
    e = (u - want).reshape(-1)
    assert np.allclose(u, _directions(humanoid, q), atol=1e-12)
    assert np.allclose(H, w * w * A.T @ A, atol=1e-12)
    assert np.allclose(c, w * w * gain * A.T @ e, atol=1e-12)
    # a cost per segment: each segment's rows weighed by its own (the second left out)
    each = np.array([0.7, 0.0, 0.3, 1.0])
    term = DirectionsTerm(humanoid, SEGMENTS, cost=each, gain=gain, jit=jit)
    term.set_directions(want)
    H1, c1 = _objective(term, tick, humanoid.nv)
    W = np.repeat(each, 3)[:, None] * A
    assert np.allclose(H1, W.T @ W, atol=1e-12)
    assert np.allclose(c1, gain * W.T @ (np.repeat(each, 3) * e), atol=1e-12)
    H0, c0 = _objective(DirectionsTerm(humanoid, SEGMENTS, cost=0.0, jit=jit), tick, humanoid.nv)
    assert not H0.any() and not c0.any()  # a cost of 0 adds nothing


def test_ticks_point_the_limbs_at_their_directions(humanoid: RobotModel) -> None:
    """The term alone in treeik's QP (joint limits on) turns four limbs to a reachable pose's
    directions from 0.5 rad off it on every hinge: every angle below 0.5 degrees at the end."""
    goal = _random_q(humanoid, 11)
    want = _directions(humanoid, goal)
    term = DirectionsTerm(humanoid, SEGMENTS, cost=1.0)
    term.set_directions(want)
    solver = QPSolver(humanoid, posture_cost=0.0, damping=1e-4, terms=[term], collision=None)
    data = mujoco.MjData(humanoid.mj)
    lo, hi = humanoid.lower_upper()
    q = goal.copy()
    q[7:] = np.clip(q[7:] + 0.5 * np.random.default_rng(1).choice([-1, 1], q.size - 7),
                    lo[7:], hi[7:])  # fmt: skip
    start = np.degrees(term.angles(data, q, want))
    idle = [make_target("body:pelvis", np.zeros(3), position_cost=0.0)]
    for _ in range(200):
        q = solver.step(q, idle, dt=0.05)
    end = np.degrees(term.angles(data, q, want))
    assert start.min() > 10.0
    assert end.max() < 0.5, end
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)


def test_without_set_directions_it_aims_between_the_position_targets(
    humanoid: RobotModel,
) -> None:
    """Aimed at the targets' directions: the limbs turn toward them with no position cost, and a
    segment whose end has no target is left out."""
    goal = _random_q(humanoid, 12)
    data = mujoco.MjData(humanoid.mj)
    data.qpos[:] = goal
    mujoco.mj_kinematics(humanoid.mj, data)
    bodies = [
        "body:right_upper_arm",
        "body:right_forearm",
        "body:right_hand",
    ]  # no target on the legs
    # Targets far from the robot, on the goal's directions: only their directions are reachable.
    far = {b: data.xpos[humanoid.frame(b).id] + 5.0 for b in bodies}
    targets = [make_target(b, far[b], position_cost=0.0) for b in bodies]
    term = DirectionsTerm(humanoid, SEGMENTS, cost=1.0)
    solver = QPSolver(humanoid, posture_cost=0.0, damping=1e-4, terms=[term], collision=None)
    q0 = goal.copy()
    q0[7:] += 0.3  # every hinge 0.3 rad off the goal (the goal's ranges leave room)
    q0 = np.clip(q0, *humanoid.lower_upper())
    q = q0.copy()
    for _ in range(200):
        q = solver.step(q, targets, dt=0.05)
    after, want = _directions(humanoid, q), _directions(humanoid, goal)
    angle = np.degrees(np.arccos(np.clip(np.einsum("li,li->l", after, want), -1, 1)))
    assert angle[2:].max() < 0.5, angle  # the arm's two segments
    legs = [humanoid.joint(n).qpos_adr for n in ("left_hip_pitch", "left_knee")]
    assert np.allclose(q[legs], q0[legs], atol=1e-9)  # no target on the legs: unmoved
