"""The acceleration term w ‖Δq − Δq_prev‖² (issue 23 item 3: chatter).

Oracles: stock ``mink.solve_ik`` with mink's ``PostureTask`` of cost √w aimed at q ⊕ Δq_prev
(gain 1: the same objective), and the closed form −H⁻¹c of an unconstrained QP.
"""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
import pytest

from treeik import load_model
from treeik.errors import SolverError
from treeik.model import RobotModel
from treeik.solvers import make_target
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.acceleration import AccelerationTerm

DT = 0.01
W = 0.7  # [cost]² per [rad]²
#: [cost]²: Levenberg–Marquardt damping, so that a floating base's directions no target fixes
#: have one minimiser (at the solver's default 1e-12 the paths differ by 1e-7 there).
DAMPING = 1e-2


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def _problem(model: RobotModel, seed: int = 3) -> tuple[np.ndarray, list, np.ndarray]:
    """A start inside the ranges, two frame targets, and a previous step (free DoFs too)."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lower_upper()
    q = model.home_q()
    limited = np.isfinite(lo) & np.isfinite(hi)
    q[limited] = rng.uniform(lo[limited] * 0.5, hi[limited] * 0.5)
    targets = [
        make_target("left_hand", [0.3, 0.35, 1.1]),
        make_target("right_foot", [0.05, -0.12, 0.05]),
    ]
    previous = rng.normal(0.0, 0.02, model.nv)  # [rad] a tick: 2 rad/s at 100 Hz
    return q, targets, previous


def _stock_equivalent(model: RobotModel, q: np.ndarray, previous: np.ndarray) -> mink.PostureTask:
    """mink's PostureTask with cost √w aimed at q ⊕ Δq_prev: ‖√w (Δq + (q ⊖ (q ⊕ Δq_prev)))‖²
    = w ‖Δq − Δq_prev‖² on the non-free DoFs."""
    aim = q.copy()
    mujoco.mj_integratePos(model.mj, aim, previous, 1.0)
    task = mink.PostureTask(model.mj, cost=math.sqrt(W), gain=1.0)
    task.set_target(aim)
    return task


def test_delta_q_equals_stock_mink_with_the_equivalent_posture_task(humanoid: RobotModel):
    """Fast path with the term == stock mink.solve_ik with the equivalent PostureTask, to 1e-9
    (velocity and position limits active as in any tick); and the term does move Δq."""
    q, targets, previous = _problem(humanoid)
    term = AccelerationTerm(humanoid, W, DT)
    term.start(previous)
    fast = QPSolver(humanoid, terms=[term], damping=DAMPING).delta_q(q, targets, DT)
    task = _stock_equivalent(humanoid, q, previous)
    stock = QPSolver(humanoid, fast=False, tasks=[task], damping=DAMPING).delta_q(q, targets, DT)
    plain = QPSolver(humanoid, damping=DAMPING).delta_q(q, targets, DT)
    assert np.abs(fast - plain).max() > 1e-3
    assert np.abs(fast - stock).max() < 1e-9


def test_the_objective_is_w_identity_and_minus_w_previous_and_solves_in_closed_form(
    humanoid: RobotModel,
):
    """H gains w on each non-free DoF's diagonal, c gains −w Δq_prev there (nothing on the
    floating base's); with every bound open, Δq = −H⁻¹c of the whole objective, to 1e-9."""
    q, targets, previous = _problem(humanoid, seed=5)
    big = 1e6  # [rad]/[s], [m]/[s]: no velocity box binds
    opts = dict(
        velocity_limits=big, free_linear_velocity=big, free_angular_velocity=big, damping=DAMPING
    )
    term = AccelerationTerm(humanoid, W, DT)
    plain = QPSolver(humanoid, **opts)
    solver = QPSolver(humanoid, terms=[term], **opts)
    q = 0.5 * q + 0.5 * humanoid.home_q()  # well inside the ranges: no position box binds
    qp0 = plain.build_qp(q, targets, DT)
    H0, c0 = qp0.H.copy(), qp0.c.copy()
    term.start(previous)
    qp = solver.build_qp(q, targets, DT)
    moved = np.arange(6, humanoid.nv)  # the humanoid's free joint is DoFs 0-5
    expect_H, expect_c = H0.copy(), c0.copy()
    expect_H[moved, moved] += W
    expect_c[moved] -= W * previous[moved]
    assert np.abs(qp.H - expect_H).max() < 1e-12
    assert np.abs(qp.c - expect_c).max() < 1e-12
    term.start(previous)
    dq = solver.delta_q(q, targets, DT)
    closed = -np.linalg.solve(expect_H, expect_c)
    assert np.abs(dq - closed).max() < 1e-9


