"""QP differential IK with mink: a frame task per end-effector, joint position and speed limits.

Every tick solves mink's quadratic program in the joint displacement Δq (tangent space):

    min_Δq  Σ_frames ‖C_f (J_f Δq + α e_f)‖² + ‖C_p (Δq + α (q ⊖ q_home))‖² + λ ‖Δq‖²
    s.t.    ConfigurationLimit, VelocityLimit (|Δq_j| ≤ v_j dt), FreeJointVelocityLimit

with ``e_f`` the body-frame pose error [v; ω] of frame ``f`` (mink's ``FrameTask``), ``C_f`` its
position [cost]/[m] and orientation [cost]/[rad] weights, ``C_p`` the posture weight and ``λ`` the
Levenberg–Marquardt damping. The next configuration is ``q ⊕ Δq``.

Two ways of building that QP, selectable with ``fast``:

* ``fast=False`` — stock mink: ``FrameTask`` / ``PostureTask`` / limits and ``mink.solve_ik``
  (``limits=`` passed by keyword).
* ``fast=True`` (default) — the same QP assembled directly into preallocated buffers: frame ids,
  limit bounds, constraint matrices and the posture Hessian are cached; the configuration and
  velocity limits are passed as box bounds (the same feasible set as mink's ``±I`` rows); daqp
  is called directly. A test checks that Δq equals ``mink.solve_ik``'s to 1e-9.

Static solves (:meth:`QPSolver.solve`) iterate ticks of ``static_dt`` (default 1 s), so the
velocity limits act as a trust region of ``v_max · static_dt`` per iteration (π rad, 1 m by
default) instead of making a static solve crawl at control-tick speed. The posture task, which
biases the answer toward home by about its cost squared, is switched to pure damping (gain 0)
once every error is below ``polish_below``, so the tolerances 1e-6 m / 1e-6 rad can be met; a
stalled descent (a local minimum or a joint limit in the way) restarts from a random in-limit
configuration, up to ``restarts`` times within ``max_iter`` steps, and the best iterate is kept.

A position-only target's task aims, each tick, at the frame's current orientation, so its error
is a pure translation: an arbitrary target rotation would leak into the position error through
SE(3)'s log (and make it ill-defined at 180°), even with orientation cost 0.

An orientation-only target is a :class:`Target` with ``position_cost=0``: the rotation rows of
SE(3)'s log do not depend on the position, so the frame's position is left free. Its position
error is reported as 0 and does not count toward convergence (as the rotation error of a
position-only target).

**Centre of mass.** The reserved frame name ``com`` (:data:`COM_FRAME`) means the robot's centre
of mass: a position-only target (``make_target("com", [x, y, z])``) adds mink's ``ComTask``,

    ‖c_p (J_com Δq + α (c(q) − c*))‖²,   c(q) = ``subtree_com[1]``,

to the QP. ``com`` always means the centre of mass; a model frame literally named ``com`` stays
reachable as ``site:com``, ``body:com`` or ``geom:com``. mink reads the subtree of body 1, so
the robot's root body must be the first body in worldbody: :func:`com_body` checks that and
raises :class:`~treeik.errors.SolverError` when another articulated body lies outside that
subtree (the CoM would then not be the whole robot's).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from ctypes import c_int
from dataclasses import dataclass
from typing import Any, ClassVar

import daqp
import mink
import mujoco
import numpy as np
import qpsolvers
import scipy.sparse
from qpsolvers.warnings import SparseConversionWarning

from treeik.errors import SolverError, TargetError, TreeikError
from treeik.model import RobotModel
from treeik.solvers.base import (
    COM_FRAME,
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    FrameError,
    IKResult,
    Solver,
    Stopwatch,
    Target,
    check_targets,
    is_com,
    is_validated,
    pose_errors,
    validate_target,
    within_tolerance,
)

__all__ = ["COM_FRAME", "QPSolver", "com_body", "com_position", "is_com"]
from treeik.solvers.registry import check_backend

try:  # mink's own compiled SE(3) kernels: the fast path must reproduce mink's numbers exactly.
    from mink.lie import _lie_ops_c as _lie_native
except ImportError:  # pragma: no cover - mink built without its C extension
    _lie_native = None

DEFAULT_HINGE_VELOCITY = math.pi  # [rad]/[s], hinge and ball joints without a setting
DEFAULT_SLIDE_VELOCITY = 1.0  # [m]/[s], slide joints without a setting

# osqp's defaults (eps 1e-3) put Δq up to 3e-2 rad away from daqp's; these bring it within
# 1e-6 (tests/test_solver_qp.py measures it), and polishing snaps the active set.
BACKEND_OPTIONS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 20000},
    # Interior point: its defaults (1e-8) leave Δq ~6e-6 away from daqp's on active bounds.
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12},
}

_INF = 1e30  # daqp's "no bound"
# Entries of a flattened 4×4 pose: its rotation (row-major 3×3) and its translation.
_ROT_IDX = np.array([0, 1, 2, 4, 5, 6, 8, 9, 10])
_POS_IDX = np.array([3, 7, 11])

#: [m], [rad]: a static solve that stalls with every error below this stops instead of
#: restarting. mink's matrix-to-quaternion conversion does not resolve rotations much below
#: ~1e-8 rad (a 1.4e-10 rad foot rotation reads as an exact match), so tolerances under this
#: floor may stall; a random restart would only trade the answer for a distant posture.
PRECISION_FLOOR = 1e-8
_JAC_FUNCS = {"site": mujoco.mj_jacSite, "body": mujoco.mj_jacBody, "geom": mujoco.mj_jacGeom}
_POS_ATTR = {"site": "site_xpos", "body": "xpos", "geom": "geom_xpos"}
_MAT_ATTR = {"site": "site_xmat", "body": "xmat", "geom": "geom_xmat"}


def com_body(model: RobotModel) -> int:
    """The body whose subtree CoM is the robot's (always 1, as mink's ``ComTask`` assumes).

    Raises:
        SolverError: body 1 (worldbody's first child) is not the root of every articulated
            body, or its subtree has no mass: a CoM target would not be the robot's CoM.
    """
    mj = model.mj
    if mj.nbody < 2:
        raise SolverError(f"model {model.name!r} has no bodies: no centre of mass to target")
    articulated = np.zeros(mj.nbody, dtype=bool)
    for b in range(1, mj.nbody):  # MuJoCo orders bodies parent-first
        articulated[b] = mj.body_dofnum[b] > 0 or articulated[mj.body_parentid[b]]
    outside = [b for b in range(1, mj.nbody) if articulated[b] and mj.body_rootid[b] != 1]
    first = mj.body(1).name or "body 1"
    if outside:
        roots = list(dict.fromkeys(mj.body(int(mj.body_rootid[b])).name for b in outside))
        raise SolverError(
            f"model {model.name!r}: a centre-of-mass target needs the robot's root body first "
            f"in worldbody (mink's ComTask reads subtree_com[1], the subtree of {first!r}), but "
            f"the articulated bodies under {', '.join(map(repr, roots))} lie outside it; move "
            "the robot's root body to be worldbody's first child"
        )
    if not mj.body_subtreemass[1] > 0:
        raise SolverError(
            f"model {model.name!r}: the subtree of {first!r} has no mass: no centre of mass"
        )
    return 1


def com_position(model: RobotModel, data: mujoco.MjData) -> np.ndarray:
    """The robot's centre of mass [m], world frame, after ``mj_kinematics`` (copy).

    Runs ``mj_comPos`` on ``data``.
    """
    mujoco.mj_comPos(model.mj, data)
    return data.subtree_com[1].copy()


def check_com_target(model: RobotModel, t: object) -> Target:
    """Validate a centre-of-mass target: a position-only :class:`Target` on a model whose root
    body comes first (:func:`com_body`)."""
    if not isinstance(t, Target):
        raise TargetError(f"expected a Target, got {type(t).__name__}")
    if not t.position_only:
        raise TargetError(
            "target 'com': the centre of mass is a point; give a position-only target "
            "(make_target('com', [x, y, z]) or 3 numbers)"
        )
    try:
        com_body(model)
    except SolverError as exc:
        raise TargetError(str(exc)) from None
    return validate_target(t)


def _check_restarts(restarts: object) -> int:
    if not isinstance(restarts, int) or isinstance(restarts, bool) or restarts < 0:
        raise SolverError(f"restarts must be an integer >= 0, got {restarts!r}")
    return restarts


def check_targets_com(
    model: RobotModel, targets: Sequence[Target] | Mapping[str, Target]
) -> list[Target]:
    """:func:`~treeik.solvers.base.check_targets` that also accepts the ``com`` target."""
    items = list(targets.values()) if isinstance(targets, Mapping) else list(targets)
    if not any(isinstance(t, Target) and t.frame == COM_FRAME for t in items):
        return check_targets(model, items)
    frames = [t for t in items if not (isinstance(t, Target) and is_com(t.frame))]
    coms = [t for t in items if isinstance(t, Target) and is_com(t.frame)]
    if len(coms) > 1:
        raise TargetError("frame 'com' has two targets")
    checked = iter(check_targets(model, frames) if frames or not coms else [])
    com = check_com_target(model, coms[0]) if coms else None
    return [com if (isinstance(t, Target) and is_com(t.frame)) else next(checked) for t in items]


def target_errors(
    model: RobotModel, q: np.ndarray, targets: Sequence[Target], data: mujoco.MjData | None = None
) -> dict[str, FrameError]:
    """Per-target errors at ``q``: position [m] and rotation [rad], by MuJoCo FK.

    Like :func:`~treeik.solvers.base.pose_errors`, plus: the ``com`` target's error is the
    distance of the centre of mass [m]; a target with ``position_cost == 0`` reports position
    error 0 (its position is not a goal).
    """
    data = mujoco.MjData(model.mj) if data is None else data
    frames = [t for t in targets if not is_com(t.frame)]
    out = pose_errors(model, q, frames, data) if frames else {}
    result = {}
    for t in targets:
        if is_com(t.frame):
            if not frames:
                data.qpos[:] = q
                mujoco.mj_kinematics(model.mj, data)
            com = com_position(model, data)
            result[t.frame] = FrameError(math.dist(com.tolist(), t.position.tolist()), 0.0)
        else:
            e = out[t.frame]
            result[t.frame] = FrameError(0.0, e.rotation) if t.position_cost == 0 else e
    return result


@dataclass
class _FrameSet:
    """Everything cached for one ordered set of targets (frames and at most one ``com``)."""

    specs: tuple[str, ...]
    tasks: list[mink.FrameTask]  # stock path
    cost: np.ndarray  # (n, 6) [position; orientation] weights, fast path
    target_wxyz_xyz: np.ndarray  # (n, 7)
    position_only: list[bool]
    W: np.ndarray  # (6n + 3c, nv) weighted task Jacobians (c = 1 with a com target)
    neg_we: np.ndarray  # (6n + 3c,) minus the weighted task errors
    frame_index: list[int]  # position of each frame task in the target list
    # Fast path, all frames at once: Jacobians (n, 6, nv) [v; ω] world-aligned, the right
    # Jacobian inverse of the log (n, 6, 6), the rotation adjoint R_frameᵀ (n, 6, 6), errors.
    jacs: np.ndarray
    jlog: np.ndarray
    radj: np.ndarray
    err: np.ndarray
    neg_cost: np.ndarray  # (n, 6, 1): −weights, W = −C (jlog · radj · jac)
    gain_cost: np.ndarray  # (n, 6): α·weights, −(weighted error) = α C e
    # Per frame: its Jacobian function and id, xmat and xpos (views of the solver's MjData),
    # and the rows of ``jacs`` the Jacobian function writes.
    views: list[tuple[Any, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    source: list[Target | None]  # the target each task was last aimed at (same object: skip)
    weights: list[tuple[float, float] | None]  # (position, orientation) cost behind cost[i]
    com_index: int | None = None  # position of the com target in the target list
    com_task: mink.ComTask | None = None  # stock path
    com_target: np.ndarray | None = None  # (3,) [m]
    com_cost: float = 0.0


def _positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        want = ">= 0" if allow_zero else "> 0"
        raise SolverError(f"QP setting {name} must be a finite number {want}, got {value!r}")
    return float(value)


class QPSolver(Solver):
    """Multi-frame differential IK as a QP (mink), with joint position and velocity limits.

    Args:
        model: the robot.
        backend: qpsolvers backend (``daqp``, ``quadprog``, ``osqp``, ``clarabel``, ...).
        fast: assemble mink's QP with cached buffers (True) or call ``mink.solve_ik`` (False).
        dt: default control tick of :meth:`step` [s].
        static_dt: tick used by :meth:`solve` [s]; the velocity limits bound each static
            iteration to ``v_max · static_dt``.
        posture_cost: weight of the posture task [cost]/[rad] ([cost]/[m] on slide joints).
            0 disables it. It pulls every hinge, slide and ball joint toward ``posture``; the
            free joints (floating base) are not pulled (mink's ``PostureTask``).
        posture: the posture task's target: a keyframe name, a qpos vector (length nq), or
            None for the home keyframe (qpos0 if the model has none).
        posture_joint_costs: per-joint posture weights overriding ``posture_cost``, joint name
            → [cost]/[rad] (e.g. a stiff waist on a humanoid whose hands move).
        damping: Levenberg–Marquardt damping λ added to the QP Hessian's diagonal [cost]².
        lm_damping: mink's per-frame-task error-scaled damping (unitless); larger values calm
            steps toward unreachable targets at the price of slower convergence.
        gain: task gain α in (0, 1]; 1 is dead-beat.
        velocity_limits: None (defaults below), one number for every hinge/slide/ball joint
            ([rad]/[s] or [m]/[s]), or a map joint name → limit overriding the defaults.
        hinge_velocity: default limit of hinge and ball joints [rad]/[s].
        slide_velocity: default limit of slide joints [m]/[s].
        free_linear_velocity: floating-base linear velocity limit [m]/[s] (base frame).
        free_angular_velocity: floating-base angular velocity limit [rad]/[s].
        min_distance_from_limits: margin kept from every joint limit [rad] or [m] (> 0: with
            0, integration can end marginally past a limit, mink#109).
        limit_gain: ConfigurationLimit gain in (0, 1]: the share of the remaining distance to
            a limit a single tick may cover.
        max_iter: default step limit of :meth:`solve`.
        restarts: random restarts :meth:`solve` may make when the descent stalls.
        polish_below: error [m] and [rad] under which :meth:`solve` turns the posture task
            into pure damping, removing its bias.
        stall_window: iterations without a 1% drop of the weighted error that count as a stall.
        seed: seed of the restart configurations (solves are deterministic).
        backend_options: keyword options for the backend, overriding ``BACKEND_OPTIONS``.
    """

    name: ClassVar[str] = "qp"
    #: Accepts the ``com`` (centre-of-mass) target.
    supports_com: ClassVar[bool] = True

    def __init__(
        self,
        model: RobotModel,
        *,
        backend: str = "daqp",
        fast: bool = True,
        dt: float = 0.01,
        static_dt: float = 1.0,
        posture_cost: float = 1e-3,
        posture: str | Sequence[float] | np.ndarray | None = None,
        posture_joint_costs: Mapping[str, float] | None = None,
        damping: float = 1e-12,
        lm_damping: float = 0.0,
        gain: float = 1.0,
        velocity_limits: float | Mapping[str, float] | None = None,
        hinge_velocity: float = DEFAULT_HINGE_VELOCITY,
        slide_velocity: float = DEFAULT_SLIDE_VELOCITY,
        free_linear_velocity: float = 1.0,
        free_angular_velocity: float = math.pi,
        min_distance_from_limits: float = 1e-6,
        limit_gain: float = 0.95,
        max_iter: int = 2000,
        restarts: int = 100,
        polish_below: float = 1e-3,
        stall_window: int = 8,
        seed: int = 0,
        backend_options: Mapping[str, Any] | None = None,
    ):
        super().__init__(model)
        self.backend = check_backend(backend)
        if not isinstance(fast, bool):
            raise SolverError(f"QP setting fast must be True or False, got {fast!r}")
        self.dt = _positive("dt", dt)
        self.static_dt = _positive("static_dt", static_dt)
        self.posture_cost = _positive("posture_cost", posture_cost, allow_zero=True)
        self.damping = _positive("damping", damping, allow_zero=True)
        self.lm_damping = _positive("lm_damping", lm_damping, allow_zero=True)
        self.gain = _positive("gain", gain)
        if self.gain > 1.0:
            raise SolverError(f"QP setting gain must be in (0, 1], got {gain!r}")
        self.limit_gain = _positive("limit_gain", limit_gain)
        if self.limit_gain > 1.0:
            raise SolverError(f"QP setting limit_gain must be in (0, 1], got {limit_gain!r}")
        self.min_distance_from_limits = _positive(
            "min_distance_from_limits", min_distance_from_limits
        )
        self.polish_below = _positive("polish_below", polish_below, allow_zero=True)
        for key, val, low in (
            ("max_iter", max_iter, 1),
            ("restarts", restarts, 0),
            ("stall_window", stall_window, 2),
            ("seed", seed, 0),
        ):
            if not isinstance(val, int) or isinstance(val, bool) or val < low:
                raise SolverError(f"QP setting {key} must be an integer >= {low}, got {val!r}")
        self.max_iter, self.restarts, self.stall_window, self.seed = (
            max_iter,
            restarts,
            stall_window,
            seed,
        )
        self._sparse_backend = self.backend not in qpsolvers.dense_solvers
        self.backend_options = dict(BACKEND_OPTIONS.get(self.backend, {}))
        if backend_options is not None:
            self.backend_options.update(backend_options)

        mj = model.mj
        self._q_home = model.home_q()
        self._q_posture = self._posture_target(posture)
        self.velocity = self._joint_velocities(
            velocity_limits,
            _positive("hinge_velocity", hinge_velocity),
            _positive("slide_velocity", slide_velocity),
        )
        free = [j for j in model.joints if j.type == "free"]
        self.free_linear_velocity = _positive("free_linear_velocity", free_linear_velocity)
        self.free_angular_velocity = _positive("free_angular_velocity", free_angular_velocity)

        # Stock mink objects (also the reference the fast path is tested against).
        self.configuration = mink.Configuration(mj, self._q_home)
        self.posture_joint_costs = self._posture_joint_costs(posture_joint_costs)
        self._post_cost = np.full(model.nv, self.posture_cost)
        for name, cost in self.posture_joint_costs.items():
            j = model.joint(name)
            self._post_cost[j.dof_adr : j.dof_adr + (3 if j.type == "ball" else 1)] = cost
        self._posture_active = bool(np.any(self._post_cost > 0))
        self.posture_task = mink.PostureTask(mj, cost=self._post_cost, gain=self.gain)
        self.posture_task.set_target(self._q_posture)
        self.limits: list[mink.Limit] = [
            mink.ConfigurationLimit(
                mj, gain=self.limit_gain, min_distance_from_limits=self.min_distance_from_limits
            )
        ]
        if self.velocity:
            # Keyed by joint id: MuJoCo's model.joint() takes ids too, and unnamed joints
            # (treeik calls them joint<id>) have no name mink could look up.
            by_id = {model.joint(name).id: v for name, v in self.velocity.items()}
            self.limits.append(mink.VelocityLimit(mj, by_id))  # type: ignore[arg-type]
        for j in free:
            self.limits.append(
                mink.FreeJointVelocityLimit(
                    mj,
                    max_linear_velocity=self.free_linear_velocity,
                    max_angular_velocity=self.free_angular_velocity,
                    joint_name=j.name if len(free) > 1 else None,
                )
            )

        self._frame_sets: dict[tuple[str, ...], _FrameSet] = {}
        self._lower, self._upper = model.lower_upper()
        self._data = mujoco.MjData(mj)  # fast path's kinematics
        self._err_data = mujoco.MjData(mj)  # convergence checks
        self._setup_fast(free)
        self.fast = fast and self._fast_supported
        self.last_status = "not run"
        self.last_dq: np.ndarray | None = None

    # ------------------------------------------------------------------ settings helpers
    def _posture_joint_costs(self, costs: Mapping[str, float] | None) -> dict[str, float]:
        """Validated per-joint posture weights (not on free joints)."""
        if costs is None:
            return {}
        if not isinstance(costs, Mapping):
            raise SolverError(
                f"QP setting posture_joint_costs must map joint names to costs, got {costs!r}"
            )
        out = {}
        for name, val in costs.items():
            try:
                joint = self.model.joint(name)
            except TreeikError as exc:
                raise SolverError(f"QP setting posture_joint_costs: {exc}") from None
            if joint.type == "free":
                raise SolverError(
                    f"QP setting posture_joint_costs: {name!r} is a free joint, which the "
                    "posture task does not pull (use a frame task on the base)"
                )
            out[name] = _positive(f"posture_joint_costs[{name!r}]", val, allow_zero=True)
        return out

    def _posture_target(self, posture: object) -> np.ndarray:
        """The posture setting as a qpos vector (keyframe name, qpos, or None for home)."""
        if posture is None:
            return self._q_home.copy()
        if isinstance(posture, str):
            try:
                return self.model.keyframe(posture)
            except TreeikError as exc:
                raise SolverError(f"QP setting posture: {exc}") from None
        try:
            return self.model.check_q(posture, "QP setting posture")
        except TreeikError as exc:
            raise SolverError(str(exc)) from None

    def _joint_velocities(
        self, setting: float | Mapping[str, float] | None, hinge: float, slide: float
    ) -> dict[str, np.ndarray]:
        """Velocity limit per hinge/slide/ball joint name, [rad]/[s] or [m]/[s]."""
        overrides: dict[str, float] = {}
        uniform: float | None = None
        if isinstance(setting, Mapping):
            for name, val in setting.items():
                joint = self.model.joint(name)  # ConfigurationError lists valid joints
                if joint.type == "free":
                    raise SolverError(
                        f"joint {name!r} is a free joint: set free_linear_velocity and "
                        "free_angular_velocity instead"
                    )
                overrides[name] = _positive(f"velocity_limits[{name!r}]", val)
        elif setting is not None:
            uniform = _positive("velocity_limits", setting)
        out: dict[str, np.ndarray] = {}
        for j in self.model.joints:
            if j.type == "free":
                continue
            default = uniform if uniform is not None else (slide if j.type == "slide" else hinge)
            width = 3 if j.type == "ball" else 1
            out[j.name] = np.full(width, overrides.get(j.name, default))
        return out

    def _setup_fast(self, free: list) -> None:
        """Cache the parts of mink's QP that do not change between ticks."""
        mj = self.model.mj
        nv = self.model.nv
        limited_ball = any(j.type == "ball" and j.range is not None for j in self.model.joints)
        self._fast_supported = _lie_native is not None and not limited_ball
        # Box bounds on Δq: configuration limits (hinge/slide) and velocity limits.
        self._cfg_dofs = np.array(
            [j.dof_adr for j in self.model.joints if j.type in ("hinge", "slide") and j.range],
            dtype=int,
        )
        self._cfg_qadr = np.array(
            [j.qpos_adr for j in self.model.joints if j.type in ("hinge", "slide") and j.range],
            dtype=int,
        )
        m = self.min_distance_from_limits
        self._cfg_lo = self._lower[self._cfg_qadr] + m
        self._cfg_hi = self._upper[self._cfg_qadr] - m
        vel = np.zeros(nv)
        vel_mask = np.zeros(nv, dtype=bool)
        for name, lim in self.velocity.items():
            j = self.model.joint(name)
            vel[j.dof_adr : j.dof_adr + lim.size] = lim
            vel_mask[j.dof_adr : j.dof_adr + lim.size] = True
        self._vel = vel
        self._vel_mask = vel_mask
        # Free joints: angular DoFs are boxes, linear DoFs rows R^T (base frame).
        self._free = [(int(mj.jnt_bodyid[j.id]), j.dof_adr) for j in free]
        for _, adr in self._free:
            self._vel[adr + 3 : adr + 6] = self.free_angular_velocity
            self._vel_mask[adr + 3 : adr + 6] = True
        self._G_free = np.zeros((3 * len(self._free), nv))
        # Posture: J = I with free-joint columns zeroed, so W_pᵀW_p is diagonal.
        post_mask = np.ones(nv)
        for _, adr in self._free:
            post_mask[adr : adr + 6] = 0.0
        self._post_mask = post_mask
        self._post_w2 = self._post_cost**2 * post_mask  # posture weights², free DoFs 0
        self._post_err = np.zeros(nv)
        self._post_scaled = np.zeros(nv)
        # Constant part of the Hessian's diagonal: damping, plus the posture weights².
        self._H_diag = np.diag(
            self.damping + (self._post_w2 if self._posture_active else np.zeros(nv))
        )
        # Configuration limits per DoF (±inf off the limited hinges and slides), and whether a
        # DoF index equals its qpos index for all of them (no free or ball joint before them).
        self._cfg_lo_dof = np.full(nv, -np.inf)
        self._cfg_hi_dof = np.full(nv, np.inf)
        self._cfg_lo_dof[self._cfg_dofs] = self._cfg_lo
        self._cfg_hi_dof[self._cfg_dofs] = self._cfg_hi
        self._q_is_dof = nv == self.model.nq and bool(np.all(self._cfg_qadr == self._cfg_dofs))
        self._q_dof = np.zeros(nv)
        self._lb = np.empty(nv)
        self._ub = np.empty(nv)
        self._vstep_dt = math.nan  # dt of the cached velocity box
        self._vstep = np.full(nv, _INF)
        self._neg_vstep = -self._vstep
        # Constant matrices for backends other than daqp (bounds as ±I rows on bounded DoFs).
        self._sense_cache: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ frame tasks
    def _frame_set(self, targets: Sequence[Target]) -> _FrameSet:
        specs = tuple(t.frame for t in targets)
        fs = self._frame_sets.get(specs)
        if fs is None:
            frame_index = [i for i, s in enumerate(specs) if not is_com(s)]
            com_index = next((i for i, s in enumerate(specs) if is_com(s)), None)
            frames = [self.model.frame(specs[i]) for i in frame_index]
            tasks = [
                mink.FrameTask(
                    fr.name,
                    fr.kind,
                    position_cost=1.0,
                    orientation_cost=1.0,
                    gain=self.gain,
                    lm_damping=self.lm_damping,
                )
                for fr in frames
            ]
            n, nv = len(frames), self.model.nv
            rows = 6 * n + (3 if com_index is not None else 0)
            jacs = np.zeros((n, 6, nv))
            data = self._data
            views = [
                (
                    _JAC_FUNCS[fr.kind],
                    fr.id,
                    getattr(data, _MAT_ATTR[fr.kind])[fr.id],
                    getattr(data, _POS_ATTR[fr.kind])[fr.id],
                    jacs[i, :3],
                    jacs[i, 3:],
                )
                for i, fr in enumerate(frames)
            ]
            fs = _FrameSet(
                specs=specs,
                tasks=tasks,
                cost=np.ones((n, 6)),
                target_wxyz_xyz=np.zeros((n, 7)),
                position_only=[False] * n,
                W=np.zeros((rows, nv)),
                neg_we=np.zeros(rows),
                frame_index=frame_index,
                jacs=jacs,
                jlog=np.zeros((n, 6, 6)),
                radj=np.zeros((n, 6, 6)),
                err=np.zeros((n, 6)),
                neg_cost=-np.ones((n, 6, 1)),
                gain_cost=np.full((n, 6), self.gain),
                views=views,
                source=[None] * n,
                weights=[None] * n,
                com_index=com_index,
            )
            if com_index is not None:
                com_body(self.model)
                fs.com_task = mink.ComTask(cost=1.0, gain=self.gain, lm_damping=self.lm_damping)
                fs.com_target = np.zeros(3)
            self._frame_sets[specs] = fs
        return fs

    def _set_targets(self, fs: _FrameSet, targets: Sequence[Target], lead: float) -> None:
        """Aim each task at its target, extrapolated ``lead`` [s] along its velocity."""
        if fs.com_index is not None:
            t = targets[fs.com_index]
            assert fs.com_target is not None and fs.com_task is not None
            fs.com_target[:] = (t.extrapolated(lead) if lead > 0 else t).position
            fs.com_cost = t.position_cost
            if not self.fast:
                fs.com_task.set_target(fs.com_target)
                fs.com_task.set_cost(fs.com_cost)
        for i, task in enumerate(fs.tasks):
            t = targets[fs.frame_index[i]]
            aim = t.extrapolated(lead) if lead > 0 else t
            if aim is fs.source[i]:
                continue  # validated targets are read-only: the same object, the same numbers
            fs.source[i] = aim if is_validated(aim) else None
            ori = t.effective_orientation_cost
            weights = (t.position_cost, ori)
            if weights != fs.weights[i]:  # a new target usually keeps its frame's weights
                fs.weights[i] = weights
                fs.cost[i, :3] = t.position_cost
                fs.cost[i, 3:] = ori
                fs.neg_cost[i, :, 0] = -fs.cost[i]
                fs.gain_cost[i] = self.gain * fs.cost[i]
            fs.position_only[i] = t.position_only
            row = fs.target_wxyz_xyz[i]
            flat = aim.T_world_target.reshape(16)
            if _lie_native is not None:
                row[:] = _lie_native.xmat_xpos_to_wxyz_xyz(flat[_ROT_IDX], flat[_POS_IDX])
            else:
                mujoco.mju_mat2Quat(row[:4], flat[_ROT_IDX])
                row[4:] = flat[_POS_IDX]
            if not self.fast:
                task.set_target(mink.SE3(wxyz_xyz=row))
                task.set_position_cost(t.position_cost)
                task.set_orientation_cost(ori)

    # ------------------------------------------------------------------ one QP
    def _dq_stock(self, q: np.ndarray, fs: _FrameSet, dt: float, post_gain: float) -> np.ndarray:
        cfg = self.configuration
        cfg.update(q)
        for i, task in enumerate(fs.tasks):
            if fs.position_only[i]:
                frame = cfg.get_transform_frame_to_world(task.frame_name, task.frame_type)
                fs.target_wxyz_xyz[i, :4] = frame.wxyz_xyz[:4]
                task.set_target(mink.SE3(wxyz_xyz=fs.target_wxyz_xyz[i]))
        self.posture_task.gain = post_gain
        tasks: list[mink.Task] = list(fs.tasks)
        if fs.com_task is not None:
            tasks.append(fs.com_task)
        if self._posture_active:
            tasks.append(self.posture_task)
        with warnings.catch_warnings():
            # mink builds dense matrices; qpsolvers warns each time it converts them.
            warnings.simplefilter("ignore", SparseConversionWarning)
            v = mink.solve_ik(
                cfg,
                tasks,
                dt,
                self.backend,
                damping=self.damping,
                limits=self.limits,
                **self.backend_options,
            )
        return v * dt

    def _qp_fast(
        self, q: np.ndarray, fs: _FrameSet, dt: float, post_gain: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """mink's QP at ``q``: H, c, box bounds lb ≤ Δq ≤ ub, and rows lo ≤ G Δq ≤ hi.

        Per frame, mink's own SE(3) kernels give the error e = target⁻¹·frame (log), the
        right Jacobian inverse of the log and the rotation adjoint; the products with the
        Jacobians and the weights then run once for all frames.
        """
        mj, data, nat = self.model.mj, self._data, _lie_native
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        W, neg_we = fs.W, fs.neg_we
        n = len(fs.views)
        targets, err, jlog, radj = fs.target_wxyz_xyz, fs.err, fs.jlog, fs.radj
        for i, (jac_fn, fid, xmat, xpos, jac_v, jac_w) in enumerate(fs.views):
            frame = nat.xmat_xpos_to_wxyz_xyz(xmat, xpos)
            jac_fn(mj, data, jac_v, jac_w, fid)
            target = targets[i]
            if fs.position_only[i]:
                target[:4] = frame[:4]
            err[i] = nat.se3_rminus(target, frame)
            jlog[i] = nat.se3_jlog(nat.se3_inverse_multiply(target, frame))
            radj[i] = nat.se3_rotation_adjoint_from_xmat(xmat)
        rows = 6 * n
        # mink's FrameTask: J = −jlog · Ad(R_frameᵀ) · jac, weighted rows C J and C (−α e).
        np.multiply(fs.neg_cost, jlog @ (radj @ fs.jacs), out=W[:rows].reshape(n, 6, -1))
        np.multiply(fs.gain_cost, err, out=neg_we[:rows].reshape(n, 6))
        mu = self.lm_damping * float(neg_we[:rows] @ neg_we[:rows]) if self.lm_damping else 0.0
        if fs.com_index is not None:
            # mink's ComTask: e = subtree_com[1] − c*, J = mj_jacSubtreeCom(body 1).
            com_rows = slice(rows, rows + 3)
            mujoco.mj_jacSubtreeCom(mj, data, W[com_rows], 1)
            W[com_rows] *= fs.com_cost
            np.multiply(
                fs.com_cost * self.gain, data.subtree_com[1] - fs.com_target, out=neg_we[com_rows]
            )
            if self.lm_damping:
                mu += self.lm_damping * float(neg_we[com_rows] @ neg_we[com_rows])
        H = W.T @ W
        H += self._H_diag
        if mu:
            H.flat[:: H.shape[0] + 1] += mu
        c = neg_we @ W
        if self._posture_active and post_gain:
            mujoco.mj_differentiatePos(mj, self._post_err, 1.0, self._q_posture, q)
            np.multiply(self._post_w2, self._post_err, out=self._post_scaled)
            self._post_scaled *= post_gain
            c += self._post_scaled
        # Box: intersection of the configuration limit and the velocity limits.
        if dt != self._vstep_dt:
            self._vstep = np.where(self._vel_mask, dt * self._vel, _INF)
            self._neg_vstep = -self._vstep
            self._vstep_dt = dt
        if self._q_is_dof:
            qd = q
        else:
            qd = self._q_dof
            qd[self._cfg_dofs] = q[self._cfg_qadr]
        lb, ub = self._lb, self._ub
        k = self.limit_gain
        np.minimum(self._vstep, k * (self._cfg_hi_dof - qd), out=ub)
        np.maximum(self._neg_vstep, k * (self._cfg_lo_dof - qd), out=lb)
        G = self._G_free
        lim = np.empty(G.shape[0])
        for j, (body, adr) in enumerate(self._free):
            G[3 * j : 3 * j + 3, adr : adr + 3] = data.xmat[body].reshape(3, 3).T
            lim[3 * j : 3 * j + 3] = dt * self.free_linear_velocity
        return H, c, lb, ub, G, lim

    def _dq_fast(self, q: np.ndarray, fs: _FrameSet, dt: float, post_gain: float) -> np.ndarray:
        H, c, lb, ub, G, lim = self._qp_fast(q, fs, dt, post_gain)
        if self.backend == "daqp":
            m = G.shape[0]
            sense = self._sense_cache.get(m)
            if sense is None:
                sense = self._sense_cache[m] = np.zeros(lb.size + m, dtype=c_int)
            bu, bl = (np.concatenate((ub, lim)), np.concatenate((lb, -lim))) if m else (ub, lb)
            x, _, exitflag, _ = daqp.solve(H, c, G, bu, bl, sense, **self.backend_options)
            if exitflag <= 0:
                raise mink.NoSolutionFound(f"daqp (exit flag {exitflag})")
            return np.asarray(x)
        # Other backends: bounded DoFs as ±I rows, free-joint rows both ways.
        bounded_hi = ub < _INF
        bounded_lo = lb > -_INF
        eye = np.eye(self.model.nv)
        G_all = np.vstack((eye[bounded_hi], -eye[bounded_lo], G, -G))
        h_all = np.concatenate((ub[bounded_hi], -lb[bounded_lo], lim, lim))
        if self._sparse_backend:
            H = scipy.sparse.csc_matrix(H)
            G_all = scipy.sparse.csc_matrix(G_all)
        problem = qpsolvers.Problem(H, c, G_all, h_all) if h_all.size else qpsolvers.Problem(H, c)
        result = qpsolvers.solve_problem(problem, solver=self.backend, **self.backend_options)
        if not result.found or result.x is None:
            raise mink.NoSolutionFound(self.backend)
        return np.asarray(result.x)

    def _tick(self, q: np.ndarray, fs: _FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """``q ⊕ Δq`` clipped into the joint range; ``q`` itself if the QP has no solution."""
        try:
            if self.fast:
                dq = self._dq_fast(q, fs, dt, post_gain)
            else:
                dq = self._dq_stock(q, fs, dt, post_gain)
        except mink.NoSolutionFound as exc:
            self.last_status = f"no solution: {exc}"
            self.last_dq = None
            return q.copy()
        except Exception as exc:  # a backend crash must not corrupt the configuration
            self.last_status = f"backend {self.backend} failed: {type(exc).__name__}: {exc}"
            self.last_dq = None
            return q.copy()
        if not math.isfinite(float(dq.sum())):  # NaN and ±inf propagate into the sum
            self.last_status = f"backend {self.backend} returned a non-finite step"
            self.last_dq = None
            return q.copy()
        q_next = q.copy()
        mujoco.mj_integratePos(self.model.mj, q_next, dq, 1.0)
        self.last_status = "ok"
        self.last_dq = dq
        # Last guard: a backend's feasibility tolerance can leave ~1e-9 overshoot.
        return self._clip(q_next)

    def _clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` clipped into the joint range, in place."""
        np.maximum(q, self._lower, out=q)
        return np.minimum(q, self._upper, out=q)

    # ------------------------------------------------------------------ public API
    def step(
        self,
        q: np.ndarray,
        targets: Sequence[Target] | Mapping[str, Target],
        dt: float | None = None,
    ) -> np.ndarray:
        """One control tick of ``dt`` [s] (default ``self.dt``) from ``q``.

        Targets are the desired poses at the start of the tick. A target with
        ``linear_velocity`` [m/s] / ``angular_velocity`` [rad/s] (world frame) is aimed at its
        pose extrapolated to the end of the tick, which removes the one-tick lag of pure
        feedback. The returned q is finite and inside the joint range (``q`` is clipped into
        it first). If the QP has no solution or the backend fails, the (clipped) input is
        returned unchanged and :attr:`last_status` says why.
        """
        dt = self.dt if dt is None else _positive("dt", dt)
        q = self._clip(self.model.check_q(q))
        checked = check_targets_com(self.model, targets)
        fs = self._frame_set(checked)
        self._set_targets(fs, checked, lead=dt)
        return self._tick(q, fs, dt, self.gain)

    def delta_q(
        self,
        q: np.ndarray,
        targets: Sequence[Target] | Mapping[str, Target],
        dt: float | None = None,
    ) -> np.ndarray:
        """The QP's Δq at ``q`` (tangent space, [rad] and [m]) without integrating it.

        Raises:
            mink.NoSolutionFound: the backend found no solution.
        """
        dt = self.dt if dt is None else _positive("dt", dt)
        q = self.model.check_q(q)
        checked = check_targets_com(self.model, targets)
        fs = self._frame_set(checked)
        self._set_targets(fs, checked, lead=dt)
        if self.fast:
            return self._dq_fast(q, fs, dt, self.gain)
        return self._dq_stock(q, fs, dt, self.gain)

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
        """Static IK: QP ticks of ``static_dt`` from ``q0`` (default home) until tolerance.

        ``restarts`` overrides the setting for this solve (0: never leave the start's basin).

        Stops at ``max_iter`` QP steps in total (default ``self.max_iter``), restarts included.
        Returns the best iterate (lowest weighted error) with ``converged=False`` and a message
        when the tolerances are not met.
        """
        tol_pos = _positive("tol_pos", tol_pos)
        tol_rot = _positive("tol_rot", tol_rot)
        max_iter = self.max_iter if max_iter is None else max_iter
        if not isinstance(max_iter, int) or isinstance(max_iter, bool) or max_iter < 0:
            raise SolverError(f"max_iter must be an integer >= 0, got {max_iter!r}")
        max_restarts = self.restarts if restarts is None else _check_restarts(restarts)
        checked = check_targets_com(self.model, targets)
        q = self._q_home.copy() if q0 is None else self.model.check_q(q0, "q0")
        q = self._clip(q)
        rng = np.random.default_rng(self.seed)
        with Stopwatch() as sw:
            fs = self._frame_set(checked)
            self._set_targets(fs, checked, lead=0.0)
            history = [q.copy()] if record_history else None
            best_q, best_cost = q, math.inf
            posture_on = self._posture_active
            window: list[float] = []
            restarts = 0
            converged = False
            reason = ""
            it = 0
            while True:
                errors = target_errors(self.model, q, checked, self._err_data)
                cost = _weighted(errors, checked)
                if cost < best_cost:
                    best_q, best_cost = q, cost
                if within_tolerance(errors, tol_pos, tol_rot):
                    best_q, converged = q, True
                    break
                if it >= max_iter:
                    reason = f"iteration limit {max_iter} reached"
                    break
                worst = max(max(e.position, e.rotation) for e in errors.values())
                if posture_on and worst < self.polish_below:
                    posture_on = False
                    window.clear()
                window.append(cost)
                if len(window) > self.stall_window + 1:
                    del window[0]
                stalled = len(window) > self.stall_window and window[-1] > 0.99 * window[0]
                q_next = self._tick(q, fs, self.static_dt, self.gain if posture_on else 0.0)
                it += 1
                failed = self.last_status != "ok"
                if stalled or failed or np.array_equal(q_next, q):
                    window.clear()
                    if posture_on and not failed:
                        posture_on = False  # its bias may be what holds the descent back
                    elif not failed and worst <= PRECISION_FLOOR:
                        # Below mink's resolution a restart cannot do better, only elsewhere.
                        reason = (
                            f"stalled at the QP's numerical resolution (worst error "
                            f"{worst:.3g} <= {PRECISION_FLOOR:g})"
                        )
                        break
                    elif restarts < max_restarts:
                        restarts += 1
                        q_next = self._random_q(rng, q)
                        posture_on = self._posture_active
                    else:
                        reason = (
                            f"stalled ({self.last_status})"
                            if failed
                            else "stalled: no progress (targets unreachable, conflicting or "
                            "blocked by joint limits)"
                        )
                        break
                q = q_next
                if history is not None:
                    history.append(q.copy())
        errors = target_errors(self.model, best_q, checked, self._err_data)
        extra = f" after {restarts} restart(s)" if restarts else ""
        if converged:
            message = f"converged in {it} iterations{extra}"
        else:
            worst_p = max(e.position for e in errors.values())
            worst_r = max(e.rotation for e in errors.values())
            message = (
                f"not converged: {reason}{extra}; best errors {worst_p:.3g} m, {worst_r:.3g} rad"
            )
        return IKResult(
            solver=self.name,
            q=best_q.copy(),
            converged=converged,
            iterations=it,
            time_s=sw.elapsed,
            errors=errors,
            message=message,
            history=np.array(history) if history is not None else None,
        )

    def _random_q(self, rng: np.random.Generator, q: np.ndarray) -> np.ndarray:
        """A restart: limited hinge/slide joints uniform in range (with margin), others kept.

        A range narrower than twice the margin gives its midpoint.
        """
        out = q.copy()
        lo, hi = self._cfg_lo, self._cfg_hi
        mid = 0.5 * (self._lower[self._cfg_qadr] + self._upper[self._cfg_qadr])
        crossed = lo > hi
        out[self._cfg_qadr] = rng.uniform(np.where(crossed, mid, lo), np.where(crossed, mid, hi))
        for j in self.model.joints:
            if j.type == "hinge" and j.range is None:
                out[j.qpos_adr] = rng.uniform(-math.pi, math.pi)
        return out

    def __repr__(self) -> str:
        return (
            f"QPSolver(model={self.model.name!r}, backend={self.backend!r}, fast={self.fast}, "
            f"posture_cost={self.posture_cost}, static_dt={self.static_dt})"
        )


def _weighted(errors: Mapping[str, FrameError], targets: Sequence[Target]) -> float:
    """Σ (c_p · position error)² + (c_o · rotation error)², [cost]²."""
    total = 0.0
    for t in targets:
        e = errors[t.frame]
        p = t.position_cost * e.position
        o = t.effective_orientation_cost * e.rotation
        total += p * p + o * o  # x * x gives inf past float range where x ** 2 raises
    return total
