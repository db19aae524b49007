"""The legs and arms of a humanoid in its rest pose (:mod:`treeik.retarget.automap`): the two
lowest chains and the pelvis they branch from, the two arms and the chest, each limb's three
points (hip, knee, ankle; shoulder, elbow, wrist) and the toe."""

from __future__ import annotations

import numpy as np

from treeik.retarget.automap_axes import (
    cluster,
    is_twist,
    nearest_point,
    on_axis_nearest,
    swing_joint,
)
from treeik.retarget.automap_rest import HINGE, Landmark, NotHumanoidError, RestPose, segment_geoms

__all__ = ["find_arms", "find_feet", "limb", "toe"]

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
#: [m]: wrist axes this close to one point meet there (:func:`_meeting`).
WRIST_MEET_M = 0.002
#: Rigid feet longer than this many times their width get a toe (ball of the foot) point.
TOE_ASPECT = 1.5
#: [m]: a toe body and its foot both reach this close to the sole's height.
TOE_FLOOR_M = 0.01
#: Ball of the foot: share of the foot's length from the heel, share of the ankle's height.
BALL_LENGTH_FRACTION = 0.78
BALL_HEIGHT_FRACTION = 1.0 / 3.0


def find_feet(rest: RestPose, bodies: list[int]) -> tuple[int, int, int]:
    """(pelvis, foot end 1, foot end 2)."""
    low = [
        b
        for b in sorted(bodies, key=lambda b: rest.low[b])
        if np.isfinite(rest.low[b]) and b not in rest.drives
    ]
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
                _two_on_the_floor(rest, a, rest.low[low[0]] + FEET_LEVEL_FRACTION * height)
                return a, b1, b2
    raise NotHumanoidError(
        f"model {rest.name!r} is not a humanoid: no two legs (two chains of 2+ joints that "
        "branch from one body and end lowest, at one height)"
    )


def _two_on_the_floor(rest: RestPose, pelvis: int, band: float) -> None:
    """Refuses a model with more than two limbs of 2+ joints from ``pelvis`` reaching below
    height ``band`` [m] (a quadruped: an ANYmal C's four legs, whose first two found were
    read as legs and refused for want of a knee, "the leg leg ending at body 'LH_SHANK'")."""
    limbs = [
        c
        for c in rest.children[pelvis]
        if sum(len(rest.joints(y)) for y in rest.subtree(c)) >= 2
        and min(rest.low[y] for y in rest.subtree(c)) <= band
    ]
    if len(limbs) > 2:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: {len(limbs)} limbs reach the floor from "
            "one body (a quadruped?)"
        )


def cut_at_hand(rest: RestPose, a: int, b: int) -> int:
    """The last body on the path ``a`` → ``b`` before the chain branches into fingers (a drive
    body beside a hinge is no finger: :func:`~treeik.retarget.automap_rest.drive_bodies`)."""
    for x in rest.path(a, b):
        jointed = [
            c
            for c in rest.children[x]
            if any(rest.joints(y) for y in rest.subtree(c) if y not in rest.drives)
        ]
        if len(jointed) >= 2:
            return x
    return b


def find_arms(
    rest: RestPose, bodies: list[int], pelvis: int, left: np.ndarray
) -> tuple[int, int, int]:
    """(chest, hand end 1, hand end 2): the longest pair of jointed chains on both sides."""
    origin = rest.xpos[pelvis]
    side = {b: float(left @ (rest.xpos[b] - origin)) for b in bodies}
    best, best_len = None, 0.0
    for x in bodies:
        if side[x] < 0.03 or x in rest.drives:
            continue
        for y in bodies:
            if side[y] > -0.03 or y == x or y in rest.drives:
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
    return a, cut_at_hand(rest, a, x), cut_at_hand(rest, a, y)


