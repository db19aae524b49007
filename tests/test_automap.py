"""The automatic retargeting map (treeik.retarget.automap): landmarks found from the kinematic
tree and the rest pose on real models and on generated humanoids with random names,
proportions, joint orders and extra bodies, compared with hand-written maps; refusals of
models that are not humanoids; ``treeik map``; ``treeik retarget`` with no map."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np
import pytest

from conftest import assert_one_line_error
from treeik import load_model
from treeik.model import RobotModel
from treeik.retarget.automap import NotHumanoidError, automatic_map, find_landmarks, map_text
from treeik.retarget.mapping import bundled_map, load_map
from treeik.retarget.pipeline import load_robot
from treeik.retarget.samples import sample_clip

ROOT = Path(__file__).resolve().parents[1]
CLIP = sample_clip()
TOL = 0.02  # [m]: a found landmark's point against the hand-written one
SEEDS = range(40)  # generated humanoids
CMU_JOINTS = ["Hips", "LHipJoint", "LeftUpLeg", "LeftToeBase", "Spine1", "Head"]

#: Landmark → source joint of the CMU dialect (how the bundled maps name them).
SOURCE = {
    "pelvis": "Hips",
    "chest": "Spine1",
    "head": "Head",
    **{
        f"{side}_{part}": f"{S}{joint}"
        for side, S in (("left", "Left"), ("right", "Right"))
        for part, joint in (
            ("hip", "UpLeg"),
            ("knee", "Leg"),
            ("ankle", "Foot"),
            ("toe", "ToeBase"),
            ("shoulder", "Arm"),
            ("elbow", "ForeArm"),
            ("wrist", "Hand"),
        )
    },
}


def _rest(model: RobotModel) -> mujoco.MjData:
    d = mujoco.MjData(model.mj)
    lo, hi = model.lower_upper()
    d.qpos[:] = np.clip(model.qpos0, lo, hi)
    mujoco.mj_kinematics(model.mj, d)
    return d


def _hand_points(model: RobotModel, dialect_joints: list[str]) -> dict[str, tuple[int, np.ndarray]]:
    """Source joint → (body id, world rest point) of the bundled (hand-written) map."""
    m = bundled_map(model, dialect_joints)
    d = _rest(model)
    out = {}
    for k in m.keypoints:
        f = model.frame(k.frame)
        if f.kind == "body":
            b, pos, R = f.id, d.xpos[f.id], d.xmat[f.id]
        elif f.kind == "site":
            b, pos, R = int(model.mj.site_bodyid[f.id]), d.site_xpos[f.id], d.site_xmat[f.id]
        else:
            b, pos, R = int(model.mj.geom_bodyid[f.id]), d.geom_xpos[f.id], d.geom_xmat[f.id]
        out[k.source] = (b, pos + R.reshape(3, 3) @ np.asarray(k.offset))
    return out


def _compare(model: RobotModel, expected: dict[str, tuple[int, np.ndarray]]) -> None:
    """Every expected landmark (keyed by source joint) found on its body, within TOL."""
    found = find_landmarks(model)
    by_source = {SOURCE[k]: v for k, v in found.items()}
    assert set(expected) <= set(by_source), set(expected) - set(by_source)
    for src, (body, point) in expected.items():
        got = by_source[src]
        name = model.mj.body(got.body).name
        assert got.body == body, f"{src}: body {name!r}, expected {model.mj.body(body).name!r}"
        err = float(np.linalg.norm(got.point - point))
        assert err <= TOL, f"{src}: {err * 1000:.1f} mm from the hand-written point"


# ---------------------------------------------------------------------- real models
@pytest.mark.parametrize("robot", ["humanoid", "gymnasium_humanoid"])
def test_bundled_robots_match_their_hand_written_maps(robot: str) -> None:
    model = load_robot(robot)
    expected = _hand_points(model, CMU_JOINTS)
    _compare(model, expected)
    if robot == "gymnasium_humanoid":  # a sphere foot: no toe, as in the hand-written map
        assert "left_toe" not in find_landmarks(model)


@pytest.mark.parametrize("robot", ["humanoid", "gymnasium_humanoid"])
def test_the_automatic_map_retargets_as_well_as_the_hand_written_one(robot: str) -> None:
    """The CMU walk with each map: the same keypoint RMS within 5 % over the points both
    maps aim at (the automatic map also aims its shoulders, 31-46 mm off their targets,
    which the hand-written maps leave to the chest; measured: 20.6 and 32.7 mm with the
    hand-written maps, 19.3 and 30.8 mm with the automatic ones)."""
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget

    model, motion = load_robot(robot), load_motion(CLIP)
    hand = retarget(motion, model).metrics
    auto = retarget(motion, model, automatic_map(model, "cmu")).metrics
    assert auto["map"].startswith("automatic map") and not hand["map"].startswith("automatic")
    h, a = hand["keypoint_rms_each_m"], auto["keypoint_rms_each_m"]
    both = [k for k in h if k in a]
    assert len(both) >= 10

    def rms(each: dict[str, float]) -> float:
        return float(np.sqrt(np.mean([each[k] ** 2 for k in both])))

    assert rms(a) <= 1.05 * rms(h)
    assert auto["limit_violations"] == 0


def _cmu_humanoid_path() -> Path:
    dm_control = pytest.importorskip("dm_control", reason="dm-control is not installed")
    return Path(dm_control.__file__).parent / "locomotion/walkers/assets/humanoid_CMU_V2020.xml"


def test_dm_control_cmu_humanoid_drawn_y_up() -> None:
    """dm_control's CMU humanoid stands along +y in a T-pose in its own file, with clavicles,
    toes and fingers: each landmark on the body a CMU skeleton names it by (the hand-written
    correspondence), at that body's joint centre."""
    model = load_model(_cmu_humanoid_path())
    d = _rest(model)
    bodies = {
        "Hips": "root",
        "UpLeg": "femur",
        "Leg": "tibia",
        "Foot": "foot",
        "ToeBase": "toes",
        "Arm": "humerus",
        "ForeArm": "radius",
        "Hand": "hand",
    }
    expected = {}
    for src, body in bodies.items():
        sides = [("", body)] if src == "Hips" else [("Left", "l" + body), ("Right", "r" + body)]
        for S, name in sides:
            b = model.frame(f"body:{name}").id
            expected[S + src] = (b, d.xpos[b].copy())
    expected["Head"] = (model.frame("body:head").id, d.xpos[model.frame("body:head").id])
    _compare(model, expected)
    # The map's up is +y: the head is above the pelvis along y, left is +x.
    lm = find_landmarks(model)
    assert lm["head"].point[1] - lm["pelvis"].point[1] > 0.4
    assert lm["left_hip"].point[0] > 0 > lm["right_hip"].point[0]


