"""An automatic retargeting map for any humanoid MJCF, from its kinematic tree and rest pose.

Names are never read (robots name links by part numbers, abbreviations and their makers'
languages). In the rest pose (qpos0 within the joint ranges), with MuJoCo's z up (a model
that is a humanoid only with y or x up, as dm_control's CMU humanoid, is read that way):

* **Legs** are the two jointed chains (two joints or more each) that end lowest, in the bodies
  whose geoms reach lowest, branching from one body: that body is the **pelvis** (the free-joint
  body on most robots, the root of a fixed-base one; on gymnasium's humanoid, whose free body is
  the chest, the body below the waist). The lateral axis runs hip to hip; **forward** is where
  the knees flex away from (their larger range), else where the feet reach farther past the
  ankles, else the pelvis body's x axis; left = up x forward.
* **Knee / elbow**: the hinge across the limb (its axis at least 60° from the limb's segments
  on both sides) farthest from both ends: from the point nearest the joint axes before it and
  from the far end of the chain.
* **Hip / shoulder / ankle / wrist / neck**: the point nearest, in least squares, to the axes of
  the run of joints next to the knee (elbow, skull) that share one point within tolerance; two
  parallel axes apart (an ankle pitch and a toe) never share one. Axes locate a joint whatever
  body carries it: a Unitree G1's hip-pitch, -roll and -yaw bodies are 16 cm apart while their
  axes pass within 2 cm of one point; the body "with the largest spread" would put the hip at
  one motor's housing. A clavicle joint is not in the shoulder's run, and a forearm twist
  alone (a Fourier N1's wrist yaw) is no wrist. A hip more than 2 cm beside the shank's line
  is moved sideways (along the knee axis) onto it (a Unitree H1's hip-yaw and -roll axes are
  11 cm medial of its leg).
* **Feet**: the sole is the lowest point of the foot's geoms (boxes, spheres, capsules, meshes:
  their bounding boxes); a toe is a jointed body on the floor below a foot on the floor. The toe
  point is the toe joint, or on a rigid foot longer than 1.5 times its width the ball of the
  foot (0.78 of its length from the heel, half its thickness and at most a third of the ankle's
  height above the sole). A foot without an ankle joint follows the centre of its lowest geom.
* **Arms** are the two other jointed chains branching from one body, the **chest**, ending
  left and right of the pelvis, each cut at its hand (the first body where fingers branch). The
  chest point is the middle of the shoulder line. A hand without a wrist joint follows the
  forearm's farthest geom: a round hand's centre, a forearm shell's far end.
* **Head**: the highest geom outside legs and arms; its point is the neck joints' common point,
  or without neck joints the bottom of that geom (a third of the way from the shoulders to its
  top when it is the trunk's own shell).

A model without two legs, two arms above them (a quadruped's "arms" reach the floor), a knee or
an elbow is refused with :class:`NotHumanoidError` naming what is missing.
:func:`map_text` writes the map as an ordinary TOML map file, commented with these reasons.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from treeik.errors import MapError
from treeik.model import RobotModel
from treeik.retarget.mapping import RetargetMap, bundled_map, detect_dialect, parse_map

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "Landmark",
    "NotHumanoidError",
    "automatic_map",
    "default_map",
    "find_landmarks",
    "map_text",
]

#: [rad]: a knee or elbow axis is at least this far (60°) from the limb's segments.
SWING_MIN_ANGLE = np.pi / 3
#: A joint joins a cluster (hip, ankle, ...) while every axis of the run stays within
#: max(CLUSTER_TOL_M, CLUSTER_TOL_FRACTION x the cluster's distance to the knee/elbow) of
#: the run's common point [m].
CLUSTER_TOL_M = 0.03
CLUSTER_TOL_FRACTION = 0.1
#: The two feet's lowest points differ by at most this share of the robot's height.
FEET_LEVEL_FRACTION = 0.15
#: [m]: a hip farther than this beside the shank's line is moved onto it.
HIP_SIDEWAYS_M = 0.02
#: The hip moves sideways onto the shank's line when that is at most this share of the thigh
#: away.
STRAIGHT_LEG_FRACTION = 0.35
#: A humanoid's hands stay above this share of its height over the soles (a quadruped's
#: front legs do not).
HANDS_ABOVE_FRACTION = 0.2
#: Rigid feet longer than this many times their width get a toe (ball of the foot) point.
TOE_ASPECT = 1.5
#: [m]: a toe body and its foot both reach this close to the sole's height.
TOE_FLOOR_M = 0.01
#: Ball of the foot: share of the foot's length from the heel, share of the ankle's height.
BALL_LENGTH_FRACTION = 0.78
BALL_HEIGHT_FRACTION = 1.0 / 3.0

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)

#: Source joints of each landmark per dialect (the bundled maps' choices).
_SOURCES: dict[str, dict[str, str]] = {
    "cmu": {"chest": "Spine1", "toe": "ToeBase"},
    "lafan1": {"chest": "Spine2", "toe": "Toe"},
}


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


# ---------------------------------------------------------------------- geometry helpers
class _Rest:
    """The model in its rest pose: tree, joints and geoms in world coordinates."""

    def __init__(self, model: RobotModel, up: Sequence[float] = (0.0, 0.0, 1.0)) -> None:
        mj = self.mj = model.mj
        self.name = model.name
        lo, hi = model.lower_upper()
        data = mujoco.MjData(mj)
        data.qpos[:] = np.clip(model.qpos0, lo, hi)
        mujoco.mj_kinematics(mj, data)
        # Everything below is in a frame whose z is the model's up (Rw: world -> that frame).
        self.Rw = _turn_to_z(np.asarray(up, float))
        Rw = self.Rw
        self.xpos = data.xpos @ Rw.T
        self.xmat = Rw @ data.xmat.reshape(-1, 3, 3)
        self.xanchor = data.xanchor @ Rw.T
        self.xaxis = data.xaxis @ Rw.T
        geom_xpos = data.geom_xpos @ Rw.T
        geom_xmat = Rw @ data.geom_xmat.reshape(-1, 3, 3)
        self.forward = np.array([1.0, 0.0, 0.0])  # set by _find
        self.parent = mj.body_parentid.copy()
        self.children: list[list[int]] = [[] for _ in range(mj.nbody)]
        for b in range(1, mj.nbody):
            self.children[self.parent[b]].append(b)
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
        return [j for j in range(adr, adr + num) if int(self.mj.jnt_type[j]) != _FREE]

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


def _turn_to_z(up: np.ndarray) -> np.ndarray:
    """A rotation taking the unit vector ``up`` (an axis direction) to +z."""
    z = np.array([0.0, 0.0, 1.0])
    if up @ z > 0.999:
        return np.eye(3)
    if up @ z < -0.999:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(up, z)
    k /= np.linalg.norm(k)
    c = float(up @ z)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sqrt(1 - c * c) * K + (1 - c) * K @ K


def _nearest_point(rest: _Rest, joints: Sequence[int]) -> tuple[np.ndarray, float]:
    """The point nearest (least squares) to the joints' axes (a ball joint: its centre), and
    the largest distance from it to one of them [m]."""
    A = np.zeros((3, 3))
    rhs = np.zeros(3)
    anchors = np.array([rest.anchor(j) for j in joints])
    for j, a in zip(joints, anchors, strict=True):
        if int(rest.mj.jnt_type[j]) == _HINGE:
            u = rest.axis(j)
            P = np.eye(3) - np.outer(u, u)
        else:
            P = np.eye(3)
        A += P
        rhs += P @ a
    eps = 1e-6  # directions no axis fixes (one axis alone) take the anchors' mean
    p = np.linalg.solve(A + eps * np.eye(3), rhs + eps * anchors.mean(axis=0))
    return p, max(_line_distance(rest, j, p) for j in joints)


def _line_distance(rest: _Rest, j: int, p: np.ndarray) -> float:
    r = p - rest.anchor(j)
    if int(rest.mj.jnt_type[j]) == _HINGE:
        u = rest.axis(j)
        r = r - u * (u @ r)
    return float(np.linalg.norm(r))


def _cluster(rest: _Rest, joints: Sequence[int], pivot: np.ndarray) -> list[int]:
    """The longest run of ``joints`` (in the given order) whose axes share one point within
    tolerance; the tolerance grows with the run's distance to ``pivot`` (the knee or elbow)."""
    run: list[int] = []
    for j in joints:
        if int(rest.mj.jnt_type[j]) not in (_HINGE, _BALL):
            continue
        p, spread = _nearest_point(rest, [*run, j])
        tol = max(CLUSTER_TOL_M, CLUSTER_TOL_FRACTION * float(np.linalg.norm(p - pivot)))
        if run and (spread > tol or _parallel_apart(rest, run, j)):
            break
        run.append(j)
    return run


