"""Retarget a motion onto a robot: :func:`retarget` (in memory) and :func:`retarget_file`.

The pipeline, one clip at a time:

1. **Map** — the given :class:`~treeik.retarget.mapping.RetargetMap`, or the bundled one for the
   clip's naming dialect and this robot; its keypoints are checked against both.
2. **Scale and align** (:mod:`treeik.retarget.align`) — limb lengths to the robot's, rest
   poses matched by bone directions, so orientation targets need no per-dialect offsets.
3. **Ground and contacts** (:mod:`treeik.retarget.contacts`) — the clip is put on the robot's
   floor (z = 0); foot contacts are detected with hysteresis; planted feet are held in place
   and on the ground.
4. **Solve** with the QP solver: the first frame statically to convergence (from the rest pose,
   carried to the first frame's root; with the collision limit, by frame ticks from the home
   pose's joint angles, where its pairs were chosen clear), then ``ticks_per_frame``
   warm-started differential ticks per frame at the clip's rate, with joint position and
   velocity limits (the velocity limits use the clip's frame time, so no joint moves faster
   than its limit) and, optionally, the collision limit.
5. **Metrics** (:mod:`treeik.retarget.metrics`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from treeik.errors import TreeikError
from treeik.model import RobotModel, load_model, rotation_to_wxyz, wxyz_to_rotation
from treeik.progress import progress_bar
from treeik.retarget.align import Alignment, align, point_frames
from treeik.retarget.automap import default_map
from treeik.retarget.contacts import (
    ContactSettings,
    detect,
    ground_shift,
    plant,
    planted_heights,
    ramp,
)
from treeik.retarget.mapping import RetargetMap, load_map, robot_with_points
from treeik.retarget.metrics import compute_metrics
from treeik.retarget.motion import Motion, load_motion
from treeik.rotations import matrix_to_quat
from treeik.runner import PROGRESS_AFTER_S
from treeik.solvers.base import IKResult, PoseTrack, Target, pose_track, validate_target
from treeik.solvers.collision import CollisionSettings, select_pairs
from treeik.solvers.qp import QPSolver
from treeik.tomlio import MAX_COST, check_number

__all__ = [
    "GYMNASIUM_HUMANOID",
    "RetargetError",
    "RetargetResult",
    "load_robot",
    "retarget",
    "retarget_file",
]

#: [rad]/[s]: default speed limit of hinge joints (MJCF files rarely declare one; human joints
#: peak around 10-15 rad/s in fast motions, robot actuators at 20-30).
DEFAULT_JOINT_SPEED = 15.0
#: Iteration limit and tolerance [m], [rad] of the first frame's static solve.
FIRST_FRAME_MAX_ITER = 300
FIRST_FRAME_TOL = 1e-6
#: The first frame's settling ticks: at most this many, each this many frame times long,
#: until no coordinate moves more than SETTLE_TOL [rad] or [m].
SETTLE_MAX_TICKS = 60
SETTLE_DT_FRAMES = 10
SETTLE_TOL = 1e-5
#: [m]: detection distance of ``collision="self"`` (see :func:`_collision_settings`).
COLLISION_DETECTION_M = 0.15
#: Share of a watched pair's remaining gap one tick may close with ``collision="self"``
#: (mink's default gain, read per tick; see :func:`_collision_settings`).
COLLISION_GAP_PER_TICK = 0.85
#: With the collision limit, the first frame is reached by at most this many frame ticks.
COLLISION_SETTLE_TICKS = 600


#: A leading frame is a calibration pose (the T-pose CMU takes start with) when some joint
#: jumps from it to the next frame by more than CALIBRATION_JUMP_M [m] and more than
#: CALIBRATION_JUMP_FACTOR times the clip's 95th-percentile jump; looked for in the first
#: CALIBRATION_WINDOW_S [s] (at most a quarter of the clip).
CALIBRATION_JUMP_M = 0.1
CALIBRATION_JUMP_FACTOR = 8.0
CALIBRATION_WINDOW_S = 1.0


#: Robot name of gymnasium's MuJoCo humanoid, read from the installed ``gymnasium`` package.
GYMNASIUM_HUMANOID = "gymnasium_humanoid"


class RetargetError(TreeikError, ValueError):
    """A retargeting setting is invalid (a robot that cannot be loaded, a bad option)."""


def gymnasium_humanoid_path() -> Path:
    """gymnasium's humanoid MJCF inside the installed package (not vendored here)."""
    try:
        import gymnasium
    except ImportError:
        raise RetargetError(
            "robot gymnasium_humanoid needs the gymnasium package (pip install gymnasium)"
        ) from None
    path = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "humanoid.xml"
    if not path.is_file():
        raise RetargetError(f"gymnasium {gymnasium.__version__} has no {path}")
    return path


