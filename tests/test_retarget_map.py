"""Retargeting maps, dialects, the robot points and the contact logic, on small inputs."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error
from treeik import load_model
from treeik.errors import TreeikError
from treeik.retarget.align import _bone_rotation
from treeik.retarget.contacts import ContactSettings, detect, ground_shift, plant
from treeik.retarget.mapping import (
    MapError,
    bundled_map,
    bundled_maps,
    detect_dialect,
    load_map,
    parse_map,
    robot_with_points,
)
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.synth import make_clip
from treeik.rotations import best_rotation

CMU = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "Spine1", "Head"]
LAFAN1 = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "Spine2", "Head"]


def test_dialects_are_told_apart_by_joint_names() -> None:
    assert detect_dialect(CMU) == "cmu"
    assert detect_dialect(LAFAN1) == "lafan1"
    assert detect_dialect(["root", "knee"]) is None


def test_bundled_maps_cover_both_dialects_on_both_robots() -> None:
    names = set(bundled_maps())
    assert {
        f"{r}.{d}" for r in ("humanoid", "gymnasium_humanoid") for d in ("cmu", "lafan1")
    } <= names
    humanoid, gym = load_model("humanoid"), load_robot("gymnasium_humanoid")
    for robot, stem in ((humanoid, "humanoid"), (gym, "gymnasium_humanoid")):
        for joints, dialect in ((CMU, "cmu"), (LAFAN1, "lafan1")):
            m = bundled_map(robot, joints)
            assert Path(m.source).name == f"{stem}.{dialect}.toml"
            assert sum(k.position_cost > 0 for k in m.keypoints) >= 6
            assert any(k.contact for k in m.keypoints)


def test_no_dialect_and_no_fitting_map_are_one_line_errors() -> None:
    humanoid = load_model("humanoid")
    assert_one_line_error(MapError, lambda: bundled_map(humanoid, ["a", "b"], "x.bvh"), "x.bvh",
                          "dialect", "--map")  # fmt: skip
    assert_one_line_error(MapError, lambda: bundled_map(load_model("seed_tree"), CMU), "cmu",
                          "seed_tree", "--map")  # fmt: skip


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


GOOD = '[[keypoints]]\nframe = "pelvis"\nsource = "Hips"\n'


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("robot = 1\n" + GOOD, ["robot", "string"]),
        ("colour = 'red'\n" + GOOD, ["unknown key", "colour"]),
        ("", ["keypoints", "non-empty"]),
        ("[[keypoints]]\nframe = 'pelvis'\n", ["keypoints[0].source"]),
        (GOOD + "offset = [0, 1]\n", ["keypoints[0].offset", "3 numbers"]),
        (GOOD + "position_cost = -1\n", ["keypoints[0].position_cost", ">= 0"]),
        (GOOD + "contact = 'yes'\n", ["keypoints[0].contact"]),
        (GOOD + "weight = 2\n", ["keypoints[0]", "unknown key", "weight"]),
        (GOOD + GOOD.replace("pelvis", "torso"), ["'Hips'", "mapped twice"]),
        ("[[keypoints]\n", ["invalid TOML"]),
        # issue 25: what the QP squares (every tick failed at 1e308), and tomllib's escapes
        (GOOD + "position_cost = 1e308\n", ["keypoints[0].position_cost", "<= 1e+06", "1e+308"]),
        (GOOD + "orientation_cost = inf\n", ["keypoints[0].orientation_cost", "got inf"]),
        (GOOD + "position_cost = true\n", ["keypoints[0].position_cost", "got True"]),
        (GOOD + "offset = [0, 0, 1e300]\n", ["keypoints[0].offset", "<= 1e+06 [m]"]),
        (GOOD + "x = " + "[" * 3000 + "]" * 3000, ["invalid TOML: nested deeper than 32"]),
        ("robot = " + "9" * 5000 + "\n" + GOOD, ["invalid TOML", "4300 digits"]),
    ],
)
def test_malformed_maps_name_file_key_and_reason(
    tmp_path: Path, text: str, words: list[str]
) -> None:
    path = _write(tmp_path, text)
    assert_one_line_error(MapError, lambda: load_map(path), str(path), *words)


def test_a_map_that_is_not_utf8_or_not_a_file_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_bytes(GOOD.encode() + b"# \xe9\n")  # Latin-1: UnicodeDecodeError escaped
    assert_one_line_error(MapError, lambda: load_map(path), str(path), "not UTF-8 text")
    assert_one_line_error(MapError, lambda: load_map(tmp_path), "cannot read map")
    assert_one_line_error(MapError, lambda: load_map("/dev/zero"), "not a regular file")


def test_a_map_file_is_parsed_again_only_when_its_bytes_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """retarget() with the bundled map parsed its TOML for every clip. An edit is read again,
    even one of the same size whose modification time is put back (a rewrite within the
    clock's tick keeps it)."""
    import treeik.retarget.mapping as mapping

    parsed: list[str] = []
    real = mapping.parse_map
    monkeypatch.setattr(mapping, "parse_map", lambda d, s="map": parsed.append(s) or real(d, s))
    path = _write(tmp_path, GOOD + "position_cost = 1.0\n")
    first = load_map(path)
    assert load_map(path) is first and load_map(str(path)).source == str(path)
    assert parsed == [str(path)]
    st = path.stat()
    path.write_text(GOOD + "position_cost = 2.0\n")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert load_map(path).keypoints[0].position_cost == 2.0
    assert first.keypoints[0].position_cost == 1.0 and len(parsed) == 2


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [("blend_s", 1e6, "<= 10"), ("blend_s", math.nan, "got nan"), ("percentile", 101.0, "<= 100"),
     ("height_on", math.inf, "got inf"), ("speed_on", "0.3", "got '0.3'")],
)  # fmt: skip
def test_contact_settings_are_bounded(field: str, value: object, words: str) -> None:
    """blend_s sizes the blend window (blend_s x fps frames: 1e6 s at 120 Hz is 10^8 frames)."""
    assert_one_line_error(
        TreeikError, lambda: ContactSettings(**{field: value}), f"contact setting {field}", words
    )