# ---------------------------------------------------------------------- generated humanoids
@dataclass
class Node:
    """A body of a generated robot, everything in the robot's own (unrotated) frame."""

    name: str
    pos: np.ndarray
    joints: list[tuple[str, np.ndarray]] = field(default_factory=list)  # (attributes, pos)
    geoms: list[str] = field(default_factory=list)  # robot-frame points between @...@
    children: list[Node] = field(default_factory=list)

    def add(self, child: Node) -> Node:
        self.children.append(child)
        return child

    def xml(self, parent: np.ndarray, extra: str = "") -> str:
        p = self.pos - parent
        out = [f'<body name="{self.name}" pos="{_v(p)}"{extra}>']
        out.append('<inertial pos="0 0 0" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>')
        for attrs, jp in self.joints:
            out.append(f'<joint name="{self.name}_{len(out)}" {attrs} pos="{_v(jp - self.pos)}"/>')
        # Geom coordinates are written in the robot's frame between @...@: make them local.
        local = lambda m: _v(np.array(m.group(1).split(), float) - self.pos)  # noqa: E731
        out += [re.sub(r"@([^@]*)@", local, gm) for gm in self.geoms]
        out += [c.xml(self.pos) for c in self.children]
        return "".join(out) + "</body>"


def _d(*xyz: float) -> np.ndarray:
    """An offset [m]."""
    return np.array(xyz, float)


def _v(x: np.ndarray) -> str:
    return " ".join(f"{a + 0.0:.5f}" for a in x)


def _at(kind: str, world: np.ndarray, rest: str) -> str:
    """A geom string at ``world``, placed relative to its body when the xml is written."""
    return f'<geom type="{kind}" {rest} pos="@{_v(world)}@"/>'


@dataclass
class Generated:
    xml: str
    #: landmark → (body name, point in the robot's own frame before its yaw and height [m])
    expected: dict[str, tuple[str, np.ndarray]]
    #: the random choices made (so the tests can check each case was drawn)
    features: set[str]


