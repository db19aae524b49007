"""The one interface every IK solver implements: targets in, :class:`IKResult` out.

* :meth:`Solver.solve` — a static solve: iterate from ``q0`` until every target holds to the
  tolerances (position [m], rotation [rad]) or the iteration limit. Not converging is a result
  (``converged=False`` with a ``message``), never an exception.
* :meth:`Solver.step` — one control tick of length ``dt`` [s] toward (possibly moving) targets,
  for trajectory runners and live dragging. Returns the next configuration, inside joint limits.

Targets are world poses ``T_world_target`` (4×4) per frame; a target may be position-only.
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import mujoco
import numpy as np

from treeik.errors import ModelError, TargetError
from treeik.errors import shown as shown  # re-exported: its old home
from treeik.model import COM_FRAME as COM_FRAME
from treeik.model import RobotModel, com_body, com_position, frame_pose, is_com, wxyz_to_rotation
from treeik.poe.core import exp3, log3
from treeik.solvers.policy import DEFAULT_TOL_POS as DEFAULT_TOL_POS  # re-exported
from treeik.solvers.policy import DEFAULT_TOL_ROT as DEFAULT_TOL_ROT
from treeik.solvers.policy import MAX_ITERATIONS as MAX_ITERATIONS

# A target rotation R must satisfy ‖RᵀR − I‖_max ≤ this and det R > 0.
_ORTHONORMAL_TOL = 1e-6


@dataclass(frozen=True)
class Target:
    """Desired world pose of one frame.

    Attributes:
        frame: frame spec (site, body or geom name, or ``kind:NAME``).
        T_world_target: desired pose, 4×4 homogeneous transform.
        position_only: ignore the orientation of ``T_world_target``.
        position_cost: weight of the position error [cost]/[m].
        orientation_cost: weight of the orientation error [cost]/[rad] (unused if position_only).
        linear_velocity: optional feed-forward velocity of the target's origin, world frame [m/s].
        angular_velocity: optional feed-forward angular velocity, world frame [rad/s].

    Solvers check a target's numbers once: :func:`make_target` and :func:`validate_target`
    return a checked copy whose arrays are read-only, which every later tick accepts without
    a second check. A target built directly is checked (and copied) on each call.
    """

    frame: str
    T_world_target: np.ndarray
    position_only: bool = False
    position_cost: float = 1.0
    orientation_cost: float = 1.0
    linear_velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        return self.T_world_target[:3, 3]

    @property
    def rotation(self) -> np.ndarray:
        return self.T_world_target[:3, :3]

    @property
    def effective_orientation_cost(self) -> float:
        return 0.0 if self.position_only else self.orientation_cost

    def extrapolated(self, dt: float) -> Target:
        """The target ``dt`` [s] ahead along its feed-forward velocity (itself if it has none).

        Position moves by v·dt; orientation turns by exp([ω dt]) in the world frame.
        """
        if self.linear_velocity is None and self.angular_velocity is None:
            return self
        T = self.T_world_target.copy()
        if self.linear_velocity is not None:
            T[:3, 3] += dt * np.asarray(self.linear_velocity, dtype=float)
        if self.angular_velocity is not None:
            T[:3, :3] = exp3(dt * np.asarray(self.angular_velocity, dtype=float)) @ T[:3, :3]
        return replace(self, T_world_target=T)


def make_target(
    frame: str,
    position: Iterable[float],
    wxyz: Iterable[float] | None = None,
    *,
    position_cost: float = 1.0,
    orientation_cost: float = 1.0,
) -> Target:
    """A target from a position [m] and an optional quaternion (w, x, y, z).

    Without ``wxyz`` the target is position-only. The quaternion is normalised; a zero-norm or
    non-finite one raises :class:`TargetError`, as does any argument of the wrong type.
    """
    _check_frame_name(frame)
    p = _finite_vector(frame, "position", position, 3)
    T = np.eye(4)
    T[:3, 3] = p
    if wxyz is None:
        return validate_target(Target(frame, T, True, position_cost, orientation_cost=0.0))
    qv = _finite_vector(frame, "quaternion", wxyz, 4, " (w,x,y,z)")
    norm = float(np.linalg.norm(qv))
    if norm < 1e-9:
        raise TargetError(f"target {frame!r}: quaternion has zero norm")
    T[:3, :3] = wxyz_to_rotation(qv / norm)
    return validate_target(Target(frame, T, False, position_cost, orientation_cost))


def _check_frame_name(frame: object) -> None:
    if not isinstance(frame, str) or not frame:
        raise TargetError(f"target frame must be a non-empty string, got {shown(frame)}")


def _finite_vector(frame: str, what: str, value: object, n: int, unit: str = "") -> np.ndarray:
    """``value`` as ``n`` finite floats, or :class:`TargetError` naming ``what``."""
    bad = TargetError(
        f"target {frame!r}: {what} must be {n} finite numbers{unit}, got {shown(value)}"
    )
    if isinstance(value, str | bytes) or value is None:
        raise bad
    try:
        # list(): any iterable of numbers (a generator too); arrays as they are.
        v = np.asarray(value if isinstance(value, np.ndarray) else list(value), dtype=float)  # type: ignore[call-overload]
    except (TypeError, ValueError, OverflowError):
        raise bad from None
    if v.shape != (n,) or not all(map(math.isfinite, v.tolist())):
        raise bad
    return v


def is_validated(t: object) -> bool:
    """True for a :class:`Target` returned by :func:`validate_target` (or :func:`make_target`)."""
    return type(t) is Target and t.__dict__.get("_validated", False)


def validate_target(t: Target) -> Target:
    """Check a target's numbers; returns a validated copy with read-only arrays.

    The copy owns its arrays and they are read-only, so it cannot change after the check and
    solvers accept it again without re-checking (:func:`check_targets` on every control tick).
    A target already validated is returned as it is. Change a pose with
    ``dataclasses.replace`` or a new target. The checks work on plain floats: NumPy calls on
    arrays this small cost more than the arithmetic.
    """
    if is_validated(t):
        return t
    if not isinstance(t, Target):
        raise TargetError(f"expected a Target, got {type(t).__name__}")
    _check_frame_name(t.frame)
    if not isinstance(t.position_only, bool | np.bool_):
        raise TargetError(f"target {t.frame!r}: position_only must be True or False")
    try:
        T = np.array(t.T_world_target, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise TargetError(
            f"target {t.frame!r}: T_world_target must be a 4x4 array of numbers, got "
            f"{type(t.T_world_target).__name__}"
        ) from None
    if T.shape != (4, 4):
        raise TargetError(f"target {t.frame!r}: T_world_target must be 4x4, got {T.shape}")
    m = T.ravel().tolist()
    if not all(map(math.isfinite, m)):
        raise TargetError(f"target {t.frame!r}: T_world_target has non-finite values")
    if abs(m[12]) + abs(m[13]) + abs(m[14]) + abs(m[15] - 1.0) > 1e-9:
        raise TargetError(f"target {t.frame!r}: last row of T_world_target must be 0 0 0 1")
    if not t.position_only:
        c0, c1, c2 = (m[0], m[4], m[8]), (m[1], m[5], m[9]), (m[2], m[6], m[10])
        dot = lambda a, b: a[0] * b[0] + a[1] * b[1] + a[2] * b[2]  # noqa: E731
        dev = max(
            abs(dot(c0, c0) - 1.0), abs(dot(c1, c1) - 1.0), abs(dot(c2, c2) - 1.0),
            abs(dot(c0, c1)), abs(dot(c0, c2)), abs(dot(c1, c2)),
        )  # fmt: skip
        cross = (
            c0[1] * c1[2] - c0[2] * c1[1],
            c0[2] * c1[0] - c0[0] * c1[2],
            c0[0] * c1[1] - c0[1] * c1[0],
        )
        det = dot(cross, c2)
        if dev > _ORTHONORMAL_TOL or det <= 0:
            raise TargetError(
                f"target {t.frame!r}: rotation is not a rotation matrix "
                f"(|R^T R - I| = {dev:.3g}, det = {det:.3g})"
            )
    costs = []
    for name in ("position_cost", "orientation_cost"):
        c = getattr(t, name)
        ok = isinstance(c, int | float | np.integer | np.floating) and not isinstance(c, bool)
        if not (ok and math.isfinite(c) and c >= 0):
            raise TargetError(
                f"target {t.frame!r}: {name} must be a finite number >= 0, got {shown(c)}"
            )
        costs.append(float(c))
    vel = []
    for name in ("linear_velocity", "angular_velocity"):
        v = getattr(t, name)
        if v is not None:
            v = _finite_vector(t.frame, name, v, 3, " [m/s]" if name[0] == "l" else " [rad/s]")
            v = v.copy() if v is getattr(t, name) else v  # own the array before freezing it
            v.flags.writeable = False
        vel.append(v)
    T.flags.writeable = False
    out = Target(t.frame, T, bool(t.position_only), costs[0], costs[1], vel[0], vel[1])
    object.__setattr__(out, "_validated", True)  # frozen dataclass: not a field, a mark
    return out


#: A quaternion row of a :class:`PoseTrack` must have a norm within this of 1.
_UNIT_TOL = 1e-6


@dataclass(frozen=True)
class PoseTrack:
    """Targets of the same frames over ``T`` ticks, as arrays checked once (:func:`pose_track`).

    Attributes:
        frames: frame specs, one per column (no ``com``, none twice).
        wxyz_xyz: ``(T, n, 7)`` unit quaternion (w, x, y, z) and position [m] per tick and frame.
        position_cost: ``(T, n)`` [cost]/[m].
        orientation_cost: ``(T, n)`` [cost]/[rad]; 0 makes that tick's target position-only
            (its quaternion is then not read).

    The arrays are read-only; slicing (``track[1:]``) gives a checked track of those ticks.
    """

    frames: tuple[str, ...]
    wxyz_xyz: np.ndarray
    position_cost: np.ndarray
    orientation_cost: np.ndarray

    def __len__(self) -> int:
        return self.wxyz_xyz.shape[0]

    def __getitem__(self, ticks: slice) -> PoseTrack:
        if not isinstance(ticks, slice):
            raise TypeError("a PoseTrack slices by ticks (track[a:b])")
        return PoseTrack(
            self.frames,
            self.wxyz_xyz[ticks],
            self.position_cost[ticks],
            self.orientation_cost[ticks],
        )


def pose_track(
    model: RobotModel,
    frames: Sequence[str],
    wxyz_xyz: object,
    position_cost: object = 1.0,
    orientation_cost: object = 1.0,
) -> PoseTrack:
    """Check a whole track of targets at once: known frames, finite numbers, unit quaternions.

    ``wxyz_xyz`` is ``(T, n, 7)``; the costs broadcast to ``(T, n)``. Raises
    :class:`TargetError` naming the frame and tick of the first bad number.
    """
    names = tuple(frames)
    for f in names:
        _check_frame_name(f)
        if is_com(f):
            raise TargetError("a pose track has no 'com' column: give the CoM as a Target")
        model.frame(f)  # FrameNotFoundError lists the valid names
    if len(set(names)) != len(names):
        twice = sorted({f for f in names if names.count(f) > 1})
        raise TargetError(f"pose track: frame {twice[0]!r} has two columns")
    try:
        poses = np.array(wxyz_xyz, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise TargetError("pose track: wxyz_xyz must be an array of numbers") from None
    n = len(names)
    if poses.ndim != 3 or poses.shape[1:] != (n, 7) or poses.shape[0] == 0:
        raise TargetError(
            f"pose track: wxyz_xyz must be (T >= 1, {n}, 7) for {n} frames, got {poses.shape}"
        )
    costs = []
    for what, value in (("position_cost", position_cost), ("orientation_cost", orientation_cost)):
        try:
            c = np.array(np.broadcast_to(np.asarray(value, dtype=float), poses.shape[:2]))
        except (TypeError, ValueError):
            raise TargetError(
                f"pose track: {what} must broadcast to {poses.shape[:2]}, got {shown(value)}"
            ) from None
        bad = ~(np.isfinite(c) & (c >= 0))
        if bad.any():
            t, i = np.argwhere(bad)[0]
            raise TargetError(
                f"pose track: {what} of frame {names[i]!r} at tick {t} must be a finite number "
                f">= 0, got {c[t, i]!r}"
            )
        costs.append(c)
    bad_pose = ~np.isfinite(poses).all(axis=2)
    norm = np.linalg.norm(poses[..., :4], axis=2)
    bad_quat = (costs[1] > 0) & ~(np.abs(norm - 1.0) <= _UNIT_TOL)
    for mask, why in ((bad_pose, "has non-finite values"), (bad_quat, "quaternion is not unit")):
        if mask.any():
            t, i = np.argwhere(mask)[0]
            raise TargetError(f"pose track: frame {names[i]!r} at tick {t}: {why}")
    for a in (poses, *costs):
        a.flags.writeable = False
    return PoseTrack(names, poses, costs[0], costs[1])


def target_items(targets: object) -> list[Any]:
    """The items of a target set (a sequence, or a mapping's values), unchecked; anything else
    (``None``, one bare :class:`Target`, a string) raises :class:`TargetError`."""
    if type(targets) is list or type(targets) is tuple:  # the common case, without ABC checks
        return list(targets)
    if isinstance(targets, Mapping):
        return list(targets.values())
    if isinstance(targets, Target):
        raise TargetError("expected a sequence of Targets, got one Target: pass [target]")
    bad = TargetError(
        f"expected a sequence of Targets (or a mapping frame -> Target), got "
        f"{type(targets).__name__}"
    )
    if isinstance(targets, str | bytes) or not isinstance(targets, Iterable):
        raise bad
    try:
        return list(targets)
    except TypeError:  # iterable in type only, e.g. a 0-d array
        raise bad from None


def check_targets(
    model: RobotModel,
    targets: Sequence[Target] | Mapping[str, Target],
    *,
    com: bool = False,
    allow_empty: bool = False,
) -> list[Target]:
    """Validate a target set: non-empty, known frames, finite numbers, no frame twice.

    With ``com``, the reserved frame ``com`` (the centre of mass) is accepted as a
    position-only target on a model whose root body comes first
    (:func:`~treeik.model.com_body`); without it, ``com`` must be a model frame.
    ``allow_empty`` accepts an empty set (a solver driven by other tasks alone).
    """
    items = target_items(targets)
    if not items and not allow_empty:
        raise TargetError("empty target set: give at least one frame target")
    seen: set[str] = set()
    out = []
    for t in items:
        if not isinstance(t, Target):
            raise TargetError(f"expected a Target, got {type(t).__name__}")
        frame = t.frame
        if type(frame) is not str or not frame:
            _check_frame_name(frame)
        if com and frame == COM_FRAME:
            _check_com(model, t)
        else:
            model.frame(frame)  # cached; raises FrameNotFoundError with the valid names
        if frame in seen:
            raise TargetError(f"frame {frame!r} has two targets")
        seen.add(frame)
        out.append(t if is_validated(t) else validate_target(t))
    return out


def _check_com(model: RobotModel, t: Target) -> None:
    """A centre-of-mass target is a point, on a model whose CoM mink's ComTask can read."""
    if not t.position_only:
        raise TargetError(
            "target 'com': the centre of mass is a point; give a position-only target "
            "(make_target('com', [x, y, z]) or 3 numbers)"
        )
    try:
        com_body(model)
    except ModelError as exc:
        raise TargetError(str(exc)) from None


@dataclass(frozen=True)
class FrameError:
    """Distance of a frame from its target: position [m] and rotation angle [rad]."""

    position: float
    rotation: float


def pose_distance(T_world_frame: np.ndarray, T_world_target: np.ndarray) -> FrameError:
    """The distance between two poses: position [m] and rotation angle [rad], both parts.

    >>> T = np.eye(4); T[:3, 3] = [0.3, 0.4, 0.0]
    >>> pose_distance(np.eye(4), T)
    FrameError(position=0.5, rotation=0.0)
    """
    pos = math.dist(T_world_frame[:3, 3].tolist(), T_world_target[:3, 3].tolist())  # no overflow
    R = np.asarray(T_world_frame[:3, :3]).T @ np.asarray(T_world_target[:3, :3])
    return FrameError(pos, float(np.linalg.norm(log3(R))))


def pose_errors(
    model: RobotModel, q: np.ndarray, targets: Sequence[Target], data: mujoco.MjData | None = None
) -> dict[str, FrameError]:
    """Per-target errors at ``q`` by MuJoCo FK: position [m] and rotation angle [rad].

    The one rule every solver, the runner, the viewer and the bench use: a component that is
    not a goal reports 0 and does not count toward convergence — the rotation of a
    position-only target, the position of an orientation-only one (``position_cost == 0``).
    The ``com`` target's error is the distance of the centre of mass [m].
    """
    data = mujoco.MjData(model.mj) if data is None else data
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    out = {}
    for t in targets:
        if is_com(t.frame):
            out[t.frame] = FrameError(
                math.dist(com_position(model, data).tolist(), t.position.tolist()), 0.0
            )
            continue
        d = pose_distance(frame_pose(data, model.frame(t.frame)), t.T_world_target)
        orientation_only = t.position_cost == 0 and not t.position_only
        out[t.frame] = FrameError(
            0.0 if orientation_only else d.position, 0.0 if t.position_only else d.rotation
        )
    return out


def within_tolerance(errors: Mapping[str, FrameError], tol_pos: float, tol_rot: float) -> bool:
    return all(e.position <= tol_pos and e.rotation <= tol_rot for e in errors.values())


@dataclass
class IKResult:
    """The outcome of a static solve.

    Attributes:
        solver: solver name (``qp``, ``poe``, ...).
        q: final configuration (qpos, length nq), always finite and inside joint limits.
        converged: every target within tolerance.
        iterations: iterations (QP steps or Newton updates) taken.
        time_s: wall time of the solve [s].
        errors: per-frame position [m] and rotation [rad] error at ``q``.
        message: why the solve stopped.
        history: optional (iterations + 1)×nq array of iterates.
        constraint_residual: largest |residual| of the model's equality constraints that the
            solver holds, at ``q`` ([m] or [rad]); None when the model declares none.
        restarts: random restarts the solve made after stalls (0: its first descent ended it).
    """

    solver: str
    q: np.ndarray
    converged: bool
    iterations: int
    time_s: float
    errors: dict[str, FrameError]
    message: str = ""
    history: np.ndarray | None = field(default=None, repr=False)
    constraint_residual: float | None = None
    restarts: int = 0

    def to_dict(self) -> dict[str, Any]:
        """The CLI's JSON form."""
        return {
            "solver": self.solver,
            "converged": bool(self.converged),
            "q": self.q.tolist(),
            "iterations": int(self.iterations),
            "time_s": float(self.time_s),
            "errors": {
                k: {"position": e.position, "rotation": e.rotation} for k, e in self.errors.items()
            },
            "message": self.message,
            "constraint_residual": self.constraint_residual,
            "restarts": int(self.restarts),
        }


class Solver(abc.ABC):
    """Base class of IK solvers on one :class:`~treeik.model.RobotModel`."""

    name: ClassVar[str] = "solver"
    # What a solver can do, declared so that no caller tests a solver's name.
    #: Tracks the reserved ``com`` (centre-of-mass) target.
    supports_com: ClassVar[bool] = False
    #: Takes mink ``Task`` / ``Limit`` objects (``tasks=``, ``limits=``, ``constraints=``).
    supports_tasks: ClassVar[bool] = False
    #: Has a choice of QP backends (``backend=``).
    has_backends: ClassVar[bool] = False
    #: Holds the model's MJCF equality constraints (couplings, connects, welds).
    honours_equality: ClassVar[bool] = False
    #: How a scenario runs it by default: ``differential`` (one step per sample) or
    #: ``newton`` (a few Newton iterations per sample, warm-started).
    default_mode: ClassVar[str] = "newton"

    def __init__(self, model: RobotModel):
        self.model = model

    def reset(self) -> None:  # noqa: B027 (a no-op by default: most solvers keep nothing)
        """Put back what earlier calls left in the solver (:meth:`QPSolver.reset
        <treeik.solvers.qp.QPSolver.reset>`), so the next calls give a new solver's numbers;
        a solver that keeps nothing between calls has nothing to put back."""

    @abc.abstractmethod
    def solve(
        self,
        targets: Sequence[Target] | Mapping[str, Target],
        q0: np.ndarray | None = None,
        *,
        tol_pos: float = DEFAULT_TOL_POS,
        tol_rot: float = DEFAULT_TOL_ROT,
        max_iter: int | None = None,
        record_history: bool = False,
        restarts: int | None = None,
    ) -> IKResult:
        """Static IK from ``q0`` (default: the home keyframe).

        ``restarts`` caps the random restarts a stalled solve may make (``None``: the solver's
        setting). Tracking loops warm-started from the last sample pass 0: a restart would make
        the trajectory jump.
        """

    @abc.abstractmethod
    def step(
        self, q: np.ndarray, targets: Sequence[Target] | Mapping[str, Target], dt: float
    ) -> np.ndarray:
        """One control tick of ``dt`` [s] from ``q``; returns the next q inside joint limits.

        Convention shared by every solver: ``targets`` are the desired poses at the *start* of
        the tick, with their feed-forward velocity if they move; the solver aims at the pose at
        the end of the tick, :meth:`Target.extrapolated` by ``dt``.
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}(model={self.model.name!r})"


class Stopwatch:
    """Wall-clock timer: ``with Stopwatch() as sw: ...; sw.elapsed`` [s]."""

    def __enter__(self) -> Stopwatch:
        self._t0 = time.perf_counter()
        self.elapsed = 0.0
        return self

    def __exit__(self, *exc: object) -> None:
        self.elapsed = time.perf_counter() - self._t0