def _is_twist(rest: _Rest, j: int, near: np.ndarray) -> bool:
    """Whether hinge ``j``'s axis runs along the segment from ``near`` to its anchor (within
    30°): it turns the limb about itself."""
    d = rest.anchor(j) - near
    n = float(np.linalg.norm(d))
    return int(rest.mj.jnt_type[j]) == _HINGE and n > 1e-6 and abs(rest.axis(j) @ d) / n > 0.87


def _parallel_apart(rest: _Rest, run: Sequence[int], j: int) -> bool:
    """Whether hinge ``j`` is parallel to one of ``run`` but not on its line: two such axes
    never meet, so they are two joints (an ankle and a toe), not one joint centre."""
    if int(rest.mj.jnt_type[j]) != _HINGE:
        return False
    u = rest.axis(j)
    for i in run:
        parallel = int(rest.mj.jnt_type[i]) == _HINGE and abs(rest.axis(i) @ u) > 0.95
        if parallel and _line_distance(rest, i, rest.anchor(j)) > CLUSTER_TOL_M / 2:
            return True
    return False


def _swing_joint(rest: _Rest, joints: Sequence[int], end: np.ndarray) -> int:
    """The hinge across the limb farthest from both of its ends (knee, elbow), or -1.

    The limb's near end, seen from a candidate, is the point nearest all joint axes before
    it (the hip or shoulder even when those joints' bodies are spread out, as on a G1); the
    far end is ``end``."""
    best, best_d = -1, 0.0
    cos_max = np.cos(SWING_MIN_ANGLE)
    for i, j in enumerate(joints):
        if int(rest.mj.jnt_type[j]) != _HINGE or i == 0:
            continue
        start, _ = _nearest_point(rest, joints[:i])
        p, u = rest.anchor(j), rest.axis(j)
        d_in, d_out = p - start, end - p
        n_in, n_out = np.linalg.norm(d_in), np.linalg.norm(d_out)
        if n_in < 1e-6 or n_out < 1e-6:
            continue
        if abs(u @ d_in) / n_in > cos_max or abs(u @ d_out) / n_out > cos_max:
            continue  # a twist joint (yaw along the limb), not a knee
        d = min(n_in, n_out)
        if d > best_d:
            best, best_d = j, d
    return best


