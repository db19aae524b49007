"""The POE model of any MJCF: space-frame screw axes, home poses and chains of a tree.

At a reference configuration ``q_ref`` (default: the model's qpos0), every hinge and slide joint
gets its space-frame screw axis S_i = [ω; v] (Modern Robotics order), and every frame (site, body
or geom) gets its home pose M = T_world_frame(q_ref) and its *chain*: the joints on the path from
the root to the frame, root first — the report's "effective manipulator". Then, with
θ_i = q_i − q_ref,i,

    T_world_frame(q) = (∏_{i ∈ chain} e^[S_i]θ_i) M.

The tree FK and space Jacobian are :mod:`treeik.poe.kernels` (``exp_prefix``,
``frame_poses``, ``space_columns``), the functions the POE Newton loop runs.

Ball joints, and free joints unless ``free_base=True``, are **locked** at their ``q_ref`` pose:
the POE model has no coordinates for them, and converting a q whose locked part differs from
``q_ref`` raises :class:`~treeik.errors.UnsupportedJointError` naming the joint. Build the model
at another reference (for example a humanoid's standing keyframe) to hold a floating base
elsewhere.

With ``free_base=True`` a free joint gets six POE coordinates (root first): three slides along
the world x, y, z axes, then three hinges about the world x, y, z axes through the body's
origin at ``q_ref``, so that T_world_body = Trans(t) · Rot_{p_ref}(R_x(a) R_y(b) R_z(c)) · M —
the position p_ref + t, the orientation R_x(a) R_y(b) R_z(c) R_ref. The angles are XYZ Euler
angles of the rotation *from the reference*: singular only at |b| = π/2, a 90° turn about the
world y axis away from ``q_ref`` (rebuild the model nearer then, as the POE solver does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.errors import ConfigurationError, UnsupportedJointError
from treeik.model import Frame, RobotModel, frame_pose, rotation_to_wxyz, wxyz_to_rotation
from treeik.poe.kernels import exp_prefix, frame_poses, screw_scales, space_columns
from treeik.rotations import normalize, quat_to_matrix

# Locked (free/ball) coordinates may differ from q_ref by this much [rad or m, quaternion units].
_LOCK_TOL = 1e-9


@dataclass(frozen=True)
class FrameChain:
    """A frame of the POE model: its home pose and the POE joints that move it."""

    spec: str
    frame: Frame
    M: np.ndarray  # T_world_frame at q_ref, 4×4
    chain: tuple[int, ...]  # indices into PoeTree.joint_names, root first


class PoeTree:
    """POE kinematics of a MuJoCo model's hinge and slide joints.

    Args:
        model: the robot.
        q_ref: reference configuration (length nq) at which screws and home poses are taken;
            defaults to the model's qpos0.
        free_base: give free joints six coordinates (see the module text) instead of locking
            them.
    """

    def __init__(
        self, model: RobotModel, q_ref: np.ndarray | None = None, *, free_base: bool = False
    ):
        self.model = model
        mj = model.mj
        self.q_ref = model.qpos0 if q_ref is None else model.check_q(q_ref, "q_ref")
        self._data = mujoco.MjData(mj)
        self._data.qpos[:] = self.q_ref
        mujoco.mj_kinematics(mj, self._data)

        movable = ("hinge", "slide", "free") if free_base else ("hinge", "slide")
        poe = [j for j in model.joints if j.type in movable]
        self.locked = [j for j in model.joints if j.type not in movable]
        self.free = [j for j in poe if j.type == "free"]
        # One entry per POE coordinate: (joint, k); k = -1 for a hinge or slide, 0..5 for a
        # free joint's x, y, z slides and x, y, z hinges.
        coords = [(j, k) for j in poe for k in (range(6) if j.type == "free" else (-1,))]
        self.joint_names: list[str] = [
            j.name if k < 0 else f"{j.name}:{_FREE_AXES[k]}" for j, k in coords
        ]
        self.joint_types: list[str] = [
            j.type if k < 0 else ("slide" if k < 3 else "hinge") for j, k in coords
        ]
        # qpos/dof address of a hinge, a slide or a free joint's translation; -1 for a free
        # joint's rotation coordinates (Euler angles, not qpos entries).
        self.qpos_adr = np.array(
            [j.qpos_adr if k < 0 else (j.qpos_adr + k if k < 3 else -1) for j, k in coords],
            dtype=int,
        )
        self.dof_adr = np.array(
            [j.dof_adr if k < 0 else (j.dof_adr + k if k < 3 else -1) for j, k in coords],
            dtype=int,
        )
        self.n = len(coords)
        index: dict[int, list[int]] = {}
        for i, (j, _) in enumerate(coords):
            index.setdefault(j.id, []).append(i)
        self._index_of_jnt = index
        self._free_index = {j.id: index[j.id][0] for j in self.free}
        self._lin = np.flatnonzero(self.qpos_adr >= 0)  # θ = q − q_ref on these
        self._lin_adr = self.qpos_adr[self._lin]
        # (index of the x hinge, qpos address of the quaternion, R_refᵀ) of each free joint
        self._free_rot = [
            (
                index[j.id][3],
                j.qpos_adr + 3,
                wxyz_to_rotation(self.q_ref[j.qpos_adr + 3 : j.qpos_adr + 7]).T.copy(),
            )
            for j in self.free
        ]

        S = np.zeros((6, self.n))
        for i, (j, k) in enumerate(coords):
            if k >= 0:
                e = np.eye(3)[k % 3]
                if k < 3:
                    S[3:, i] = e
                else:  # about the body's origin at q_ref (a free joint's qpos position)
                    S[:3, i] = e
                    S[3:, i] = -np.cross(e, self.q_ref[j.qpos_adr : j.qpos_adr + 3])
                continue
            axis = self._data.xaxis[j.id].copy()
            if j.type == "hinge":
                S[:3, i] = axis
                S[3:, i] = -np.cross(axis, self._data.xanchor[j.id])
            else:
                S[3:, i] = axis
        self.S = S + 0.0  # no -0.0 in printed screws
        self.k = screw_scales(self.S)  # ‖ω_i‖, 0 for a slide

        # The POE coordinate just before each one on its path to the root (-1: none).
        self.prev = np.full(self.n, -1, dtype=np.int64)
        for i, (j, k) in enumerate(coords):
            if k > 0:
                self.prev[i] = i - 1
                continue
            chain = self._body_chain(int(mj.jnt_bodyid[j.id]), upto_jnt=j.id)
            self.prev[i] = chain[-1] if chain else -1
            if self.prev[i] >= i:  # exp_prefix needs parents first (MuJoCo's joint order)
                raise UnsupportedJointError(f"joint {j.name!r} precedes its parent joint")

        lo = np.full(self.n, -np.inf)
        hi = np.full(self.n, np.inf)
        for i, (j, k) in enumerate(coords):
            if k < 0 and j.range is not None:
                lo[i] = j.range[0] - self.q_ref[j.qpos_adr]
                hi[i] = j.range[1] - self.q_ref[j.qpos_adr]
        self.theta_lower, self.theta_upper = lo, hi
        self._frames: dict[str, FrameChain] = {}
        # Per frame spec: (first coordinate, qpos address, M) of the free joint that alone
        # moves it, or False (see base_coordinates).
        self._carriers: dict[str, tuple[int, int, np.ndarray] | bool] = {}

    # ------------------------------------------------------------------ structure
    def _body_chain(self, body: int, upto_jnt: int | None = None) -> list[int]:
        """POE joint indices from the root to ``body`` (before ``upto_jnt`` if given)."""
        mj = self.model.mj
        bodies = []
        b = body
        while b > 0:
            bodies.append(b)
            b = int(mj.body_parentid[b])
        out: list[int] = []
        for b in reversed(bodies):
            start, num = int(mj.body_jntadr[b]), int(mj.body_jntnum[b])
            for jid in range(start, start + num) if start >= 0 else ():
                if upto_jnt is not None and jid == upto_jnt:
                    return out
                out += self._index_of_jnt.get(jid, [])
        return out

    def frame(self, spec: str) -> FrameChain:
        """Home pose and chain of a frame (site, body or geom spec)."""
        cached = self._frames.get(spec)
        if cached is not None:
            return cached
        fr = self.model.frame(spec)
        mj = self.model.mj
        body = {
            "site": lambda i: int(mj.site_bodyid[i]),
            "body": lambda i: i,
            "geom": lambda i: int(mj.geom_bodyid[i]),
        }[fr.kind](fr.id)
        fc = FrameChain(spec, fr, frame_pose(self._data, fr), tuple(self._body_chain(body)))
        self._frames[spec] = fc
        return fc

    def chain_names(self, spec: str) -> list[str]:
        """Joint names of a frame's chain, root first."""
        return [self.joint_names[i] for i in self.frame(spec).chain]

    # ------------------------------------------------------------------ coordinates
    def theta(self, q: np.ndarray) -> np.ndarray:
        """POE coordinates of a qpos vector: θ = q − q_ref of the hinge and slide joints (and
        of a free joint's position); a free joint's XYZ Euler angles from its q_ref rotation."""
        q = self.model.check_q(q)
        for j in self.locked:
            size = 7 if j.type == "free" else 4
            a = j.qpos_adr
            if np.max(np.abs(q[a : a + size] - self.q_ref[a : a + size])) > _LOCK_TOL:
                raise UnsupportedJointError(
                    f"the POE model locks {j.type} joint {j.name!r} at its reference pose, but q "
                    f"moves it; rebuild the POE model at this q or use the QP solver"
                )
        th = np.empty(self.n)
        th[self._lin] = q[self._lin_adr] - self.q_ref[self._lin_adr]
        for i, a, R_ref_T in self._free_rot:
            th[i : i + 3] = _euler_xyz(quat_to_matrix(normalize(q[a : a + 4])) @ R_ref_T)
        return th

    def qpos(self, theta: np.ndarray) -> np.ndarray:
        """The qpos vector of POE coordinates θ (locked joints at their reference pose)."""
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.shape[0] != self.n:
            raise ConfigurationError(f"theta has {th.shape[0]} values, the POE model has {self.n}")
        q = self.q_ref.copy()
        q[self._lin_adr] += th[self._lin]
        for i, a, R_ref_T in self._free_rot:
            q[a : a + 4] = rotation_to_wxyz(_rot_xyz(th[i], th[i + 1], th[i + 2]) @ R_ref_T.T)
        return q

    def base_coordinates(
        self, spec: str, T_world_frame: np.ndarray
    ) -> tuple[int, np.ndarray] | None:
        """The six coordinates of the free joint that alone moves frame ``spec`` (the frame is
        fixed to a floating base), putting the frame at ``T_world_frame``: (index of the first
        coordinate, θ of the six); None when the frame's chain is not one free joint's.

        With T_world_frame = Trans(t) · Rot_{p_ref}(R) · M (module text), R = R_d M_Rᵀ and
        t = p_d − p_ref − R (M_p − p_ref).
        """
        carrier = self._carriers.get(spec)
        if carrier is None:
            fc = self.frame(spec)
            carrier = next(
                (
                    (self._free_index[j.id], j.qpos_adr, fc.M)
                    for j in self.free
                    if fc.chain == tuple(range(self._free_index[j.id], self._free_index[j.id] + 6))
                ),
                False,
            )
            self._carriers[spec] = carrier
        if carrier is False:
            return None
        i, adr, M = carrier
        R = T_world_frame[:3, :3] @ M[:3, :3].T
        p_ref = self.q_ref[adr : adr + 3]
        t = T_world_frame[:3, 3] - p_ref - R @ (M[:3, 3] - p_ref)
        return i, np.array([*t, *_euler_xyz(R)])

    # ------------------------------------------------------------------ kinematics
    # The tree FK and Jacobian are treeik.poe.kernels, the functions the Newton loop runs.
    def joint_transforms(self, theta: np.ndarray) -> np.ndarray:
        """Prefix products P_i = (∏ over the path to joint i, inclusive) e^[S]θ, shape (n, 4, 4)."""
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.shape[0] != self.n:
            raise ConfigurationError(f"theta has {th.shape[0]} values, the POE model has {self.n}")
        P = np.empty((self.n, 4, 4))
        exp_prefix(self.S, self.k, self.prev, th, P)
        return P

    def space_columns(self, P: np.ndarray) -> np.ndarray:
        """Space-Jacobian columns [Ad_{P_prev(i)}] S_i of every joint (6×n).

        In a tree the column of joint i is the same for every frame whose chain holds i.
        """
        cols = np.empty((6, self.n))
        space_columns(self.S, P, cols)
        return cols

    def fk(self, theta: np.ndarray, spec: str) -> np.ndarray:
        """T_world_frame(θ) = (∏_{chain} e^[S_i]θ_i) M."""
        return self.fk_jacobians(theta, [spec], jacobians=False)[0][spec]

    def jacobian_space(self, theta: np.ndarray, spec: str) -> np.ndarray:
        """Space Jacobian (6×n, rows [ω; v]) of one frame; columns off its chain are zero."""
        return self.fk_jacobians(theta, [spec])[1][spec]

    def fk_jacobians(
        self, theta: np.ndarray, specs: list[str], jacobians: bool = True
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Poses and space Jacobians of several frames from one pass over the tree."""
        P = self.joint_transforms(theta)
        fcs = [self.frame(spec) for spec in specs]
        T = np.empty((len(fcs), 4, 4))
        last = np.array([fc.chain[-1] if fc.chain else -1 for fc in fcs], dtype=np.int64)
        frame_poses(P, last, np.array([fc.M for fc in fcs]).reshape(-1, 4, 4), T)
        poses = {spec: T[g] for g, spec in enumerate(specs)}
        jacs: dict[str, np.ndarray] = {}
        if jacobians:
            cols = self.space_columns(P)
            for spec, fc in zip(specs, fcs, strict=True):
                J = np.zeros((6, self.n))
                idx = list(fc.chain)
                J[:, idx] = cols[:, idx]
                jacs[spec] = J
        return poses, jacs


_FREE_AXES = ("x", "y", "z", "rx", "ry", "rz")


def _rot_xyz(a: float, b: float, c: float) -> np.ndarray:
    """R_x(a) R_y(b) R_z(c)."""
    ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
    cc, sc = math.cos(c), math.sin(c)
    return np.array(
        [
            [cb * cc, -cb * sc, sb],
            [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
            [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb],
        ]
    )


def _euler_xyz(R: np.ndarray) -> tuple[float, float, float]:
    """(a, b, c) with R = R_x(a) R_y(b) R_z(c), b in [−π/2, π/2] (at |b| = π/2: c = 0)."""
    sb = min(max(float(R[0, 2]), -1.0), 1.0)
    b = math.asin(sb)
    if abs(sb) < 1.0 - 1e-12:
        return math.atan2(-R[1, 2], R[2, 2]), b, math.atan2(-R[0, 1], R[0, 0])
    return math.atan2(R[2, 1], R[1, 1]), b, 0.0  # gimbal lock: a + c only