@pytest.mark.parametrize(
    ("setting", "value"), [("stance_cost", 1e308), ("base_speed", math.nan), ("joint_speed", 1e300)]
)
def test_absurd_retarget_settings_are_refused_before_any_solve(setting: str, value: float) -> None:
    """Before, 1e308 was taken (every QP tick failed, exit 0 with a robot that never moved)."""
    clip = make_clip("walk", "cmu", duration=0.1).motion
    with pytest.raises(TreeikError, match=rf"{setting.split('_')[0]}.* must be a number"):
        retarget(clip, "humanoid", **{setting: value})


def test_a_map_naming_missing_frames_or_joints_is_refused_by_key(tmp_path: Path) -> None:
    humanoid = load_model("humanoid")
    bad_frame = load_map(_write(tmp_path, GOOD.replace('"pelvis"', '"tail"')))
    assert_one_line_error(MapError, lambda: bad_frame.check(humanoid, CMU, "walk.bvh"),
                          "keypoints[0].frame", "tail")  # fmt: skip
    bad_joint = load_map(_write(tmp_path, GOOD.replace('"Hips"', '"Pelvis"')))
    assert_one_line_error(MapError, lambda: bad_joint.check(humanoid, CMU, "walk.bvh"),
                          "keypoints[0].source", "Pelvis", "walk.bvh", "Hips")  # fmt: skip
    rest = parse_map({"rest": "crouch", "keypoints": [{"frame": "pelvis", "source": "Hips"}]})
    assert_one_line_error(MapError, lambda: rest.check(humanoid, CMU), "rest", "crouch")


def test_offset_points_are_sites_at_the_offset_with_the_frames_orientation() -> None:
    humanoid = load_model("humanoid")
    m = bundled_map(humanoid, CMU)
    robot = robot_with_points(humanoid, m)
    assert (robot.nq, robot.nv) == (humanoid.nq, humanoid.nv)
    q = humanoid.home_q()
    ankle = next(k for k in m.keypoints if k.source == "LeftFoot")
    T_foot = humanoid.fk(q, ["left_foot"])["left_foot"]
    T_point = robot.fk(q, ["retarget_left_foot_LeftFoot"])["retarget_left_foot_LeftFoot"]
    expected = T_foot[:3, 3] + T_foot[:3, :3] @ np.array(ankle.offset)
    assert np.abs(T_point[:3, 3] - expected).max() < 1e-12
    assert np.abs(T_point[:3, :3] - T_foot[:3, :3]).max() < 1e-12
    # The ankle point is the ankle joint's anchor: 6.2 cm above the sole at qpos0.
    assert abs(robot.fk(robot.qpos0, ["retarget_left_foot_LeftFoot"])[
        "retarget_left_foot_LeftFoot"][2, 3] - 0.062) < 1e-9  # fmt: skip


