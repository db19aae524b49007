"""mink's differential-IK QP at one configuration, assembled for speed.

The quadratic program in the joint displacement Δq (tangent space) is mink's (``mink.build_ik``):

    min_Δq  ½ Δqᵀ H Δq + cᵀ Δq
    s.t.    lb ≤ Δq ≤ ub,   lo ≤ G Δq ≤ hi   (rows with lo = hi are equalities)

The terms every tick has are assembled here in one pass over preallocated buffers
(:func:`treeik.solvers._qp_kernels.assemble`, compiled by Numba once a process has run it for a
moment, see :mod:`treeik.solvers.qp_jit`): one frame task per target (``mink.FrameTask``'s
error and Jacobian), the centre-of-mass task (``mink.ComTask``), the posture task
(``mink.PostureTask``, a diagonal), and the limits ``ConfigurationLimit`` / ``VelocityLimit``
as box bounds (the same feasible set as mink's ±I rows) and ``FreeJointVelocityLimit``
(angular part a box, linear part rows Rᵀ). Every other mink
``Task``, ``Limit`` or constraint a user passes enters the same QP through mink's own public
methods (``compute_qp_residual`` / ``compute_qp_objective``, ``compute_qp_inequalities``,
``compute_jacobian`` / ``compute_error`` for equality rows), so its numbers are mink's.

Everything reads one ``mink.Configuration`` updated once per tick (``mj_kinematics``,
``mj_comPos`` and, on models with equality constraints, ``mj_makeConstraint``). Tests check Δq
against stock ``mink.solve_ik`` to 1e-9 for every task and limit class.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from treeik.model import RobotModel, is_com
from treeik.solvers import qp_jit
from treeik.solvers._qp_kernels import BODY, GEOM, INF, SITE
from treeik.solvers.base import Target, is_validated

if TYPE_CHECKING:
    import mink
    from mink.tasks import BaseTask

#: [m]: beyond this a target's error products may overflow float range (checked per target).
FAR = 1e100
# Entries of a flattened 4×4 pose: its rotation (row-major 3×3) and its translation.
_ROT_IDX = np.array([0, 1, 2, 4, 5, 6, 8, 9, 10])
_POS_IDX = np.array([3, 7, 11])
_KINDS = {"site": SITE, "body": BODY, "geom": GEOM}


@dataclass
class QP:
    """One assembled QP: objective (H, c), box lb ≤ Δq ≤ ub, rows lo ≤ G Δq ≤ hi.

    ``equality`` marks the rows with lo = hi (held exactly).
    """

    H: np.ndarray
    c: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    equality: np.ndarray


@dataclass
class FrameSet:
    """Everything cached for one ordered set of targets (frames and at most one ``com``)."""

    specs: tuple[str, ...]
    tasks: list[mink.FrameTask]  # mink's objects: the stock path solves with them
    target_wxyz_xyz: np.ndarray  # (n, 7)
    position_only: np.ndarray  # (n,) bool: the frame's task aims at its own orientation
    W: np.ndarray  # (6n + 3c, nv) weighted task Jacobians (c = 1 with a com target)
    neg_we: np.ndarray  # (6n + 3c,) minus the weighted task errors
    frame_index: list[int]  # position of each frame task in the target list
    # Per frame: MuJoCo object kind (SITE, BODY, GEOM), its id and its body.
    kinds: np.ndarray
    ids: np.ndarray
    bodies: np.ndarray
    cost: np.ndarray  # (n, 6): position, orientation weights per row
    err: np.ndarray  # (n, 6): the frames' errors e [v; ω] of the last build
    com_jac: np.ndarray  # (3, nv): mj_jacSubtreeCom of body 1 (with a com target)
    source: list[Target | None]  # the target each task was last aimed at (same object: skip)
    com_index: int | None = None  # position of the com target in the target list
    com_task: mink.ComTask | None = None
    com_target: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m]
    com_cost: float = 0.0
    #: Largest |coordinate| of the aimed frame targets' and the CoM target's positions [m].
    reach: float = 0.0
    com_reach: float = 0.0
    #: Some target lies so far out (> :data:`FAR` m) that the QP's products may overflow.
    far: bool = False


class Assembly:
    """Builds mink's QP for a :class:`~treeik.solvers.qp.QPSolver`, tick after tick.

    Args:
        model: the robot.
        configuration: the configuration every term reads (updated by :meth:`build`): a
            ``mink.Configuration``, or the solver's bare MjData holder when no mink object
            needs one.
        gain: task gain α of the frame and CoM tasks.
        lm_damping: mink's per-task error-scaled damping of the frame and CoM tasks.
        damping: Levenberg–Marquardt damping on the Hessian's diagonal [cost]².
        posture_cost: the posture task's cost per DoF (free DoFs not pulled).
        q_posture: the posture target (qpos).
        dof_velocity: velocity limit per DoF [rad]/[s] or [m]/[s] (0 where unlimited).
        free_joints: (body id, DoF address) of every free joint.
        free_linear_velocity: floating-base linear velocity limit [m]/[s] (base frame).
        cfg_dofs, cfg_qadr: DoF and qpos addresses of the limited hinge and slide joints.
        cfg_lo, cfg_hi: their limits with the margin ``min_distance_from_limits`` applied.
        limit_gain: ConfigurationLimit's gain.
        tasks, limits, constraints: the user's mink objects (and the model's equalities).
        jit: run the compiled assembly (True), the Python one (False) or let
            :func:`treeik.solvers.qp_jit.assembler` choose (None).
        stock: the stock path (``mink.solve_ik``) is in use: build mink's task objects too.
    """

    def __init__(
        self,
        model: RobotModel,
        configuration: Any,
        *,
        gain: float,
        lm_damping: float,
        damping: float,
        posture_cost: np.ndarray,
        q_posture: np.ndarray,
        dof_velocity: np.ndarray,
        free_joints: list[tuple[int, int]],
        free_linear_velocity: float,
        cfg_dofs: np.ndarray,
        cfg_qadr: np.ndarray,
        cfg_lo: np.ndarray,
        cfg_hi: np.ndarray,
        limit_gain: float,
        tasks: Sequence[BaseTask],
        limits: Sequence[mink.Limit],
        constraints: Sequence[mink.Task],
        jit: bool | None = None,
        stock: bool = False,
    ):
        nv = model.nv
        self.jit, self.stock = jit, stock
        self.damping = damping
        self.model, self.configuration = model, configuration
        self.gain, self.lm_damping, self.limit_gain = gain, lm_damping, limit_gain
        self.tasks, self.limits, self.constraints = list(tasks), list(limits), list(constraints)
        self._frame_sets: dict[tuple[str, ...], FrameSet] = {}
        # Posture: J = I with free-joint columns zeroed, so its Hessian is a diagonal.
        post_mask = np.ones(nv)
        for _, adr in free_joints:
            post_mask[adr : adr + 6] = 0.0
        self._post_w2 = np.asarray(posture_cost, dtype=float) ** 2 * post_mask
        self.posture_active = bool(np.any(self._post_w2 > 0))
        self._q_posture = q_posture
        self._post_err = np.zeros(nv)
        self._H, self._c = np.zeros((nv, nv)), np.zeros(nv)
        # Box bounds: configuration limits (hinge/slide) and velocity limits per DoF.
        self._vel_mask = dof_velocity > 0
        self._vel = dof_velocity
        self._cfg_lo_dof = np.full(nv, -np.inf)
        self._cfg_hi_dof = np.full(nv, np.inf)
        self._cfg_lo_dof[cfg_dofs] = cfg_lo
        self._cfg_hi_dof[cfg_dofs] = cfg_hi
        self._dof_qadr = np.full(nv, -1, dtype=np.int64)  # qpos address of a limited DoF
        self._dof_qadr[cfg_dofs] = cfg_qadr
        self._vstep_dt = math.nan  # dt of the cached velocity box
        self._vstep = np.full(nv, INF)
        self._lb, self._ub = np.empty(nv), np.empty(nv)
        # Free joints: linear DoFs bounded in the base frame, rows Rᵀ.
        self._free_bodies = np.array([b for b, _ in free_joints], dtype=np.int64)
        self._free_adr = np.array([a for _, a in free_joints], dtype=np.int64)
        self._free_lin = free_linear_velocity
        self._G_free = np.zeros((3 * len(free_joints), nv))
        self._no_eq = np.zeros(3 * len(free_joints), dtype=bool)

    # ------------------------------------------------------------------ targets
    def frame_set(self, targets: Sequence[Target]) -> FrameSet:
        """The cached buffers of this ordered set of target frames (built on first use)."""
        specs = tuple(t.frame for t in targets)
        fs = self._frame_sets.get(specs)
        if fs is None:
            fs = self._frame_sets[specs] = self._new_frame_set(specs)
        return fs

    def _new_frame_set(self, specs: tuple[str, ...]) -> FrameSet:
        frame_index = [i for i, s in enumerate(specs) if not is_com(s)]
        com_index = next((i for i, s in enumerate(specs) if is_com(s)), None)
        frames = [self.model.frame(specs[i]) for i in frame_index]
        n, nv = len(frames), self.model.nv
        rows = 6 * n + (3 if com_index is not None else 0)
        mj = self.model.mj
        body_of = {"site": mj.site_bodyid, "geom": mj.geom_bodyid}
        tasks = []
        if self.stock:  # mink's objects, for the stock path only
            import mink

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
        fs = FrameSet(
            specs=specs,
            tasks=tasks,
            target_wxyz_xyz=np.zeros((n, 7)),
            position_only=np.zeros(n, dtype=bool),
            W=np.zeros((rows, nv)),
            neg_we=np.zeros(rows),
            frame_index=frame_index,
            kinds=np.array([_KINDS[fr.kind] for fr in frames], dtype=np.int64),
            ids=np.array([fr.id for fr in frames], dtype=np.int64),
            bodies=np.array(
                [fr.id if fr.kind == "body" else body_of[fr.kind][fr.id] for fr in frames],
                dtype=np.int64,
            ),
            cost=np.ones((n, 6)),
            err=np.zeros((n, 6)),
            com_jac=np.zeros((3, nv)),
            source=[None] * n,
            com_index=com_index,
        )
        if com_index is not None and self.stock:
            import mink

            fs.com_task = mink.ComTask(cost=1.0, gain=self.gain, lm_damping=self.lm_damping)
        return fs

    def aim(self, fs: FrameSet, targets: Sequence[Target], lead: float, stock: bool) -> None:
        """Aim each task at its target, extrapolated ``lead`` [s] along its velocity.

        A validated target seen on the last call (the same object) keeps its row as it is;
        the others are converted into the frame set's rows in place. With ``stock``, mink's
        task objects are aimed too (the stock path solves with them).
        """
        if fs.com_index is not None:
            t = targets[fs.com_index]
            fs.com_target[:] = (t.extrapolated(lead) if lead > 0 else t).position
            fs.com_cost = t.position_cost
            fs.com_reach = float(np.abs(fs.com_target).max())
            if stock and fs.com_task is not None:
                fs.com_task.set_target(fs.com_target)
                fs.com_task.set_cost(fs.com_cost)
        changed = False
        for i, index in enumerate(fs.frame_index):
            t = targets[index]
            aim = t.extrapolated(lead) if lead > 0 else t
            if aim is fs.source[i]:
                continue  # validated targets are read-only: the same object, the same numbers
            changed = True
            fs.source[i] = aim if is_validated(aim) else None
            flat = aim.T_world_target.reshape(16)
            row = fs.target_wxyz_xyz[i]
            mujoco.mju_mat2Quat(row[:4], flat[_ROT_IDX])
            row[4:] = flat[_POS_IDX]
            fs.cost[i, :3] = t.position_cost
            fs.cost[i, 3:] = t.effective_orientation_cost
            fs.position_only[i] = t.position_only
        if changed:
            self._aimed(fs, stock)
        else:  # every task keeps its target: only the CoM may have moved
            fs.far = max(fs.reach, fs.com_reach) > FAR

    def set_poses(
        self,
        fs: FrameSet,
        wxyz_xyz: np.ndarray,
        position_cost: np.ndarray,
        orientation_cost: np.ndarray,
        position_only: np.ndarray,
        *,
        stock: bool | None = None,
    ) -> None:
        """Aim the frame tasks of ``fs`` (in its frame order) at one tick's checked rows.

        ``wxyz_xyz`` ``(n, 7)``: unit quaternion (w, x, y, z) and position [m] per frame;
        ``position_cost``, ``orientation_cost`` ``(n,)`` [cost]/[m], [cost]/[rad];
        ``position_only`` ``(n,)`` bool: the task aims at the frame's own orientation. The
        array entry of :meth:`~treeik.solvers.qp.QPSolver.follow`; :meth:`aim` is the one
        from :class:`~treeik.solvers.base.Target` objects. Both end in :meth:`_aimed`.
        """
        fs.target_wxyz_xyz[:] = wxyz_xyz
        fs.cost[:, :3] = position_cost[:, None]
        fs.cost[:, 3:] = orientation_cost[:, None]
        fs.position_only[:] = position_only
        fs.source = [None] * len(fs.source)  # rows from arrays: no target object behind them
        self._aimed(fs, self.stock if stock is None else stock)

    def _aimed(self, fs: FrameSet, stock: bool) -> None:
        """After the frame rows changed: their reach, and mink's tasks on the stock path."""
        fs.reach = float(np.abs(fs.target_wxyz_xyz[:, 4:]).max(initial=0.0))
        fs.far = max(fs.reach, fs.com_reach) > FAR
        if stock:
            import mink

            for i, task in enumerate(fs.tasks):
                task.set_target(mink.SE3(wxyz_xyz=fs.target_wxyz_xyz[i]))
                task.set_position_cost(float(fs.cost[i, 0]))
                task.set_orientation_cost(float(fs.cost[i, 3]))

    # ------------------------------------------------------------------ the QP
    def build(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> QP:
        """mink's QP at ``q`` for a tick of ``dt`` [s]; ``post_gain`` is the posture's gain."""
        cfg = self.configuration
        cfg.update(q)
        mj, data = self.model.mj, cfg.data
        if dt != self._vstep_dt:
            self._vstep = np.where(self._vel_mask, dt * self._vel, INF)
            self._free_lim = np.full(self._G_free.shape[0], dt * self._free_lin)
            self._free_neg_lim = -self._free_lim
            self._vstep_dt = dt
        if fs.com_index is not None:
            mujoco.mj_jacSubtreeCom(mj, data, fs.com_jac, 1)
        post_gain = post_gain if self.posture_active else 0.0
        if post_gain:
            mujoco.mj_differentiatePos(mj, self._post_err, 1.0, self._q_posture, q)
        H, c, lb, ub = self._H, self._c, self._lb, self._ub
        mu = qp_jit.assembler(self.jit)(
            q,
            fs.kinds,
            fs.ids,
            fs.bodies,
            fs.target_wxyz_xyz,
            fs.position_only,
            fs.cost,
            self.gain,
            self.lm_damping,
            data.site_xpos,
            data.site_xmat,
            data.xpos,
            data.xmat,
            data.geom_xpos,
            data.geom_xmat,
            data.cdof,
            data.subtree_com,
            mj.body_rootid,
            mj.body_dofnum,
            mj.body_dofadr,
            mj.body_parentid,
            mj.dof_parentid,
            fs.com_index is not None,
            fs.com_cost,
            fs.com_target,
            fs.com_jac,
            self._post_w2,
            self._post_err,
            post_gain,
            self.damping,
            self._vstep,
            self._cfg_lo_dof,
            self._cfg_hi_dof,
            self._dof_qadr,
            self.limit_gain,
            self._free_bodies,
            self._free_adr,
            fs.W,
            fs.neg_we,
            H,
            c,
            lb,
            ub,
            self._G_free,
            fs.err,
        )
        for task in self.tasks:  # the user's tasks, through mink's own methods
            residual = task.compute_qp_residual(cfg)
            if residual is None:
                H_task, c_task = task.compute_qp_objective(cfg)
                H += H_task
                c += c_task
            else:
                W_task, we_task, mu_task = residual
                H += W_task.T @ W_task
                c -= we_task @ W_task
                mu += mu_task
        if mu:
            H.flat[:: H.shape[0] + 1] += mu
        G, lo, hi, eq = self._rows(dt)
        return QP(H, c, lb, ub, G, lo, hi, eq)

    def _rows(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Free-joint linear speed rows, the user's limits, and equality rows."""
        G_free = self._G_free  # its rows Rᵀ filled by the assembly
        lim = self._free_lim  # cached per dt by build
        if not self.limits and not self.constraints:
            return G_free, self._free_neg_lim, lim, self._no_eq
        Gs, los, his = [G_free], [-lim], [lim]
        for limit in self.limits:
            ineq = limit.compute_qp_inequalities(self.configuration, dt)
            if not ineq.inactive:
                h = np.atleast_1d(ineq.h)
                bounded = h < INF  # rows without a bound (a far collision pair) add nothing
                Gs.append(np.atleast_2d(ineq.G)[bounded])
                his.append(h[bounded])
                los.append(np.full(his[-1].shape, -INF))
        n_ineq = sum(g.shape[0] for g in Gs)
        for task in self.constraints:
            A = np.atleast_2d(task.compute_jacobian(self.configuration))
            b = -task.gain * np.atleast_1d(task.compute_error(self.configuration))
            Gs.append(A)
            los.append(b)
            his.append(b)
        G = np.vstack(Gs) if len(Gs) > 1 else G_free
        eq = np.zeros(G.shape[0], dtype=bool)
        eq[n_ineq:] = True
        return G, np.concatenate(los), np.concatenate(his), eq

    # ------------------------------------------------------------------ stock mink
    def stock_tasks(self, fs: FrameSet, posture_task: mink.PostureTask) -> list[BaseTask]:
        """The same objective as mink task objects, for ``mink.solve_ik``.

        Position-only frame tasks are re-aimed at the frame's current orientation (as in
        :meth:`_frame_terms`); call after ``configuration.update(q)``.
        """
        import mink

        cfg = self.configuration
        for i, task in enumerate(fs.tasks):
            if fs.position_only[i]:
                frame = cfg.get_transform_frame_to_world(task.frame_name, task.frame_type)
                fs.target_wxyz_xyz[i, :4] = frame.wxyz_xyz[:4]
                task.set_target(mink.SE3(wxyz_xyz=fs.target_wxyz_xyz[i]))
        tasks: list[BaseTask] = list(fs.tasks)
        if fs.com_task is not None:
            tasks.append(fs.com_task)
        if self.posture_active:
            tasks.append(posture_task)
        return tasks + self.tasks
