"""A retargeted clip as the format writers see it: the robot's qpos at one frame rate, its
velocities, its bodies' world poses and velocities from MuJoCo's kinematics, and the joint
order the joint columns follow.

Resampling (:func:`resample`) to a rate other than the clip's own: the output frames are at
``t = k / fps`` [s] for ``k = 0 .. floor(duration * fps)`` (the last source frame is kept only
when it falls on the new grid). Scalar coordinates (the floating base's position, hinges,
slides) follow a PCHIP curve through the source frames: a piecewise cubic whose velocity is
continuous but which, unlike a cubic spline, never overshoots its neighbouring samples, so a
joint inside its limits and a foot on the floor stay so between frames. Orientations (the base's
and every ball joint's quaternion) are slerped between the two source frames around each
output time.

Velocities (:func:`velocities`) are finite differences of the (resampled) poses on the
configuration manifold (``mj_differentiatePos``): central ``(q[t+1] ⊖ q[t-1]) / 2dt`` inside the
clip, one-sided at its first and last frame (what ``np.gradient`` does for a scalar). Body
velocities (:func:`body_states`) are those joint velocities through MuJoCo's kinematics
(``mj_comVel``), taken at each body's frame origin in world axes, so they are the derivatives
of the body poses to second order in the frame time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from treeik.errors import MotionError, closest_first
from treeik.model import RobotModel
from treeik.retarget.motion import check_fps
from treeik.rotations import slerp  # re-exported: its first home

if TYPE_CHECKING:
    from treeik.retarget.pipeline import RetargetResult

__all__ = [
    "ACTUATORS",
    "BodyStates",
    "JointOrder",
    "RobotClip",
    "body_states",
    "check_floating_base",
    "joint_order",
    "read_joint_names",
    "resample",
    "slerp",
    "velocities",
]

#: ``--joint-order actuators``: the joints in the order of the model's actuators.
ACTUATORS = "actuators"
_FREE, _BALL = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL)


@dataclass(frozen=True)
class JointOrder:
    """The robot's joints (the floating base left out) in the order joint columns follow.

    Attributes:
        names: The joints, in column order.
        qpos_cols: ``qpos`` index of each joint-position column (a ball joint: its 4, wxyz).
        qvel_cols: ``qvel`` index of each joint-velocity column (a ball joint: its 3).
        source: Where the order came from: ``"model"`` (qpos order), ``"actuators"`` or a file.
    """

    names: tuple[str, ...]
    qpos_cols: np.ndarray
    qvel_cols: np.ndarray
    source: str


def _movable_joints(mj: mujoco.MjModel) -> list[int]:
    return [j for j in range(mj.njnt) if int(mj.jnt_type[j]) != _FREE]


def _order(mj: mujoco.MjModel, ids: list[int], source: str) -> JointOrder:
    qpos: list[int] = []
    qvel: list[int] = []
    for j in ids:
        kind, qa, va = int(mj.jnt_type[j]), int(mj.jnt_qposadr[j]), int(mj.jnt_dofadr[j])
        nq, nv = (4, 3) if kind == _BALL else (1, 1)
        qpos += range(qa, qa + nq)
        qvel += range(va, va + nv)
    names = tuple(mj.joint(j).name or f"joint{j}" for j in ids)
    return JointOrder(names, np.array(qpos, dtype=int), np.array(qvel, dtype=int), source)


def read_joint_names(path: str | Path) -> list[tuple[int, str]]:
    """The joint names of a ``--joint-order`` file with their line numbers: one name a line,
    ``#`` starts a comment, blank lines skipped. MotionError (one line) if it cannot be read."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise MotionError(f"joint order {path}: cannot read: {reason}") from None
    lines = ((n, line.split("#", 1)[0].strip()) for n, line in enumerate(text.splitlines(), 1))
    names = [(n, name) for n, name in lines if name]
    if not names:
        raise MotionError(f"joint order {path}: no joint names in it")
    return names