def _on_axis_nearest(rest: _Rest, j: int, q: np.ndarray) -> np.ndarray:
    """The point of hinge ``j``'s axis nearest to ``q`` (a knee above its ankle)."""
    p, u = rest.anchor(j), rest.axis(j)
    return p + u * (u @ (q - p))


# ---------------------------------------------------------------------- the search
def _robot_root(rest: _Rest) -> int:
    mj = rest.mj
    free = [int(mj.jnt_bodyid[j]) for j in range(mj.njnt) if int(mj.jnt_type[j]) == _FREE]
    cands = free or rest.children[0]
    if not cands:
        raise NotHumanoidError(f"model {rest.name!r} is not a humanoid: it has no bodies")
    return max(cands, key=lambda b: sum(len(rest.joints(x)) for x in rest.subtree(b)))


def _segment_geoms(rest: _Rest, b: int, *, stop: set[int] | None = None) -> list[int]:
    """Geoms of body ``b`` and all its descendants (except subtrees rooted in ``stop``)."""
    out = []
    todo = [b]
    while todo:
        x = todo.pop()
        out.extend(rest.geoms[x])
        todo.extend(c for c in rest.children[x] if not stop or c not in stop)
    return out


def _find_feet(rest: _Rest, bodies: list[int]) -> tuple[int, int, int]:
    """(pelvis, foot end 1, foot end 2)."""
    low = [b for b in sorted(bodies, key=lambda b: rest.low[b]) if np.isfinite(rest.low[b])]
    if not low:
        raise NotHumanoidError(f"model {rest.name!r} is not a humanoid: it has no geoms")
    top = max(rest.high[b] for b in bodies if np.isfinite(rest.high[b]))
    height = top - rest.low[low[0]]
    for i, b1 in enumerate(low):
        if rest.low[b1] - rest.low[low[0]] > FEET_LEVEL_FRACTION * height:
            break
        for b2 in low[i + 1 :]:
            if rest.low[b2] - rest.low[b1] > FEET_LEVEL_FRACTION * height:
                break
            a = rest.lca(b1, b2)
            if a in (b1, b2):
                continue
            if len(rest.path_joints(a, b1)) >= 2 and len(rest.path_joints(a, b2)) >= 2:
                return a, b1, b2
    raise NotHumanoidError(
        f"model {rest.name!r} is not a humanoid: no two legs (two chains of 2+ joints that "
        "branch from one body and end lowest, at one height)"
    )