class _Names:
    """Random link names: part numbers and abbreviations, nothing a search could key on."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng, self.used = rng, set()
        self.style = int(rng.integers(3))

    def __call__(self) -> str:
        while True:
            n = int(self.rng.integers(1_000_000))
            name = (f"P{n:06d}", f"lnk{n % 997}_{n // 997 % 13}", f"zj{n:x}")[self.style]
            if name not in self.used:
                self.used.add(name)
                return name


_AXES = {"pitch": (0.0, 1.0, 0.0), "roll": (1.0, 0.0, 0.0), "yaw": (0.0, 0.0, 1.0)}


def _hinge(
    axis: tuple[float, ...] | np.ndarray, at: np.ndarray, lo: float = -1.0, hi: float = 1.0
) -> tuple[str, np.ndarray]:
    return (f'axis="{axis[0]:g} {axis[1]:g} {axis[2]:g}" range="{lo:g} {hi:g}"', at)


def _ball_joint_chain(
    parent: Node,
    centre: np.ndarray,
    axes: list[str],
    spread: bool,
    names: _Names,
    rng: np.random.Generator,
    s: float,
    medial: np.ndarray | None = None,
) -> Node:
    """Hinges about ``axes`` (in this order) through ``centre``: on one body at the centre, or
    (``spread``) one body per joint, each origin moved along its own axis (pitch, roll) or
    below the centre (yaw) and its axis up to 8 mm off the centre, as on a Unitree G1 (axes
    that do not quite meet). ``medial``: the yaw and roll axes moved by this much, off the
    limb, as on a Unitree H1. Returns the last body."""
    if not spread:
        body = parent.add(Node(names(), centre.copy()))
        body.joints += [_hinge(_AXES[a], centre) for a in axes]
        return body
    for a in axes:
        d = np.array({"pitch": (0, 1, 0), "roll": (1, 0, 0), "yaw": (0, 0, -1)}[a], float)
        sign = 1.0 if a == "yaw" else float(rng.choice([-1, 1]))
        miss = rng.uniform(-1, 1, 3) * 0.008 / np.sqrt(3)
        miss -= np.asarray(_AXES[a]) * (miss @ np.asarray(_AXES[a]))  # across the axis
        origin = centre + d * sign * float(rng.uniform(0.03, 0.1)) * s + miss
        if medial is not None and a != "pitch":
            origin = origin + medial
        parent = parent.add(Node(names(), origin))
        parent.joints.append(_hinge(_AXES[a], origin))  # the axis within 8 mm of centre
    return parent


def generate(seed: int, *, free: bool | None = None, yaw: float | None = None) -> Generated:
    """A random humanoid MJCF; the generator records which body and point each landmark is."""
    rng = np.random.default_rng(seed)
    names = _Names(rng)
    s = float(rng.uniform(0.6, 1.15))  # overall size: about 0.95-1.8 m tall

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi)) * s

    hip_w, thigh, shank, ankle_h = u(0.07, 0.12), u(0.3, 0.42), u(0.3, 0.42), u(0.045, 0.08)
    foot_l, foot_w = u(0.18, 0.26), u(0.07, 0.1)
    pelvis_up, chest_up, shoulder_w = u(0.0, 0.1), u(0.3, 0.45), u(0.14, 0.22)
    upper, fore = u(0.22, 0.3), u(0.2, 0.27)
    free = bool(rng.integers(2)) if free is None else free
    feat = {"free root" if free else "fixed root"}
    yaw = float(rng.uniform(-np.pi, np.pi)) if yaw is None else yaw
    expected: dict[str, tuple[str, np.ndarray]] = {}
    assets: list[str] = []
    hip_z = ankle_h + shank + thigh
    pelvis = Node(names(), np.array([0.0, 0.0, hip_z + pelvis_up]))
    pelvis.geoms.append(
        _at("box", pelvis.pos, f'size="{0.08 * s:.4f} {hip_w + 0.04 * s:.4f} {0.06 * s:.4f}"')
    )
    expected["pelvis"] = (pelvis.name, pelvis.pos)
    if rng.integers(2):  # an IMU board welded to the pelvis (a body without a joint)
        feat.add("IMU body")
        imu = pelvis.add(Node(names(), pelvis.pos + _d(-0.05 * s, 0, 0.02 * s)))
        imu.geoms.append(_at("box", imu.pos, 'size="0.01 0.01 0.005"'))

    def capsule(a: np.ndarray, b: np.ndarray, r: float) -> str:
        return f'<geom type="capsule" size="{r:.4f}" fromto="@{_v(a)}@ @{_v(b)}@"/>'

    for side, sign in (("left", 1.0), ("right", -1.0)):
        hip = np.array([0.0, sign * hip_w, hip_z])
        knee, ankle = hip - [0, 0, thigh], hip - [0, 0, thigh + shank]
        order = [str(a) for a in rng.permutation(["pitch", "roll", "yaw"])]
        spread = bool(rng.integers(2))
        feat |= {f"hip order {''.join(a[0] for a in order)}", "spread hip" * spread}
        medial = None
        if spread and rng.integers(2):  # yaw and roll axes inside the leg's line, as on an H1
            medial = _d(0, -sign * float(rng.uniform(0.04, 0.1)) * s, 0)
            feat.add("medial hip axes")
        top = _ball_joint_chain(pelvis, hip, order, spread, names, rng, s, medial)
        top.geoms.append(capsule(hip - [0, 0, 0.03 * s], knee + _d(0, 0, 0.03 * s), 0.05 * s))
        expected[f"{side}_hip"] = (top.name, hip)
        shin = top.add(Node(names(), knee.copy()))
        flex = float(rng.choice([-1, 1]))  # flexion: positive about +y, or negative about -y
        shin.joints.append(_hinge((0, flex, 0), knee, *((0, 2.3) if flex > 0 else (-2.3, 0))))
        shin.geoms.append(capsule(knee - [0, 0, 0.03 * s], ankle + _d(0, 0, 0.05 * s), 0.04 * s))
        expected[f"{side}_knee"] = (shin.name, knee)
        n_ankle = int(rng.integers(0, 3))
        ankle_axes = [str(a) for a in rng.permutation(["pitch", "roll"])][:n_ankle]
        shape = ["box", "mesh", "sphere"][int(rng.integers(3))]
        feat |= {f"{shape} foot", f"{n_ankle} ankle joints"}
        heel = -foot_l * float(rng.uniform(0.2, 0.3))  # heel behind the ankle [m]
        sole_c = np.array([heel + foot_l / 2, sign * hip_w, 0.0])
        # The foot body's origin: the ankle, or the sole's centre (joints moved to the ankle).
        foot = shin.add(Node(names(), sole_c.copy() if rng.integers(2) else ankle.copy()))
        foot.joints += [_hinge(_AXES[a], ankle, -0.6, 0.6) for a in ankle_axes]
        if shape == "sphere":
            centre = np.array([0.0, sign * hip_w, ankle_h])
            foot.geoms.append(_at("sphere", centre, f'size="{ankle_h:.4f}"'))
        else:
            h = min(0.02 * s, ankle_h / 3)
            centre = sole_c + _d(0, 0, h)
            half = np.array([foot_l / 2, foot_w / 2, h])
            if shape == "box":
                foot.geoms.append(_at("box", centre, f'size="{_v(half)}"'))
            else:
                mesh = f"m{len(assets)}"
                corners = [half * [x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
                verts = " ".join(_v(c) for c in corners)
                assets.append(f'<mesh name="{mesh}" vertex="{verts}"/>')
                foot.geoms.append(_at("mesh", centre, f'mesh="{mesh}"'))
        expected[f"{side}_ankle"] = (foot.name, ankle if ankle_axes else centre)
        # The ball of the foot: 0.78 of its length from the heel (as the bundled humanoid's
        # hand-written map), at half its thickness.
        ball = np.array([heel + 0.78 * foot_l, sign * hip_w, centre[2]])
        if shape != "sphere" and rng.integers(2):  # a toe joint at the ball of the foot
            feat.add("toe joint")
            toe = foot.add(Node(names(), ball.copy()))
            toe.joints.append(_hinge((0, 1, 0), ball, -0.5, 0.8))
            toe.geoms.append(
                _at(
                    "box",
                    ball + _d(0.02 * s, 0, 0.01 - ball[2]),
                    f'size="{0.02 * s:.4f} {foot_w / 2:.4f} 0.01"',
                )
            )
            expected[f"{side}_toe"] = (toe.name, ball)
        elif shape != "sphere":
            expected[f"{side}_toe"] = (foot.name, ball)
        if rng.integers(2):  # a welded sole sensor body
            feat.add("sole sensor body")
            sensor = foot.add(Node(names(), sole_c + _d(0, 0, 0.005)))
            sensor.geoms.append('<site size="0.005"/>')

    # ---------------------------------------------------------------- trunk, arms, head
    waist = np.array([0.0, 0.0, pelvis.pos[2] + 0.05 * s])
    chest_c = waist + _d(0, 0, chest_up)
    torso = pelvis.add(Node(names(), chest_c.copy()))
    n_waist = int(rng.integers(0, 4))
    torso.joints += [
        _hinge(_AXES[str(a)], waist, -0.5, 0.5)
        for a in rng.permutation(["yaw", "roll", "pitch"])[:n_waist]
    ]
    torso.geoms.append(
        _at(
            "box",
            chest_c - [0, 0, chest_up / 3],
            f'size="{0.09 * s:.4f} {shoulder_w - 0.05 * s:.4f} {chest_up / 2:.4f}"',
        )
    )
    shoulder_z = chest_c[2] + float(rng.uniform(0.0, 0.1)) * s
    for side, sign in (("left", 1.0), ("right", -1.0)):
        sh = np.array([0.0, sign * shoulder_w, shoulder_z])
        el, wr = sh - [0, 0, upper], sh - [0, 0, upper + fore]
        order = [str(a) for a in rng.permutation(["pitch", "roll", "yaw"])]
        spread = bool(rng.integers(2))
        feat |= {f"shoulder order {''.join(a[0] for a in order)}", "spread shoulder" * spread}
        top = _ball_joint_chain(torso, sh, order, spread, names, rng, s)
        top.geoms.append(capsule(sh - [0, 0, 0.03 * s], el + _d(0, 0, 0.03 * s), 0.035 * s))
        expected[f"{side}_shoulder"] = (top.name, sh)
        fa = top.add(Node(names(), el.copy()))
        fa.joints.append(_hinge((0, -1, 0), el, 0, 2.5))
        expected[f"{side}_elbow"] = (fa.name, el)
        n_wrist = int(rng.integers(0, 3))
        feat.add(f"{n_wrist} wrist joints")
        shell = not n_wrist and bool(rng.integers(2))  # a forearm shell ending at the wrist
        if shell:
            feat.add("forearm shell")
            fa.geoms.append(
                f'<geom type="cylinder" size="{0.03 * s:.4f}" fromto="@{_v(el)}@ @{_v(wr)}@"/>'
            )
            expected[f"{side}_wrist"] = (fa.name, wr)
        else:
            fa.geoms.append(capsule(el - [0, 0, 0.03 * s], wr + _d(0, 0, 0.02 * s), 0.03 * s))
        twist = n_wrist == 1 and bool(rng.integers(3) == 0)
        if twist:  # a forearm twist halfway down (as on a Fourier N1), a ball hand at its end
            feat.add("twist wrist")
            hand = fa.add(Node(names(), el - _d(0, 0, fore / 2)))
            hand.joints.append(_hinge(_AXES["yaw"], hand.pos))
            ball_c = wr - _d(0, 0, 0.03 * s)
            hand.geoms.append(_at("sphere", ball_c, f'size="{0.035 * s:.4f}"'))
            expected[f"{side}_wrist"] = (hand.name, ball_c)
        elif n_wrist:
            hand = fa.add(Node(names(), wr - [0, 0, 0.05 * s]))  # origin at the palm
            hand.joints += [
                _hinge(_AXES[str(a)], wr) for a in rng.permutation(["roll", "pitch"])[:n_wrist]
            ]
            hand.geoms.append(
                _at("box", hand.pos, f'size="{0.015 * s:.4f} {0.04 * s:.4f} {0.05 * s:.4f}"')
            )
            expected[f"{side}_wrist"] = (hand.name, wr)
            if rng.integers(2):  # fingers: two jointed chains branching at the hand
                feat.add("fingers")
                for dx in (-0.02, 0.02):
                    f0 = hand.add(Node(names(), hand.pos + _d(dx * s, 0, -0.05 * s)))
                    f0.joints.append(_hinge((0, -1, 0), f0.pos, 0, 1.5))
                    f0.geoms.append(capsule(f0.pos, f0.pos - [0, 0, 0.04 * s], 0.008))
                    f1 = f0.add(Node(names(), f0.pos - [0, 0, 0.04 * s]))
                    f1.joints.append(_hinge((0, -1, 0), f1.pos, 0, 1.5))
                    f1.geoms.append(capsule(f1.pos, f1.pos - [0, 0, 0.03 * s], 0.007))
        elif not shell:  # a rigid hand: a sphere at the forearm's end
            hand_c = wr - [0, 0, 0.04 * s]
            fa.geoms.append(_at("sphere", hand_c, f'size="{0.04 * s:.4f}"'))
            expected[f"{side}_wrist"] = (fa.name, hand_c)
    expected["chest"] = (torso.name, np.array([0.0, 0.0, shoulder_z]))
    head_r = 0.1 * s
    neck = np.array([0.0, 0.0, shoulder_z + 0.06 * s])
    n_neck = int(rng.integers(0, 3))
    feat.add(f"{n_neck} neck joints")
    if n_neck:
        head = torso.add(Node(names(), neck + _d(0, 0, head_r + 0.03 * s)))
        head.joints += [
            _hinge(_AXES[str(a)], neck) for a in rng.permutation(["yaw", "pitch"])[:n_neck]
        ]
        head.geoms.append(_at("sphere", head.pos, f'size="{head_r:.4f}"'))
        expected["head"] = (head.name, neck)
    else:  # a head shell on the chest body
        c = neck + _d(0, 0, head_r)
        torso.geoms.append(_at("sphere", c, f'size="{head_r:.4f}"'))
        expected["head"] = (torso.name, neck)
    if rng.integers(2):  # a welded camera mount on the chest
        feat.add("camera body")
        cam = torso.add(Node(names(), chest_c + _d(0.1 * s, 0, 0)))
        cam.geoms.append(_at("box", cam.pos, 'size="0.01 0.02 0.01"'))

    quat = f' quat="{np.cos(yaw / 2):.6f} 0 0 {np.sin(yaw / 2):.6f}"'
    body = pelvis.xml(np.zeros(3), quat)
    if free:
        body = body.replace(">", f'><freejoint name="{names()}"/>', 1)
    xml = (
        f'<mujoco model="gen{seed}"><compiler angle="radian" autolimits="true"/>'
        '<default><geom contype="0" conaffinity="0"/></default>'
        f"<asset>{''.join(assets)}</asset><worldbody>{body}"
        '<geom name="floor" type="plane" size="3 3 0.1"/></worldbody></mujoco>'
    )
    return Generated(xml, expected, feat - {""})


def _write(tmp_path: Path, gen: Generated, stem: str = "robot") -> Path:
    path = tmp_path / f"{stem}.xml"
    path.write_text(gen.xml)
    return path


def _expected_world(model: RobotModel, gen: Generated) -> dict[str, tuple[int, np.ndarray]]:
    """The generator's landmarks as source joint → (body id, world rest point): the robot's
    frame is the root body's (turned by its yaw), its bodies unrotated within it."""
    d = _rest(model)
    root = model.frame(f"body:{gen.expected['pelvis'][0]}").id
    R, p0 = d.xmat[root].reshape(3, 3), d.xpos[root]
    pelvis_pos = gen.expected["pelvis"][1]
    return {
        SOURCE[k]: (model.frame(f"body:{b}").id, p0 + R @ (pt - pelvis_pos))
        for k, (b, pt) in gen.expected.items()
    }


