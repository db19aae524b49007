"""The batched frames term: every frame task, the CoM task, the posture task and the damping.

mink's ``FrameTask`` per target (error e = log(T_frame⁻¹ T_target), [v; ω] body frame), its
``ComTask``, its ``PostureTask`` (a diagonal: free DoFs not pulled) and the Levenberg–Marquardt
damping λ on the diagonal, added to the objective in one compiled pass
(:func:`treeik.solvers._qp_kernels.frame_objective`, see :mod:`treeik.solvers.qp_jit`) over
the buffers of a :class:`FrameSet`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.solvers import qp_jit
from treeik.solvers.base import Target
from treeik.solvers.terms.base import ObjectiveTerm, Tick

if TYPE_CHECKING:
    import mink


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
    #: Some target lies so far out (> ``qp_problem.FAR`` m) that the QP's products may overflow.
    far: bool = False


class FramesTerm(ObjectiveTerm):
    """The tick's frame, CoM and posture tasks and the damping, as one compiled term.

    Args:
        model: the robot.
        gain: task gain α of the frame and CoM tasks.
        lm_damping: mink's per-task error-scaled damping of the frame and CoM tasks.
        damping: Levenberg–Marquardt damping on the Hessian's diagonal [cost]².
        posture_cost: the posture task's cost per DoF (free DoFs are not pulled).
        q_posture: the posture target (qpos).
        free_dofs: the first DoF address of every free joint.
        jit: run the compiled pass (True), the Python one (False) or let
            :func:`treeik.solvers.qp_jit.assembler` choose (None).
    """

    def __init__(
        self,
        model: RobotModel,
        gain: float,
        lm_damping: float,
        damping: float,
        posture_cost: np.ndarray,
        q_posture: np.ndarray,
        free_dofs: Sequence[int],
        jit: bool | None = None,
    ):
        self.model, self.jit = model, jit
        self.gain, self.lm_damping, self.damping = gain, lm_damping, damping
        post_mask = np.ones(model.nv)  # posture: J = I with free-joint columns zeroed
        for adr in free_dofs:
            post_mask[adr : adr + 6] = 0.0
        self.post_w2 = np.asarray(posture_cost, dtype=float) ** 2 * post_mask
        #: Some DoF is pulled toward the posture.
        self.posture_active = bool(np.any(self.post_w2 > 0))
        self.q_posture = q_posture
        self._post_err = np.zeros(model.nv)
        self._data: object = None  # the MjData whose views _views holds
        self._views: tuple[np.ndarray, ...] = ()

    def _arrays(self, data: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """The kernel's MjData arrays (after mj_kinematics + mj_comPos) and model topology:
        views made once per MjData (each of MuJoCo's attribute reads makes a new one, ~0.1 µs,
        13 of them a tick)."""
        if data is not self._data:
            mj = self.model.mj
            self._views = (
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
            )
            self._data = data
        return self._views

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        fs, mj, data = tick.frames, self.model.mj, tick.configuration.data
        if fs.com_index is not None:
            mujoco.mj_jacSubtreeCom(mj, data, fs.com_jac, 1)
        post_gain = tick.posture_gain if self.posture_active else 0.0
        if post_gain:
            mujoco.mj_differentiatePos(mj, self._post_err, 1.0, self.q_posture, tick.q)
        return qp_jit.assembler(self.jit)(
            fs.kinds,
            fs.ids,
            fs.bodies,
            fs.target_wxyz_xyz,
            fs.position_only,
            fs.cost,
            self.gain,
            self.lm_damping,
            *self._arrays(data),
            fs.com_index is not None,
            fs.com_cost,
            fs.com_target,
            fs.com_jac,
            self.post_w2,
            self._post_err,
            post_gain,
            self.damping,
            fs.W,
            fs.neg_we,
            H,
            c,
            fs.err,
        )

    def __repr__(self) -> str:
        return f"FramesTerm(gain={self.gain}, damping={self.damping})"
