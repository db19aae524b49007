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
   velocity limits (per the clip's frame time) and the collision limit (default on); with
   sole passes to follow, this first track runs without the limit, and the first pass
   (:mod:`treeik.retarget.passes`) solves every frame again with it.
5. **Metrics** (:mod:`treeik.retarget.metrics`).
"""

from __future__ import annotations

import copy
import math
import pickle
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel, load_model, placement_stamp
from treeik.progress import end_at_full, progress_bar
from treeik.retarget.automap import default_map
from treeik.retarget.chatter_repair import ChatterRepair, repair_metrics
from treeik.retarget.first_frame import FIRST_FRAME_MAX_ITER, first_frame, first_frame_info
from treeik.retarget.idle_joints import untargeted_joints
from treeik.retarget.mapping import RetargetMap, load_map, robot_with_points
from treeik.retarget.metrics import MetricTargets, compute_metrics
from treeik.retarget.motion import Motion, load_motion
from treeik.retarget.passes import refine, rough_first_solve
from treeik.retarget.prepare import Prepared, prepare
from treeik.retarget.self_collision import collision_settings, resolve_collision
from treeik.retarget.settings import (
    DEFAULT_JOINT_SPEED,
    RetargetError,
    RetargetSettings,
    settings_from,
)
from treeik.retarget.targets import dof_speed_limits, limb_direction_term
from treeik.runner import PROGRESS_AFTER_S
from treeik.solvers.base import IKResult, PoseTrack
from treeik.solvers.qp import QPSolver

__all__ = [
    "DEFAULT_JOINT_SPEED",
    "GYMNASIUM_HUMANOID",
    "RetargetError",
    "RetargetResult",
    "RetargetSettings",
    "Solvers",
    "load_robot",
    "retarget",
    "retarget_file",
]

#: A leading frame is a calibration pose (the T-pose CMU takes start with) when some joint
#: jumps from it to the next frame by more than CALIBRATION_JUMP_M [m] and more than
#: CALIBRATION_JUMP_FACTOR times the clip's 95th-percentile jump; looked for in the first
#: CALIBRATION_WINDOW_S [s] (at most a quarter of the clip).
CALIBRATION_JUMP_M = 0.1
CALIBRATION_JUMP_FACTOR = 8.0
CALIBRATION_WINDOW_S = 1.0


#: Robot name of gymnasium's MuJoCo humanoid, read from the installed ``gymnasium`` package.
GYMNASIUM_HUMANOID = "gymnasium_humanoid"

#: Share of each joint range the QP keeps clear at both ends (just outside the figures' band,
#: :data:`~treeik.retarget.quality.LIMIT_BAND`; see :func:`_with_limit_margin`); a joint on it
#: counts as pinned (``pinned_share``, :data:`~treeik.retarget.pinned.PIN_BAND`). Every bit of
#: it costs a straight knee: 2 % kept the bundled humanoid's knees 2.7 degrees bent and its
#: keypoint RMS on the 2 s walk rose 17.7 -> 20.6 mm; 1.2 %: 19.4 mm.
LIMIT_MARGIN_SHARE = 0.012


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


#: Per robot: its keypoint sites (frame, source, offset) → the robot with them
#: (:func:`_with_points`).
_POINTED: weakref.WeakKeyDictionary[RobotModel, dict[tuple[Any, ...], RobotModel]] = (
    weakref.WeakKeyDictionary()
)


#: Per robot: (margin share, its :func:`~treeik.model.placement_stamp`) → the robot with its
#: ranges narrowed (:func:`_with_limit_margin`).
_NARROWED: weakref.WeakKeyDictionary[RobotModel, dict[tuple[float, bytes], RobotModel]] = (
    weakref.WeakKeyDictionary()
)


def _with_points(robot: RobotModel, m: RetargetMap, floating: bool = False) -> RobotModel:
    """:func:`~treeik.retarget.mapping.robot_with_points`, once per robot and set of keypoint
    points: a batch worker's clips share one map, and each clip recompiled the MJCF (the
    compiled model is only read afterwards)."""
    # what names and places a site, and whether a fixed root gets a free joint
    key = (*((k.frame, k.source, k.offset) for k in m.keypoints), floating)
    memo = _POINTED.setdefault(robot, {})
    if key not in memo:
        out = robot_with_points(robot, m, floating=floating)
        if out is robot:  # no offset sites: nothing to keep (and a value holding its key leaks)
            return out
        memo[key] = out
    return memo[key]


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


def retarget(
    motion: Motion,
    model: RobotModel | str | Path,
    mapping: RetargetMap | str | Path | None = None,
    settings: RetargetSettings | None = None,
    *,
    progress: bool = False,
    whole: Motion | None = None,
    solvers: Solvers | None = None,
    **overrides: Any,
) -> RetargetResult:
    """Retarget ``motion`` onto ``model`` (module docstring).

    Args:
        motion: the source clip (:func:`~treeik.retarget.motion.load_motion`).
        model: the robot, or a model spec for :func:`~treeik.model.load_model`.
        mapping: a map, a map file, or None for the bundled map of the clip's dialect.
        settings: the retarget's settings (:class:`~treeik.retarget.settings.RetargetSettings`;
            None: the defaults).
        progress: a progress bar on stderr for clips that take more than a couple of seconds.
        whole: the clip ``motion`` was cut from (:meth:`~treeik.retarget.motion.Motion.slice`):
            the floor's height is the whole clip's (less its calibration pose), as when it is
            retargeted whole, not the piece's own (up to 5.5 mm off on 2 s pieces of the CMU
            hop clip, 11.7 mm on 1 s pieces, the bundled humanoid).
        solvers: where the clip's QP solver is kept for the next clips, reset before each
            (:class:`Solvers`; a batch worker's); None: a new solver for this clip.
        overrides: fields of ``settings`` for this call (``ticks_per_frame=2``,
            ``collision="self"``, ...), checked like the settings. With ``keep_calibration``
            off (the default) a leading calibration pose (:func:`calibration_frames`) is left
            out; ``metrics["calibration_frames"]`` counts its frames and the result starts
            after them.

    Raises:
        RetargetError: a bad setting, naming it (before anything is solved).
    """
    s = settings_from(settings, overrides)
    robot_in = load_robot(model)
    skipped = 0 if s.keep_calibration else calibration_frames(motion)
    if skipped:
        motion = motion.slice(float(motion.times[skipped]), None)
    ground = None if whole is None else _ground_clip(whole, motion, s.keep_calibration)
    m = resolve_map(mapping, robot_in, motion.joint_names, motion.source)
    # A humanoid fixed to the world (no joint on its root body) would stand nailed in place:
    # it floats for the clip (robot_with_points).
    robot = _with_points(robot_in, m, floating=any(k.contact for k in m.keypoints))
    s = resolve_collision(s, robot)
    clip = prepare(motion, m, robot, s, ground)
    if solvers is None:
        solver = new_solver(robot, m, motion.fps, clip.q_rest, s)
    else:
        solver = solvers.solver(robot, m, motion.fps, clip.q_rest, s)
    run = _track(solver, robot, m, clip, s, motion, progress)
    return _result(motion, robot, m, clip, solver, run, skipped, s.ticks_per_frame)


def _ground_clip(whole: Motion, piece: Motion, keep_calibration: bool) -> Motion:
    """The frames of ``whole`` whose stances set the floor of ``piece``, a piece of it: all
    but its calibration pose (unless kept), as when ``whole`` is retargeted.

    Raises:
        RetargetError: ``piece`` is not of ``whole``'s skeleton.
    """
    if whole.joint_names != piece.joint_names or not np.array_equal(whole.offsets, piece.offsets):
        raise RetargetError(
            f"whole: {whole.source} is not the clip {piece.source} was cut from (another skeleton)"
        )
    skipped = 0 if keep_calibration else calibration_frames(whole)
    return whole.slice(float(whole.times[skipped]), None) if skipped else whole


def resolve_map(
    mapping: RetargetMap | str | Path | None, robot: RobotModel, joint_names: list[str], source: str
) -> RetargetMap:
    """The map given, read from its file, or (None) the bundled one for the clip's dialect and
    this robot, else the automatic one (:mod:`treeik.retarget.automap`); checked against both."""
    if isinstance(mapping, RetargetMap):
        m = mapping
    elif mapping is None:
        m = default_map(robot, joint_names, source)
    else:
        m = load_map(mapping)
    m.check(robot, joint_names, source)
    return m


@dataclass
class _Run:
    """The solve loop's output and timings."""

    qpos: np.ndarray
    first: IKResult | None  # the first frame's static solve (None: by frame ticks)
    t_first: float  # [s] the first frame
    solve_s: float  # [s] wall clock of the loop
    solve_cpu_s: float  # [s] CPU time of this process
    repair: ChatterRepair | None = None  # what the chatter repair did (None: it did not run)


def _track(
    solver: QPSolver,
    robot: RobotModel,
    m: RetargetMap,
    clip: Prepared,
    s: RetargetSettings,
    motion: Motion,
    progress: bool,
) -> _Run:
    """Step 4: the first frame, then ``ticks_per_frame`` ticks per frame (without the collision
    limit where sole passes follow: the first of them solves every frame again with it); then
    the sole passes and the chatter repair (:func:`treeik.retarget.passes.refine`; ``clip``'s
    positions and targets become the last pass's)."""
    T, fps = motion.n_frames, motion.fps
    dt_tick = 1.0 / (fps * s.ticks_per_frame)
    passes = s.sole_passes if clip.is_contact.any() else 0
    bar = progress_bar(T * (1 + passes), desc=f"retarget {Path(motion.source).name}",
                       unit="frame", enabled=progress, delay=PROGRESS_AFTER_S)  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    first: IKResult | None = None

    def first_q(seed: np.ndarray | None = None) -> np.ndarray:  # a sole pass's: seeded
        nonlocal first
        q, first = first_frame(
            solver, robot, clip.al, clip.targets.first(), clip.positions[0],
            clip.rotations[0], clip.oriented[0], s.collision, fps, seed=seed,
        )  # fmt: skip
        bar.update(1)
        return q

    def follow(a: int, b: int, q: np.ndarray, by: QPSolver = solver) -> np.ndarray:
        # Frames a..b-1 from q, from the track's arrays: no target objects, checked once.
        n = bar.n
        out = by.follow(clip.targets.track[a:b], q, dt_tick,
                        ticks_per_pose=s.ticks_per_frame, progress=bar.update)  # fmt: skip
        bar.update(b - a - (bar.n - n))  # the frames after its last 64 (it counts 64 at a time)
        return out

    # The first solve only starts the sole passes (their corrections read the feet from it):
    # with passes to come, it runs without the collision limit and the first pass solves every
    # frame again with it (refine's ``rough``), so every frame out is a guarded solve's.
    rough = rough_first_solve(passes, solver.collision)
    try:
        qpos = np.empty((T, robot.nq))
        qpos[0] = first_q()
        t_first = time.perf_counter() - t0
        qpos[1:] = follow(1, T, qpos[0], solver.without_collision() if rough else solver)
        qpos, repair = refine(robot, m, clip, qpos, follow, first_q, fps, s,
                              dof_speed_limits(solver, robot), rough=rough)  # fmt: skip
        solve_s = time.perf_counter() - t0
        solve_cpu_s = time.process_time() - c0
        end_at_full(bar)  # the passes settled early or re-solved windows: fewer frames
    finally:
        bar.close()
    return _Run(qpos, first, t_first, solve_s, solve_cpu_s, repair)


def _result(
    motion: Motion,
    robot: RobotModel,
    m: RetargetMap,
    clip: Prepared,
    solver: QPSolver,
    run: _Run,
    skipped: int,
    ticks_per_frame: int,
) -> RetargetResult:
    """Step 5: the metrics, and the result."""
    T, fps = motion.n_frames, motion.fps
    speed_limits = dof_speed_limits(solver, robot)
    aims = MetricTargets(
        frames=clip.frames,
        names=[k.source for k in m.keypoints],
        targeted=np.array([k.position_cost > 0 for k in m.keypoints]),
        targets=clip.positions,
        scaled=clip.scaled,
        contacts=clip.flags,
        is_contact=clip.is_contact,
        heights=clip.heights,
        source=motion.positions[:, [motion.index(k.source) for k in m.keypoints]],
    )
    metrics = compute_metrics(robot, run.qpos, fps, aims, speed_limits, solver.collision_pairs,
                              limit_margin=LIMIT_MARGIN_SHARE)  # fmt: skip
    points = metrics.pop("_points")
    counts = [None if run.repair is None else run.repair.counts()]
    metrics.update(repair_metrics(counts, metrics["chatter_frames"]))
    solve_s, t_first = run.solve_s, run.t_first
    metrics.update(
        frames=T,
        calibration_frames=skipped,
        fps=fps,
        keypoints=clip.targets.count,
        ticks_per_frame=ticks_per_frame,
        solve_s=solve_s,
        frames_per_s=T / solve_s if solve_s > 0 else math.inf,
        # The loop apart from its start (the first frame's static solve, and in a new process
        # the compiled kernels' load, 0.2-1.5 s): what a longer clip runs at.
        startup_s=t_first,
        track_s=solve_s - t_first,
        track_frames_per_s=(T - 1) / (solve_s - t_first) if T > 1 and solve_s > t_first else None,
        # CPU time of this process: on a shared machine, closer to what an idle core gives.
        solve_cpu_s=run.solve_cpu_s,
        frames_per_cpu_s=T / run.solve_cpu_s if run.solve_cpu_s > 0 else math.inf,
        first_frame=first_frame_info(run.first, t_first),
        failed_ticks=int(solver.failed_ticks),
        clipped_ticks=int(solver.clipped_ticks),
        root_scale=clip.al.root_scale,
        map=m.source,
        source=motion.source,
        orientation_targets=[
            m.keypoints[i].source for i in np.flatnonzero(clip.oriented.max(axis=0) > 0)
        ],
    )
    return RetargetResult(
        qpos=run.qpos,
        fps=fps,
        joint_names=[j.name for j in robot.joints],
        frame_names=[k.frame for k in m.keypoints],
        source_names=[k.source for k in m.keypoints],
        keypoints=clip.positions,
        robot_points=points,
        contacts=clip.flags,
        contact_keypoints=clip.is_contact,
        metrics=metrics,
        model=robot,
        map=m,
        speed_limits=speed_limits,
        collision_pairs=list(solver.collision_pairs.names) if solver.collision_pairs else [],
        track=clip.targets.track,
        track_keypoints=np.array([r[0] for r in clip.targets.rows], dtype=int),
    )


#: [s] Half a unit of a frame time's sixth decimal: the coarsest precision BVH files print it
#: with (CMU's ``Frame Time: 0.008333`` is 120.0048 Hz, LAFAN1's ``0.033333`` 30.0003 Hz).
FRAME_TIME_PRINTED_S = 5e-7


def solver_rate(fps: float) -> float:
    """The rate [Hz] a clip's solver is built for (:func:`new_solver`): the whole rate whose
    frame time is within :data:`FRAME_TIME_PRINTED_S` of the clip's (120 for a CMU clip's
    0.008333 s), else ``fps`` itself. The solver's rate sets only its default tick and the
    collision limit's gain (a share of the gap per tick, :func:`collision_settings`): the
    clip's ticks are of its own frame time (:func:`_track`), so a clip 40 ppm off 120 Hz runs
    on the solver a 120 Hz one does, that of a batch worker's warm-up (:class:`Solvers`).
    """
    whole = round(fps)
    if whole >= 1 and abs(1.0 / whole - 1.0 / fps) <= FRAME_TIME_PRINTED_S:
        return float(whole)
    return float(fps)


def new_solver(
    robot: RobotModel, m: RetargetMap, fps: float, q_rest: np.ndarray, s: RetargetSettings
) -> QPSolver:
    """The QP solver of a clip at ``fps`` [Hz] (built for :func:`solver_rate`'s rate) with
    settings ``s``, on a copy of ``robot`` whose hinge and slide ranges keep
    :data:`LIMIT_MARGIN_SHARE` of each range clear at both ends (:func:`_with_limit_margin`);
    with ``s.limb_direction_costs``, the limbs' directions between their targets as a term
    (:func:`~treeik.retarget.targets.limb_direction_term`)."""
    narrowed = _with_limit_margin(robot, LIMIT_MARGIN_SHARE)
    term = limb_direction_term(narrowed, m, s.limb_direction_costs)
    rate = solver_rate(fps)
    return QPSolver(
        narrowed,
        backend=s.backend,
        dt=1.0 / rate,
        posture_cost=s.posture_cost,
        posture=q_rest,
        posture_joint_costs=dict.fromkeys(untargeted_joints(robot, m, q_rest), s.idle_posture_cost)
        if s.idle_posture_cost > 0
        else None,
        damping=s.damping,
        velocity_limits=s.joint_speed,
        free_linear_velocity=s.base_speed,
        free_angular_velocity=s.base_angular_speed,
        restarts=0,
        max_iter=FIRST_FRAME_MAX_ITER,
        collision=collision_settings(s.collision, robot, m, 1.0 / (rate * s.ticks_per_frame)),
        terms=[term] if term is not None else None,
    )


#: Solvers a :class:`Solvers` keeps (a batch's clips share a robot, settings and map; their
#: rates and dialects may differ).
SOLVERS_KEPT = 4


class Solvers:
    """QP solvers kept from clip to clip (a batch worker's), one per what :func:`new_solver`
    builds from: the robot, the clip's :func:`solver_rate`, the rest pose, the settings and
    the map (a file clip at 120.0048 Hz gets the 120 Hz warm-up's solver). A kept
    solver is reset (:meth:`QPSolver.reset <treeik.solvers.qp.QPSolver.reset>`) before each
    clip it is handed to, so the clip's numbers are a new solver's, bit for bit, without its
    construction. The last :data:`SOLVERS_KEPT` used are kept. One clip at a time: a solver
    handed out is the one the next clip with the same key gets."""

    def __init__(self, size: int = SOLVERS_KEPT):
        self.size = size
        self._kept: dict[tuple[Any, ...], QPSolver] = {}

    def solver(
        self, robot: RobotModel, m: RetargetMap, fps: float, q_rest: np.ndarray, s: RetargetSettings
    ) -> QPSolver:
        """:func:`new_solver`'s solver for these arguments: the kept one, reset, else a new one."""
        # The narrowed robot, held by its solver: a range changed in place narrows afresh (a new
        # key). Settings and map pickled: every number exactly; equal ones pickled otherwise (a
        # table in another order) only miss.
        narrowed = _with_limit_margin(robot, LIMIT_MARGIN_SHARE)
        key = (narrowed, solver_rate(fps), q_rest.tobytes(), pickle.dumps((s, m)))
        solver = self._kept.pop(key, None)
        if solver is None:
            solver = new_solver(robot, m, fps, q_rest, s)
        else:
            solver.reset()
        self._kept[key] = solver  # the last used, last
        while len(self._kept) > self.size:
            del self._kept[next(iter(self._kept))]
        return solver


def _with_limit_margin(robot: RobotModel, share: float) -> RobotModel:
    """``robot`` with each limited hinge's and slide's range narrowed by ``share`` of it at both
    ends (the same coordinates; ``robot`` itself when ``share`` is 0).

    A joint the targets push past its range sat on its stop (a planted foot's ankle in a deep
    squat, 20 % of the hop clip's frames on the bundled humanoid): a real robot's stops are
    not positions to track, and the figures count the outer 1 % of a range as infeasible
    (:data:`~treeik.retarget.quality.LIMIT_BAND`). Narrower, never wider: no range is loosened.
    """
    if share <= 0:
        return robot
    # Kept per robot: a batch worker's clips share one robot (and so one narrowed copy, whose
    # collision pairs are then chosen once: treeik.solvers.collision_pairs.select_pairs).
    memo = _NARROWED.setdefault(robot, {})
    key = (share, placement_stamp(robot.mj))  # a range changed in place: narrowed afresh
    if key not in memo:
        memo[key] = _narrowed(robot, share)
    return memo[key]


def _narrowed(robot: RobotModel, share: float) -> RobotModel:
    mj = copy.deepcopy(robot.mj)
    linear = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    for j in range(mj.njnt):
        if mj.jnt_limited[j] and int(mj.jnt_type[j]) in linear:
            lo, hi = mj.jnt_range[j]
            band = share * (hi - lo)
            mj.jnt_range[j] = (lo + band, hi - band)
    return RobotModel(mj, name=robot.name, path=robot.path)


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

    motion, whole = load_motion(path), None
    if start is not None or end is not None:  # the piece on the whole clip's floor
        whole, motion = motion, motion.slice(start, end)
    result = retarget(motion, robot, map, whole=whole, **options)
    if out_dir is not None:
        write_outputs(result, out_dir, plots=plots)
    return result.metrics