def _cut_at_hand(rest: _Rest, a: int, b: int) -> int:
    """The last body on the path ``a`` → ``b`` before the chain branches into fingers."""
    for x in rest.path(a, b):
        jointed = [c for c in rest.children[x] if any(rest.joints(y) for y in rest.subtree(c))]
        if len(jointed) >= 2:
            return x
    return b


def _find_arms(
    rest: _Rest, bodies: list[int], pelvis: int, left: np.ndarray
) -> tuple[int, int, int]:
    """(chest, hand end 1, hand end 2): the longest pair of jointed chains on both sides."""
    origin = rest.xpos[pelvis]
    side = {b: float(left @ (rest.xpos[b] - origin)) for b in bodies}
    best, best_len = None, 0.0
    for x in bodies:
        if side[x] < 0.03:
            continue
        for y in bodies:
            if side[y] > -0.03 or y == x:
                continue
            a = rest.lca(x, y)
            if a in (x, y):
                continue
            if len(rest.path_joints(a, x)) < 2 or len(rest.path_joints(a, y)) < 2:
                continue
            length = 0.0
            for end in (x, y):
                pts = [rest.xpos[a]] + [rest.xpos[c] for c in rest.path(a, end)]
                length += float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
            if length > best_len:
                best, best_len = (a, x, y), length
    if best is None:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: no two arms (two chains of 2+ joints "
            "branching from one body above the legs, one on each side)"
        )
    a, x, y = best
    return a, _cut_at_hand(rest, a, x), _cut_at_hand(rest, a, y)