def load_robot(spec: str | Path | RobotModel) -> RobotModel:
    """A robot from a model spec (:func:`~treeik.model.load_model`) or ``gymnasium_humanoid``."""
    if isinstance(spec, RobotModel):
        return spec
    if str(spec) == GYMNASIUM_HUMANOID:
        model = load_model(gymnasium_humanoid_path())
        model.name = GYMNASIUM_HUMANOID
        return model
    return load_model(spec)


@dataclass
class RetargetResult:
    """A retargeted clip.

    Attributes:
        qpos: ``(T, nq)`` robot configuration per frame.
        fps: frames per second.
        joint_names: the robot's joints in qpos order.
        frame_names: robot frame of each keypoint.
        source_names: source joint of each keypoint.
        keypoints: ``(T, K, 3)`` the scaled source keypoints the robot points aimed at [m].
        robot_points: ``(T, K, 3)`` where the robot points went [m].
        contacts: ``(T, K)`` detected contact of each contact keypoint (False for others).
        contact_keypoints: which keypoints are contact (foot) points.
        metrics: see :func:`treeik.retarget.metrics.compute_metrics`.
        model: the robot, with a site at each keypoint's offset point.
        map: the map used.
        speed_limits: ``(nv,)`` each DoF's speed limit [rad]/[s] or [m]/[s].
        collision_pairs: the geom pairs the collision limit watched (names; empty without it).
        track: the frame targets the solver aimed at, every frame (``None`` where not kept);
            ``track_keypoints`` the keypoint index of each of its columns.
    """

    qpos: np.ndarray
    fps: float
    joint_names: list[str]
    frame_names: list[str]
    source_names: list[str]
    keypoints: np.ndarray
    robot_points: np.ndarray
    contacts: np.ndarray
    contact_keypoints: np.ndarray
    metrics: dict[str, Any]
    model: RobotModel = field(repr=False)
    map: RetargetMap = field(repr=False)
    speed_limits: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    collision_pairs: list[tuple[str, str]] = field(repr=False, default_factory=list)
    track: PoseTrack | None = field(repr=False, default=None)
    track_keypoints: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, int))


def calibration_frames(motion: Motion) -> int:
    """How many leading frames of ``motion`` are a calibration pose before the take (0: none).

    Motion-capture takes often begin with a T-pose frame or two, then jump to the first pose
    of the motion (0.64 m in one frame on CMU 12_01, against 18 mm for a typical frame): the
    frames up to the last such jump near the start (see :data:`CALIBRATION_JUMP_M`).
    """
    P = motion.positions
    if P.shape[0] < 8:
        return 0
    return calibration_from_jumps(frame_jumps(P), motion.fps)


def frame_jumps(P: np.ndarray) -> np.ndarray:
    """``(T - 1,)`` the farthest any joint moves from each frame of ``P`` ``(T, J, 3)`` to the
    next [m] (a streamed clip joins its blocks' jumps)."""
    return np.linalg.norm(np.diff(P, axis=0), axis=-1).max(axis=1)


