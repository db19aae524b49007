"""An automatic retargeting map for any humanoid MJCF, from its kinematic tree and rest pose.

Names are never read (robots name links by part numbers, abbreviations and their makers'
languages). In the rest pose (qpos0 within the joint ranges), with MuJoCo's z up (a model
that is a humanoid only with y or x up, as dm_control's CMU humanoid, is read that way):

* **Legs** are the two jointed chains (two joints or more each) that end lowest, in the bodies
  whose geoms reach lowest, branching from one body: that body is the **pelvis** (the free-joint
  body on most robots, the root of a fixed-base one; on gymnasium's humanoid, whose free body is
  the chest, the body below the waist), at its origin, moved fore or aft under the chest point
  when the line between leans more than 5° (a ToddlerBot's waist origin, 12.5°: the targets
  keep the source's upright hips-to-chest line). The lateral axis runs hip to hip;
  **forward** is where the knees flex away from (their larger range; a symmetric one, as a
  HighTorque Hi's ±π, tells nothing), else where the feet reach farther past the ankles, else
  the pelvis body's x axis; left = up x forward.
* **Knee / elbow**: the hinge across the limb (its axis at least 60° from the limb's segments
  on both sides) farthest from both ends: from the point nearest the joint axes before it and
  from the far end of the chain (a leg's: the sole's height under the hinge); a later hinge
  only when 10 % farther than an earlier one (a ToddlerBot 2xc's hand is as long as its
  forearm).
* **Hip / shoulder / ankle / wrist / neck**: the point nearest, in least squares, to the axes of
  the run of joints next to the knee (elbow, skull) that share one point within tolerance; two
  parallel axes apart (an ankle pitch and a toe) never share one. Axes locate a joint whatever
  body carries it: a Unitree G1's hip-pitch, -roll and -yaw bodies are 16 cm apart while their
  axes pass within 2 cm of one point; the body "with the largest spread" would put the hip at
  one motor's housing. A clavicle joint is not in the shoulder's run, and a forearm twist
  alone (a Fourier N1's wrist yaw) is no wrist; a wrist whose axes pass apart takes the point
  where its first axes meet (a Kuavo's pitch 21 mm past its roll). A hip more than 2 cm
  beside the shank's line is moved sideways (along the knee axis) onto it (a Unitree H1's
  hip-yaw and -roll axes are 11 cm medial of its leg).
* **Feet**: the sole is the lowest point of the foot's geoms (boxes, spheres, capsules, meshes:
  their bounding boxes); a toe is a jointed body on the floor below a foot on the floor. The toe
  point is the toe joint, or on a rigid foot longer than 1.5 times its width the ball of the
  foot (0.78 of its length from the heel, half its thickness and at most a third of the ankle's
  height above the sole). A foot without an ankle joint follows the centre of its lowest geom.
  That lowest geom is one the floor figures judge (a collision geom, when the foot has some),
  not a visual shell below it.
* **Arms** are the two other jointed chains branching from one body, the **chest**, ending
  left and right of the pelvis, each cut at its hand (the first body where fingers branch; a
  gear drive's leaf beside a hinge, coupled to it by a joint equality, is no finger). The
  chest point is the middle of the shoulder line. A hand without a wrist joint follows the
  forearm's farthest geom: a round hand's centre, a forearm shell's far end.
* **Head**: the highest geom outside legs and arms; its point is the neck joints' common point,
  or without neck joints the bottom of that geom above the shoulder line's centre (a third of
  the way from the shoulders to its top when it is the trunk's own shell).

A model without two legs, two arms above them (a quadruped's "arms" reach the floor; more than
two limbs from the legs' body reaching the floor are refused first), a knee or an elbow is
refused with :class:`NotHumanoidError` naming what is missing.
:func:`map_text` writes the map as an ordinary TOML map file, commented with these reasons.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from treeik.errors import MapError
from treeik.model import RobotModel
from treeik.retarget.automap_axes import cluster, nearest_point
from treeik.retarget.automap_limbs import HANDS_ABOVE_FRACTION, find_arms, find_feet, limb, toe
from treeik.retarget.automap_rest import (
    BALL,
    HINGE,
    Landmark,
    NotHumanoidError,
    RestPose,
    robot_root,
    segment_geoms,
)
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

#: Source joints of each landmark per dialect (the bundled maps' choices).
_SOURCES: dict[str, dict[str, str]] = {
    "cmu": {"chest": "Spine1", "toe": "ToeBase"},
    "lafan1": {"chest": "Spine2", "toe": "Toe"},
}


#: A knee's range tells its flexion only when one side is longer than the other by at least
#: this share of the whole range (a human knee: about 150° one way, 0-10° the other).
KNEE_SKEW_FRACTION = 0.2

#: [cost]/[m] of a shoulder: the upper arm's root. As a scaling point only, placed by the
#: chest's pose (a compromise of the pelvis, chest and head targets), it missed its target by
#: 2-3 cm on a Booster T1 and the upper arms hung 8.4-8.7° off the source's. Half the chest's
#: cost: at 1 the limbs gained twice as much (hop clip, limb angle: T1 8.5 -> 8.1°, Kuavo
#: 7.9 -> 7.1°) but the trunk's pose moved the feet (non-skating ToddlerBot 95.0 -> 92.2 %,
#: T1 87.5 -> 86.3 %); at 2, or with hip targets as well, the T1's knees chattered more.
#: A hip stays a scaling point.
SHOULDER_COST = 0.5

#: [rad]: a pelvis origin whose line to the chest point leans more than this (5°) fore or aft
#: is moved under the chest point (G1, H1, T1, Kuavo: at most 2.4°, kept; ToddlerBot: 12.5°).
PELVIS_TILT = np.radians(5.0)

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


def _search(model: RobotModel) -> tuple[RestPose, dict[str, Landmark]]:
    """The landmarks in the frame of the first up direction in which the model is a humanoid
    (the error of z up when none is)."""
    first: NotHumanoidError | None = None
    for up in _UPS:
        rest = RestPose(model, up)
        try:
            return rest, _find(rest)
        except NotHumanoidError as exc:
            first = first or exc
    assert first is not None
    raise first


def _find(rest: RestPose) -> dict[str, Landmark]:
    root = robot_root(rest)
    bodies = rest.subtree(root)
    pelvis, f1, f2 = find_feet(rest, bodies)
    landmarks: dict[str, Landmark] = {
        "pelvis": Landmark(
            pelvis,
            rest.xpos[pelvis].copy(),
            "the pelvis: the body both legs branch from, at its origin",
        )
    }
    legs, toes = {}, {}
    for f in (f1, f2):
        toes[f] = limb(rest, pelvis, f, "leg", landmarks, "leg")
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
        toe(rest, toes[f], landmarks[f"{side}_ankle"].body, landmarks, side)
    # Arms: among the bodies outside both legs.
    leg_bodies = set()
    for f in (f1, f2):
        leg_bodies.update(rest.subtree(rest.path(pelvis, f)[0]))
    others = [b for b in bodies if b not in leg_bodies]
    chest, h1, h2 = find_arms(rest, others, pelvis, left)
    sole = min(rest.low[f1], rest.low[f2])
    height = max(rest.high[b] for b in bodies if np.isfinite(rest.high[b])) - sole
    for h in (h1, h2):
        geoms = segment_geoms(rest, rest.path(chest, h)[0])
        lowest = min((rest.corners[g, :, 2].min() for g in geoms), default=rest.xpos[h][2])
        if lowest - sole < HANDS_ABOVE_FRACTION * height:
            raise NotHumanoidError(
                f"model {rest.name!r} is not a humanoid: besides two legs, two more limbs reach "
                f"the floor (no arms above the legs: a quadruped?)"
            )
    for side, h in (("left", h1), ("right", h2)):
        limb(rest, chest, h, "arm", landmarks, side)
    centre = 0.5 * (landmarks["left_shoulder"].point + landmarks["right_shoulder"].point)
    landmarks["chest"] = Landmark(
        chest, centre, "the chest: the body both arms branch from, at the shoulder line's centre"
    )
    # The pelvis point under the chest's, fore and aft: a human's hips-to-chest line stands
    # upright, and the targets keep its direction; a pelvis origin 2.3 cm ahead of the chest's
    # (a ToddlerBot's waist) tilted that line 12.5°, which the robot fought in every frame.
    # A lean of a few degrees is left (moving a Kuavo's pelvis 1.7 cm back under its chest
    # cost 1.5 points of non-penetration on the hop clip).
    p = landmarks["pelvis"].point
    shift = rest.forward * float((centre - p) @ rest.forward)
    if np.linalg.norm(shift) > np.tan(PELVIS_TILT) * (centre[2] - p[2]):
        way = "forward" if shift @ rest.forward > 0 else "back"
        landmarks["pelvis"] = Landmark(
            pelvis,
            p + shift,
            "the pelvis: the body both legs branch from, at its origin moved "
            f"{np.linalg.norm(shift) * 1000:.0f} mm {way} under the chest point",
        )
    arm_bodies = set()
    for h in (h1, h2):
        arm_bodies.update(rest.subtree(rest.path(chest, h)[0]))
    head = _head(rest, [b for b in others if b not in arm_bodies], chest, centre)
    if head is not None:
        landmarks["head"] = head
    return landmarks


def _facing(
    rest: RestPose, pelvis: int, legs: dict[int, dict[str, Landmark]], fwd: np.ndarray
) -> float:
    """> 0 when the robot faces ``fwd``, < 0 when it faces away: a knee flexes its ankle
    backward (its larger range); without knee limits the feet reach farther forward than
    behind the ankles; with round feet the pelvis body's x axis decides."""
    mj = rest.mj
    vote = 0.0
    for leg in legs.values():
        j = next((j for j in rest.joints(leg["knee"].body) if int(mj.jnt_type[j]) == HINGE), -1)
        if j >= 0 and mj.jnt_limited[j]:
            lo, hi = mj.jnt_range[j]
            if abs(hi + lo) < KNEE_SKEW_FRACTION * (hi - lo):
                continue  # a symmetric range (a HighTorque Hi's ±π knees) tells no flexion
            flex = 1.0 if hi > -lo else -1.0
            move = flex * np.cross(rest.axis(j), leg["ankle"].point - leg["knee"].point)
            vote -= float(move @ fwd)
    if abs(vote) > 1e-3:
        return vote
    for leg in legs.values():
        along = rest.corners[segment_geoms(rest, leg["ankle"].body)].reshape(-1, 3) @ fwd
        a = leg["ankle"].point @ fwd
        vote += (along.max() - a) - (a - along.min())
    if abs(vote) > 0.02:  # [m]
        return vote
    return float(rest.xmat[pelvis][:, 0] @ fwd)


