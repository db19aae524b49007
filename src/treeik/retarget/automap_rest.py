"""The robot in its rest pose as the automatic map reads it (:mod:`treeik.retarget.automap`):
its tree, joint anchors and axes, and its geoms' bounding boxes, in a frame whose z is the
model's up; and what the search finds (:class:`Landmark`) or refuses (:class:`NotHumanoidError`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from treeik.errors import MapError
from treeik.model import RobotModel
from treeik.retarget.floor import judged_geoms
from treeik.rotations import shortest_rotation

__all__ = [
    "BALL",
    "FREE",
    "HINGE",
    "Landmark",
    "NotHumanoidError",
    "RestPose",
    "drive_bodies",
    "robot_root",
    "segment_geoms",
    "turn_to_z",
]

HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
BALL = int(mujoco.mjtJoint.mjJNT_BALL)
FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_EQ_JOINT = int(mujoco.mjtEq.mjEQ_JOINT)


class NotHumanoidError(MapError):
    """The model has no humanoid structure (the message names what is missing)."""


@dataclass(frozen=True)
class Landmark:
    """One found point of the robot.

    Attributes:
        body: body id that carries the point.
        point: ``(3,)`` world position in the rest pose [m].
        why: one line on how it was found (written as the map file's comment).
    """

    body: int
    point: np.ndarray
    why: str


class RestPose:
    """The model in its rest pose: tree, joints and geoms in world coordinates."""

    def __init__(self, model: RobotModel, up: Sequence[float] = (0.0, 0.0, 1.0)) -> None:
        mj = self.mj = model.mj
        self.name = model.name
        lo, hi = model.lower_upper()
        data = mujoco.MjData(mj)
        data.qpos[:] = np.clip(model.qpos0, lo, hi)
        mujoco.mj_kinematics(mj, data)
        # Everything below is in a frame whose z is the model's up (Rw: world -> that frame).
        self.Rw = turn_to_z(np.asarray(up, float))
        Rw = self.Rw
        self.xpos = data.xpos @ Rw.T
        self.xmat = Rw @ data.xmat.reshape(-1, 3, 3)
        self.xanchor = data.xanchor @ Rw.T
        self.xaxis = data.xaxis @ Rw.T
        geom_xpos = data.geom_xpos @ Rw.T
        geom_xmat = Rw @ data.geom_xmat.reshape(-1, 3, 3)
        self.forward = np.array([1.0, 0.0, 0.0])  # set by _find
        #: The geoms the floor figures judge (collision geoms, else all).
        self.judged = set(judged_geoms(mj)[0].tolist())
        self.parent = mj.body_parentid.copy()
        self.children: list[list[int]] = [[] for _ in range(mj.nbody)]
        for b in range(1, mj.nbody):
            self.children[self.parent[b]].append(b)
        #: Drive bodies (:func:`drive_bodies`): no limb ends in one, no hand branches at one.
        self.drives = drive_bodies(mj, self.children)
        # Lowest/highest point of each body's own geoms (world bounding-box corners).
        self.low = np.full(mj.nbody, np.inf)
        self.high = np.full(mj.nbody, -np.inf)
        self.geoms: list[list[int]] = [[] for _ in range(mj.nbody)]
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        self.corners = np.zeros((mj.ngeom, 8, 3))
        for g in range(mj.ngeom):
            b = int(mj.geom_bodyid[g])
            if b == 0 or int(mj.geom_type[g]) == _PLANE:
                continue
            R = geom_xmat[g]
            c, h = mj.geom_aabb[g, :3], mj.geom_aabb[g, 3:]
            self.corners[g] = geom_xpos[g] + (c + signs * h) @ R.T
            self.geoms[b].append(g)
            self.low[b] = min(self.low[b], self.corners[g, :, 2].min())
            self.high[b] = max(self.high[b], self.corners[g, :, 2].max())

    def joints(self, b: int) -> list[int]:
        adr, num = int(self.mj.body_jntadr[b]), int(self.mj.body_jntnum[b])
        return [j for j in range(adr, adr + num) if int(self.mj.jnt_type[j]) != FREE]

    def path(self, a: int, b: int) -> list[int]:
        """Bodies from ``a`` (excluded) down to its descendant ``b`` (included)."""
        out = []
        while b != a:
            out.append(b)
            b = int(self.parent[b])
            if b == 0 and a != 0:
                raise ValueError("not a descendant")
        return out[::-1]

    def ancestors(self, b: int) -> list[int]:
        out = [b]
        while b:
            b = int(self.parent[b])
            out.append(b)
        return out

    def lca(self, a: int, b: int) -> int:
        up = set(self.ancestors(a))
        return next(x for x in self.ancestors(b) if x in up)

    def subtree(self, b: int) -> list[int]:
        out, todo = [], [b]
        while todo:
            x = todo.pop()
            out.append(x)
            todo.extend(self.children[x])
        return out

    def path_joints(self, a: int, b: int) -> list[int]:
        return [j for x in self.path(a, b) for j in self.joints(x)]

    def anchor(self, j: int) -> np.ndarray:
        return self.xanchor[j].copy()

    def axis(self, j: int) -> np.ndarray:
        return self.xaxis[j] / np.linalg.norm(self.xaxis[j])

    def body_name(self, b: int) -> str:
        name = self.mj.body(b).name
        if not name:
            raise MapError(
                f"model {self.name!r}: body {b} (a landmark) has no name; name it in the MJCF"
            )
        return name

    def local(self, b: int, p: np.ndarray) -> np.ndarray:
        """World point ``p`` in body ``b``'s axes."""
        return self.xmat[b].T @ (p - self.xpos[b])


def drive_bodies(mj: mujoco.MjModel, children: list[list[int]]) -> set[int]:
    """Leaf bodies whose every joint a joint equality couples to a joint of another body: a
    ToddlerBot's gear beside each driven hinge (shoulder, elbow and wrist), whose drive turns
    with it. Read as limbs, they cut its arms at the shoulder (two jointed branches: fingers)."""
    partners: dict[int, set[int]] = {}  # joint -> bodies of the joints coupled to it
    for e in range(mj.neq):
        j1, j2 = int(mj.eq_obj1id[e]), int(mj.eq_obj2id[e])
        if int(mj.eq_type[e]) != _EQ_JOINT or j2 < 0:  # j2 < 0: a joint held at a value
            continue
        partners.setdefault(j1, set()).add(int(mj.jnt_bodyid[j2]))
        partners.setdefault(j2, set()).add(int(mj.jnt_bodyid[j1]))
    out = set()
    for b in range(1, mj.nbody):
        adr, num = int(mj.body_jntadr[b]), int(mj.body_jntnum[b])
        if children[b] or num == 0:
            continue
        if all(partners.get(j, set()) - {b} for j in range(adr, adr + num)):
            out.add(b)
    return out


def turn_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation taking the unit vector ``up`` (an axis direction) to +z: the smallest
    (:func:`~treeik.rotations.shortest_rotation`; −z turns half a turn about y)."""
    return shortest_rotation(up, np.array([0.0, 0.0, 1.0]))


def robot_root(rest: RestPose) -> int:
    mj = rest.mj
    free = [int(mj.jnt_bodyid[j]) for j in range(mj.njnt) if int(mj.jnt_type[j]) == FREE]
    cands = free or rest.children[0]
    if not cands:
        raise NotHumanoidError(f"model {rest.name!r} is not a humanoid: it has no bodies")
    return max(cands, key=lambda b: sum(len(rest.joints(x)) for x in rest.subtree(b)))


def segment_geoms(rest: RestPose, b: int, *, stop: set[int] | None = None) -> list[int]:
    """Geoms of body ``b`` and all its descendants (except subtrees rooted in ``stop``)."""
    out = []
    todo = [b]
    while todo:
        x = todo.pop()
        out.extend(rest.geoms[x])
        todo.extend(c for c in rest.children[x] if not stop or c not in stop)
    return out