@pytest.mark.parametrize("seed", SEEDS)
def test_generated_humanoids_match_the_generators_landmarks(seed: int, tmp_path: Path) -> None:
    gen = generate(seed)
    model = load_model(_write(tmp_path, gen))
    _compare(model, _expected_world(model, gen))


def test_links_named_with_newlines_quotes_and_del_round_trip_through_the_map_file(
    tmp_path: Path,
) -> None:
    """MJCF allows any character in a name (``&#10;``, ``&#127;``, quotes, backslashes): the map
    file's strings must carry them, so the automatic map still finds every landmark."""
    gen = generate(SEEDS[0])
    hostile = {b: b + '\n\t"\\é\x7f' for b, _ in gen.expected.values()}
    xml = gen.xml
    for b, h in hostile.items():
        xml = xml.replace(f'name="{b}"', f"name={quoteattr(h)}")
    gen = replace(gen, xml=xml, expected={k: (hostile[b], p) for k, (b, p) in gen.expected.items()})
    model = load_model(_write(tmp_path, gen))
    assert model.frame(f"body:{next(iter(hostile.values()))}").id > 0
    text = map_text(model, "cmu")
    assert "\x7f" not in text and "\\u007f" in text
    _compare(model, _expected_world(model, gen))
    frames = {k.frame.removeprefix("body:") for k in automatic_map(model).keypoints}
    assert frames <= {model.mj.body(i).name for i in range(model.mj.nbody)}
    assert frames & set(hostile.values()), "no keypoint on a renamed body"