def calibration_from_jumps(jump: np.ndarray, fps: float) -> int:
    """:func:`calibration_frames` from the clip's :func:`frame_jumps`."""
    T = jump.shape[0] + 1
    if T < 8:
        return 0
    limit = max(CALIBRATION_JUMP_M, CALIBRATION_JUMP_FACTOR * float(np.percentile(jump, 95)))
    window = max(1, min(round(CALIBRATION_WINDOW_S * fps), (T - 1) // 4))
    big = np.flatnonzero(jump[:window] > limit)
    return int(big[-1]) + 1 if big.size else 0


def _positive(name: str, value: object) -> float:
    return check_number(
        value, f"retarget setting {name}", RetargetError, low=0.0, high=MAX_COST, strict=True
    )


def _rest_q(robot: RobotModel, m: RetargetMap) -> np.ndarray:
    q = robot.qpos0 if m.rest == "qpos0" else robot.keyframe(m.rest)
    lo, hi = robot.lower_upper()
    return np.clip(q, lo, hi)


def _start_q(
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


def retarget(
    motion: Motion,
    model: RobotModel | str | Path,
    mapping: RetargetMap | str | Path | None = None,
    *,
    ticks_per_frame: int = 1,
    joint_speed: float | Mapping[str, float] = DEFAULT_JOINT_SPEED,
    base_speed: float = 5.0,
    base_angular_speed: float = 15.0,
    posture_cost: float = 1e-2,
    stance_cost: float = 10.0,
    damping: float = 1e-3,
    collision: Any = None,
    contacts: ContactSettings | None = None,
    backend: str = "daqp",
    progress: bool = False,
    keep_calibration: bool = False,
) -> RetargetResult:
    """Retarget ``motion`` onto ``model`` (module docstring).

    Args:
        motion: the source clip (:func:`~treeik.retarget.motion.load_motion`).
        model: the robot, or a model spec for :func:`~treeik.model.load_model`.
        mapping: a map, a map file, or None for the bundled map of the clip's dialect.
        ticks_per_frame: differential QP ticks per frame (1 or 2 are typical).
        joint_speed: speed limit of hinge joints [rad]/[s] (slide joints: [m]/[s]), one
            number or joint name → limit.
        base_speed: floating-base linear speed limit [m]/[s].
        base_angular_speed: floating-base angular speed limit [rad]/[s].
        posture_cost: pull toward the rest pose [cost]/[rad] (keeps redundant joints calm).
        damping: Levenberg–Marquardt damping of every tick [cost]²: calms joints that the
            keypoints barely determine (a hip's yaw about a straight leg) and the jerk.
        stance_cost: factor on a contact keypoint's position cost while it is in contact.
        collision: None (off), ``"self"`` or a collision table for the QP solver
            (:class:`~treeik.solvers.collision.CollisionSettings`).
        contacts: contact detection settings.
        backend: QP backend.
        progress: a progress bar on stderr for clips that take more than a couple of seconds.
        keep_calibration: retarget a leading calibration pose too (by default its frames,
            :func:`calibration_frames`, are left out; ``metrics["calibration_frames"]``
            counts them and the result starts after them).
    """
    robot_in = load_robot(model)
    if not isinstance(ticks_per_frame, int) or isinstance(ticks_per_frame, bool):
        raise RetargetError(
            f"retarget setting ticks_per_frame must be an integer, got {ticks_per_frame!r}"
        )
    if not 1 <= ticks_per_frame <= 10:
        raise RetargetError(
            f"retarget setting ticks_per_frame must be 1 to 10, got {ticks_per_frame}"
        )
    base_speed = _positive("base_speed", base_speed)
    base_angular_speed = _positive("base_angular_speed", base_angular_speed)
    stance_cost = _positive("stance_cost", stance_cost)
    if not isinstance(joint_speed, Mapping):  # a table is checked by the QP, per joint
        joint_speed = _positive("joint_speed", joint_speed)
    settings = contacts if contacts is not None else ContactSettings()
    skipped = 0 if keep_calibration else calibration_frames(motion)
    if skipped:
        motion = motion.slice(float(motion.times[skipped]), None)
    if isinstance(mapping, RetargetMap):
        m = mapping
    elif mapping is None:  # the bundled map, else the automatic one (treeik.retarget.automap)
        m = default_map(robot_in, motion.joint_names, motion.source)
    else:
        m = load_map(mapping)
    m.check(robot_in, motion.joint_names, motion.source)
    robot = robot_with_points(robot_in, m)

    q_rest = _rest_q(robot, m)
    al = align(motion, m, robot, q_rest)
    frames = point_frames(m)
    K = len(frames)
    T = motion.n_frames
    fps = motion.fps
    is_contact = np.array([k.contact for k in m.keypoints])
    heights = np.zeros(K)
    positions = al.positions.copy()
    flags = np.zeros((T, K), dtype=bool)
    if is_contact.any():
        ci = np.flatnonzero(is_contact)
        heights[ci] = planted_heights(robot, [frames[i] for i in ci], al.rest_points[ci, 2], q_rest)
        # The ground from the first contact point of each leg (the ankle, not the toe after it:
        # foot shapes differ, while the leg chain above the ankle has the robot's lengths).
        lead = [i for i in ci if al.parents[i] < 0 or not is_contact[al.parents[i]]]
        positions[..., 2] += ground_shift(positions[:, lead, 2], heights[lead], settings.percentile)
        flags[:, ci] = detect(positions[:, ci], heights[ci], fps, settings)
    else:
        # No feet mapped: put the lowest keypoint's lowest frame on the floor.
        positions[..., 2] -= float(positions[..., 2].min())
    scaled = positions.copy()
    if is_contact.any():
        positions[:, ci] = plant(positions[:, ci], flags[:, ci], heights[ci], fps, settings.blend_s)
        for c in lead:  # the knee above a moved ankle, back onto the robot's leg
            _bend_knee(positions, scaled, al.parents, c)

    # Orientation targets: where the source's rotations are meaningful (determined by the
    # rest alignment) and on planted feet (level, turned to the heading of their points).
    rotations = np.tile(al.rest_rotations, (T, 1, 1, 1))
    oriented = np.zeros((T, K))  # weight of each keypoint's orientation cost, 0 to 1
    wants = np.array([k.orientation_cost > 0 for k in m.keypoints])
    if al.rotations is not None:
        use = wants & al.determined
        rotations[:, use] = al.rotations[:, use]
        oriented[:, use] = 1.0
    blend = max(1, round(settings.blend_s * fps))
    _level_planted(
        m, positions, al.rest_points, al.rest_rotations, rotations, oriented, flags, wants, blend
    )
    # The stance cost fades in and out with the contact, so the QP's balance does not jump.
    boost = np.ones((T, K))
    for i in np.flatnonzero(is_contact):
        boost[:, i] += (stance_cost - 1.0) * ramp(flags[:, i], blend)[0]

    targets = _TargetStream(robot, m, frames, positions, rotations, oriented, boost)
    solver = _new_solver(
        robot, m, fps, q_rest, ticks_per_frame=ticks_per_frame, joint_speed=joint_speed,
        base_speed=base_speed, base_angular_speed=base_angular_speed,
        posture_cost=posture_cost, damping=damping, collision=collision, backend=backend,
    )  # fmt: skip
    qpos = np.empty((T, robot.nq))
    dt_tick = 1.0 / (fps * ticks_per_frame)
    bar = progress_bar(
        T,
        desc=f"retarget {Path(motion.source).name}",
        unit="frame",
        enabled=progress,
        delay=PROGRESS_AFTER_S,
    )
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        q, first = _first_frame(
            solver, robot, al, targets, positions[0], rotations[0], oriented[0], collision, fps
        )
        qpos[0] = q
        t_first = time.perf_counter() - t0
        # The other frames from the track's arrays: no target objects, checked once.
        solver.follow(
            targets.track[1:], q, dt_tick, ticks_per_pose=ticks_per_frame, out=qpos[1:],
            progress=bar.update,
        )  # fmt: skip
        solve_s = time.perf_counter() - t0
        solve_cpu_s = time.process_time() - c0
    finally:
        bar.close()
    speed_limits = _speed_limits(solver, robot)
    metrics = compute_metrics(
        robot=robot,
        frames=frames,
        names=[k.source for k in m.keypoints],
        targeted=np.array([k.position_cost > 0 for k in m.keypoints]),
        qpos=qpos,
        fps=fps,
        targets=positions,
        scaled=scaled,
        contacts=flags,
        is_contact=is_contact,
        heights=heights,
        speed_limits=speed_limits,
        collision_pairs=solver.collision_pairs,
        source=motion.positions[:, [motion.index(k.source) for k in m.keypoints]],
    )
    points = metrics.pop("_points")
    metrics.update(
        frames=T,
        calibration_frames=skipped,
        fps=fps,
        keypoints=targets.count,
        ticks_per_frame=ticks_per_frame,
        solve_s=solve_s,
        frames_per_s=T / solve_s if solve_s > 0 else math.inf,
        # The loop apart from its start (the first frame's static solve, and in a new process
        # the compiled kernels' load, 0.2-1.5 s): what a longer clip runs at.
        startup_s=t_first,
        track_s=solve_s - t_first,
        track_frames_per_s=(T - 1) / (solve_s - t_first) if T > 1 and solve_s > t_first else None,
        # CPU time of this process: on a shared machine, closer to what an idle core gives.
        solve_cpu_s=solve_cpu_s,
        frames_per_cpu_s=T / solve_cpu_s if solve_cpu_s > 0 else math.inf,
        first_frame={
            "static_solve": first is not None,
            "converged": None if first is None else bool(first.converged),
            # "best fit" (the usual end, a stall where the error stopped falling: a human's
            # keypoints are rarely all reachable), "matched" (converged) or "frame ticks".
            "result": "frame ticks"
            if first is None
            else ("matched" if first.converged else "best fit"),
            "iterations": None if first is None else int(first.iterations),
            "time_s": t_first,
            "message": _first_frame_message(first),
        },
        failed_ticks=int(solver.failed_ticks),
        clipped_ticks=int(solver.clipped_ticks),
        root_scale=al.root_scale,
        map=m.source,
        source=motion.source,
        orientation_targets=[
            m.keypoints[i].source for i in np.flatnonzero(oriented.max(axis=0) > 0)
        ],
    )
    return RetargetResult(
        qpos=qpos,
        fps=fps,
        joint_names=[j.name for j in robot.joints],
        frame_names=[k.frame for k in m.keypoints],
        source_names=[k.source for k in m.keypoints],
        keypoints=positions,
        robot_points=points,
        contacts=flags,
        contact_keypoints=is_contact,
        metrics=metrics,
        model=robot,
        map=m,
        speed_limits=speed_limits,
        collision_pairs=list(solver.collision_pairs.names) if solver.collision_pairs else [],
        track=targets.track,
        track_keypoints=np.array([r[0] for r in targets.rows], dtype=int),
    )


def _new_solver(
    robot: RobotModel,
    m: RetargetMap,
    fps: float,
    q_rest: np.ndarray,
    *,
    ticks_per_frame: int,
    joint_speed: float | Mapping[str, float],
    base_speed: float,
    base_angular_speed: float,
    posture_cost: float,
    damping: float,
    collision: Any,
    backend: str,
) -> QPSolver:
    """The QP solver of a clip (the settings of :func:`retarget`)."""
    return QPSolver(
        robot,
        backend=backend,
        dt=1.0 / fps,
        posture_cost=posture_cost,
        posture=q_rest,
        damping=damping,
        velocity_limits=joint_speed,
        free_linear_velocity=base_speed,
        free_angular_velocity=base_angular_speed,
        restarts=0,
        max_iter=FIRST_FRAME_MAX_ITER,
        collision=_collision_settings(collision, robot, m, 1.0 / (fps * ticks_per_frame)),
    )


def _first_frame(
    solver: QPSolver,
    robot: RobotModel,
    al: Alignment,
    targets: _TargetStream,
    position: np.ndarray,
    rotation: np.ndarray,
    oriented: np.ndarray,
    collision: Any,
    fps: float,
) -> tuple[np.ndarray, IKResult | None]:
    """The first frame's q (step 4 of the module docstring) and its static solve (None with
    the collision limit)."""
    first_targets = targets.first()
    q_start = _start_q(robot, al, position, rotation, oriented)
    if collision is not None:
        q_start = _collision_free_start(robot, q_start)
    if collision is None:
        first = solver.solve(
            first_targets, q_start, tol_pos=FIRST_FRAME_TOL, tol_rot=FIRST_FRAME_TOL
        )
        q = _settle(solver, first.q, first_targets, SETTLE_DT_FRAMES / fps)
    else:
        # The collision limit is a linearisation: it holds for small steps only, so the
        # first frame is reached by frame-length ticks instead of 1 s static steps.
        first = None
        q = _settle(solver, q_start, first_targets, 1.0 / fps, COLLISION_SETTLE_TICKS)
    return q, first


def _first_frame_message(first: IKResult | None) -> str:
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


def _settle(
    solver: QPSolver,
    q: np.ndarray,
    targets: list[Target],
    dt: float,
    max_ticks: int = 0,
) -> np.ndarray:
    """Ticks of ``dt`` [s] on the first frame's targets until they stop moving the robot.

    The static solve ends at its best iterate without the posture task's pull; the frame
    ticks keep it, so without this the first ticks would still be converging (a jump).
    """
    for _ in range(max_ticks or SETTLE_MAX_TICKS):
        q_next = solver.step(q, targets, dt)
        moved = float(np.abs(q_next - q).max())
        q = q_next
        if moved < SETTLE_TOL:
            break
    return q


def _leg_lengths(scaled: np.ndarray, parents: np.ndarray, c: int) -> tuple[float, float]:
    """The thigh and shin lengths :func:`_bend_knee` uses: medians over the clip [m]."""
    k = parents[c]
    h = parents[k]
    L1 = float(np.median(np.linalg.norm(scaled[:, k] - scaled[:, h], axis=-1)))
    L2 = float(np.median(np.linalg.norm(scaled[:, c] - scaled[:, k], axis=-1)))
    return L1, L2


def _bend_knee(
    positions: np.ndarray,
    scaled: np.ndarray,
    parents: np.ndarray,
    c: int,
    lengths: tuple[float, float] | None = None,
) -> None:
    """Re-place the middle keypoint of the chain hip → knee → ``c`` after ``c`` was planted.

    Planting moves the end of the leg away from where the scaled chain put it; the knee target
    then lies off every configuration the robot's leg can take, and the QP pays for it in the
    knee and again when the foot is released. The knee is put back on the circle of points at
    the robot's thigh and shin lengths from the hip and the planted end, on the side where the
    scaled knee bends (a two-bone solve), so the leg's targets stay consistent. ``lengths``:
    :func:`_leg_lengths` of the whole clip, for a part of it (a streamed chunk).
    """
    k = parents[c]
    if k < 0 or parents[k] < 0:
        return
    h = parents[k]
    A, B0, C = positions[:, h], scaled[:, k], positions[:, c]
    L1, L2 = lengths if lengths is not None else _leg_lengths(scaled, parents, c)
    AC = C - A
    d = np.clip(np.linalg.norm(AC, axis=-1), abs(L1 - L2) + 1e-9, L1 + L2 - 1e-9)
    u = AC / np.maximum(np.linalg.norm(AC, axis=-1), 1e-12)[:, None]
    a = (L1 * L1 - L2 * L2 + d * d) / (2 * d)
    r = np.sqrt(np.maximum(L1 * L1 - a * a, 0.0))
    w = B0 - A
    w -= np.sum(w * u, axis=-1)[:, None] * u
    n = np.linalg.norm(w, axis=-1)
    ok = n > 1e-9  # a straight scaled leg keeps its knee where it is
    w[ok] /= n[ok, None]
    knee = A + a[:, None] * u + r[:, None] * w
    positions[ok, k] = knee[ok]


def _collision_settings(collision: Any, robot: RobotModel, m: RetargetMap, dt: float) -> Any:
    """``"self"``: the pairs a retargeted human motion brings close, with a detection distance
    that a frame's motion cannot jump over and a gain read per tick of ``dt`` [s]; any other
    setting as given.

    The pairs are those of ``"self"`` (:func:`~treeik.solvers.collision.select_pairs` at the
    home pose) between an arm below the elbow (the bodies of the keypoints on ``*ForeArm``
    and ``*Hand`` and their subtrees) and the trunk and thighs (the bodies of ``Hips``,
    ``Spine*`` and ``*UpLeg``, and the bodies between hips and spine), where hands pass
    closest to the body. Limbs against limbs of the other side and the feet are left out:
    on the walks measured they stay farther apart than the detection distance or slide past
    each other, and each watched pair costs its distance and Jacobian on every QP. A map
    without these joints gets every ``"self"`` pair.

    At 15 rad/s a 0.3 m forearm moves ~4 cm in a 120 Hz frame: a pair farther apart than the
    limit's detection distance at the start of a tick is not watched during it, so the
    distance must exceed a frame's motion (0.15 m here; mink's default is 0.05 m).

    mink's ``CollisionAvoidanceLimit`` (1.3) bounds a pair's approach by ``gain · gap / dt``
    on a row of the displacement Δq, so a gain g lets a tick close g/dt times the gap (102×
    at 120 Hz with mink's 0.85): the linearised limit then held only at contact, ticks ended
    up to 25 mm inside, and the step guard split a third of the frames into up to 8 QPs
    (3.5 QPs per frame measured on gymnasium's humanoid). A gain of 0.85 · dt makes each tick
    close at most 85% of the gap, as the gain means: no tick was split on the same walk.
    """
    if collision != "self":
        return collision
    settings = CollisionSettings(
        detection_distance=COLLISION_DETECTION_M, gain=COLLISION_GAP_PER_TICK * min(dt, 1.0)
    )
    mj = robot.mj
    arms, trunk = set(), set()
    for k in m.keypoints:
        body = _body(robot, k.frame)
        if k.source.endswith(("ForeArm", "Hand")):
            arms.add(body)
        elif k.source == "Hips" or k.source.startswith("Spine") or k.source.endswith("UpLeg"):
            trunk.add(body)
    hips = [_body(robot, k.frame) for k in m.keypoints if k.source == "Hips"]
    for k in m.keypoints:  # the bodies between the hips and each spine keypoint
        if k.source.startswith("Spine") and hips:
            trunk.update(_between(mj, hips[0], _body(robot, k.frame)))
    arm_geoms = {g for g in range(mj.ngeom) if _under(mj, int(mj.geom_bodyid[g]), arms)}
    trunk_geoms = {g for g in range(mj.ngeom) if int(mj.geom_bodyid[g]) in trunk}
    if not arm_geoms or not trunk_geoms:
        return settings
    home = np.clip(robot.home_q(), *robot.lower_upper())
    chosen = select_pairs(robot, settings, home)
    named = []
    for (a, b), names in zip(chosen.pairs, chosen.names, strict=True):
        crosses = (a in arm_geoms and b in trunk_geoms) or (b in arm_geoms and a in trunk_geoms)
        if crosses and mj.geom(a).name and mj.geom(b).name:
            named.append(names)
    if not named:
        return settings
    return replace(settings, pairs=named)


def _body(robot: RobotModel, spec: str) -> int:
    """The body a frame (site, body or geom) moves with."""
    fr, mj = robot.frame(spec), robot.mj
    if fr.kind == "body":
        return fr.id
    return int((mj.site_bodyid if fr.kind == "site" else mj.geom_bodyid)[fr.id])


def _under(mj: Any, body: int, roots: set[int]) -> bool:
    """``body`` is one of ``roots`` or below one of them."""
    while body > 0:
        if body in roots:
            return True
        body = int(mj.body_parentid[body])
    return False


def _between(mj: Any, a: int, b: int) -> set[int]:
    """The bodies on the tree path from body ``a`` to body ``b`` (both included)."""
    up_a, x = [a], a
    while x > 0:
        x = int(mj.body_parentid[x])
        up_a.append(x)
    path, x = {b}, b
    while x not in up_a:
        x = int(mj.body_parentid[x])
        path.add(x)
    path.update(up_a[: up_a.index(x) + 1])
    path.discard(0)
    return path


def _speed_limits(solver: QPSolver, robot: RobotModel) -> np.ndarray:
    """Speed limit per DoF [rad]/[s] or [m]/[s] (free joints: linear, then angular)."""
    lim = np.zeros(robot.nv)
    for j in robot.joints:
        if j.type == "free":
            lim[j.dof_adr : j.dof_adr + 3] = solver.free_linear_velocity
            lim[j.dof_adr + 3 : j.dof_adr + 6] = solver.free_angular_velocity
        else:
            v = solver.velocity[j.name]
            lim[j.dof_adr : j.dof_adr + v.size] = v
    return lim


def _level_planted(
    m: RetargetMap,
    positions: np.ndarray,
    rest_points: np.ndarray,
    rest_rotations: np.ndarray,
    rotations: np.ndarray,
    oriented: np.ndarray,
    flags: np.ndarray,
    wants: np.ndarray,
    blend: int,
) -> None:
    """Planted feet aim level, turned to the heading of their own points.

    A foot frame with two or more contact keypoints (heel and toe) is planted while all of them
    are in contact; its keypoints that carry an orientation cost then aim at the robot's rest
    orientation turned about z by the heading of the line through its points (targets against
    rest): from positions only, so no source rotation convention enters. The orientation cost
    fades in and out over ``blend`` frames around each planted phase.
    """
    by_frame: dict[str, list[int]] = {}
    for i, k in enumerate(m.keypoints):
        if k.contact:
            by_frame.setdefault(k.frame, []).append(i)
    for idx in by_frame.values():
        if len(idx) < 2 or not wants[idx].any():
            continue
        a, b = idx[0], idx[-1]
        rest = rest_points[b, :2] - rest_points[a, :2]
        rest_heading = math.atan2(rest[1], rest[0])
        weight, source = ramp(flags[:, idx].all(axis=1), blend)
        for t in np.flatnonzero(weight > 0):
            d = positions[source[t], b, :2] - positions[source[t], a, :2]
            turn = math.atan2(d[1], d[0]) - rest_heading
            c, s = math.cos(turn), math.sin(turn)
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            for i in idx:
                if wants[i] and weight[t] > oriented[t, i]:
                    rotations[t, i] = Rz @ rest_rotations[i]
                    oriented[t, i] = weight[t]


class _TargetStream:
    """The clip's targets: a :class:`~treeik.solvers.base.PoseTrack` of every frame, built and
    checked in one pass, and the first frame's as :class:`Target` objects (its static solve).

    ``oriented[t, k]`` weighs keypoint ``k``'s orientation cost at frame ``t`` (0: position
    only) and ``boost[t, k]`` its position cost (the stance factor, faded in and out). A
    keypoint whose costs are both 0 at a frame (an orientation-only keypoint without its
    orientation) stays in the track with zero weights: it adds nothing to the QP.
    """

    def __init__(
        self,
        robot: RobotModel,
        m: RetargetMap,
        frames: list[str],
        positions: np.ndarray,
        rotations: np.ndarray,
        oriented: np.ndarray,
        boost: np.ndarray,
        ever_oriented: np.ndarray | None = None,
    ):
        # ever_oriented (K,): whether the whole clip orients each keypoint (a streamed chunk).
        ever = oriented.any(axis=0) if ever_oriented is None else ever_oriented
        self.rows = []  # (keypoint index, frame, position cost, orientation cost)
        for i, (k, f) in enumerate(zip(m.keypoints, frames, strict=True)):
            if k.position_cost > 0 or (k.orientation_cost > 0 and ever[i]):
                self.rows.append((i, f, k.position_cost, k.orientation_cost))
        self.count = len(self.rows)
        idx = np.array([r[0] for r in self.rows], dtype=int)
        pc = np.array([r[2] for r in self.rows])
        oc = np.array([r[3] for r in self.rows])
        self.positions, self.rotations = positions[:, idx], rotations[:, idx]
        self.position_cost = pc * boost[:, idx]
        self.orientation_cost = np.where(oc > 0, oc * oriented[:, idx], 0.0)
        poses = np.zeros((*self.position_cost.shape, 7))
        poses[..., 0] = 1.0  # position-only targets: their quaternion is not read
        poses[..., 4:] = self.positions
        # MuJoCo's conversion, as the solver's Target path uses: the same q to the last bit.
        for t, j in np.argwhere(self.orientation_cost > 0):
            poses[t, j, :4] = matrix_to_quat(self.rotations[t, j], canonical=False)
        self.track = pose_track(
            robot, [r[1] for r in self.rows], poses, self.position_cost, self.orientation_cost
        )

    def first(self) -> list[Target]:
        """The first frame's targets (those with a cost)."""
        out = []
        for j, (_, f, _, _) in enumerate(self.rows):
            pc, oc = float(self.position_cost[0, j]), float(self.orientation_cost[0, j])
            if pc == 0.0 and oc == 0.0:
                continue
            H = np.eye(4)
            H[:3, :3], H[:3, 3] = self.rotations[0, j], self.positions[0, j]
            out.append(
                validate_target(
                    Target(f, H, position_only=oc == 0.0, position_cost=pc, orientation_cost=oc)
                )
            )
        return out


def retarget_file(
    path: str | Path,
    robot: RobotModel | str,
    map: RetargetMap | str | Path | None = None,
    out_dir: str | Path | None = None,
    *,
    start: float | None = None,
    end: float | None = None,
    plots: bool = True,
    **options: Any,
) -> dict[str, Any]:
    """Read a motion file, retarget it, write the outputs (when ``out_dir``); the metrics.

    ``options`` go to :func:`retarget`. The outputs (see :func:`write_outputs`) appear in
    ``out_dir`` all at once or not at all.
    """
    from treeik.retarget.output import write_outputs

    motion = load_motion(path)
    if start is not None or end is not None:
        motion = motion.slice(start, end)
    result = retarget(motion, robot, map, **options)
    if out_dir is not None:
        write_outputs(result, out_dir, plots=plots)
    return result.metrics