def _limb(
    rest: _Rest, top: int, end: int, kind: str, landmarks: dict[str, Landmark], side: str
) -> list[int]:
    """Hip/knee/ankle (``kind="leg"``) or shoulder/elbow/wrist (``"arm"``) of one limb, put
    into ``landmarks``; returns the limb's joints after the last cluster (toe candidates)."""
    toes: list[int] = []
    if kind == "leg":
        # A toe: a jointed body on the floor whose parent (the foot) is on the floor too.
        path = rest.path(top, end)
        on_floor = [rest.low[b] - rest.low[end] < TOE_FLOOR_M for b in path]
        if len(path) >= 3 and on_floor[-1] and on_floor[-2] and rest.joints(path[-1]):
            toes = rest.joints(path.pop())
        end = path[-1]
    joints = rest.path_joints(top, end)
    names = ("hip", "knee", "ankle") if kind == "leg" else ("shoulder", "elbow", "wrist")
    start = rest.anchor(joints[0])  # only to pick the far end of the last geoms
    if kind == "leg":
        geoms = _segment_geoms(rest, end)
        pts = rest.corners[geoms].reshape(-1, 3)
        far = pts[np.argmin(pts[:, 2])]
    else:
        geoms = _segment_geoms(rest, end)
        pts = np.vstack([rest.xpos[end][None], rest.corners[geoms].reshape(-1, 3)])
        far = pts[np.argmax(np.linalg.norm(pts - start, axis=1))]
    mid = _swing_joint(rest, joints, far)
    if mid < 0:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: the {side} {kind} ending at body "
            f"{rest.mj.body(end).name!r} has no {names[1]} (a hinge across the limb between "
            f"{names[0]} and {names[2]})"
        )
    k = joints.index(mid)
    mid_p = rest.anchor(mid)
    before = _cluster(rest, joints[:k][::-1], mid_p)
    if not before:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: the {side} {kind} has no joint above its "
            f"{names[1]} (no {names[0]})"
        )
    p_top, top_spread = _nearest_point(rest, before)
    top_body = int(rest.mj.jnt_bodyid[before[0]])  # the last joint before the knee/elbow
    landmarks[f"{side}_{names[0]}"] = Landmark(
        top_body,
        p_top,
        f"the {names[0]}: nearest point to the axes of its {len(before)} joint(s) "
        f"(within {top_spread * 1000:.0f} mm of each)",
    )
    after = _cluster(rest, joints[k + 1 :], mid_p)
    if kind == "arm" and after and all(_is_twist(rest, j, mid_p) for j in after):
        after = []  # a forearm twist (an N1's wrist yaw) fixes no wrist point: as if rigid
    if after:
        p_end, spread = _nearest_point(rest, after)
        end_body = int(rest.mj.jnt_bodyid[after[-1]])
        why = (
            f"the {names[2]}: nearest point to the axes of its {len(after)} joint(s) "
            f"(within {spread * 1000:.0f} mm of each)"
        )
    else:
        # No joint after the knee/elbow: the foot or hand is rigid; follow its geometry.
        stop = {int(rest.mj.jnt_bodyid[j]) for j in toes}
        geoms = _segment_geoms(rest, int(rest.mj.jnt_bodyid[mid]), stop=stop)
        if not geoms:
            raise NotHumanoidError(
                f"model {rest.name!r} is not a humanoid: the {side} {kind} has no geometry "
                f"past its {names[1]} (no {'foot' if kind == 'leg' else 'hand'})"
            )
        if kind == "leg":
            g = min(geoms, key=lambda g: rest.corners[g, :, 2].min())
            why = f"no {names[2]} joint: the centre of the foot's lowest geom"
        else:
            g = max(
                geoms, key=lambda g: float(np.linalg.norm(rest.corners[g].mean(axis=0) - mid_p))
            )
            why = f"no {names[2]} joint: the centre of the forearm's farthest geom"
        p_end = rest.corners[g].mean(axis=0)
        if kind == "arm":
            # A forearm shell (longer along the forearm than twice its width) ends at the
            # wrist: its far end; a round hand (a sphere) is followed at its centre.
            u = (p_end - mid_p) / max(float(np.linalg.norm(p_end - mid_p)), 1e-9)
            v = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
            v /= np.linalg.norm(v)
            c = rest.corners[g]
            width = max(np.ptp(c @ v), np.ptp(c @ np.cross(u, v)))
            if np.ptp(c @ u) > 2 * width:
                p_end = p_end + u * (float((c @ u).max()) - p_end @ u)
                why = f"no {names[2]} joint: the far end of the forearm's farthest geom"
        end_body = int(rest.mj.geom_bodyid[g])
    p_mid = _on_axis_nearest(rest, mid, p_end)
    landmarks[f"{side}_{names[1]}"] = Landmark(
        int(rest.mj.jnt_bodyid[mid]),
        p_mid,
        f"the {names[1]}: the hinge across the limb farthest from both of its ends, at the "
        f"point of its axis nearest the {names[2]}",
    )
    if kind == "leg":
        # A hip more than HIP_SIDEWAYS_M beside the shank's line is moved sideways (along the
        # knee axis) onto it: a Unitree H1's hip-yaw and -roll axes are 11 cm medial of its
        # leg. Not fore and aft: a knee bent in the rest pose (an Apptronik Apollo's) tilts
        # the shank so. Closer, the axes are the hip (gymnasium's thigh slants 1 cm inward).
        d = (p_mid - p_end) / max(float(np.linalg.norm(p_mid - p_end)), 1e-9)
        on_line = p_mid + d * float((p_top - p_mid) @ d)
        a = rest.axis(mid)
        shift = a * float((on_line - p_top) @ a)
        off = float(np.linalg.norm(shift))
        if HIP_SIDEWAYS_M < off < STRAIGHT_LEG_FRACTION * np.linalg.norm(p_top - p_mid):
            landmarks[f"{side}_hip"] = Landmark(
                top_body,
                p_top + shift,
                f"the hip: nearest point to the axes of its {len(before)} joint(s) (within "
                f"{top_spread * 1000:.0f} mm of each), moved {np.linalg.norm(shift) * 1000:.0f} mm "
                "sideways onto the shank's line",
            )
    landmarks[f"{side}_{names[2]}"] = Landmark(end_body, p_end, why)
    return joints[k + 1 + len(after) :] + toes


def _toe(
    rest: _Rest, rest_joints: list[int], foot: int, landmarks: dict[str, Landmark], side: str
) -> None:
    ankle = landmarks[f"{side}_ankle"]
    fwd = rest.forward
    lat = np.cross([0.0, 0.0, 1.0], fwd)
    pts = rest.corners[_segment_geoms(rest, foot)].reshape(-1, 3)
    along, across = pts @ fwd, pts @ lat
    mid_lat = 0.5 * (across.min() + across.max())  # the foot's mid-line
    # A toe joint: after the ankle on the path, or any hinge below the foot body.
    cands = [j for j in rest_joints if int(rest.mj.jnt_type[j]) == _HINGE]
    if not cands:
        for b in rest.subtree(foot)[1:]:
            cands += [j for j in rest.joints(b) if int(rest.mj.jnt_type[j]) == _HINGE]
    cands = [j for j in cands if abs(rest.axis(j) @ lat) > 0.7]
    cands = [j for j in cands if (rest.anchor(j) - ankle.point) @ fwd > 0.02]
    if cands:
        j = cands[0]
        p, u = rest.anchor(j), rest.axis(j)
        p = p - u * ((p @ lat - mid_lat) / (u @ lat))
        landmarks[f"{side}_toe"] = Landmark(
            int(rest.mj.jnt_bodyid[j]), p, "the toe joint's axis at the foot's mid-line"
        )
        return
    length, width = np.ptp(along), np.ptp(across)
    if length < TOE_ASPECT * width:
        return  # a round foot: no toe to follow
    sole = pts[:, 2].min()
    up = 0.5 * (pts[:, 2].max() - sole)  # half the foot's thickness
    if ankle.why.startswith("the ankle"):  # a real ankle joint: at most a third of its height
        up = min(up, BALL_HEIGHT_FRACTION * (ankle.point[2] - sole))
    p = fwd * (along.min() + BALL_LENGTH_FRACTION * length) + lat * mid_lat
    p[2] = sole + max(up, 0.0)
    landmarks[f"{side}_toe"] = Landmark(
        foot,
        p,
        f"the ball of the foot: {BALL_LENGTH_FRACTION:.2f} of its {length * 1000:.0f} mm from "
        f"the heel, {p[2] - sole:.3f} m above the sole (half the foot's thickness, at most a "
        "third of the ankle's height)",
    )