def test_generated_humanoids_cover_the_hard_cases() -> None:
    """The seeds of the test above draw every case the generator has, so each is tested."""
    drawn = set().union(*(generate(seed).features for seed in SEEDS))
    orders = {"".join(p) for p in ("pry", "pyr", "rpy", "ryp", "ypr", "yrp")}
    wanted = {
        *(f"hip order {o}" for o in orders),
        *(f"shoulder order {o}" for o in orders),
        *(f"{shape} foot" for shape in ("box", "mesh", "sphere")),
        *(f"{n} {part} joints" for n in (0, 1, 2) for part in ("ankle", "wrist", "neck")),
        "spread hip", "spread shoulder", "toe joint", "fingers", "free root", "fixed root",
        "IMU body", "sole sensor body", "camera body", "forearm shell", "twist wrist",
        "medial hip axes",
    }  # fmt: skip
    assert wanted <= drawn, wanted - drawn


def _quadruped(knee_out: float = 0.0) -> str:
    """Four jointed legs reaching the floor from one trunk, and a head; each knee ``knee_out``
    [m] outward of its hip (an ANYmal's thighs hang beside their hips)."""
    trunk = Node("trunk", np.array([0.0, 0.0, 0.5]))
    trunk.geoms.append(_at("box", trunk.pos, 'size="0.3 0.12 0.06"'))
    for i, (x, y) in enumerate(((0.25, 0.1), (0.25, -0.1), (-0.25, 0.1), (-0.25, -0.1))):
        hip = trunk.add(Node(f"h{i}", np.array([x, y, 0.45])))
        hip.joints += [_hinge((1, 0, 0), hip.pos), _hinge((0, 1, 0), hip.pos)]
        hip.geoms.append('<geom type="capsule" size="0.03" fromto="0 0 0 0 0 -0.2"/>')
        shin = hip.add(Node(f"s{i}", np.array([x, y + np.sign(y) * knee_out, 0.25])))
        shin.joints.append(_hinge((0, 1, 0), shin.pos, 0, 2))
        shin.geoms.append('<geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.225"/>')
    head = trunk.add(Node("hd", np.array([0.35, 0.0, 0.6])))
    head.joints.append(_hinge((0, 1, 0), head.pos))
    head.geoms.append('<geom type="sphere" size="0.06"/>')
    body = trunk.xml(np.zeros(3)).replace(">", '><freejoint name="root"/>', 1)
    return f'<mujoco model="dog"><worldbody>{body}</worldbody></mujoco>'