def joint_order(model: RobotModel, spec: str | Path | tuple[str, ...] | None = None) -> JointOrder:
    """The joint columns' order: None, the model's (qpos order); ``"actuators"``, the order of
    the model's actuators (each must drive one joint, every joint must have one); a text file
    of joint names (:func:`read_joint_names`) or a tuple of names, each joint of the model
    exactly once.

    Raises:
        MotionError: one line: a file that cannot be read, a name that is not a joint of the
            model (the closest named), a joint listed twice or missing, a model without
            actuators, an actuator that drives no joint.
    """
    mj = model.mj
    movable = _movable_joints(mj)
    if spec is None:
        return _order(mj, movable, "model")
    listed: list[int] = []
    if isinstance(spec, str) and spec == ACTUATORS:
        where = f"{model.name}'s actuators"
        if mj.nu == 0:
            raise MotionError(
                f"{model.name} has no actuators, so no actuator order; give --joint-order FILE"
            )
        for a in range(mj.nu):
            j = int(mj.actuator_trnid[a, 0])
            if int(mj.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) or j not in movable:
                raise MotionError(f"{where}: actuator {mj.actuator(a).name!r} drives no joint")
            if j in listed:
                raise MotionError(
                    f"{where}: joint {mj.joint(j).name!r} has two actuators; give --joint-order "
                    "FILE"
                )
            listed.append(j)
    else:
        if isinstance(spec, tuple):
            where, entries = "joint order", list(enumerate(spec, 1))
        else:
            where, entries = str(spec), read_joint_names(spec)
        by_name = {mj.joint(j).name: j for j in movable}
        free = {mj.joint(j).name for j in range(mj.njnt) if j not in movable}
        for n, name in entries:
            if name in free:
                raise MotionError(
                    f"{where}:{n}: {name!r} is the floating base (its pose has its own "
                    "columns), not a joint column"
                )
            if name not in by_name:
                raise MotionError(
                    f"{where}:{n}: {model.name} has no joint {name!r}; joints: "
                    f"{closest_first(name, by_name)}"
                )
            if by_name[name] in listed:
                raise MotionError(f"{where}:{n}: joint {name!r} is listed twice")
            listed.append(by_name[name])
    missing = [mj.joint(j).name for j in movable if j not in listed]
    if missing:
        raise MotionError(
            f"{where}: {len(missing)} of {model.name}'s {len(movable)} joints missing: "
            f"{', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}"
        )
    return _order(mj, listed, where)


def check_floating_base(model: RobotModel, fmt: str) -> None:
    """MotionError naming ``fmt`` unless the robot has one floating base: a free joint, its
    first joint (qpos 0-6), on its first body."""
    mj = model.mj
    frees = [j for j in range(mj.njnt) if int(mj.jnt_type[j]) == _FREE]
    if len(frees) != 1 or int(mj.jnt_qposadr[frees[0]]) != 0 or mj.jnt_bodyid[frees[0]] != 1:
        where = " (not first, on the first body)" if len(frees) == 1 else ""
        raise MotionError(
            f"format {fmt} needs a robot with one floating base (a free joint, first, on its "
            f"first body); {model.name} has {len(frees)} free joints{where}"
        )


def _blocks(mj: mujoco.MjModel) -> tuple[np.ndarray, list[int]]:
    """qpos indices of the scalar coordinates, and the first index of each quaternion."""
    scalar: list[int] = []
    quats: list[int] = []
    for j in range(mj.njnt):
        kind, a = int(mj.jnt_type[j]), int(mj.jnt_qposadr[j])
        if kind == _FREE:
            scalar += range(a, a + 3)
            quats.append(a + 3)
        elif kind == _BALL:
            quats.append(a)
        else:
            scalar.append(a)
    return np.array(scalar, dtype=int), quats