#: Up directions tried in turn: MuJoCo's z first; then models drawn y-up or x-up (dm_control's
#: CMU humanoid stands along +y in its own file).
_UPS = ((0, 0, 1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, -1))


def find_landmarks(model: RobotModel) -> dict[str, Landmark]:
    """The humanoid's landmarks (module docstring): ``pelvis``, ``chest``, ``head`` (when it
    has one) and per side (``left_``/``right_``) ``hip``, ``knee``, ``ankle``, ``toe`` (when the
    foot has one), ``shoulder``, ``elbow``, ``wrist``.

    Raises:
        NotHumanoidError: no two legs, no two arms above them, a limb without knee or elbow.
    """
    rest, lm = _search(model)
    return {k: Landmark(v.body, rest.Rw.T @ v.point, v.why) for k, v in lm.items()}


def _search(model: RobotModel) -> tuple[_Rest, dict[str, Landmark]]:
    """The landmarks in the frame of the first up direction in which the model is a humanoid
    (the error of z up when none is)."""
    first: NotHumanoidError | None = None
    for up in _UPS:
        rest = _Rest(model, up)
        try:
            return rest, _find(rest)
        except NotHumanoidError as exc:
            first = first or exc
    assert first is not None
    raise first


def _find(rest: _Rest) -> dict[str, Landmark]:
    root = _robot_root(rest)
    bodies = rest.subtree(root)
    pelvis, f1, f2 = _find_feet(rest, bodies)
    landmarks: dict[str, Landmark] = {
        "pelvis": Landmark(
            pelvis,
            rest.xpos[pelvis].copy(),
            "the pelvis: the body both legs branch from, at its origin",
        )
    }
    legs, toes = {}, {}
    for f in (f1, f2):
        toes[f] = _limb(rest, pelvis, f, "leg", landmarks, "leg")
        legs[f] = {k[4:]: landmarks.pop(k) for k in list(landmarks) if k.startswith("leg_")}
        hip, knee, ankle = (legs[f][k].point for k in ("hip", "knee", "ankle"))
        if hip[2] - ankle[2] < 0.5 * (np.linalg.norm(hip - knee) + np.linalg.norm(knee - ankle)):
            raise NotHumanoidError(
                f"model {rest.name!r} is not a humanoid: its lowest limbs do not stand (hips "
                "not above the ankles in the rest pose)"
            )
    # Lateral axis: hip to hip; forward: the way the knees flex (or the feet point, or the
    # pelvis body's x axis, MuJoCo's convention); left = up x forward.
    lateral = legs[f1]["hip"].point - legs[f2]["hip"].point
    lateral[2] = 0.0
    if np.linalg.norm(lateral) < 0.02:  # [m]
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: its two legs are not side by side"
        )
    lateral /= np.linalg.norm(lateral)
    fwd = np.cross(lateral, [0.0, 0.0, 1.0])
    rest.forward = fwd if _facing(rest, pelvis, legs, fwd) >= 0 else -fwd
    left = np.cross([0.0, 0.0, 1.0], rest.forward)
    s1 = left @ (legs[f1]["hip"].point - legs[f2]["hip"].point)
    lf, rf = (f1, f2) if s1 > 0 else (f2, f1)
    for side, f in (("left", lf), ("right", rf)):
        for k, v in legs[f].items():
            landmarks[f"{side}_{k}"] = v
        _toe(rest, toes[f], landmarks[f"{side}_ankle"].body, landmarks, side)
    # Arms: among the bodies outside both legs.
    leg_bodies = set()
    for f in (f1, f2):
        leg_bodies.update(rest.subtree(rest.path(pelvis, f)[0]))
    others = [b for b in bodies if b not in leg_bodies]
    chest, h1, h2 = _find_arms(rest, others, pelvis, left)
    sole = min(rest.low[f1], rest.low[f2])
    height = max(rest.high[b] for b in bodies if np.isfinite(rest.high[b])) - sole
    for h in (h1, h2):
        geoms = _segment_geoms(rest, rest.path(chest, h)[0])
        lowest = min((rest.corners[g, :, 2].min() for g in geoms), default=rest.xpos[h][2])
        if lowest - sole < HANDS_ABOVE_FRACTION * height:
            raise NotHumanoidError(
                f"model {rest.name!r} is not a humanoid: besides two legs, two more limbs reach "
                f"the floor (no arms above the legs: a quadruped?)"
            )
    for side, h in (("left", h1), ("right", h2)):
        _limb(rest, chest, h, "arm", landmarks, side)
    centre = 0.5 * (landmarks["left_shoulder"].point + landmarks["right_shoulder"].point)
    landmarks["chest"] = Landmark(
        chest, centre, "the chest: the body both arms branch from, at the shoulder line's centre"
    )
    arm_bodies = set()
    for h in (h1, h2):
        arm_bodies.update(rest.subtree(rest.path(chest, h)[0]))
    head = _head(rest, [b for b in others if b not in arm_bodies], chest, centre)
    if head is not None:
        landmarks["head"] = head
    return landmarks