def test_models_that_are_not_humanoids_are_refused_naming_what_is_missing(
    tmp_path: Path,
) -> None:
    for name in ("planar_2r", "seed_tree"):
        assert_one_line_error(
            NotHumanoidError, lambda n=name: find_landmarks(load_model(n)), name, "no two legs"
        )
    dog = tmp_path / "dog.xml"
    dog.write_text(_quadruped())
    assert_one_line_error(
        NotHumanoidError, lambda: automatic_map(load_model(dog)), "dog", "reach the floor"
    )
    # Refused by retarget() too, when no bundled map fits: the same one line.
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget

    assert_one_line_error(
        NotHumanoidError, lambda: retarget(load_motion(CLIP), str(dog)), "not a humanoid"
    )


def test_a_quadruped_whose_knees_hang_beside_its_hips_is_refused_as_one(tmp_path: Path) -> None:
    """Knees 12 cm outward of their hips read as no knee at all (the hinge's line to the hip
    runs along its axis): the first two legs found were refused "the leg leg ending at body
    ... has no knee" (an ANYmal C's); the four limbs on the floor say what it is first."""
    dog = tmp_path / "dog.xml"
    dog.write_text(_quadruped(knee_out=0.12))
    assert_one_line_error(
        NotHumanoidError,
        lambda: find_landmarks(load_model(dog)),
        "dog",
        "4 limbs reach the floor from one body (a quadruped?)",
    )


