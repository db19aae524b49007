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
full-pose target places is held there first, on the fast path; not the POE solvers' two
levels on a tree, which cost the QP more ticks than they save, see
:meth:`~treeik.solvers.qp_static.QPStatic._search`). Measured against the QP's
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
one warning on the ``treeik`` logger each time the status changes from ok to a failure. Only
what the backend and the numerics raise fail a tick (:mod:`~treeik.solvers.qp_tick`): a bug in
a term propagates.

**Centre of mass.** The reserved frame name ``com`` (:data:`treeik.model.COM_FRAME`) means the
robot's centre of mass: a position-only target (``make_target("com", [x, y, z])``) adds mink's
``ComTask``. mink reads the subtree of body 1, so the robot's root body must be the first body
in worldbody (:func:`treeik.model.com_body` checks it).

The solver is written in four modules: this one (settings in, the public API),
:mod:`~treeik.solvers.qp_build` (settings → terms), :mod:`~treeik.solvers.qp_tick` (one tick,
its collision guard and clip) and :mod:`~treeik.solvers.qp_static` (the static descent).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import mujoco
import numpy as np

from treeik.errors import SolverError
from treeik.model import RobotModel, equalities
from treeik.solvers.base import (
    DEFAULT_TOL_POS,
    DEFAULT_TOL_ROT,
    MAX_ITERATIONS,
    IKResult,
    PoseTrack,
    Solver,
    Stopwatch,
    Target,
    check_targets,
)
from treeik.solvers.policy import (
    PolicyOwner,
    RestartPolicy,
)
from treeik.solvers.qp_backends import BACKEND_OPTIONS, QPBackend
from treeik.solvers.qp_build import Kinematics, QPBuild, checked_terms, mink_objects
from treeik.solvers.qp_settings import (
    DEFAULT_HINGE_VELOCITY,
    DEFAULT_SLIDE_VELOCITY,
    QPSettings,
    check_integer,
    check_positive,
)
from treeik.solvers.qp_static import PRECISION_FLOOR, Budget, QPStatic
from treeik.solvers.qp_tick import CLIP_ROUNDING, QPTick
from treeik.solvers.reach import ReachBound
from treeik.solvers.terms import QP, Term
from treeik.tomlio import MAX_MAGNITUDE

if TYPE_CHECKING:
    import mink
    from mink.tasks import BaseTask

    from treeik.solvers.collision import CollisionPairs, CollisionSettings

__all__ = [
    "BACKEND_OPTIONS",
    "CLIP_ROUNDING",
    "DEFAULT_HINGE_VELOCITY",
    "DEFAULT_SLIDE_VELOCITY",
    "PRECISION_FLOOR",
    "QPSettings",
    "QPSolver",
]


