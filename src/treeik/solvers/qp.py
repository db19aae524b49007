"""QP differential IK with mink: a frame task per end-effector, any mink task and limit.

Every tick solves mink's quadratic program in the joint displacement Δq (tangent space):

    min_Δq  Σ_frames ‖C_f (J_f Δq + α e_f)‖² + ‖C_p (Δq + α (q ⊖ q_home))‖² + λ ‖Δq‖²
            + the user's mink tasks
    s.t.    ConfigurationLimit, VelocityLimit (|Δq_j| ≤ v_j dt), FreeJointVelocityLimit,
            the user's mink limits, and equality rows (the user's ``constraints`` and the
            model's MJCF equality constraints)

with ``e_f`` the body-frame pose error [v; ω] of frame ``f`` (mink's ``FrameTask``), ``C_f`` its
position [cost]/[m] and orientation [cost]/[rad] weights, ``C_p`` the posture weight and ``λ`` the
Levenberg–Marquardt damping. The next configuration is ``q ⊕ Δq``.

**Tasks and limits are mink's objects.** Frame targets (:func:`~treeik.solvers.make_target`)
are the short form of frame tasks; any other ``mink.Task`` (``RelativeFrameTask``,
``DampingTask``, ``LookAtTask``, a user's subclass, ...) goes in ``tasks=``, any ``mink.Limit``
(``CollisionAvoidanceLimit``, ...) in ``limits=``, and tasks to hold exactly (as
``mink.solve_ik``'s ``constraints``, e.g. ``DofFreezingTask``) in ``constraints=``. They enter
the same QP on every tick of :meth:`QPSolver.step` and every iteration of
:meth:`QPSolver.solve`; a task's target (``set_target``) is the user's to set.

**Equality constraints** that the MJCF declares active (joint couplings, connects, welds) are
held by default as equality rows (mink's ``EqualityConstraintTask`` in ``constraints``);
``equality_constraints=False`` ignores them. Results report the largest residual
(:attr:`IKResult.constraint_residual`) and a static solve counts as converged only with the
residual within ``tol_pos``.

Two ways of building the QP, selectable with ``fast``, give the same Δq (tested to 1e-9):

* ``fast=True`` (default) — the QP is a list of terms (:mod:`treeik.solvers.terms`) stacked
  by one loop: the hot ones (frames, posture, CoM, configuration and velocity limits) fill
  cached buffers in one pass (compiled by Numba, see ``jit``), the user's mink objects (and a
  limited ball joint's rows of mink's ``ConfigurationLimit``) enter through mink's own public
  methods, the user's own ``terms=`` beside them; daqp is called directly, warm-started from
  the previous tick's active set.
* ``fast=False`` — ``mink.solve_ik`` with the same task and limit objects: the oracle the
  tests compare the fast path with.

Static solves (:meth:`QPSolver.solve`) iterate ticks of ``static_dt`` (default 1 s), so the
velocity limits act as a trust region of ``v_max · static_dt`` per iteration (π rad, 1 m by
default) instead of making a static solve crawl at control-tick speed. The posture task, which
biases the answer toward home by about its cost squared, is switched to pure damping (gain 0)
once every error is below ``polish_below``, so the tolerances 1e-6 m / 1e-6 rad can be met; a
stalled descent (a local minimum or a joint limit in the way) restarts, up to ``restarts``
times within ``max_iter`` steps, and the best iterate is kept: the static search the POE
solvers use too (:mod:`treeik.solvers.search`: partial restarts that redraw only the joints of
the frames a stall missed, from the best stall and the last in turn; a floating base that a
full-pose target places is held there first, on the fast path). Measured against the QP's
former full random restarts (bench problems from home, 100 each): Unitree G1 96 -> 100 solved,
median 70.8 -> 11.7 ms; 60-joint 8-frame tree 36 -> 59; 36-joint 6-frame tree (30) 16 -> 24.
A restart moves only along the held constraints (``constraints=`` and the MJCF equalities): a
frozen DoF keeps its value, a joint coupling holds.

A position-only target's task aims, each tick, at the frame's current orientation, so its error
is a pure translation. An orientation-only target is a :class:`Target` with
``position_cost=0``: its position is left free and not reported.

**A tick whose QP fails** (no solution, a backend error, a non-finite step) returns its input
unchanged, so a control loop always holds a valid configuration; :attr:`QPSolver.last_status`
says why (``"ok"`` otherwise), :attr:`QPSolver.failed_ticks` counts them, and :meth:`step` logs
one warning on the ``treeik`` logger each time the status changes from ok to a failure.

**Centre of mass.** The reserved frame name ``com`` (:data:`treeik.model.COM_FRAME`) means the
robot's centre of mass: a position-only target (``make_target("com", [x, y, z])``) adds mink's
``ComTask``. mink reads the subtree of body 1, so the robot's root body must be the first body
in worldbody (:func:`treeik.model.com_body` checks it).
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import mujoco
import numpy as np

from treeik.errors import SolverError, TreeikError
from treeik.model import RobotModel, equalities, frame_pose, is_com
from treeik.model import equality_residual as _equality_residual
from treeik.rotations import matrix_to_quat, quat_to_matrix
from treeik.solvers.base import (
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    MAX_ITERATIONS,
    FrameError,
    IKResult,
    PoseTrack,
    Solver,
    Stopwatch,
    Target,
    check_targets,
    pose_errors,
    within_tolerance,
)
from treeik.solvers.policy import (
    PolicyOwner,
    RestartPolicy,
)
from treeik.solvers.qp_backends import BACKEND_OPTIONS, QPBackend
from treeik.solvers.qp_problem import Assembly, FrameSet
from treeik.solvers.qp_settings import (
    DEFAULT_HINGE_VELOCITY,
    DEFAULT_SLIDE_VELOCITY,
    QPSettings,
    _integer,
    _positive,
)
from treeik.solvers.search import Attempt, Found, Part, held_then_free
from treeik.solvers.terms import QP, Stack, Term
from treeik.solvers.terms.base import KINDS as TERM_KINDS
from treeik.solvers.terms.boxes import FreeJointRows, HeldDofs, JointBoxes
from treeik.solvers.terms.collision import CollisionRows
from treeik.solvers.terms.equality import MinkConstraint
from treeik.solvers.terms.frames import FramesTerm
from treeik.solvers.terms.mink_limit import MinkLimit
from treeik.solvers.terms.mink_task import MinkTask

if TYPE_CHECKING:
    import mink
    from mink.tasks import BaseTask

    from treeik.solvers.collision import CollisionPairs, CollisionSettings

__all__ = [
    "BACKEND_OPTIONS",
    "DEFAULT_HINGE_VELOCITY",
    "DEFAULT_SLIDE_VELOCITY",
    "QPSettings",
    "QPSolver",
]


#: [m], [rad]: a static solve that stalls with every error below this stops instead of
#: restarting. mink's matrix-to-quaternion conversion does not resolve rotations much below
#: ~1e-8 rad (a 1.4e-10 rad foot rotation reads as an exact match), so tolerances under this
#: floor may stall; a random restart would only trade the answer for a distant posture.
PRECISION_FLOOR = 1e-8
#: [rad] or [m]: a final clip that moves a coordinate by more than this counts in
#: :attr:`QPSolver.clipped_ticks` (below it is rounding: the QP keeps q + Δq in range).
CLIP_ROUNDING = 1e-9


def _mink_objects(name: str, items: object, kind_name: str, what: str) -> list[Any]:
    """A list of mink objects of class ``kind_name`` (``BaseTask``, ``Limit``, ``Task``) for
    ``tasks``, ``limits``, ``constraints``; mink is imported only when there are some."""
    if items is None or (isinstance(items, Sequence) and not isinstance(items, str) and not items):
        return []
    import mink
    from mink.tasks import BaseTask

    kind = BaseTask if kind_name == "BaseTask" else getattr(mink, kind_name)
    if isinstance(items, kind):
        items = [items]
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise SolverError(f"QP setting {name} must be a list of {what}, got {items!r}")
    out = list(items)
    for i, item in enumerate(out):
        if not isinstance(item, kind):
            raise SolverError(
                f"QP setting {name}[{i}] must be a {what} (an instance of {kind.__module__}."
                f"{kind.__qualname__}), got {type(item).__name__}"
            )
    return out


def _terms(items: object) -> list[Term]:
    """The user's own QP terms (``terms=``): instances of one of the four kinds."""
    if items is None:
        return []
    if isinstance(items, Term):
        items = [items]
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise SolverError(f"QP setting terms must be a list of QP terms, got {items!r}")
    out = list(items)
    for i, item in enumerate(out):
        if not isinstance(item, TERM_KINDS):
            raise SolverError(
                f"QP setting terms[{i}] must be an ObjectiveTerm, BoxTerm, InequalityTerm or "
                f"EqualityTerm (treeik.solvers.terms), got {type(item).__name__}"
            )
    return out