def resample(model: RobotModel, qpos: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """``qpos`` ``(T, nq)`` at ``fps_in`` [Hz] resampled to ``fps_out`` (module docstring):
    PCHIP for positions and hinge angles, slerp for quaternions. The same rate: a copy."""
    q = np.asarray(qpos, dtype=float)
    check_fps(fps_out, "output")
    if fps_out == fps_in or q.shape[0] == 1:
        return q.copy()
    T = q.shape[0]
    duration = (T - 1) / fps_in
    n = math.floor(duration * fps_out + 1e-9) + 1
    t_out = np.arange(n) / fps_out
    out = np.empty((n, q.shape[1]))
    scalar, quats = _blocks(model.mj)
    if scalar.size:
        from scipy.interpolate import PchipInterpolator  # SciPy only when resampling

        t_in = np.arange(T) / fps_in
        out[:, scalar] = PchipInterpolator(t_in, q[:, scalar], axis=0)(t_out)
    x = t_out * fps_in  # the output times in source frames
    i0 = np.minimum(np.floor(x + 1e-9).astype(int), T - 2)
    u = np.clip(x - i0, 0.0, 1.0)
    for a in quats:
        out[:, a : a + 4] = slerp(q[i0, a : a + 4], q[i0 + 1, a : a + 4], u)
    return out


def velocities(model: RobotModel, qpos: np.ndarray, fps: float) -> np.ndarray:
    """``(T, nv)`` joint velocities of ``qpos`` at ``fps`` [Hz]: central differences on the
    configuration manifold inside the clip, one-sided at its ends; zero for one frame."""
    mj = model.mj
    T = qpos.shape[0]
    v = np.zeros((T, mj.nv))
    if T < 2:
        return v
    dt = 1.0 / fps
    for t in range(T):
        a, b = max(t - 1, 0), min(t + 1, T - 1)
        mujoco.mj_differentiatePos(mj, v[t], (b - a) * dt, qpos[a], qpos[b])
    return v


class BodyStates(NamedTuple):
    """Bodies' world-frame states over a clip, from MuJoCo's kinematics (``(T, B, ·)``)."""

    pos: np.ndarray  #: frame origin ``xpos`` [m]
    quat: np.ndarray  #: orientation ``xquat``, wxyz
    lin_vel: np.ndarray  #: velocity of the frame origin, world axes [m/s]
    ang_vel: np.ndarray  #: angular velocity, world axes [rad/s]


def body_states(
    model: RobotModel, qpos: np.ndarray, qvel: np.ndarray, bodies: np.ndarray
) -> BodyStates:
    """World poses and velocities of ``bodies`` (body ids) at each frame: ``mj_kinematics``,
    ``mj_comPos`` and ``mj_comVel`` with ``qvel``, then each body's ``cvel`` (its spatial
    velocity at its tree's centre of mass) moved to the body's origin, as
    ``mj_objectVelocity`` does: ``v = v_com - (xpos - subtree_com) x omega``."""
    mj = model.mj
    data = mujoco.MjData(mj)
    T = qpos.shape[0]
    pos = np.empty((T, len(bodies), 3))
    quat = np.empty((T, len(bodies), 4))
    cvel = np.empty((T, len(bodies), 6))
    com = np.empty((T, len(bodies), 3))
    roots = mj.body_rootid[bodies]
    for t in range(T):
        data.qpos[:] = qpos[t]
        data.qvel[:] = qvel[t]
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        mujoco.mj_comVel(mj, data)
        pos[t] = data.xpos[bodies]
        quat[t] = data.xquat[bodies]
        cvel[t] = data.cvel[bodies]
        com[t] = data.subtree_com[roots]
    ang = cvel[..., :3]
    lin = cvel[..., 3:] - np.cross(pos - com, ang)
    return BodyStates(pos, quat, lin, ang)


@dataclass(frozen=True, eq=False)
class RobotClip:
    """A retargeted clip at one frame rate, what a format's ``write`` gets.

    Attributes:
        result: The solved clip (:class:`~treeik.retarget.pipeline.RetargetResult`), at its
            own rate, with its keypoints, contacts and metrics.
        qpos: ``(T, nq)`` the robot's configurations at ``fps``: ``result.qpos`` resampled.
        fps: Frames per second of ``qpos`` [Hz].
        order: The joint columns' order.
    """

    result: RetargetResult
    qpos: np.ndarray
    fps: float
    order: JointOrder

    @property
    def model(self) -> RobotModel:
        return self.result.model

    @cached_property
    def qvel(self) -> np.ndarray:
        """``(T, nv)`` joint velocities consistent with ``qpos`` (:func:`velocities`)."""
        return velocities(self.model, self.qpos, self.fps)

    @cached_property
    def bodies(self) -> np.ndarray:
        """Ids of the robot's bodies: the first body's tree (world left out), MJCF order."""
        return np.flatnonzero(self.model.mj.body_rootid == 1)

    @property
    def body_names(self) -> list[str]:
        mj = self.model.mj
        return [mj.body(int(b)).name or f"body{int(b)}" for b in self.bodies]

    @cached_property
    def body_states(self) -> BodyStates:
        """World poses and velocities of :attr:`bodies` (:func:`body_states`)."""
        return body_states(self.model, self.qpos, self.qvel, self.bodies)