def _facing(
    rest: _Rest, pelvis: int, legs: dict[int, dict[str, Landmark]], fwd: np.ndarray
) -> float:
    """> 0 when the robot faces ``fwd``, < 0 when it faces away: a knee flexes its ankle
    backward (its larger range); without knee limits the feet reach farther forward than
    behind the ankles; with round feet the pelvis body's x axis decides."""
    mj = rest.mj
    vote = 0.0
    for leg in legs.values():
        j = next((j for j in rest.joints(leg["knee"].body) if int(mj.jnt_type[j]) == _HINGE), -1)
        if j >= 0 and mj.jnt_limited[j]:
            lo, hi = mj.jnt_range[j]
            flex = 1.0 if hi > -lo else -1.0
            move = flex * np.cross(rest.axis(j), leg["ankle"].point - leg["knee"].point)
            vote -= float(move @ fwd)
    if abs(vote) > 1e-3:
        return vote
    for leg in legs.values():
        along = rest.corners[_segment_geoms(rest, leg["ankle"].body)].reshape(-1, 3) @ fwd
        a = leg["ankle"].point @ fwd
        vote += (along.max() - a) - (a - along.min())
    if abs(vote) > 0.02:  # [m]
        return vote
    return float(rest.xmat[pelvis][:, 0] @ fwd)


def _head(rest: _Rest, bodies: list[int], chest: int, shoulders: np.ndarray) -> Landmark | None:
    geoms = [g for b in bodies for g in rest.geoms[b]]
    if not geoms:
        return None
    g = max(geoms, key=lambda g: rest.corners[g, :, 2].max())
    if rest.corners[g, :, 2].max() < shoulders[2] + 0.05:
        return None  # nothing above the shoulders
    b = int(rest.mj.geom_bodyid[g])
    neck = rest.path_joints(chest, b) if chest in rest.ancestors(b) and b != chest else []
    neck = _cluster(rest, neck[::-1], shoulders)  # the joints at the skull base, not lower
    if neck:
        p, spread = _nearest_point(rest, neck)
        return Landmark(
            b,
            p,
            f"the head (highest geom): the skull base, nearest point to the axes of its "
            f"{len(neck)} neck joint(s) (within {spread * 1000:.0f} mm of each)",
        )
    c = rest.corners[g]
    top, bottom = c[:, 2].max(), c[:, 2].min()
    if bottom > shoulders[2]:
        p = np.array([c[:, 0].mean(), c[:, 1].mean(), bottom])
        return Landmark(b, p, "the head (highest geom), no neck joint: the bottom of that geom")
    # A trunk shell that includes the head: the skull base a third of the way up from the
    # shoulder line to its top (a human's proportion).
    p = np.array([shoulders[0], shoulders[1], shoulders[2] + (top - shoulders[2]) / 3])
    return Landmark(
        b, p, "the head, on the trunk's geom: a third of the way from the shoulders to its top"
    )


# ---------------------------------------------------------------------- the map
def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x + 0.0:.4f}" for x in v) + "]"