def _head(rest: RestPose, bodies: list[int], chest: int, shoulders: np.ndarray) -> Landmark | None:
    geoms = [g for b in bodies for g in rest.geoms[b]]
    if not geoms:
        return None
    g = max(geoms, key=lambda g: rest.corners[g, :, 2].max())
    if rest.corners[g, :, 2].max() < shoulders[2] + 0.05:
        return None  # nothing above the shoulders
    b = int(rest.mj.geom_bodyid[g])
    neck = rest.path_joints(chest, b) if chest in rest.ancestors(b) and b != chest else []
    neck = cluster(rest, neck[::-1], shoulders)  # the joints at the skull base, not lower
    if neck:
        p, spread = nearest_point(rest, neck)
        return Landmark(
            b,
            p,
            f"the head (highest geom): the skull base, nearest point to the axes of its "
            f"{len(neck)} neck joint(s) (within {spread * 1000:.0f} mm of each)",
        )
    c = rest.corners[g]
    top, bottom = c[:, 2].max(), c[:, 2].min()
    if bottom > shoulders[2]:
        # Above the shoulder line's centre, not the geom's: the chest's rest frame takes its
        # pitch from the chest -> head line alone (the shoulder bones are lateral), and a
        # ToddlerBot's head centre 8 mm ahead of its shoulders, 31 mm above them, pitched it
        # 12.7 degrees: the chest and head targets leaned its rigid trunk back 9 degrees.
        p = np.array([shoulders[0], shoulders[1], bottom])
        return Landmark(
            b,
            p,
            "the head (highest geom), no neck joint: the bottom of that geom, above the "
            "shoulder line's centre",
        )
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
    pitches = _trunk_pitches(rest, lm)
    rows: list[tuple[str, str, float, float, bool, str]] = [
        (
            "pelvis",
            "Hips",
            1.0,
            0.5 if pitches else 0.0,
            False,
            "" if pitches else "no orientation target: no joint pitches the trunk against it",
        ),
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
            (f"{side}_shoulder", f"{S}Arm", SHOULDER_COST, 0.0, False, ""),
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


def _trunk_pitches(rest: RestPose, lm: dict[str, Landmark]) -> bool:
    """Whether a hinge between pelvis and chest pitches one against the other (its axis
    within 45° of the lateral one). Without one (a Unitree H1's, a Booster T1's waist turns
    only about the vertical; a Kuavo's trunk is rigid) the pelvis and chest orientation
    targets, the source's hips and upper spine, fought each other in every frame the source
    bends its back: the pelvis then has a position target only and the chest leads the
    trunk (hop clip: HighTorque Hi limb angle 10.9 -> 10.0°, chatter 1.8 -> 1.1 %)."""
    pelvis, chest = lm["pelvis"].body, lm["chest"].body
    top = rest.lca(pelvis, chest)
    joints = [j for b in (pelvis, chest) if b != top for j in rest.path_joints(top, b)]
    lateral = np.cross([0.0, 0.0, 1.0], rest.forward)
    return any(
        int(rest.mj.jnt_type[j]) in (HINGE, BALL)
        and (int(rest.mj.jnt_type[j]) == BALL or abs(rest.axis(j) @ lateral) > np.cos(np.pi / 4))
        for j in joints
    )


def _toml_str(s: str) -> str:
    """``s`` as a TOML basic string. JSON's escapes are TOML's (``\\n``, ``\\t``, ``\\uXXXX``);
    DEL, which JSON leaves raw and TOML refuses, is escaped too: a link named with a newline or
    a DEL (MJCF allows both) must round-trip, not break the map file."""
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def automatic_map(model: RobotModel, dialect: str = "cmu") -> RetargetMap:
    """The automatic map of ``model`` for skeletons of ``dialect`` (parsed from
    :func:`map_text`, so it is exactly what ``treeik map`` writes)."""
    text = map_text(model, dialect)
    return parse_map(tomllib.loads(text), f"automatic map of {model.name}")


def default_map(
    model: RobotModel, joint_names: Sequence[str], source: str = "", *, announce: bool = True
) -> RetargetMap:
    """The bundled map for this robot and dialect, else the automatic one (saying so on
    stderr in one line, :func:`announce_automatic`, unless ``announce`` is false).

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
    if announce:
        announce_automatic(model)
    return m


def announce_automatic(model: RobotModel) -> None:
    """The one stderr line saying that ``model`` has no bundled map and the automatic one is
    used, with the command that shows it."""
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
