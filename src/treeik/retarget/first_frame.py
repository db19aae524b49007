"""The first frame of a retarget: the start pose, the static solve, the settling ticks.

The first frame is solved statically to convergence from the rest pose, carried to the first
frame's root (:func:`start_q`), then settled by frame ticks (:func:`_settle`); with the
collision limit, it is reached by frame ticks from the home pose's joint angles, where its
pairs were chosen clear (:func:`_collision_free_start`), with little damping where that
comes to rest (:func:`_collision_settle`). A sole pass's first frame, its targets a few
millimetres off the last pass's, starts from the last pass's frame 0 instead (``seed``): no
static solve without the limit and no way out of home, damped ticks to :data:`SEEDED_NEAR_TOL`
before the ticks of little damping.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from treeik.model import RobotModel, rotation_to_wxyz, wxyz_to_rotation
from treeik.retarget.align import Alignment
from treeik.retarget.self_collision import clear_start
from treeik.solvers.base import IKResult, Target
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.frames import FramesTerm

__all__ = ["first_frame", "first_frame_info", "first_frame_message", "start_q"]

#: Iteration limit and tolerance [m], [rad] of the first frame's static solve.
FIRST_FRAME_MAX_ITER = 300
FIRST_FRAME_TOL = 1e-6
#: The first frame's settling ticks: at most this many, each this many frame times long,
#: until no coordinate moves more than SETTLE_TOL [rad] or [m].
SETTLE_MAX_TICKS = 60
SETTLE_DT_FRAMES = 10
SETTLE_TOL = 1e-5
#: With the collision limit, the first frame is reached by at most this many frame ticks ...
COLLISION_SETTLE_TICKS = 600
#: ... or first by at most this many with this damping [cost]², if they come to rest
#: (:func:`_collision_settle`; more while they creep, each under COLLISION_NEAR_TOL) ...
COLLISION_FAST_TICKS = 150
COLLISION_SETTLE_DAMPING = 1e-6
#: [rad] or [m]: ... after ticks with the solver's damping until none moves a coordinate more
#: than this (at most COLLISION_NEAR_TICKS of them).
COLLISION_NEAR_TOL = 3e-3
COLLISION_NEAR_TICKS = 60
#: [rad] or [m]: from a seed (:func:`first_frame`), the ticks with the solver's damping go on
#: until none moves a coordinate more than this before the ticks of little damping (at 3e-3 a
#: ToddlerBot's sole-pass frame 0 took 6 damped ticks, then 65 of little damping swinging its
#: arm, 66 ms CPU; at 3e-4 40 and 4, 23 ms; H1 the same 104 ticks either way; hop clip).
SEEDED_NEAR_TOL = 3e-4
#: The mark (:attr:`QPSolver.marks <treeik.solvers.qp.QPSolver.marks>`) of a solver whose
#: ticks with little damping did not come to rest: its next first frames (a sole pass's, its
#: targets a few millimetres off) go to the solver's damping at once, until a reset.
NOT_FAST = "first_frame.not_fast"


def start_q(
    robot: RobotModel,
    al: Alignment,
    position: np.ndarray,
    rotation: np.ndarray,
    oriented: np.ndarray,
) -> np.ndarray:
    """The rest pose with its floating base carried so the root point meets its first target.

    ``position`` ``(K, 3)`` and ``rotation`` ``(K, 3, 3)`` are the first frame's keypoint
    targets; the rest orientation is kept unless the root keypoint is ``oriented``.
    """
    q = al.q_rest.copy()
    free = [j for j in robot.joints if j.type == "free"]
    roots = np.flatnonzero(al.parents < 0)
    if not free or roots.size == 0:
        return q
    a, r = free[0].qpos_adr, int(roots[0])
    R_base = wxyz_to_rotation(q[a + 3 : a + 7])
    R_pt = al.rest_rotations[r]
    R_goal = rotation[r] if oriented[r] > 0 else R_pt
    turn = R_goal @ R_pt.T  # the base turns with the root point
    q[a : a + 3] = position[r] + turn @ (q[a : a + 3] - al.rest_points[r])
    quat = rotation_to_wxyz(turn @ R_base)
    q[a + 3 : a + 7] = quat / np.linalg.norm(quat)
    return q


def first_frame(
    solver: QPSolver,
    robot: RobotModel,
    al: Alignment,
    first_targets: list[Target],
    position: np.ndarray,
    rotation: np.ndarray,
    oriented: np.ndarray,
    collision: Any,
    fps: float,
    seed: np.ndarray | None = None,
) -> tuple[np.ndarray, IKResult | None]:
    """The first frame's q and its static solve (None with the collision limit).

    ``first_targets``: the first frame's targets; ``position`` ``(K, 3)``, ``rotation``
    ``(K, 3, 3)`` and ``oriented`` ``(K,)`` its keypoint targets (:func:`start_q`). ``seed``:
    a first frame solved before on targets a few millimetres off (a sole pass's: the last
    pass's frame 0), where the solve and the ticks start instead.
    """
    cold = seed is None
    q_start = start_q(robot, al, position, rotation, oriented) if seed is None else seed.copy()
    if collision is not None and cold:  # on the way from home to the pose without the limit
        home = _collision_free_start(robot, q_start)
        q_start = clear_start(solver, home, q_start, first_targets, FIRST_FRAME_TOL)
    if collision is None:
        first = solver.solve(
            first_targets, q_start, tol_pos=FIRST_FRAME_TOL, tol_rot=FIRST_FRAME_TOL
        )
        q = _settle(solver, first.q, first_targets, SETTLE_DT_FRAMES / fps)[0]
    else:
        # The collision limit is a linearisation: it holds for small steps only, so the
        # first frame is reached by frame-length ticks instead of 1 s static steps.
        first = None
        q = _collision_settle(solver, q_start, first_targets, 1.0 / fps, not cold)
    return q, first


def first_frame_message(first: IKResult | None) -> str:
    """What the first frame's static solve did, in words that fit a retarget: a human's
    keypoints are rarely all reachable at once, so its usual end is a stall at the best fit
    (the error stopped falling), not a failure; the solver's own words follow."""
    if first is None:
        return "reached by frame ticks (collision limit on)"
    if first.converged:
        return f"matched every keypoint target: {first.message}"
    if "stalled" in first.message:
        return (
            "best fit (the usual start: the keypoints are not all reachable at once, and the "
            f"solve stopped where its error stopped falling); the solver: {first.message}"
        )
    return f"best fit so far (the solve stopped early); the solver: {first.message}"


def _collision_free_start(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """``q`` with the joint angles of the robot's home pose (its floating bases kept).

    The QP solver chooses the collision pairs at home, each outside ``minimum_distance``
    there; the map's rest pose need not be (the bundled humanoid's hanging forearms touch
    its pelvis at qpos0). A tick may not bring a pair that is already too close closer
    still, so from the rest pose the robot stood frozen for the clip's first 20 frames and
    then caught up at its speed limits (measured on the 2 s CMU walk).
    """
    lo, hi = robot.lower_upper()
    out = np.clip(robot.home_q(), lo, hi)
    for j in robot.joints:
        if j.type == "free":
            out[j.qpos_adr : j.qpos_adr + 7] = q[j.qpos_adr : j.qpos_adr + 7]
    return out


def _collision_settle(
    solver: QPSolver,
    q: np.ndarray,
    targets: list[Target],
    dt: float,
    seeded: bool = False,
) -> np.ndarray:
    """The first frame reached from ``q`` by frame ticks of ``dt`` [s] with the collision
    limit: ticks with the solver's damping until they move no coordinate more than
    :data:`COLLISION_NEAR_TOL` (at most :data:`COLLISION_NEAR_TICKS`), then at most
    :data:`COLLISION_FAST_TICKS` with the damping lowered to :data:`COLLISION_SETTLE_DAMPING`,
    and more while each moves no coordinate :data:`COLLISION_NEAR_TOL` or more (a creep);
    where those do not come to rest, the solver's own ticks go on from where its first ones
    stopped, up to :data:`COLLISION_SETTLE_TICKS` in all (and from ``q`` at once for this
    solver's later first frames).

    The damping sets how fast ticks on fixed targets converge, not where: a still pose
    (Δq = 0) is one where the tasks' weighted errors balance, whatever λ. With the solver's
    λ = 0.1 against a posture cost of 1e-2, the directions the keypoints hardly fix (an
    elbow's swivel) close ~0.5 % a tick: 600 ticks still moved a Unitree G1's wrist 0.35 mrad
    a tick at their end. The damped ticks first: from home, ticks of little damping took a
    Booster T1's hips 0.73 rad away into another still pose, which the clip's tracking left
    only 400 frames later (its limb angle mean 8.43 -> 8.84°). Measured on the hop clip: the
    first frame in 24-103 ticks on the bundled humanoid, gymnasium's, two Unitree G1 models,
    an H1, the T1, a HighTorque Hi and a Kuavo S45 (sole passes included), each clip's figures
    the same to 4 digits or better; where the undamped steps overshoot (a ToddlerBot's sole
    pass: an arm stretched to its reach swung at its speed limit, the step guard correcting
    most ticks) the damped ticks stay, at most 150 more once per clip.

    A hand held on the hips by its target (a Unitree G1's, an H1-2's on the hop clip's first
    frame) comes to rest too, but after 70-115 ticks of little damping, not 60: the nearly free
    wrist roll is kicked 0.01-0.02 rad each time the pressed mesh pair's nearest point jumps to
    another hull vertex and relaxes back over a few ticks (G1), or swings ±1.3 mrad a tick as
    the step guard re-solves each tick against the hip (H1-2), until a tick lands still. With
    60 the G1 fell back to 600 damped ticks from home, which did not come to rest either
    (2.3e-4 rad a tick at their end, the wrist still creeping).

    A creep goes on past :data:`COLLISION_FAST_TICKS`; a swing (a tick past them moving
    :data:`COLLISION_NEAR_TOL` or more) falls back at once. With the limbs' direction cost a
    ToddlerBot's hands, aimed into its waist on the hop clip's first frame, wedge between its
    waist and hip links (both pairs inside their 1 cm): its hip and waist yaws creep ~1e-4 rad
    a tick, and the ticks come to rest after 193, where 150 fell back to 568 damped ticks (not
    at rest either): 750 ticks -> 225, the first frame 2-3x faster (in one process, interleaved;
    2026-12-24 18:28 UTC, load 4-7), its targets' weighted error the same to 4 digits (1.01533e-2
    against 1.01525e-2), the clip's limb angle mean 9.9798 -> 9.9809°, its other figures equal.

    ``seeded``: ``q`` is the last sole pass's frame 0 (:func:`first_frame`), already at rest on
    targets a few millimetres off: damped ticks to :data:`SEEDED_NEAR_TOL`, then at most
    :data:`COLLISION_FAST_TICKS` of little damping, no creep past them and no fall-back (nor its
    mark). Ticks from a seed that do not come to rest there cycle: on branch ``passes3`` (hop
    clip) an H1's second-pass frame 0 swung its left shoulder yaw 1.9 mrad a tick with period
    ~3 ticks through 586 ticks of little damping, then 0.2-0.4 mrad through 586 damped ones,
    neither at rest: 0.36 s CPU, 42 ms with this rule.
    """
    if NOT_FAST not in solver.marks:
        tol = SEEDED_NEAR_TOL if seeded else COLLISION_NEAR_TOL
        near, _, used = _settle(solver, q, targets, dt, COLLISION_NEAR_TICKS, tol)
        # While they creep; from a seed, not past COLLISION_FAST_TICKS (a cycle, docstring).
        more = 0 if seeded else COLLISION_SETTLE_TICKS - used - COLLISION_FAST_TICKS
        with _damping(solver, COLLISION_SETTLE_DAMPING):
            fast, still, _ = _settle(solver, near, targets, dt, COLLISION_FAST_TICKS,
                                     creep=COLLISION_NEAR_TOL, creep_ticks=more)  # fmt: skip
        if still or seeded:
            return fast
        solver.marks.add(NOT_FAST)
        # The solver's own ticks from q again would repeat the first ones tick for tick.
        return _settle(solver, near, targets, dt, COLLISION_SETTLE_TICKS - used)[0]
    return _settle(solver, q, targets, dt, COLLISION_SETTLE_TICKS)[0]


@contextmanager
def _damping(solver: QPSolver, damping: float) -> Iterator[None]:
    """The solver's ticks with ``damping`` [cost]² on the QP's diagonal: its frames terms'
    Levenberg–Marquardt damping, the solver's own restored at the end."""
    terms = [t for t in getattr(solver, "terms", ()) if isinstance(t, FramesTerm)]
    kept = [t.damping for t in terms]
    for t in terms:
        t.damping = damping
    try:
        yield
    finally:
        for t, d in zip(terms, kept, strict=True):
            t.damping = d


def _settle(
    solver: QPSolver,
    q: np.ndarray,
    targets: list[Target],
    dt: float,
    max_ticks: int = 0,
    tol: float = SETTLE_TOL,
    creep: float = 0.0,
    creep_ticks: int = 0,
) -> tuple[np.ndarray, bool, int]:
    """Ticks of ``dt`` [s] on the first frame's targets until they stop moving the robot (no
    coordinate more than ``tol`` [rad] or [m]); the last q, whether it came to rest, the ticks.
    Past ``max_ticks``, up to ``creep_ticks`` more while no tick moves a coordinate ``creep`` or
    more (the robot creeping to rest, not swinging).

    The static solve ends at its best iterate without the posture task's pull; the frame
    ticks keep it, so without this the first ticks would still be converging (a jump).
    """
    ticks = max_ticks or SETTLE_MAX_TICKS
    tick = 0
    while tick < ticks + creep_ticks:
        tick += 1
        q_next = solver.step(q, targets, dt)
        moved = float(np.abs(q_next - q).max())
        q = q_next
        if moved < tol:
            return q, True, tick
        if tick >= ticks and moved >= creep:  # past max_ticks: a creep only
            break
    return q, False, tick


def first_frame_info(first: IKResult | None, t_first: float) -> dict[str, Any]:
    """``metrics["first_frame"]``: how the first frame was reached."""
    return {
        "static_solve": first is not None,
        "converged": None if first is None else bool(first.converged),
        # "best fit" (the usual end, a stall where the error stopped falling: a human's
        # keypoints are rarely all reachable), "matched" (converged) or "frame ticks".
        "result": "frame ticks"
        if first is None
        else ("matched" if first.converged else "best fit"),
        "iterations": None if first is None else int(first.iterations),
        "time_s": t_first,
        "message": first_frame_message(first),
    }