def map_text(model: RobotModel, dialect: str = "cmu") -> str:
    """The automatic map as a TOML map file (mapping.py's format), commented with why each
    point was chosen.

    Raises:
        NotHumanoidError: see :func:`find_landmarks`.
        MapError: unknown dialect, or a landmark on an unnamed body.
    """
    if dialect not in _SOURCES:
        raise MapError(f"unknown dialect {dialect!r}; valid: {', '.join(_SOURCES)}")
    rest, lm = _search(model)
    src = _SOURCES[dialect]
    # (landmark, source joint, position cost, orientation cost, contact, extra comment)
    rows: list[tuple[str, str, float, float, bool, str]] = [
        ("pelvis", "Hips", 1.0, 0.5, False, ""),
        ("chest", src["chest"], 1.0, 0.3, False, ""),
        ("head", "Head", 0.5, 0.0, False, ""),
    ]
    for side, S in (("left", "Left"), ("right", "Right")):
        foot_oriented = lm[f"{side}_ankle"].why.startswith("the ankle")
        rows += [
            (
                f"{side}_hip",
                f"{S}UpLeg",
                0.0,
                0.0,
                False,
                "scaling only: the pelvis pose places it",
            ),
            (f"{side}_knee", f"{S}Leg", 1.0, 0.0, False, ""),
            (f"{side}_ankle", f"{S}Foot", 2.0, 0.3 if foot_oriented else 0.0, True, ""),
            (f"{side}_toe", f"{S}{src['toe']}", 1.0, 0.0, True, ""),
            (
                f"{side}_shoulder",
                f"{S}Arm",
                0.0,
                0.0,
                False,
                "scaling only: the chest pose places it",
            ),
            (f"{side}_elbow", f"{S}ForeArm", 1.0, 0.0, False, ""),
            (f"{side}_wrist", f"{S}Hand", 1.0, 0.0, False, ""),
        ]
    lines = [
        f"# Automatic {dialect.upper()}-dialect map for model {model.name!r}, written by",
        "# `treeik map` from the kinematic tree and the rest pose (qpos0), not from names: see",
        "# treeik.retarget.automap. Each point is in its body's axes [m]; the comment says why it",
        "# was chosen. Edit freely and pass it with --map. Costs: [cost]/[m], [cost]/[rad].",
        f"robot = {_toml_str(model.name)}",
        f'dialect = "{dialect}"',
        'rest = "qpos0"',
    ]
    up = rest.Rw.T @ np.array([0.0, 0.0, 1.0])  # the model's up in its own file
    if up[2] < 0.999:
        lines.append(f"up = {_fmt(up)}  # the model is drawn with this axis up: stood up on z")
    missing = [name for name, *_ in rows if name not in lm]
    if missing:
        lines.append(f"# not found, so not mapped: {', '.join(missing)}")
    for name, source, pc, oc, contact, note in rows:
        if name not in lm:
            continue
        L = lm[name]
        lines += [
            "",
            f"# {name} = {L.why}" + (f"; {note}" if note else ""),
            "[[keypoints]]",
            f"frame = {_toml_str('body:' + rest.body_name(L.body))}",
            f'source = "{source}"',
            f"offset = {_fmt(rest.local(L.body, L.point))}",
            f"position_cost = {pc:g}",
        ]
        if oc:
            lines.append(f"orientation_cost = {oc:g}")
        if contact:
            lines.append("contact = true")
    return "\n".join(lines) + "\n"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def automatic_map(model: RobotModel, dialect: str = "cmu") -> RetargetMap:
    """The automatic map of ``model`` for skeletons of ``dialect`` (parsed from
    :func:`map_text`, so it is exactly what ``treeik map`` writes)."""
    text = map_text(model, dialect)
    return parse_map(tomllib.loads(text), f"automatic map of {model.name}")


def default_map(model: RobotModel, joint_names: Sequence[str], source: str = "") -> RetargetMap:
    """The bundled map for this robot and dialect, else the automatic one (saying so on
    stderr in one line).

    Raises:
        MapError: no dialect recognised; NotHumanoidError when no bundled map fits and the
            model is not a humanoid.
    """
    try:
        return bundled_map(model, joint_names, source)
    except MapError:
        dialect = detect_dialect(joint_names)
        if dialect is None:
            raise
    m = automatic_map(model, dialect)
    name = model.name
    if model.path is not None:
        try:
            name = str(Path(model.path).relative_to(Path.cwd()))
        except ValueError:
            name = str(model.path)
    print(
        f"no bundled map for {name}: using the automatic map (treeik map {name} to see it)",
        file=sys.stderr,
        flush=True,
    )
    return m