def test_the_map_file_is_the_automatic_map_with_a_reason_per_point(tmp_path: Path) -> None:
    model = load_model(_write(tmp_path, generate(3)))
    for dialect, chest, toe in (("cmu", "Spine1", "ToeBase"), ("lafan1", "Spine2", "Toe")):
        text = map_text(model, dialect)
        path = tmp_path / f"auto.{dialect}.toml"
        path.write_text(text)
        loaded = load_map(path)
        assert loaded.keypoints == automatic_map(model, dialect).keypoints
        assert loaded.dialect == dialect
        sources = {k.source for k in loaded.keypoints}
        assert {"Hips", chest, "Head", f"Left{toe}", "RightHand"} <= sources
        blocks = text.split("[[keypoints]]")[:-1]
        assert len(blocks) == len(loaded.keypoints)
        for block in blocks:  # each keypoint preceded by its reason
            assert block.rstrip().splitlines()[-1].startswith("# ")
        loaded.check(model, sorted(sources))


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_cli_map_writes_the_file_and_refuses_non_humanoids(tmp_path: Path) -> None:
    robot = _write(tmp_path, generate(5))
    out = tmp_path / "robot.toml"
    done = _cli("map", str(robot), "--dialect", "lafan1", "--out", str(out), cwd=tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert load_map(out).keypoints == automatic_map(load_model(robot), "lafan1").keypoints
    printed = _cli("map", str(robot), cwd=tmp_path)
    assert printed.returncode == 0 and printed.stdout == map_text(load_model(robot), "cmu")
    bad = tmp_path / "arm.toml"
    refused = _cli("map", str(ROOT / "models" / "planar_2r.xml"), "--out", str(bad), cwd=tmp_path)
    assert refused.returncode == 2 and refused.stdout == ""
    lines = refused.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("treeik map: error: model 'planar_2r'")
    assert "not a humanoid: no two legs" in lines[0]
    assert not bad.exists()


def test_retarget_without_a_map_onto_a_random_named_humanoid(tmp_path: Path) -> None:
    """The CMU walk onto a generated humanoid with no bundled map: the automatic map, said so
    in one stderr line, and a keypoint RMS near the bundled humanoid's with its bundled map."""
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget

    bundled = retarget(load_motion(CLIP), "humanoid").metrics
    robot = _write(tmp_path, generate(2, free=True, yaw=0.0), "zj_robot")
    done = _cli(
        "retarget", str(CLIP), "--robot", "zj_robot.xml", "--out", "out", "--json",
        "--no-plots", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr.splitlines() == [
        "no bundled map for zj_robot.xml: using the automatic map (treeik map zj_robot.xml to "
        "see it)",
        # The generator's geoms are visual only: collision (on by default) says it is off.
        "zj_robot: no collision geoms (contype/conaffinity 0 on every geom): retargeting "
        "without the collision limit",
    ]
    m = json.loads(done.stdout)
    assert m["map"] == "automatic map of zj_robot" and m["frames"] == bundled["frames"]
    assert m["limit_violations"] == 0
    # Measured: 22.4 mm here, 19.8 mm on the bundled humanoid (its proportions are human).
    assert m["keypoint_rms_m"] <= 1.5 * bundled["keypoint_rms_m"]
    assert m["keypoint_max_m"] < 0.15
    assert (tmp_path / "out" / "motion.npz").is_file()
    assert robot.is_file()


def test_a_batch_of_clips_uses_the_automatic_map_too(tmp_path: Path) -> None:
    """`treeik retarget 'clips/*.bvh' --workers 2` onto a robot no bundled map fits: each
    worker takes the automatic map, every clip done; the batch says so once, in the parent
    (before: once per worker, twice here; the pool waits for both workers before it hands
    out the two clips, so each worker retargets one)."""
    _write(tmp_path, generate(4, free=True, yaw=0.0), "zj_batch")
    (tmp_path / "clips").mkdir()
    for name in ("a", "b"):
        (tmp_path / "clips" / f"{name}.bvh").write_bytes(CLIP.read_bytes())
    done = _cli(
        "retarget", "clips/*.bvh", "--robot", "zj_batch.xml", "--out", "out", "--workers", "2",
        "--no-plots", "--json", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["done"] == 2
    journal = (tmp_path / "out" / "manifest.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in journal]
    workers = {r["worker"].split(":")[0] for r in records if r.get("status") == "done"}
    assert workers == {"pool-0", "pool-1"}  # a clip each: each said it before
    assert done.stderr.count("no bundled map for zj_batch.xml: using the automatic map") == 1
    assert done.stderr.count("zj_batch: no collision geoms") == 1  # the same, for collision
    for name in ("a", "b"):
        metrics = json.loads((tmp_path / "out" / name / "metrics.json").read_text())
        assert metrics["map"] == "automatic map of zj_batch"


def test_a_batch_of_lafan1_clips_says_the_automatic_map_once(tmp_path: Path) -> None:
    """The worker's warm-up retargets a short CMU walk first, whatever the clips' dialect: its
    automatic map is not announced, so a LAFAN1 batch says "no bundled map" once, not twice."""
    from treeik.retarget.bvh_write import write_bvh
    from treeik.retarget.synth import make_clip

    _write(tmp_path, generate(4, free=True, yaw=0.0), "zj_lafan")
    (tmp_path / "clips").mkdir()
    for name in ("a", "b"):
        clip = make_clip("walk", "lafan1", fps=30, duration=1.0).motion
        write_bvh(clip, tmp_path / "clips" / f"{name}.bvh")
    done = _cli(
        "retarget", "clips/*.bvh", "--robot", "zj_lafan.xml", "--out", "out", "--workers", "1",
        "--no-plots", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("2 done, 0 failed")
    assert done.stderr.count("no bundled map for zj_lafan.xml: using the automatic map") == 1
    for name in ("a", "b"):
        metrics = json.loads((tmp_path / "out" / name / "metrics.json").read_text())
        assert metrics["map"] == "automatic map of zj_lafan"
