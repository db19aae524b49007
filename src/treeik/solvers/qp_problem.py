"""mink's differential-IK QP at one configuration: the frame sets and the stack of terms.

The quadratic program in the joint displacement Δq (tangent space) is mink's (``mink.build_ik``):

    min_Δq  ½ Δqᵀ H Δq + cᵀ Δq
    s.t.    lb ≤ Δq ≤ ub,   lo ≤ G Δq ≤ hi   (rows with lo = hi are equalities)

Every objective and constraint of it is a term (:mod:`treeik.solvers.terms`): the batched
frames term (frame tasks, CoM, posture, damping; compiled), the joint boxes and the floating
base's speed rows, each of the user's mink tasks, limits and constraints (and the model's MJCF
equalities) through mink's own public methods, the collision rows, the user's own terms.
:class:`~treeik.solvers.terms.stack.Stack` stacks them in one loop. This module keeps, per
ordered set of targets, the cached buffers the frames term reads (:class:`FrameSet`) and aims
them; :meth:`Assembly.build` updates the one configuration every term reads (``mj_kinematics``,
``mj_comPos`` and, on models with equality constraints, ``mj_makeConstraint``) and stacks.
Tests check Δq against stock ``mink.solve_ik`` to 1e-9 for every task and limit class.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from treeik.model import RobotModel, is_com
from treeik.solvers._qp_kernels import BODY, GEOM, INF, SITE
from treeik.solvers.base import Target, is_validated
from treeik.solvers.terms.base import Tick
from treeik.solvers.terms.frames import FrameSet, FramesTerm
from treeik.solvers.terms.stack import QP, Stack

if TYPE_CHECKING:
    import mink
    from mink.tasks import BaseTask

__all__ = ["FAR", "INF", "QP", "Assembly", "FrameSet"]

#: [m]: beyond this a target's error products may overflow float range (checked per target).
FAR = 1e100
# Entries of a flattened 4×4 pose: its rotation (row-major 3×3) and its translation.
_ROT_IDX = np.array([0, 1, 2, 4, 5, 6, 8, 9, 10])
_POS_IDX = np.array([3, 7, 11])
_KINDS = {"site": SITE, "body": BODY, "geom": GEOM}


class Assembly:
    """Builds mink's QP for a :class:`~treeik.solvers.qp.QPSolver`, tick after tick.

    Args:
        model: the robot.
        configuration: the configuration every term reads (updated by :meth:`build`): a
            ``mink.Configuration``, or the solver's bare MjData holder when no mink object
            needs one.
        stack: the QP's terms.
        frames: the frames term among them (its gains and posture).
        stock: the stock path (``mink.solve_ik``) is in use: build mink's task objects too.
    """

    def __init__(
        self,
        model: RobotModel,
        configuration: Any,
        stack: Stack,
        frames: FramesTerm,
        stock: bool = False,
    ):
        self.model, self.configuration = model, configuration
        self.stack, self.frames, self.stock = stack, frames, stock
        self.gain, self.lm_damping = frames.gain, frames.lm_damping
        self.posture_active = frames.posture_active
        self._frame_sets: dict[tuple[str, ...], FrameSet] = {}

    def reset(self) -> None:
        """Drop the frame sets of earlier targets (each remembers the targets it was last aimed
        at): the next tick's are built as a new assembly's (:meth:`QPSolver.reset
        <treeik.solvers.qp.QPSolver.reset>`)."""
        self._frame_sets.clear()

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
        self.configuration.update(q)
        return self.stack.build(Tick(self.configuration, q, dt, fs, post_gain))

    # ------------------------------------------------------------------ stock mink
    def stock_tasks(
        self, fs: FrameSet, posture_task: mink.PostureTask, user_tasks: Sequence[BaseTask]
    ) -> list[BaseTask]:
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
        return tasks + user_tasks