def limb(
    rest: RestPose, top: int, end: int, kind: str, landmarks: dict[str, Landmark], side: str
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
        geoms = segment_geoms(rest, end)
        pts = rest.corners[geoms].reshape(-1, 3)
        far = pts[np.argmin(pts[:, 2])]
    else:
        geoms = segment_geoms(rest, end)
        pts = np.vstack([rest.xpos[end][None], rest.corners[geoms].reshape(-1, 3)])
        far = pts[np.argmax(np.linalg.norm(pts - start, axis=1))]
    mid = swing_joint(rest, joints, far, below=kind == "leg")
    limb_name = kind if side == kind else f"{side} {kind}"  # a leg before its side is known
    if mid < 0:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: the {limb_name} ending at body "
            f"{rest.mj.body(end).name!r} has no {names[1]} (a hinge across the limb between "
            f"{names[0]} and {names[2]})"
        )
    k = joints.index(mid)
    mid_p = rest.anchor(mid)
    before = cluster(rest, joints[:k][::-1], mid_p)
    if not before:
        raise NotHumanoidError(
            f"model {rest.name!r} is not a humanoid: the {limb_name} has no joint above its "
            f"{names[1]} (no {names[0]})"
        )
    p_top, top_spread = nearest_point(rest, before)
    top_body = int(rest.mj.jnt_bodyid[before[0]])  # the last joint before the knee/elbow
    landmarks[f"{side}_{names[0]}"] = Landmark(
        top_body,
        p_top,
        f"the {names[0]}: nearest point to the axes of its {len(before)} joint(s) "
        f"(within {top_spread * 1000:.0f} mm of each)",
    )
    after = cluster(rest, joints[k + 1 :], mid_p)
    if kind == "arm" and after and all(is_twist(rest, j, mid_p) for j in after):
        after = []  # a forearm twist (an N1's wrist yaw) fixes no wrist point: as if rigid
    if after:
        meet = _meeting(rest, after, mid_p) if kind == "arm" else after
        p_end, spread = nearest_point(rest, meet)
        end_body = int(rest.mj.jnt_bodyid[meet[-1]])
        why = (
            f"the {names[2]}: nearest point to the axes of its {len(meet)} joint(s) "
            f"(within {spread * 1000:.0f} mm of each)"
        )
        if len(meet) < len(after):
            why += f"; {len(after) - len(meet)} joint(s) beyond it turn the hand only"
    else:
        # No joint after the knee/elbow: the foot or hand is rigid; follow its geometry.
        stop = {int(rest.mj.jnt_bodyid[j]) for j in toes}
        geoms = segment_geoms(rest, int(rest.mj.jnt_bodyid[mid]), stop=stop)
        if not geoms:
            raise NotHumanoidError(
                f"model {rest.name!r} is not a humanoid: the {limb_name} has no geometry "
                f"past its {names[1]} (no {'foot' if kind == 'leg' else 'hand'})"
            )
        if kind == "leg":
            on_floor = [g for g in geoms if g in rest.judged] or geoms  # as in toe()
            g = min(on_floor, key=lambda g: rest.corners[g, :, 2].min())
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
    p_mid = on_axis_nearest(rest, mid, p_end)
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


def _meeting(rest: RestPose, wrist: list[int], elbow: np.ndarray) -> list[int]:
    """The first of the wrist's joints whose axes meet within :data:`WRIST_MEET_M` (at least
    one that is not a twist; else all of them).

    A wrist point off a hinge's axis is moved by it: Kuavo's pitch sits 21 mm past its roll,
    and the point nearest all three axes, 10.5 mm from each, kept its pitch on a stop (16 % of
    the hop clip's frames) reaching for the hand's last millimetres. The point where the first
    axes meet, on the body of the last of them, no wrist joint moves.
    """
    for n in range(len(wrist), 0, -1):
        run = wrist[:n]
        if nearest_point(rest, run)[1] <= WRIST_MEET_M and not all(
            is_twist(rest, j, elbow) for j in run
        ):
            return run
    return wrist


def toe(
    rest: RestPose, rest_joints: list[int], foot: int, landmarks: dict[str, Landmark], side: str
) -> None:
    ankle = landmarks[f"{side}_ankle"]
    fwd = rest.forward
    lat = np.cross([0.0, 0.0, 1.0], fwd)
    # All the foot's geoms, visual ones too: the ball's height read on the collision geoms
    # alone (a Booster T1's visual mesh reaches 12 mm below its collision box) raised the toe
    # point ~1 cm above the real sole on the T1 and a ToddlerBot, and traded non-floating
    # for non-penetration on the hop clip (T1 95.5 -> 93.4 % / 90.8 -> 97.7 %, ToddlerBot
    # 99.4 -> 96.6 % / 98.1 -> 100 %), so the rule stays as tuned.
    pts = rest.corners[segment_geoms(rest, foot)].reshape(-1, 3)
    along, across = pts @ fwd, pts @ lat
    mid_lat = 0.5 * (across.min() + across.max())  # the foot's mid-line
    # A toe joint: after the ankle on the path, or any hinge below the foot body.
    cands = [j for j in rest_joints if int(rest.mj.jnt_type[j]) == HINGE]
    if not cands:
        for b in rest.subtree(foot)[1:]:
            cands += [j for j in rest.joints(b) if int(rest.mj.jnt_type[j]) == HINGE]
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