def test_rotation_helpers() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=3)
    b = rng.normal(size=3)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    R = _bone_rotation(a, b)  # a · b > -0.5: the smallest turn (tests/test_rotations.py)
    assert np.abs(R @ a - b).max() < 1e-12 and abs(np.linalg.det(R) - 1) < 1e-12
    Q = _bone_rotation(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    pts = rng.normal(size=(4, 3))
    assert np.abs(best_rotation(pts, pts @ Q.T) - Q).max() < 1e-12
    # A leg laid along the spine (LAFAN1's rest pose) turned down: a flexion about the
    # lateral axis y, which keeps y and flips the forward axis.
    up, down = np.array([0, 0, 1.0]), np.array([0, 0, -1.0])
    H = _bone_rotation(up, down)
    assert np.abs(H @ up - down).max() < 1e-12
    assert np.abs(H @ [0, 1.0, 0] - [0, 1.0, 0]).max() < 1e-12
    assert np.abs(H @ [1.0, 0, 0] - [-1.0, 0, 0]).max() < 1e-12
    # A bone along y turned round keeps the forward axis instead.
    assert np.abs(_bone_rotation(np.array([0, 1.0, 0]), np.array([0, -1.0, 0])) @ [1.0, 0, 0]
                  - [1.0, 0, 0]).max() < 1e-12  # fmt: skip


def test_contact_detection_uses_hysteresis() -> None:
    fps = 100.0
    z = np.array([0.10, 0.06, 0.04, 0.02, 0.02, 0.02, 0.035, 0.045, 0.055, 0.08, 0.1])
    pos = np.zeros((z.size, 1, 3))
    pos[:, 0, 2] = z
    s = ContactSettings(height_on=0.03, height_off=0.05, speed_on=10.0, speed_off=20.0,
                        min_frames=2)  # fmt: skip
    on = detect(pos, np.zeros(1), fps, s)[:, 0]
    # Enters below 3 cm, stays in up to 5 cm (the band), leaves above it.
    assert on.tolist() == [False, False, False, True, True, True, True, True, False, False, False]
    # Moving fast is not a contact, however low.
    pos[:, 0, 0] = np.arange(z.size) * 0.5  # 50 m/s
    assert not detect(pos, np.zeros(1), fps, s).any()


def test_a_short_break_between_two_contacts_is_bridged() -> None:
    """A heel that slides past drift_off and lands again at once stays one contact (held where
    it first touched down); a real lift of more than bridge_frames stays two contacts."""
    fps = 100.0
    x = np.r_[np.zeros(10), 0.03 + 0.001 * np.arange(10)]  # slides 3 cm between frames 9 and 10
    pos = np.zeros((x.size, 1, 3))
    pos[:, 0, 0] = x
    s = ContactSettings(speed_on=10.0, speed_off=20.0, drift_off=0.02)
    assert detect(pos, np.zeros(1), fps, s)[:, 0].all()  # bridged: one contact
    unbridged = detect(pos, np.zeros(1), fps, ContactSettings(speed_on=10.0, speed_off=20.0,
                                                             bridge_frames=0))[:, 0]  # fmt: skip
    assert not unbridged[10] and unbridged[:10].all() and unbridged[11:].all()
    pos[10:13, 0, 2] = 0.08  # lifted for 3 frames: two contacts
    lifted = detect(pos, np.zeros(1), fps, s)[:, 0]
    assert not lifted[10:13].any() and lifted[:10].all() and lifted[13:].all()
    with pytest.raises(TreeikError, match="bridge_frames must be an integer >= 0"):
        ContactSettings(bridge_frames=-1)


def test_planting_holds_the_touchdown_point_on_the_ground_and_blends_around_it() -> None:
    T, fps = 60, 30.0
    pos = np.zeros((T, 1, 3))
    pos[:, 0, 0] = np.arange(T) * 0.001  # the source foot slides 1 mm a frame (2 cm a stance)
    pos[:, 0, 2] = 0.07
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[20:40] = True
    out = plant(pos, contacts, np.array([0.062]), fps, blend_s=0.1)
    assert np.abs(out[20:40, 0] - [pos[20, 0, 0], 0.0, 0.062]).max() < 1e-15
    assert np.abs(out[:15] - pos[:15]).max() == 0.0 and np.abs(out[45:] - pos[45:]).max() == 0.0
    steps = np.linalg.norm(np.diff(out[:, 0], axis=0), axis=-1)
    # No jump in or out: the 2 cm the source slid are given back over the 3 blend frames.
    assert steps.max() < 0.01
    assert ground_shift(np.array([[0.1], [0.02], [0.02]]), np.array([0.062]), 5.0) == pytest.approx(
        0.042
    )