class _Kinematics:
    """What the fast path reads of a ``mink.Configuration``: an MjData that :meth:`update`
    brings to q as mink does (``mj_kinematics``, ``mj_comPos``), without importing mink."""

    def __init__(self, model: RobotModel, q: np.ndarray):
        self.model = model.mj
        self.data = mujoco.MjData(model.mj)
        self.update(q)

    def update(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()


class QPSolver(PolicyOwner, Solver):
    """Multi-frame differential IK as a QP (mink), with joint position and velocity limits.

    ``QPSolver(model, settings)`` takes a :class:`~treeik.solvers.qp_settings.QPSettings`;
    its fields may also be given as keyword arguments (``QPSolver(model, dt=0.02)``), which
    override the settings object's. The mink objects and the user's terms are per solver.

    Args:
        model: the robot.
        settings: every setting below but the mink objects and terms (default: the defaults).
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
        stall_window: iterations without a 1% drop of the weighted error that count as a stall
            (see :mod:`treeik.solvers.policy`, shared with the POE solvers).
        seed: seed of the restart configurations (solves are deterministic).
        backend_options: keyword options for the backend, overriding ``BACKEND_OPTIONS``.
        tasks: more mink tasks (``BaseTask``) in the objective, beside the frame
            targets; their targets and costs are the caller's to set between ticks.
        limits: more mink limits (``mink.Limit``), e.g. ``CollisionAvoidanceLimit``.
        constraints: mink tasks held exactly as equality rows (``mink.solve_ik``'s
            ``constraints``), e.g. ``DofFreezingTask``.
        equality_constraints: hold the model's active MJCF equality constraints (joint
            couplings, connects, welds) as equality rows (True, default) or ignore them.
        collision: keep geoms apart with mink's ``CollisionAvoidanceLimit`` on the pairs
            :mod:`treeik.solvers.collision` chooses: ``"self"``, or a
            :class:`~treeik.solvers.collision.CollisionSettings` or a mapping of its fields
            (pairs, exclude, environment, minimum_distance [m], detection_distance [m], gain).
        jit: True runs the Numba-compiled assembly (:mod:`treeik.solvers.qp_jit`); False the
            same functions as plain Python (the same Δq, 10–100 times slower); None (default)
            compiled once the process has spent a quarter second in the Python assembly, so a
            one-off solve never waits for Numba to load; the first compile after an install
            (an empty Numba cache: 15-30 s) runs in a background thread while the Python
            assembly serves the ticks, after one line on stderr.
        terms: the user's own QP terms (:mod:`treeik.solvers.terms`: subclasses of
            ``ObjectiveTerm``, ``BoxTerm``, ``InequalityTerm`` or ``EqualityTerm``), stacked
            after the others (fast path only).
    """

    name: ClassVar[str] = "qp"
    supports_com: ClassVar[bool] = True
    supports_tasks: ClassVar[bool] = True
    has_backends: ClassVar[bool] = True
    honours_equality: ClassVar[bool] = True
    default_mode: ClassVar[str] = "differential"

    #: The type of this solver's settings (names for :func:`~treeik.solvers.make_solver`).
    settings_type: ClassVar[type[QPSettings]] = QPSettings

    def __init__(
        self,
        model: RobotModel,
        settings: QPSettings | None = None,
        *,
        tasks: Sequence[BaseTask] | None = None,
        limits: Sequence[mink.Limit] | None = None,
        constraints: Sequence[mink.Task] | None = None,
        terms: Sequence[Term] | None = None,
        **overrides: Any,
    ):
        super().__init__(model)
        if settings is not None and not isinstance(settings, QPSettings):
            raise SolverError(
                f"QPSolver: settings must be a QPSettings, got {type(settings).__name__} (or "
                "pass the settings as keyword arguments)"
            )
        base = QPSettings() if settings is None else settings
        s = base.replace(**overrides) if overrides else base
        #: Every setting in force (checked, frozen).
        self.settings = s
        self.jit, self.backend, fast = s.jit, s.backend, s.fast
        self.dt, self.static_dt = s.dt, s.static_dt
        self.posture_cost, self.damping, self.lm_damping = s.posture_cost, s.damping, s.lm_damping
        self.gain, self.limit_gain = s.gain, s.limit_gain
        self.min_distance_from_limits = s.min_distance_from_limits
        self.polish_below, self.max_iter = s.polish_below, s.max_iter
        #: When a static solve gives up on its basin (the one policy every solver uses).
        self.policy = RestartPolicy(restarts=s.restarts, stall_window=s.stall_window, seed=s.seed)
        self._backend = QPBackend(self.backend, dict(s.backend_options or {}), jit=self.jit)
        self.backend_options = self._backend.options
        self.user_tasks = _mink_objects("tasks", tasks, "BaseTask", "mink task")
        self.user_limits = _mink_objects("limits", limits, "Limit", "mink limit")
        self.user_constraints = _mink_objects("constraints", constraints, "Task", "mink task")
        self.user_terms = _terms(terms)
        if self.user_terms and not fast:
            raise SolverError(
                "QP setting terms needs fast=True: stock mink.solve_ik takes mink tasks and "
                "limits only"
            )

        mj = model.mj
        self._q_home = model.home_q()
        self._q_posture = self._posture_target(s.posture)
        self.velocity = self._joint_velocities(
            s.velocity_limits, s.hinge_velocity, s.slide_velocity
        )
        free = [j for j in model.joints if j.type == "free"]
        self.free_linear_velocity = s.free_linear_velocity
        self.free_angular_velocity = s.free_angular_velocity

        self.posture_joint_costs = self._posture_joint_costs(s.posture_joint_costs)
        post_cost = np.full(model.nv, self.posture_cost)
        for name, cost in self.posture_joint_costs.items():
            j = model.joint(name)
            post_cost[j.dof_adr : j.dof_adr + (3 if j.type == "ball" else 1)] = cost
        self._post_cost = post_cost
        self._posture_task: mink.PostureTask | None = None
        self.equalities = (
            [e for e in equalities(model) if e.active] if s.equality_constraints else []
        )
        self._eq_ids = [e.id for e in self.equalities]
        held = list(self.user_constraints)
        if self._eq_ids:
            import mink

            held.append(mink.EqualityConstraintTask(mj, cost=1.0, equalities=self._eq_ids))
        self.constraints = held
        #: The geom pairs the collision limit watches (None without ``collision``).
        self.collision_pairs: CollisionPairs | None = None
        #: The collision setting in force (None without ``collision``).
        self.collision: CollisionSettings | None = None
        self._guard: StepGuard | None = None
        self._collision_limit: Any = None
        #: Ticks whose step :class:`~treeik.solvers.collision.StepGuard` shortened.
        self.guarded_ticks = 0
        if s.collision is not None:
            from treeik.solvers.collision import StepGuard, collision_limit

            self.collision = s.collision
            limit, self.collision_pairs = collision_limit(model, self.collision, self._q_home)
            self.user_limits.append(limit)
            self._collision_limit = limit
            self._guard = StepGuard(model, limit)
        self.fast = fast
        #: DoFs of the limited ball joints, whose limit is mink's ConfigurationLimit's rows.
        balls = [j.dof_adr for j in model.joints if j.type == "ball" and j.range is not None]
        self._ball_dofs = np.array([a + k for a in balls for k in range(3)], dtype=np.int64)
        self._extras = bool(
            self.user_tasks
            or self.user_limits
            or self.constraints
            or self.user_terms
            or self._ball_dofs.size
        )
        # mink itself (and qpsolvers, SciPy with it) is imported only when something needs
        # it: the stock path, or mink objects in the QP. The fast path reads a bare MjData.
        if self._extras or not self.fast:
            import mink

            self.configuration: Any = mink.Configuration(mj, self._q_home)
        else:
            self.configuration = _Kinematics(model, self._q_home)
        self._free = free
        self._limits: list[Any] | None = None
        self._lower, self._upper = model.lower_upper()
        self._err_data = mujoco.MjData(mj)  # convergence checks
        self._assembly = self._new_assembly(free)
        self.last_status = "not run"
        self.last_dq: np.ndarray | None = None
        #: Ticks whose QP failed (their input was returned unchanged).
        self.failed_ticks = 0
        #: Ticks whose result the final clip into the joint range moved by more than
        #: :data:`CLIP_ROUNDING` (the QP's own bounds should make it 0).
        self.clipped_ticks = 0
        self._quiet = False  # static solves report failures in their result, not the log
        self._over = np.zeros(model.nq)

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
            out[name] = val  # checked by QPSettings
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
                overrides[name] = val  # checked by QPSettings
        elif setting is not None:
            uniform = float(setting)
        out: dict[str, np.ndarray] = {}
        for j in self.model.joints:
            if j.type == "free":
                continue
            default = uniform if uniform is not None else (slide if j.type == "slide" else hinge)
            width = 3 if j.type == "ball" else 1
            out[j.name] = np.full(width, overrides.get(j.name, default))
        return out

    @property
    def posture_task(self) -> mink.PostureTask:
        """The posture task as mink's object (built on first use: the fast path needs none)."""
        if self._posture_task is None:
            import mink

            task = mink.PostureTask(self.model.mj, cost=self._post_cost, gain=self.gain)
            task.set_target(self._q_posture)
            self._posture_task = task
        return self._posture_task

    @property
    def limits(self) -> list[mink.Limit]:
        """Every limit as mink objects: configuration, velocity, floating base, the user's
        (built on first use, for the stock path)."""
        if self._limits is None:
            self._limits = self._mink_limits(self._free) + self.user_limits
        return self._limits

    def _mink_limits(self, free: list) -> list[mink.Limit]:
        """The configuration, velocity and floating-base limits as mink objects."""
        import mink

        mj = self.model.mj
        limits: list[mink.Limit] = [
            mink.ConfigurationLimit(
                mj, gain=self.limit_gain, min_distance_from_limits=self.min_distance_from_limits
            )
        ]
        if self.velocity:
            # Keyed by joint id: MuJoCo's model.joint() takes ids too, and unnamed joints
            # (treeik calls them joint<id>) have no name mink could look up.
            by_id = {self.model.joint(name).id: v for name, v in self.velocity.items()}
            limits.append(mink.VelocityLimit(mj, by_id))  # type: ignore[arg-type]
        for j in free:
            limits.append(
                mink.FreeJointVelocityLimit(
                    mj,
                    max_linear_velocity=self.free_linear_velocity,
                    max_angular_velocity=self.free_angular_velocity,
                    joint_name=j.name if len(free) > 1 else None,
                )
            )
        return limits

    def _new_assembly(self, free: list) -> Assembly:
        """The batched QP terms of these settings (see :mod:`treeik.solvers.qp_problem`)."""
        model, mj = self.model, self.model.mj
        limited = [j for j in model.joints if j.type in ("hinge", "slide") and j.range]
        self._cfg_qadr = np.array([j.qpos_adr for j in limited], dtype=int)
        m = self.min_distance_from_limits
        self._cfg_lo = self._lower[self._cfg_qadr] + m
        self._cfg_hi = self._upper[self._cfg_qadr] - m
        dof_velocity = np.zeros(model.nv)
        for name, lim in self.velocity.items():
            j = model.joint(name)
            dof_velocity[j.dof_adr : j.dof_adr + lim.size] = lim
        free_joints = [(int(mj.jnt_bodyid[j.id]), j.dof_adr) for j in free]
        for _, adr in free_joints:  # angular DoFs of a free joint are boxes
            dof_velocity[adr + 3 : adr + 6] = self.free_angular_velocity
        self._dof_velocity = dof_velocity  # the boxes a split tick's whole motion must keep
        self._free_dofs = free_joints
        frames = FramesTerm(
            model,
            self.gain,
            self.lm_damping,
            self.damping,
            self._post_cost,
            self._q_posture,
            [adr for _, adr in free_joints],
            jit=self.jit,
        )
        cfg_dofs = np.array([j.dof_adr for j in limited], dtype=int)
        dof_qadr = np.full(model.nv, -1, dtype=np.int64)  # qpos address of a limited DoF
        dof_qadr[cfg_dofs] = self._cfg_qadr
        lower, upper = np.full(model.nv, -np.inf), np.full(model.nv, np.inf)
        lower[cfg_dofs], upper[cfg_dofs] = self._cfg_lo, self._cfg_hi
        self._held_dofs = HeldDofs()  # a static descent's placed floating base
        terms: list[Term] = [
            frames,
            JointBoxes(dof_velocity, dof_qadr, lower, upper, self.limit_gain, jit=self.jit),
            self._held_dofs,
            FreeJointRows(model.nv, free_joints, self.free_linear_velocity),
        ]
        if self._ball_dofs.size:  # the ball rows of mink's ConfigurationLimit (boxes: the rest)
            import mink

            ball = mink.ConfigurationLimit(
                mj, gain=self.limit_gain, min_distance_from_limits=self.min_distance_from_limits
            )
            terms.append(MinkLimit(ball, within=self._ball_dofs))
        terms += [MinkTask(task) for task in self.user_tasks]
        terms += [
            CollisionRows(limit) if limit is self._collision_limit else MinkLimit(limit)
            for limit in self.user_limits
        ]
        terms += [MinkConstraint(task) for task in self.constraints]
        terms += self.user_terms
        #: Every term of the QP, in the stack's order (the fast path's).
        self.terms = terms
        return Assembly(model, self.configuration, Stack(model.nv, terms), frames, not self.fast)

    # ------------------------------------------------------------------ one QP
    def _dq(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """The QP's Δq at ``q``. Raises mink.NoSolutionFound (or a backend's error)."""
        if self.fast:
            return self._backend.solve(self._assembly.build(q, fs, dt, post_gain))
        import mink
        from qpsolvers.warnings import SparseConversionWarning

        cfg = self.configuration
        cfg.update(q)
        self.posture_task.gain = post_gain
        tasks = self._assembly.stock_tasks(fs, self.posture_task, self.user_tasks)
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
                constraints=self.constraints or None,
                **self.backend_options,
            )
        return v * dt

    def _tick(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> np.ndarray:
        """``q ⊕ Δq`` (inside the joint range); ``q`` itself if the QP fails."""
        try:
            if fs.far or self._extras:
                with np.errstate(all="ignore"):  # an overflow shows as a non-finite step
                    dq = self._dq(q, fs, dt, post_gain)
            else:
                dq = self._dq(q, fs, dt, post_gain)
            status = "ok" if math.isfinite(float(dq.sum())) else "non-finite step"
        except Exception as exc:  # a backend crash must not corrupt the configuration
            mink = sys.modules.get("mink")  # a mink exception means mink is imported
            if mink is not None and isinstance(exc, mink.NoSolutionFound):
                status = f"no solution: {exc}"
            else:
                status = f"backend {self.backend} failed: {type(exc).__name__}: {exc}"
        if status != "ok":
            if status == "non-finite step":
                status = f"backend {self.backend} returned a non-finite step"
            if not self._quiet and self.last_status in ("ok", "not run"):
                import logging  # here: a failed tick is rare, logging's import is not free

                logging.getLogger("treeik").warning(
                    "QP tick failed (input returned unchanged): %s", status
                )
            self.last_status = status
            self.last_dq = None
            self.failed_ticks += 1
            return q.copy()
        if self._guard is not None:
            q_next, dq = self._guarded(q, dq, fs, dt, post_gain)
        else:
            q_next = q.copy()
            mujoco.mj_integratePos(self.model.mj, q_next, dq, 1.0)
        self.last_status = "ok"
        self.last_dq = dq
        # Last guard against a backend's feasibility tolerance (~1e-9); counted, since the
        # QP's bounds alone should keep q ⊕ Δq in range.
        over = np.maximum(q_next - self._upper, self._lower - q_next, out=self._over)
        if over.max() > 0.0:
            if over.max() > CLIP_ROUNDING:
                self.clipped_ticks += 1
            self._clip(q_next)
        return q_next

    def _guarded(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        fs: FrameSet,
        dt: float,
        post_gain: float,
        splits: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q ⊕ Δq, Δq)`` where no collision pair ends too close: a violating tick is split
        into two half ticks, each its own QP (``splits`` more times), then shortened (see
        :class:`~treeik.solvers.collision.StepGuard`). The Δq returned is the whole motion."""
        guard = self._guard
        assert guard is not None
        start = self.configuration.data  # the kinematics at q, from the QP's assembly
        q_next, worst = guard.overshoot(q, dq, start)
        if worst == 0.0:
            return q_next, dq
        whole = splits is None  # the whole tick (not one of its halves)
        if whole:
            from treeik.solvers.collision import GUARD_SPLITS

            splits = GUARD_SPLITS
            self.guarded_ticks += 1
        if splits == 0:
            return guard.shorten(q, dq, start)
        q_mid = q
        for _ in range(2):
            try:
                with np.errstate(all="ignore"):
                    dq_half = self._dq(q_mid, fs, 0.5 * dt, post_gain)
            except Exception:  # a sub-step's QP failed: keep what the halves reached
                break
            if not math.isfinite(float(dq_half.sum())):
                break
            q_mid, _ = self._guarded(q_mid, dq_half, fs, 0.5 * dt, post_gain, splits - 1)
        total = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(self.model.mj, total, 1.0, q, q_mid)
        if whole:
            return self._within_speed(q, q_mid, total, dt)
        return q_mid, total

    def _within_speed(
        self, q: np.ndarray, q_end: np.ndarray, total: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(q_end, total)``, or ``q ⊕ α·total`` with the largest α ≤ 1 inside the tick's
        velocity limits. Each sub-step of a split tick keeps its own share of them, but a
        floating base's limits are in its own frame, which turns between sub-steps: the
        sub-steps' rotations and body-frame translations do not add up to the whole tick's
        (measured: 7 % over the angular limit). Hinge and slide sub-steps add up exactly."""
        box = self._dof_velocity * dt
        limited = box > 0.0
        over = np.abs(total[limited]) / box[limited]
        ratio = float(over.max(initial=0.0))
        mj = self.model.mj
        data = self._err_data
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        for body, adr in self._free_dofs:  # linear: a box in the base frame at the tick's start
            lin = data.xmat[body].reshape(3, 3).T @ total[adr : adr + 3]
            ratio = max(ratio, float(np.abs(lin).max()) / (self.free_linear_velocity * dt))
        if ratio <= 1.0 + 1e-9:
            return q_end, total
        step = total / ratio
        assert self._guard is not None
        self.configuration.update(q)  # the guard measures from the tick's start
        self._guard.limit.compute_qp_inequalities(self.configuration, dt)
        q_next, worst = self._guard.overshoot(q, step, self.configuration.data)
        if worst > 0.0:
            return self._guard.shorten(q, step, self.configuration.data)
        return q_next, step

    def _clip(self, q: np.ndarray) -> np.ndarray:
        """``q`` clipped into the joint range, in place."""
        np.maximum(q, self._lower, out=q)
        return np.minimum(q, self._upper, out=q)

    def _prepare(
        self, targets: Sequence[Target] | Mapping[str, Target], lead: float
    ) -> tuple[list[Target], FrameSet]:
        # With the user's tasks, an empty target set is allowed: they alone drive the tick.
        checked = check_targets(self.model, targets, com=True, allow_empty=bool(self.user_tasks))
        fs = self._assembly.frame_set(checked)
        self._assembly.aim(fs, checked, lead=lead, stock=not self.fast)
        return checked, fs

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
        feedback. With ``tasks=`` set, ``targets`` may be empty. The returned q is finite and
        inside the joint range (``q`` is clipped into it first). If the QP fails, the
        (clipped) input is returned unchanged, :attr:`last_status` says why,
        :attr:`failed_ticks` counts it and a warning is logged when the status turns bad.
        """
        dt = self.dt if dt is None else _positive("dt", dt)
        q = self._clip(self.model.check_q(q))
        _, fs = self._prepare(targets, lead=dt)
        return self._tick(q, fs, dt, self.gain)

    def follow(
        self,
        track: PoseTrack,
        q0: np.ndarray,
        dt: float | None = None,
        *,
        ticks_per_pose: int = 1,
        out: np.ndarray | None = None,
        progress: Callable[[int], object] | None = None,
    ) -> np.ndarray:
        """Control ticks along a checked track (:func:`~treeik.solvers.base.pose_track`).

        For each of the track's ``T`` rows, ``ticks_per_pose`` ticks of ``dt`` [s] (default
        ``self.dt``) toward that row's targets from the last tick's q: the same ticks as
        :meth:`step` with the same targets as :class:`Target` objects, without building or
        checking them per tick. Returns (or fills ``out``) the ``(T, nq)`` configurations, the
        last of each row's ticks. ``progress(k)`` is called after every 64 rows with ``k`` = 64.
        """
        dt = self.dt if dt is None else _positive("dt", dt)
        ticks = _integer("ticks_per_pose", ticks_per_pose, 1)
        if not isinstance(track, PoseTrack):
            raise SolverError(f"follow needs a PoseTrack (pose_track), got {type(track).__name__}")
        # The track's frames checked on this model (pose_track may have seen another).
        columns = check_targets(self.model, [Target(f, np.eye(4), True) for f in track.frames])
        T = len(track)
        qpos = np.empty((T, self.model.nq)) if out is None else out
        if qpos.shape != (T, self.model.nq):
            raise SolverError(f"follow: out must be ({T}, {self.model.nq}), got {qpos.shape}")
        q = self._clip(self.model.check_q(q0, "q0"))
        fs = self._assembly.frame_set(columns)
        set_poses, tick, gain = self._assembly.set_poses, self._tick, self.gain
        poses, pc, oc = track.wxyz_xyz, track.position_cost, track.orientation_cost
        position_only = oc == 0.0
        for t in range(T):
            set_poses(fs, poses[t], pc[t], oc[t], position_only[t])
            for _ in range(ticks):
                q = tick(q, fs, dt, gain)
            qpos[t] = q
            if progress is not None and t % 64 == 63:
                progress(64)
        return qpos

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
        _, fs = self._prepare(targets, lead=dt)
        return self._dq(q, fs, dt, self.gain)

    def build_qp(
        self,
        q: np.ndarray,
        targets: Sequence[Target] | Mapping[str, Target],
        dt: float | None = None,
    ) -> QP:
        """The QP of a tick at ``q`` as the backend gets it: every term of :attr:`terms`
        stacked (fast path). Its arrays are the solver's buffers: valid until the next tick."""
        if not self.fast:
            raise SolverError("build_qp needs fast=True: the stock path is mink.solve_ik's own")
        dt = self.dt if dt is None else _positive("dt", dt)
        q = self.model.check_q(q)
        _, fs = self._prepare(targets, lead=dt)
        return self._assembly.build(q, fs, dt, self.gain)

    def constraint_residual(self, q: np.ndarray) -> float | None:
        """Largest |residual| of the held MJCF equality constraints at ``q`` (None if none)."""
        if not self._eq_ids:
            return None
        self._err_data.qpos[:] = q
        return _equality_residual(self.model, self._err_data, self._eq_ids)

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
        when the tolerances are not met. The user's tasks shape the path and the answer; the
        frame targets (and the equality residual, within ``tol_pos``) decide convergence.
        """
        tol_pos = _positive("tol_pos", tol_pos)
        tol_rot = _positive("tol_rot", tol_rot)
        if max_iter is not None:
            max_iter = _integer("max_iter", max_iter, 0, MAX_ITERATIONS)
        max_iter = self.max_iter if max_iter is None else max_iter
        max_restarts = self.restarts if restarts is None else _integer("restarts", restarts, 0)
        checked = check_targets(self.model, targets, com=True)
        q = self._q_home.copy() if q0 is None else self.model.check_q(q0, "q0")
        self._quiet = True
        try:
            with Stopwatch() as sw:
                fs = self._assembly.frame_set(checked)
                self._assembly.aim(fs, checked, lead=0.0, stock=not self.fast)
                budget = _Budget(max_iter, record_history)
                found = self._search(
                    self._clip(q), checked, fs, (tol_pos, tol_rot), budget, max_restarts
                )
        finally:
            self._quiet = False
        return self._result(found, checked, budget, sw.elapsed)

    def _search(
        self,
        q: np.ndarray,
        targets: list[Target],
        fs: FrameSet,
        tols: tuple[float, float],
        budget: _Budget,
        restarts: int,
    ) -> Found:
        """The shared static search (:func:`~treeik.solvers.search.held_then_free`) around
        this solver's descent, with a floating base that a full-pose target places held first
        (fast path only: the stock one has no held DoFs)."""
        whole = _QPDescent(self, targets, fs, tols, budget)
        held = _place_bases(self, targets, q) if restarts and self.fast else None
        parts = None
        if held is not None:
            q, dofs = held
            parts = [
                Part(np.arange(self.model.nq), _QPDescent(self, targets, fs, tols, budget, dofs))
            ]
        history: list[np.ndarray] | None = [] if budget.record_history else None
        return held_then_free(whole, q, parts, whole.evaluate, restarts, self.policy, history)

    def _result(
        self, found: Found, targets: list[Target], budget: _Budget, elapsed: float
    ) -> IKResult:
        best = found.best
        errors = pose_errors(self.model, best.x, targets, self._err_data)
        residual = self.constraint_residual(best.x)
        n = found.restarts
        extra = f" after {n} restart{'s' if n != 1 else ''}" if n else ""
        if best.converged:
            message = f"converged in {found.iterations} iterations{extra}"
        else:
            worst_p = max((e.position for e in errors.values()), default=0.0)
            worst_r = max((e.rotation for e in errors.values()), default=0.0)
            message = (
                f"not converged: {budget.reason}{extra}; best errors {worst_p:.3g} m, "
                f"{worst_r:.3g} rad"
            )
            if residual is not None:
                message += f", constraint residual {residual:.3g}"
        history = found.history
        return IKResult(
            solver=self.name,
            q=best.x.copy(),
            converged=best.converged,
            iterations=found.iterations,
            time_s=elapsed,
            errors=errors,
            message=message,
            history=np.array(history) if history is not None else None,
            constraint_residual=residual,
            restarts=n,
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
        if self.constraints:
            out = self._along_constraints(q, out)
        return out

    def _along_constraints(self, q: np.ndarray, drawn: np.ndarray) -> np.ndarray:
        """``q`` moved toward ``drawn`` only along the held constraints (the user's and the
        MJCF equalities): the step projected onto the null space of their Jacobians at ``q``.

        A frozen DoF (``DofFreezingTask``, whose error is always 0) thus keeps its value
        exactly and a linear coupling stays satisfied; a nonlinear constraint is left with
        a second-order residual, which the next tick's equality rows correct.
        """
        mj, cfg = self.model.mj, self.configuration
        step = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(mj, step, 1.0, q, drawn)
        cfg.update(q)
        A = np.vstack([np.atleast_2d(task.compute_jacobian(cfg)) for task in self.constraints])
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        rows = vt[sv > sv.max(initial=0.0) * max(A.shape) * np.finfo(float).eps]
        step -= rows.T @ (rows @ step)
        out = q.copy()
        mujoco.mj_integratePos(mj, out, step, 1.0)
        return self._clip(out)

    def __repr__(self) -> str:
        return (
            f"QPSolver(model={self.model.name!r}, backend={self.backend!r}, fast={self.fast}, "
            f"posture_cost={self.posture_cost}, static_dt={self.static_dt})"
        )


class _Budget:
    """What the descents of one static solve share: the QP's tick budget, why the last
    descent stopped and whether to record iterates."""

    def __init__(self, max_iter: int, record_history: bool):
        self.max_iter, self.spent = max_iter, 0
        self.reason = ""
        self.record_history = record_history


class _QPDescent:
    """One static descent of the QP for the shared search (:mod:`treeik.solvers.search`): ticks
    of ``static_dt`` from a start until every target holds, the descent stalls (or a tick
    fails), or the solve's tick budget is spent; ``held`` DoFs (a placed floating base) do not
    move. Coordinates are qpos."""

    def __init__(
        self,
        solver: QPSolver,
        targets: list[Target],
        fs: FrameSet,
        tols: tuple[float, float],
        budget: _Budget,
        held: np.ndarray | None = None,
    ):
        self.solver, self.targets, self.fs = solver, targets, fs
        self.tol_pos, self.tol_rot = tols
        self.budget, self.held = budget, held
        self.chained = _chained(solver.model, targets)
        self.moves = self.chained.any(axis=0)

    def _errors(self, q: np.ndarray) -> dict[str, FrameError]:
        return pose_errors(self.solver.model, q, self.targets, self.solver._err_data)

    def _holds(self, errors: Mapping[str, FrameError], q: np.ndarray) -> bool:
        if not within_tolerance(errors, self.tol_pos, self.tol_rot):
            return False
        residual = self.solver.constraint_residual(q)
        return residual is None or residual <= self.tol_pos

    def evaluate(self, q: np.ndarray) -> Attempt:
        """A descent of no tick: ``q`` judged as it is."""
        errors = self._errors(q)
        cost = _weighted(errors, self.targets)
        ok = self._holds(errors, q)
        return Attempt(q, cost, _errs(errors, self.targets), 0, ok, True)

    def descend(self, x0: np.ndarray) -> Attempt:
        s, budget = self.solver, self.budget
        s._held_dofs.dofs = self.held
        try:
            return self._descend(x0, s, budget)
        finally:
            s._held_dofs.dofs = None

    def _descend(self, q: np.ndarray, s: QPSolver, budget: _Budget) -> Attempt:
        history = [q.copy()] if budget.record_history else None
        posture_on = s._assembly.posture_active
        stall = s.policy.detector()
        best: tuple[np.ndarray, float, dict[str, FrameError]] | None = None
        ticks = 0
        while True:
            errors = self._errors(q)
            cost = _weighted(errors, self.targets)
            if best is None or cost < best[1]:  # the first even at an infinite cost
                best = (q, cost, errors)
            if self._holds(errors, q):
                return Attempt(q, cost, _errs(errors, self.targets), ticks, True, True, history)
            if budget.spent >= budget.max_iter:
                budget.reason = f"iteration limit {budget.max_iter} reached"
                return self._stop(best, ticks, True, history)
            worst = max((max(e.position, e.rotation) for e in errors.values()), default=0.0)
            if posture_on and worst < s.polish_below:
                posture_on = False
                stall.reset()
            stalled = stall.update(cost)
            q_next = s._tick(q, self.fs, s.static_dt, s.gain if posture_on else 0.0)
            ticks += 1
            budget.spent += 1
            failed = s.last_status != "ok"
            if stalled or failed or np.array_equal(q_next, q):
                stall.reset()
                if posture_on and not failed:
                    posture_on = False  # its bias may be what holds the descent back
                elif not failed and worst <= PRECISION_FLOOR:
                    # Below mink's resolution a restart cannot do better, only elsewhere.
                    budget.reason = (
                        f"stalled at the QP's numerical resolution (worst error {worst:.3g} "
                        f"<= {PRECISION_FLOOR:g})"
                    )
                    return self._stop(best, ticks, True, history)
                else:
                    budget.reason = (
                        f"stalled ({s.last_status})"
                        if failed
                        else f"{s.policy.stall_message()} (targets unreachable, conflicting "
                        "or blocked by joint limits)"
                    )
                    return self._stop(best, ticks, False, history)
            q = q_next
            if history is not None:
                history.append(q.copy())

    def _stop(
        self,
        best: tuple[np.ndarray, float, dict[str, FrameError]] | None,
        ticks: int,
        ended: bool,
        history: list[np.ndarray] | None,
    ) -> Attempt:
        """The descent's best iterate as its outcome."""
        assert best is not None
        q, cost, errors = best
        return Attempt(q, cost, _errs(errors, self.targets), ticks, False, ended, history)

    def draw(self, rng: np.random.Generator, around: np.ndarray) -> np.ndarray:
        return self.solver._random_q(rng, around)

    def settle(self, stalled: np.ndarray, x: np.ndarray) -> np.ndarray:
        # A restart moves only along the held constraints: from the stall toward the draw.
        return self.solver._along_constraints(stalled, x) if self.solver.constraints else x


def _errs(errors: Mapping[str, FrameError], targets: Sequence[Target]) -> np.ndarray:
    """Per target: position [m], rotation [rad] (the search's ``Attempt.errs``)."""
    return np.array([[errors[t.frame].position, errors[t.frame].rotation] for t in targets])


def _body_of(model: RobotModel, spec: str) -> int:
    """The body that carries frame ``spec``."""
    frame, mj = model.frame(spec), model.mj
    if frame.kind == "site":
        return int(mj.site_bodyid[frame.id])
    if frame.kind == "geom":
        return int(mj.geom_bodyid[frame.id])
    return frame.id


def _chained(model: RobotModel, targets: Sequence[Target]) -> np.ndarray:
    """(targets, nq) bool: target g's frame moves with qpos coordinate i (every joint on its
    body's path to the world; every joint for the centre of mass)."""
    mj = model.mj
    widths = {"free": 7, "ball": 4}
    out = np.zeros((len(targets), model.nq), dtype=bool)
    for g, t in enumerate(targets):
        if is_com(t.frame):
            out[g] = True
            continue
        b = _body_of(model, t.frame)
        while b > 0:
            for j in range(mj.body_jntadr[b], mj.body_jntadr[b] + mj.body_jntnum[b]):
                info = model.joints[j]
                out[g, info.qpos_adr : info.qpos_adr + widths.get(info.type, 1)] = True
            b = int(mj.body_parentid[b])
    return out


def _place_bases(
    solver: QPSolver, targets: Sequence[Target], q: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """``q`` with every floating base that carries a full-pose target (no joint between) put
    where the target puts it, and those bases' DoF indices; None when no target fixes one."""
    model, mj, data = solver.model, solver.model.mj, solver._err_data
    q = q.copy()
    dofs: list[int] = []
    for j in solver._free:
        base = int(mj.jnt_bodyid[j.id])
        for t in targets:
            if t.position_only or t.position_cost == 0.0 or t.orientation_cost == 0.0:
                continue
            if is_com(t.frame):
                continue
            b = _body_of(model, t.frame)
            while b != base and b > 0 and mj.body_jntnum[b] == 0:
                b = int(mj.body_parentid[b])
            if b != base:
                continue
            data.qpos[:] = q
            mujoco.mj_kinematics(mj, data)
            T_world_base = np.eye(4)
            T_world_base[:3, :3] = quat_to_matrix(q[j.qpos_adr + 3 : j.qpos_adr + 7])
            T_world_base[:3, 3] = q[j.qpos_adr : j.qpos_adr + 3]
            T_frame_base = np.linalg.solve(frame_pose(data, model.frame(t.frame)), T_world_base)
            placed = t.T_world_target @ T_frame_base
            q[j.qpos_adr : j.qpos_adr + 3] = placed[:3, 3]
            q[j.qpos_adr + 3 : j.qpos_adr + 7] = matrix_to_quat(placed[:3, :3])
            dofs += range(j.dof_adr, j.dof_adr + 6)
            break
    return (q, np.array(dofs, dtype=np.int64)) if dofs else None


def _weighted(errors: Mapping[str, FrameError], targets: Sequence[Target]) -> float:
    """Σ (c_p · position error)² + (c_o · rotation error)², [cost]²."""
    total = 0.0
    for t in targets:
        e = errors[t.frame]
        p = t.position_cost * e.position
        o = t.effective_orientation_cost * e.rotation
        total += p * p + o * o  # x * x gives inf past float range where x ** 2 raises
    return total