class QPSolver(QPBuild, QPTick, QPStatic, PolicyOwner, Solver):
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
            With ``posture_cost=0`` it alone holds the directions no task sees: at 1e-12 the
            minimiser is numerically not unique (treeik's two paths agree, stock mink's Δq was
            2.3e-2 rad off on the bundled humanoid); 1e-6 brought all within 2e-10 (both
            humanoids, bench tick problems).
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
        max_iter: default step limit of :meth:`solve`, restarts included (10,000: room for
            the ``restarts``, which then bound a solve as they bound the POE solvers').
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
            (pairs, exclude, environment, minimum_distance [m], detection_distance [m], gain,
            closer).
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
        self.user_tasks = mink_objects("tasks", tasks, "BaseTask", "mink task")
        self.user_limits = mink_objects("limits", limits, "Limit", "mink limit")
        self.user_constraints = mink_objects("constraints", constraints, "Task", "mink task")
        self.user_terms = checked_terms(terms)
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
            limit.jit = self.jit  # its compiled loops follow the assembly's setting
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
            self.configuration = Kinematics(model, self._q_home)
        self._free = free
        self._limits: list[Any] | None = None
        self._lower, self._upper = model.lower_upper()
        self._err_data = mujoco.MjData(mj)  # convergence checks
        self._reach = ReachBound(model)  # targets no restart can reach
        self._assembly = self._new_assembly(free)
        self._build, self._solve_qp = self._paths()  # the one build and solve of every tick
        self.last_status = "not run"
        self.last_dq: np.ndarray | None = None
        #: Ticks whose QP failed (their input was returned unchanged).
        self.failed_ticks = 0
        #: Ticks whose result the final clip into the joint range moved by more than
        #: :data:`CLIP_ROUNDING` (the QP's own bounds should make it 0).
        self.clipped_ticks = 0
        self._quiet = False  # static solves report failures in their result, not the log
        self._over, self._spare = np.zeros(model.nq), np.zeros(model.nq)  # the final check's
        # Its range: an unlimited coordinate's bound is the largest float, not inf, so that a
        # non-finite q ⊕ Δq shows without inf - inf (NumPy's "invalid value" warning).
        big = np.finfo(float).max
        self._check_lower = np.maximum(self._lower, -big)
        self._check_upper = np.minimum(self._upper, big)
        #: Notes callers keep on this solver's past runs (a retarget's first frame that did not
        #: come to rest, :mod:`treeik.retarget.first_frame`); :meth:`reset` clears them.
        self.marks: set[str] = set()
        self._without: QPSolver | None = None  # :meth:`without_collision`'s companion

    def reset(self) -> None:
        """Put the solver back as it was built, so that what ran on it before changes nothing
        after: a clip on a reset solver gives a new solver's numbers, bit for bit
        (tests/test_solver_reset.py), without its construction (the collision pairs' choice,
        the assembly, mink's objects: ~4 ms on a humanoid).

        Goes: the counters (failed, clipped, guarded ticks) and the last status and Δq, the
        backend's warm starts, the collision limit's measured and kept distances
        (:meth:`~treeik.solvers.collision_limit.WatchedLimit.reset`), what a term remembers
        (:meth:`~treeik.solvers.terms.base.Term.reset`), the frame sets of earlier targets,
        the configuration's and the convergence check's MjData (reset, at home), the
        :attr:`marks`; :meth:`without_collision`'s companion is reset too. Kept: the model, the
        settings, the terms, mink's objects, the collision pairs, their broad phase and
        compiled loops, and the caches that depend on these alone (per-model reach bounds,
        views of the solver's own arrays). The user's mink tasks keep the targets the user set.
        """
        self.last_status, self.last_dq = "not run", None
        self.failed_ticks = self.clipped_ticks = self.guarded_ticks = 0
        self.resolved_ticks = self.scaled_ticks = 0
        self._quiet = self._errors_ignored = False
        self._checked_targets = None
        self._backend.forget()
        self._assembly.reset()
        for term in self.terms:
            term.reset()
        if self._collision_limit is not None:
            self._collision_limit.reset()
        mj = self.model.mj
        mujoco.mj_resetData(mj, self._err_data)
        mujoco.mj_resetData(mj, self.configuration.data)
        self.configuration.update(self._q_home)  # where construction leaves it
        self.marks.clear()
        if self._without is not None:
            self._without.reset()

    def without_collision(self) -> QPSolver:
        """A solver with this one's settings and terms but no collision limit (a retarget's
        clear start, :func:`~treeik.retarget.self_collision.clear_start`): built on the first
        call, then the same one, reset with this one (:meth:`reset`)."""
        if self._without is None:
            self._without = QPSolver(
                self.model, self.settings.replace(collision=None), terms=self.user_terms
            )
        return self._without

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
        if dt is None:
            dt = self.dt
        elif type(dt) is not float or not 0.0 < dt <= MAX_MAGNITUDE:  # (a float: checked)
            dt = check_positive("dt", dt)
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
        dt = self.dt if dt is None else check_positive("dt", dt)
        ticks = check_integer("ticks_per_pose", ticks_per_pose, 1)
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
        with self._quiet_ticks():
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
        dt = self.dt if dt is None else check_positive("dt", dt)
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
        dt = self.dt if dt is None else check_positive("dt", dt)
        q = self.model.check_q(q)
        _, fs = self._prepare(targets, lead=dt)
        return self._build(q, fs, dt, self.gain)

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
        tol_pos = check_positive("tol_pos", tol_pos)
        tol_rot = check_positive("tol_rot", tol_rot)
        if max_iter is not None:
            max_iter = check_integer("max_iter", max_iter, 0, MAX_ITERATIONS)
        max_iter = self.max_iter if max_iter is None else max_iter
        max_restarts = self.restarts if restarts is None else check_integer("restarts", restarts, 0)
        checked = check_targets(self.model, targets, com=True)
        q = self._q_home.copy() if q0 is None else self.model.check_q(q0, "q0")
        self._quiet = True
        try:
            with Stopwatch() as sw:
                fs = self._assembly.frame_set(checked)
                self._assembly.aim(fs, checked, lead=0.0, stock=not self.fast)
                budget = Budget(max_iter, record_history)
                found = self._search(
                    self._clip(q), checked, fs, (tol_pos, tol_rot), budget, max_restarts
                )
        finally:
            self._quiet = False
        return self._result(found, checked, budget, sw.elapsed)

    def __repr__(self) -> str:
        return (
            f"QPSolver(model={self.model.name!r}, backend={self.backend!r}, fast={self.fast}, "
            f"posture_cost={self.posture_cost}, static_dt={self.static_dt})"
        )
