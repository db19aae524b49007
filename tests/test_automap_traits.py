"""The automatic map on traits of real robots that the generated humanoids of test_automap.py
do not draw: knees whose range tells no flexion (a HighTorque Hi's ±π), a pelvis origin ahead
of the hips and chest (a ToddlerBot's waist), a visual shell reaching below a foot's collision
geoms (a Booster T1's mesh: 12 mm)."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from test_automap import Generated, _compare, _expected_world, _write, generate
from treeik import load_model
from treeik.model import RobotModel
from treeik.retarget.automap import automatic_map, find_landmarks

SEEDS = range(12)


def _symmetric_knees(xml: str) -> str:
    """The generator's knees (the only hinges with a one-sided range 0..2.3) given ±π."""
    out, n = re.subn(r'range="(0 2\.3|-2\.3 0)"', 'range="-3.14159 3.14159"', xml)
    assert n == 2, n
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_symmetric_knee_ranges_leave_forward_to_the_feet(seed: int, tmp_path: Path) -> None:
    """A knee range of ±π tells no flexion: the robot faces where its feet reach (left and
    right, toes in front). Before, such a knee voted by the sign of its axis: on the Hi both
    did, the robot was read facing backward, its toe points at the heels (non-penetration
    77 % on the hop clip, limb angle 12.6 degrees)."""
    gen = generate(seed)
    gen.xml = _symmetric_knees(gen.xml)
    model = load_model(_write(tmp_path, gen))
    _compare(model, _expected_world(model, gen))


def _shift_root_origin(xml: str, d: np.ndarray) -> RobotModel:
    """The model with its root body's origin moved by ``d`` (in the root's axes) and nothing
    else moved: its children, geoms, joints and sites moved back by ``d``."""
    spec = mujoco.MjSpec.from_string(xml)
    root = spec.worldbody.bodies[0]
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(root.quat, float))
    root.pos = np.asarray(root.pos) + R.reshape(3, 3) @ d
    for item in [*root.bodies, *root.geoms, *root.joints, *root.sites]:
        item.pos = np.asarray(item.pos) - d
    return RobotModel(spec.compile(), "shifted")


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("ahead", [0.06, -0.06])
def test_a_pelvis_origin_off_the_trunk_line_is_moved_under_the_chest(
    seed: int, ahead: float
) -> None:
    """A pelvis origin 6 cm ahead of or behind the trunk's line (a lean of 6-11 degrees to
    the chest point) is moved under the chest point, fore and aft: the targets keep the
    source's upright hips-to-chest line, which that point would tilt (a ToddlerBot's waist
    origin: 2.3 cm, 12.5 degrees; its limb angle mean fell 21.8 -> 18.0 degrees on the hop
    clip with the point moved). The other landmarks do not move."""
    gen = generate(seed)
    model = _shift_root_origin(gen.xml, np.array([ahead, 0.0, 0.0]))
    expected = _expected_world(model, gen)
    # _expected_world reads the root's (moved) origin as the generator's pelvis position: the
    # generator's points are where they were, so take the shift back out.
    d = mujoco.MjData(model.mj)
    d.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model.mj, d)
    root = model.frame(f"body:{gen.expected['pelvis'][0]}").id
    back = d.xmat[root].reshape(3, 3) @ np.array([ahead, 0.0, 0.0])
    expected = {k: (b, p - back) for k, (b, p) in expected.items()}
    _compare(model, expected)
    lm = find_landmarks(model)
    chest, pelvis = lm["chest"].point, lm["pelvis"].point
    assert np.linalg.norm((chest - pelvis)[:2]) < 0.005
    assert "mm forward" in lm["pelvis"].why or "mm back" in lm["pelvis"].why


def test_a_pelvis_origin_leaning_a_little_stays_at_its_origin() -> None:
    """A lean of 2 degrees to the chest point (a Kuavo's: 2.4) keeps the origin: moving a
    Kuavo's pelvis 1.7 cm back under its chest lost 1.5 points of non-penetration."""
    gen = generate(0)
    rise = gen.expected["chest"][1][2] - gen.expected["pelvis"][1][2]
    ahead = float(np.tan(np.radians(2.0)) * rise)
    model = _shift_root_origin(gen.xml, np.array([ahead, 0.0, 0.0]))
    d = mujoco.MjData(model.mj)
    d.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model.mj, d)
    root = model.frame(f"body:{gen.expected['pelvis'][0]}").id
    pelvis = find_landmarks(model)["pelvis"]
    assert pelvis.body == root
    assert np.linalg.norm(pelvis.point - d.xpos[root]) < 1e-9