def test_each_tick_aims_at_the_motion_the_last_tick_made(humanoid: RobotModel):
    """After a tick the term's Δq_prev is q₁ ⊖ q₀ (the realised motion, clip and guard
    included); a half-length build (the collision guard's sub-step) aims at half of it and
    leaves it; a stopped term and a static solve's long iterations add nothing."""
    q, targets, previous = _problem(humanoid, seed=7)
    term = AccelerationTerm(humanoid, W, DT)
    solver = QPSolver(humanoid, terms=[term], damping=DAMPING)
    plain = QPSolver(humanoid, damping=DAMPING)
    term.start(previous)
    q1 = solver.step(q, targets, DT)
    q2 = solver.step(q1, targets, DT)
    made = np.zeros(humanoid.nv)
    mujoco.mj_differentiatePos(humanoid.mj, made, 1.0, q, q1)
    assert np.abs(term.previous - made).max() < 1e-12
    assert np.abs(made - previous).max() > 1e-3  # a new step, not the one it started with
    # the second tick's Δq is the closed QP with Δq_prev = q₁ ⊖ q₀: stock mink agrees
    stock = QPSolver(
        humanoid, fast=False, tasks=[_stock_equivalent(humanoid, q1, made)], damping=DAMPING
    )
    expect = stock.step(q1, targets, DT)
    assert np.abs(q2 - expect).max() < 1e-9
    # a sub-step of half the tick: c −= w Δq_prev / 2, Δq_prev kept
    held = term.previous
    c_half = solver.build_qp(q2, targets, 0.5 * DT).c.copy()
    c0 = plain.build_qp(q2, targets, 0.5 * DT).c
    assert np.abs(c_half[6:] - (c0[6:] - 0.5 * W * held[6:])).max() < 1e-12
    assert np.array_equal(term.previous, held)
    term.stop()
    # (not to the bit: each solver's backend warm-starts from its own last active set)
    assert np.abs(solver.delta_q(q2, targets, DT) - plain.delta_q(q2, targets, DT)).max() < 1e-12
    term.start()
    a = solver.solve(targets, q, max_iter=30, restarts=0)  # static_dt 1 s > the term's dt
    b = plain.solve(targets, q, max_iter=30, restarts=0)
    assert np.abs(a.q - b.q).max() < 1e-9


def test_the_term_calms_a_joint_banging_between_its_speed_cap_and_rest(humanoid: RobotModel):
    """A hand target jumping 0.3 m up and down every 2 ticks swings the arm's joints at their
    5 rad/s caps; with the term (w = 0.5) the RMS tick-to-tick change of the step (what
    chatter is made of) is less than half. A held target is reached all the same: at rest
    Δq_prev is 0, so the term biases no fixed point."""
    q0 = humanoid.home_q()
    data = mujoco.MjData(humanoid.mj)
    hand_id = humanoid.mj.body("left_hand").id

    def hand(q: np.ndarray) -> np.ndarray:
        data.qpos[:] = q
        mujoco.mj_kinematics(humanoid.mj, data)
        return data.xpos[hand_id].copy()

    start = hand(q0)
    square = [start + np.array([0.0, 0.0, 0.15 * (1 if (k // 2) % 2 else -1)]) for k in range(40)]
    held = [start + np.array([0.05, 0.05, 0.1])] * 300

    def run(aims: list, weight: float) -> tuple[float, float]:
        terms = [AccelerationTerm(humanoid, weight, DT)] if weight else []
        solver = QPSolver(humanoid, terms=terms, velocity_limits=5.0)
        for t in terms:
            t.start()
        q, qs = q0.copy(), [q0.copy()]
        for aim in aims:
            q = solver.step(q, [make_target("left_hand", aim)], DT)
            qs.append(q.copy())
        change = np.diff(np.array(qs)[:, 7:], n=2, axis=0)  # hinges: after the free joint's 7
        rms = float(np.sqrt((change**2).sum(axis=1).mean()))
        return rms, float(np.linalg.norm(hand(q) - aims[-1]))

    plain, _ = run(square, 0.0)
    calmed, _ = run(square, 0.5)
    assert calmed < 0.5 * plain, (calmed, plain)
    _, err_plain = run(held, 0.0)
    _, err_term = run(held, 0.5)
    assert err_plain < 1e-3 and err_term < 1e-3, (err_plain, err_term)


@pytest.mark.parametrize(
    ("weight", "dt", "words"),
    [(0.0, DT, "weight"), (math.nan, DT, "weight"), ("1", DT, "weight"), (1.0, -DT, "dt")],
)
def test_a_bad_weight_or_dt_is_one_error(humanoid: RobotModel, weight, dt, words: str):
    with pytest.raises(SolverError, match=words):
        AccelerationTerm(humanoid, weight, dt)
