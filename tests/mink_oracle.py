"""The stock-mink oracle of a QP tick: Δq from ``mink.solve_ik`` with tasks and limits built
here from the targets' numbers, independently of :class:`~treeik.solvers.qp.QPSolver`'s own
assembly (not with the solver's code).

Every test that compares a tick's Δq with stock mink (to 1e-9) builds it through
:func:`mink_dq`: one oracle, not one per test file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mink
import numpy as np

from treeik.model import RobotModel, equalities, is_com
from treeik.solvers.base import Target

#: daqp's primal tolerance for the oracle: its default, 1e-6, ends a solve with a bound
#: violated by up to 1e-6 (tests/test_qp_one_answer.py); 1e-12 gives the exact minimiser.
ORACLE_PRIMAL_TOL = 1e-12


def _target_task(
    model: RobotModel, q: np.ndarray, t: Target, gain: float, lm_damping: float
) -> mink.Task:
    if is_com(t.frame):
        task = mink.ComTask(cost=t.position_cost, gain=gain, lm_damping=lm_damping)
        task.set_target(np.array(t.T_world_target[:3, 3]))
        return task
    fr = model.frame(t.frame)
    T = np.array(t.T_world_target)
    if t.position_only:  # aimed at the frame's own orientation: mink's error is the SE(3)
        T[:3, :3] = model.fk(q, [t.frame])[t.frame][:3, :3]  # log, which couples the two
    task = mink.FrameTask(
        fr.name,
        fr.kind,
        position_cost=t.position_cost,
        orientation_cost=0.0 if t.position_only else t.orientation_cost,
        gain=gain,
        lm_damping=lm_damping,
    )
    task.set_target(mink.SE3.from_matrix(T))
    return task


def _velocity_limits(model: RobotModel) -> list[mink.Limit]:
    """π rad/s on hinges and ball joints, 1 m/s on slides, mink's free-joint limit (1 m/s,
    π rad/s) with a free joint: QPSolver's defaults."""
    vel: dict = {}
    for j in model.joints:
        if j.type in ("hinge", "slide"):
            vel[j.id] = [math.pi if j.type == "hinge" else 1.0]
        elif j.type == "ball":
            vel[j.id] = [math.pi] * 3
    out: list[mink.Limit] = [mink.VelocityLimit(model.mj, vel)] if vel else []
    if any(j.type == "free" for j in model.joints):
        out.append(mink.FreeJointVelocityLimit(model.mj, 1.0, math.pi))
    return out


def mink_dq(
    model: RobotModel,
    q: np.ndarray,
    targets: Sequence[Target],
    dt: float,
    *,
    posture_cost: float = 1e-3,
    damping: float = 1e-12,
    gain: float = 1.0,
    lm_damping: float = 0.0,
    tasks: Sequence[mink.Task] = (),
    limits: Sequence[mink.Limit] = (),
    constraints: Sequence[mink.Task] = (),
    equality: bool = True,
) -> np.ndarray:
    """mink.solve_ik's Δq [rad, m] for ``targets`` at ``q`` over ``dt`` [s].

    One FrameTask (a ComTask for ``"com"``) per target with its own costs, a posture task at
    the model's home pose, the configuration limit (mink's gain 0.95, 1e-6 from the limits),
    the default velocity limits, the model's active equality constraints (``equality``), and
    the caller's extra ``tasks``, ``limits`` and ``constraints``: what QPSolver builds with the
    same settings (``posture_cost`` [cost]/[rad], ``damping`` [cost]², ``gain``, and
    ``lm_damping`` on the frame and CoM tasks).
    """
    mj = model.mj
    stack = [_target_task(model, q, t, gain, lm_damping) for t in targets]
    posture = mink.PostureTask(mj, cost=posture_cost, gain=gain)  # lm_damping: frame tasks only
    posture.set_target(model.home_q())
    cons = list(constraints)
    active = [e.id for e in equalities(model) if e.active]
    if equality and active:
        cons.append(mink.EqualityConstraintTask(mj, cost=1.0, equalities=active))
    v = mink.solve_ik(
        mink.Configuration(mj, q),
        [*stack, posture, *tasks],
        dt,
        "daqp",
        damping=damping,
        limits=[
            mink.ConfigurationLimit(mj, min_distance_from_limits=1e-6),
            *_velocity_limits(model),
            *limits,
        ],
        constraints=cons or None,
        primal_tol=ORACLE_PRIMAL_TOL,
    )
    return v * dt