def _shelled(xml: str, feet: list[str], drop: float) -> str:
    """Every geom colliding, and on each of ``feet`` (box feet) a visual box (contype 0) like
    its sole's reaching ``drop`` lower (a Booster T1's mesh: 12 mm, a Kuavo's: 9 mm)."""
    xml = xml.replace('<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="1"/>')
    spec = mujoco.MjSpec.from_string(xml)
    for name in feet:
        body = spec.body(name)
        box = next(g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX)
        shell = body.add_geom()
        shell.type = mujoco.mjtGeom.mjGEOM_BOX
        shell.size = np.asarray(box.size) + np.array([0.0, 0.0, drop / 2])
        shell.pos = np.asarray(box.pos) - np.array([0.0, 0.0, drop / 2])
        shell.contype, shell.conaffinity = 0, 0
    return spec.to_xml()


def _jointless_box_feet(gen: Generated) -> list[str]:
    """The generated robot's feet that are boxes without an ankle or a toe joint."""
    spec = mujoco.MjSpec.from_string(gen.xml)
    out = []
    for side in ("left", "right"):
        foot = spec.body(gen.expected[f"{side}_ankle"][0])
        box = any(g.type == mujoco.mjtGeom.mjGEOM_BOX for g in foot.geoms)
        toe = gen.expected.get(f"{side}_toe", ("",))[0] != foot.name
        if box and not foot.joints and not toe:
            out.append(foot.name)
    return out


JOINTLESS_SEEDS = [seed for seed in range(40) if _jointless_box_feet(generate(seed))][:5]


@pytest.mark.parametrize("seed", JOINTLESS_SEEDS)
def test_a_foot_without_ankle_joint_follows_its_collision_geom(seed: int) -> None:
    """A visual shell 2 cm below a jointless box foot's collision box moves neither its ankle
    point nor the other leg landmarks: the foot follows the lowest geom the floor figures
    judge (its collision box), not the shell. Before, it followed the shell's centre."""
    gen = generate(seed)
    feet = _jointless_box_feet(gen)
    plain, shelled = (
        RobotModel(mujoco.MjModel.from_xml_string(_shelled(gen.xml, feet, drop)), "shell")
        for drop in (0.0, 0.02)
    )
    a, b = find_landmarks(plain), find_landmarks(shelled)
    assert a.keys() == b.keys()
    for k in a:
        if k.endswith(("_hip", "_knee", "_ankle")):
            assert np.linalg.norm(a[k].point - b[k].point) < 1e-6, k


@pytest.mark.parametrize("seed", range(16))
def test_a_trunk_that_cannot_pitch_leaves_the_pelvis_without_orientation_target(
    seed: int,
) -> None:
    """A waist without a pitch hinge (a Unitree H1's, a Booster T1's and a HighTorque Hi's turn
    only about the vertical; a Kuavo's trunk is rigid) gets no pelvis orientation target: the
    source's hips and upper-spine orientations cannot both be met by one rigid trunk, and the
    chest's leads (hop clip, HighTorque Hi: non-penetration 98.5 -> 99.3 %, chatter 1.8 ->
    1.1 %, limb angle 10.9 -> 10.0°; Booster T1: 90.8 -> 94.3 %, 2.7 -> 1.7 %, 8.6 -> 8.4°).
    A waist that pitches keeps the pelvis's 0.5 [cost]/[rad]."""
    gen = generate(seed)
    spec = mujoco.MjSpec.from_string(gen.xml)
    torso = spec.body(gen.expected["chest"][0])
    pitch = any(abs(float(np.asarray(j.axis) @ [0.0, 1.0, 0.0])) > 0.99 for j in torso.joints)
    model = RobotModel(mujoco.MjModel.from_xml_string(gen.xml), "gen")
    pelvis = next(k for k in automatic_map(model, "cmu").keypoints if k.source == "Hips")
    assert pelvis.position_cost == 1.0
    assert pelvis.orientation_cost == (0.5 if pitch else 0.0), (pitch, pelvis)
