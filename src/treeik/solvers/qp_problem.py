"""mink's differential-IK QP at one configuration, assembled for speed.

The quadratic program in the joint displacement Δq (tangent space) is mink's (``mink.build_ik``):

    min_Δq  ½ Δqᵀ H Δq + cᵀ Δq
    s.t.    lb ≤ Δq ≤ ub,   lo ≤ G Δq ≤ hi   (rows with lo = hi are equalities)

The terms every tick has are batched here into preallocated buffers: one frame task per target
(``mink.FrameTask``'s error and Jacobian, all frames in one product), the centre-of-mass task
(``mink.ComTask``), the posture task (``mink.PostureTask``, a diagonal), and the limits
``ConfigurationLimit`` / ``VelocityLimit`` as box bounds (the same feasible set as mink's ±I
rows) and ``FreeJointVelocityLimit`` (angular part a box, linear part rows Rᵀ). Every other mink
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
from typing import Any

import mink
import mujoco
import numpy as np
from mink.tasks import BaseTask

from treeik.model import RobotModel, is_com
from treeik.solvers.base import Target, is_validated

try:  # mink's own compiled SE(3) kernels: the batched frame terms reproduce mink's numbers.
    from mink.lie import _lie_ops_c as _lie_native
except ImportError:  # pragma: no cover - mink built without its C extension
    _lie_native = None

#: daqp's "no bound".
INF = 1e30
#: [m]: beyond this a target's error products may overflow float range (checked per target).
FAR = 1e100
# Entries of a flattened 4×4 pose: its rotation (row-major 3×3) and its translation.
_ROT_IDX = np.array([0, 1, 2, 4, 5, 6, 8, 9, 10])
_POS_IDX = np.array([3, 7, 11])
_JAC_FUNCS = {"site": mujoco.mj_jacSite, "body": mujoco.mj_jacBody, "geom": mujoco.mj_jacGeom}
_POS_ATTR = {"site": "site_xpos", "body": "xpos", "geom": "geom_xpos"}
_MAT_ATTR = {"site": "site_xmat", "body": "xmat", "geom": "geom_xmat"}


def batching_available() -> bool:
    """True when mink's compiled SE(3) kernels are there (the batched frame terms need them)."""
    return _lie_native is not None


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
    position_only: list[bool]
    W: np.ndarray  # (6n + 3c, nv) weighted task Jacobians (c = 1 with a com target)
    neg_we: np.ndarray  # (6n + 3c,) minus the weighted task errors
    frame_index: list[int]  # position of each frame task in the target list
    # All frames at once: Jacobians (n, 6, nv) [v; ω] world-aligned, the right Jacobian
    # inverse of the log (n, 6, 6), the rotation adjoint R_frameᵀ (n, 6, 6), errors (n, 6).
    jacs: np.ndarray
    jlog: np.ndarray
    radj: np.ndarray
    err: np.ndarray
    neg_cost: np.ndarray  # (n, 6, 1): −weights, W = −C (jlog · radj · jac)
    gain_cost: np.ndarray  # (n, 6): α·weights, −(weighted error) = α C e
    # Per frame: Jacobian function and id, xmat and xpos (views of the configuration's MjData),
    # and the rows of ``jacs`` the Jacobian function writes.
    views: list[tuple[Any, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    source: list[Target | None]  # the target each task was last aimed at (same object: skip)
    weights: list[tuple[float, float] | None]  # (position, orientation) cost behind a row
    com_index: int | None = None  # position of the com target in the target list
    com_task: mink.ComTask | None = None
    com_target: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m]
    com_cost: float = 0.0
    #: Largest |coordinate| of each aimed target's position [m] (frames, then the CoM).
    reach: list[float] = field(default_factory=list)
    #: Some target lies so far out (> :data:`FAR` m) that the QP's products may overflow.
    far: bool = False


class Assembly:
    """Builds mink's QP for a :class:`~treeik.solvers.qp.QPSolver`, tick after tick.

    Args:
        model: the robot.
        configuration: the mink configuration every term reads (updated by :meth:`build`).
        gain: task gain α of the frame and CoM tasks.
        lm_damping: mink's per-task error-scaled damping of the frame and CoM tasks.
        damping: Levenberg–Marquardt damping on the Hessian's diagonal [cost]².
        posture_task: mink's posture task (its cost per DoF, free DoFs not pulled).
        q_posture: the posture target (qpos).
        dof_velocity: velocity limit per DoF [rad]/[s] or [m]/[s] (0 where unlimited).
        free_joints: (body id, DoF address) of every free joint.
        free_linear_velocity: floating-base linear velocity limit [m]/[s] (base frame).
        cfg_dofs, cfg_qadr: DoF and qpos addresses of the limited hinge and slide joints.
        cfg_lo, cfg_hi: their limits with the margin ``min_distance_from_limits`` applied.
        limit_gain: ConfigurationLimit's gain.
        tasks, limits, constraints: the user's mink objects (and the model's equalities).
    """

    def __init__(
        self,
        model: RobotModel,
        configuration: mink.Configuration,
        *,
        gain: float,
        lm_damping: float,
        damping: float,
        posture_task: mink.PostureTask,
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
    ):
        nv = model.nv
        self.model, self.configuration = model, configuration
        self.gain, self.lm_damping, self.limit_gain = gain, lm_damping, limit_gain
        self.tasks, self.limits, self.constraints = list(tasks), list(limits), list(constraints)
        self._frame_sets: dict[tuple[str, ...], FrameSet] = {}
        # Posture: J = I with free-joint columns zeroed, so its Hessian is a diagonal.
        post_mask = np.ones(nv)
        for _, adr in free_joints:
            post_mask[adr : adr + 6] = 0.0
        self._post_w2 = np.asarray(posture_task.cost, dtype=float) ** 2 * post_mask
        self.posture_active = bool(np.any(self._post_w2 > 0))
        self._q_posture = q_posture
        self._post_err = np.zeros(nv)
        self._post_scaled = np.zeros(nv)
        self._H_diag = np.diag(damping + (self._post_w2 if self.posture_active else 0.0))
        # Box bounds: configuration limits (hinge/slide) and velocity limits per DoF.
        self._vel_mask = dof_velocity > 0
        self._vel = dof_velocity
        self._cfg_dofs, self._cfg_qadr = cfg_dofs, cfg_qadr
        self._cfg_lo_dof = np.full(nv, -np.inf)
        self._cfg_hi_dof = np.full(nv, np.inf)
        self._cfg_lo_dof[cfg_dofs] = cfg_lo
        self._cfg_hi_dof[cfg_dofs] = cfg_hi
        # A DoF index equals its qpos index for all limited joints (no free/ball joint before).
        self._q_is_dof = nv == model.nq and bool(np.all(cfg_qadr == cfg_dofs))
        self._q_dof = np.zeros(nv)
        self._vstep_dt = math.nan  # dt of the cached velocity box
        self._vstep = np.full(nv, INF)
        self._neg_vstep = -self._vstep
        self._lb, self._ub = np.empty(nv), np.empty(nv)
        # Free joints: linear DoFs bounded in the base frame, rows Rᵀ.
        self._free = free_joints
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
        jacs = np.zeros((n, 6, nv))
        data = self.configuration.data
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
            reach=[0.0] * (n + (com_index is not None)),
        )
        if com_index is not None:
            fs.com_task = mink.ComTask(cost=1.0, gain=self.gain, lm_damping=self.lm_damping)
        return fs

    def aim(self, fs: FrameSet, targets: Sequence[Target], lead: float, stock: bool) -> None:
        """Aim each task at its target, extrapolated ``lead`` [s] along its velocity.

        With ``stock``, mink's task objects are aimed too (the stock path solves with them).
        """
        if fs.com_index is not None:
            t = targets[fs.com_index]
            fs.com_target[:] = (t.extrapolated(lead) if lead > 0 else t).position
            fs.com_cost = t.position_cost
            fs.reach[-1] = float(np.abs(fs.com_target).max())
            if stock and fs.com_task is not None:
                fs.com_task.set_target(fs.com_target)
                fs.com_task.set_cost(fs.com_cost)
        for i, task in enumerate(fs.tasks):
            t = targets[fs.frame_index[i]]
            aim = t.extrapolated(lead) if lead > 0 else t
            if aim is fs.source[i]:
                continue  # validated targets are read-only: the same object, the same numbers
            fs.source[i] = aim if is_validated(aim) else None
            flat = aim.T_world_target.reshape(16)
            fs.reach[i] = max(abs(flat[3]), abs(flat[7]), abs(flat[11]))
            ori = t.effective_orientation_cost
            weights = (t.position_cost, ori)
            if weights != fs.weights[i]:  # a new target usually keeps its frame's weights
                fs.weights[i] = weights
                cost = np.array([t.position_cost] * 3 + [ori] * 3)
                fs.neg_cost[i, :, 0] = -cost
                fs.gain_cost[i] = self.gain * cost
            fs.position_only[i] = t.position_only
            row = fs.target_wxyz_xyz[i]
            if _lie_native is not None:
                row[:] = _lie_native.xmat_xpos_to_wxyz_xyz(flat[_ROT_IDX], flat[_POS_IDX])
            else:
                mujoco.mju_mat2Quat(row[:4], flat[_ROT_IDX])
                row[4:] = flat[_POS_IDX]
            if stock:
                task.set_target(mink.SE3(wxyz_xyz=row))
                task.set_position_cost(t.position_cost)
                task.set_orientation_cost(ori)
        fs.far = max(fs.reach, default=0.0) > FAR

    # ------------------------------------------------------------------ the QP
    def build(self, q: np.ndarray, fs: FrameSet, dt: float, post_gain: float) -> QP:
        """mink's QP at ``q`` for a tick of ``dt`` [s]; ``post_gain`` is the posture's gain."""
        cfg = self.configuration
        cfg.update(q)
        H, c = self._objective(q, fs, post_gain)
        lb, ub = self._box(q, dt)
        G, lo, hi, eq = self._rows(dt)  # after _box: it caches the per-dt bounds
        return QP(H, c, lb, ub, G, lo, hi, eq)

    def _frame_terms(self, fs: FrameSet) -> float:
        """Fill ``fs.W`` and ``fs.neg_we`` with the frame and CoM terms; returns their LM μ.

        Per frame, mink's SE(3) kernels give the error e = log(target⁻¹·frame), the right
        Jacobian inverse of the log and the rotation adjoint; the products with the Jacobians
        and the weights then run once for all frames.
        """
        mj, data, nat = self.model.mj, self.configuration.data, _lie_native
        W, neg_we = fs.W, fs.neg_we
        n = len(fs.views)
        targets, err, jlog, radj = fs.target_wxyz_xyz, fs.err, fs.jlog, fs.radj
        for i, (jac_fn, fid, xmat, xpos, jac_v, jac_w) in enumerate(fs.views):
            frame = nat.xmat_xpos_to_wxyz_xyz(xmat, xpos)
            jac_fn(mj, data, jac_v, jac_w, fid)
            target = targets[i]
            if fs.position_only[i]:
                # Aim at the frame's own orientation: the error is then a pure translation
                # (a target rotation would leak into it through SE(3)'s log).
                target[:4] = frame[:4]
            err[i] = nat.se3_rminus(target, frame)
            jlog[i] = nat.se3_jlog(nat.se3_inverse_multiply(target, frame))
            radj[i] = nat.se3_rotation_adjoint_from_xmat(xmat)
        rows = 6 * n
        mu = 0.0
        if n:
            # mink's FrameTask: J = −jlog · Ad(R_frameᵀ) · jac, weighted rows C J and C (−α e).
            np.multiply(fs.neg_cost, jlog @ (radj @ fs.jacs), out=W[:rows].reshape(n, 6, -1))
            np.multiply(fs.gain_cost, err, out=neg_we[:rows].reshape(n, 6))
            if self.lm_damping:
                mu = self.lm_damping * float(neg_we[:rows] @ neg_we[:rows])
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
        return mu

    def _objective(
        self, q: np.ndarray, fs: FrameSet, post_gain: float
    ) -> tuple[np.ndarray, np.ndarray]:
        mu = self._frame_terms(fs)
        W, neg_we = fs.W, fs.neg_we
        H = W.T @ W
        H += self._H_diag
        c = neg_we @ W
        if self.posture_active and post_gain:
            mujoco.mj_differentiatePos(self.model.mj, self._post_err, 1.0, self._q_posture, q)
            np.multiply(self._post_w2, self._post_err, out=self._post_scaled)
            self._post_scaled *= post_gain
            c += self._post_scaled
        for task in self.tasks:  # the user's tasks, through mink's own methods
            residual = task.compute_qp_residual(self.configuration)
            if residual is None:
                H_task, c_task = task.compute_qp_objective(self.configuration)
                H += H_task
                c += c_task
            else:
                W_task, we_task, mu_task = residual
                H += W_task.T @ W_task
                c -= we_task @ W_task
                mu += mu_task
        if mu:
            H.flat[:: H.shape[0] + 1] += mu
        return H, c

    def _box(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Intersection of the configuration limit and the velocity limits, per DoF."""
        if dt != self._vstep_dt:
            self._vstep = np.where(self._vel_mask, dt * self._vel, INF)
            self._neg_vstep = -self._vstep
            self._free_lim = np.full(self._G_free.shape[0], dt * self._free_lin)
            self._free_neg_lim = -self._free_lim
            self._vstep_dt = dt
        if self._q_is_dof:
            qd = q
        else:
            qd = self._q_dof
            qd[self._cfg_dofs] = q[self._cfg_qadr]
        k = self.limit_gain
        lb, ub = self._lb, self._ub
        np.minimum(self._vstep, k * (self._cfg_hi_dof - qd), out=ub)
        np.maximum(self._neg_vstep, k * (self._cfg_lo_dof - qd), out=lb)
        return lb, ub

    def _rows(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Free-joint linear speed rows, the user's limits, and equality rows."""
        data = self.configuration.data
        G_free = self._G_free
        for j, (body, adr) in enumerate(self._free):
            G_free[3 * j : 3 * j + 3, adr : adr + 3] = data.xmat[body].reshape(3, 3).T
        lim = self._free_lim  # cached per dt by _box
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
