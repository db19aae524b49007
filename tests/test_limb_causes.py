"""scripts/limb_causes.py: the frames that carry a limb's angle."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from limb_causes import (  # scripts/, on the tests' path
    WINDOW,
    foot_headings,
    limb_rows,
    worst_window,
)
from treeik.retarget.quality import LIMBS


def test_the_worst_window_is_the_run_of_frames_with_the_largest_mean_angle() -> None:
    a = np.full(400, 2.0)
    a[10] = 90.0  # one frame far off: its window's mean is only 3.8
    a[200 : 200 + WINDOW] = 30.0
    start, mean = worst_window(a)
    assert start == 200 and mean == pytest.approx(30.0)
    a[300 : 300 + WINDOW // 2] = 50.0  # higher, but for half a window only: 26 there
    assert worst_window(a) == (200, pytest.approx(30.0))


def test_a_clip_shorter_than_the_window_is_one_window() -> None:
    assert worst_window(np.array([1.0, 3.0])) == (0, pytest.approx(2.0))


def test_the_floor_is_what_the_joint_ranges_allow() -> None:
    """The bundled humanoid reaches the source's limb directions (floor ~0, below the
    retarget's angles); with its elbows held straight by their ranges, an arm's two segments
    point along one line, so their floors add up to about the source's elbow bend (the
    triangle inequality on the sphere: its lower bound)."""
    import copy

    from limb_causes import floor_angles
    from treeik.model import RobotModel
    from treeik.retarget.motion import load_motion
    from treeik.retarget.pipeline import retarget
    from treeik.retarget.quality import limb_angles
    from treeik.retarget.samples import sample_clip

    motion = load_motion(sample_clip("cmu_131_03_hop.bvh")).slice(2.0, 2.2)
    r = retarget(motion, "humanoid", sole_passes=0, keep_calibration=True)
    source = motion.positions[:, [motion.index(n) for n in r.source_names]]
    robot = limb_angles(r.source_names, r.robot_points, source)
    floor = floor_angles(r, source, restarts=0)
    for limb, f in floor.items():
        assert f.max() < 0.1 and f.mean() < robot[limb].mean(), limb
    mj = copy.deepcopy(r.model.mj)
    for side in ("left", "right"):
        j = r.model.joint(f"{side}_elbow")
        lo, hi = mj.jnt_range[j.id]
        rest = float(np.clip(0.0, lo, hi))
        mj.jnt_range[j.id] = (rest - 1e-3, rest + 1e-3)
    stiff = copy.copy(r)
    stiff.model = RobotModel(mj, name=r.model.name, path=r.model.path)
    held = floor_angles(stiff, source, restarts=0)
    for side, Side in (("left", "Left"), ("right", "Right")):
        a, b, c = (source[:, r.source_names.index(Side + n)] for n in ("Arm", "ForeArm", "Hand"))
        u, v = b - a, c - b
        cos = np.einsum("ti,ti->t", u, v) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        bend = np.degrees(np.arccos(cos))  # the source's elbow bend per frame
        both = held[f"{side}_upper_arm"] + held[f"{side}_forearm"]
        assert bend.mean() > 20.0  # an elbow bent enough to tell
        assert 0.9 * bend.mean() < both.mean() < 1.1 * bend.mean() + 1.0, (side, bend.mean())


def test_moved_is_how_far_the_sole_passes_moved_each_limbs_end_target() -> None:
    """A left ankle target 30 mm off its plant-only place in half the frames (the sole passes'
    move) reads 15 mm on the left shin, 0 on every limb whose end stayed."""
    names = sorted({n for pair in LIMBS.values() for n in pair})
    rng = np.random.default_rng(3)
    source = rng.normal(size=(10, len(names), 3))
    aimed = source.copy()
    aimed[:5, names.index("LeftFoot")] += [0.03, 0.0, 0.0]
    down = np.zeros((10, len(names)), dtype=bool)
    run = SimpleNamespace(source_names=names, robot_points=aimed, keypoints=aimed, contacts=down)
    plant = SimpleNamespace(source_names=names, robot_points=source, keypoints=source)
    rows = {r["limb"]: r for r in limb_rows({"default": run, "passes-0": plant}, source)}
    assert abs(rows["left_shin"]["moved_mm"] - 15.0) < 1e-9
    assert all(r["moved_mm"] == 0.0 for limb, r in rows.items() if limb != "left_shin")


def test_knee_turn_is_the_knees_bend_heading_off_the_sources() -> None:
    """A left leg whose knee bends 30 degrees about the vertical off the source's reads 30; the
    right leg, the same as the source's, 0; a straight leg has no heading (NaN)."""
    from limb_causes import knee_turns

    names = ["LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]

    def leg(hip: np.ndarray, bend: float, heading: float) -> np.ndarray:
        knee = hip + np.array([bend * np.cos(heading), bend * np.sin(heading), -0.2])
        return np.stack([hip, knee, hip + np.array([0.0, 0.0, -0.4])])

    left, right = np.array([0.0, 0.1, 1.0]), np.array([0.0, -0.1, 1.0])
    source = np.concatenate([leg(left, 0.05, 0.2), leg(right, 0.05, -0.4)])[None]
    robot = np.concatenate([leg(left, 0.08, 0.2 + np.radians(30)), leg(right, 0.03, -0.4)])[None]
    straight = np.concatenate([leg(left, 0.0, 0.0), leg(right, 0.05, -0.4)])[None]
    turns = knee_turns(names, np.concatenate([robot, straight]), np.concatenate([source] * 2))
    assert turns["left"][0] == pytest.approx(30.0) and np.isnan(turns["left"][1])
    assert turns["right"] == pytest.approx([0.0, 0.0], abs=1e-9)


def test_heading_is_how_far_a_down_foot_is_turned_off_the_sources() -> None:
    """A left foot held at heading 0 while the source's turns to 40 degrees reads 40 where its
    ankle is down, nothing where it is up; a foot pointing straight down has no heading; the
    right foot, turned with the source's, reads 0."""
    names = ["LeftFoot", "LeftToeBase", "RightFoot", "RightToeBase"]
    T = 6
    source = np.zeros((T, 4, 3))
    turn = np.radians(40.0)
    source[:, 1] = [0.1 * np.cos(turn), 0.1 * np.sin(turn), 0.0]
    source[:, 3] = [0.0, 0.1, 0.0]
    points = source.copy()
    points[:, 1] = [0.07, 0.0, 0.0]  # the left foot's heading held at 0 (and shorter)
    points[:, 3] *= 0.5
    points[4, 1] = [0.0, 0.0, -0.07]  # pointing down: no heading
    down = np.ones((T, 4), dtype=bool)
    down[5, 0] = False  # the left ankle up
    h = foot_headings(names, points, source, down)
    assert h["left"][:4] == pytest.approx(40.0) and np.isnan(h["left"][4:]).all()
    assert h["right"] == pytest.approx(0.0, abs=1e-9)


def test_held_names_the_pair_at_the_limits_distance() -> None:
    """``held_by``: a small robot's arm (tests/test_collision_margin_size.py's) hanging 13 mm
    from its torso is not held; pressed to the limit's 2.9 mm (its hand ball on the torso) it
    is, by that pair; a leg keypoint's subtree holds nothing of the arm's."""
    import mujoco

    from limb_causes import held_by
    from test_collision_margin_size import HAND, SHOULDER_Y, TORSO_Y, _robot
    from treeik.retarget.self_collision import minimum_distance

    size = 0.29
    model, m, n = _robot(7, size)
    mj, data = model.mj, mujoco.MjData(model.mj)
    roll = int(mj.jnt_qposadr[mj.body(n["roll"]).jntadr[0]])
    keep = minimum_distance(model, m)
    hand, torso = mj.geom(n["hand"]).id, mj.geom(n["torso"]).id
    rest = model.home_q()
    pressed = rest.copy()
    for angle in np.linspace(-0.6, 0.6, 2401):  # the roll with the ball at the limit's distance
        pressed[roll] = angle
        data.qpos[:] = pressed
        mujoco.mj_kinematics(mj, data)
        if abs(mujoco.mj_geomDistance(mj, data, hand, torso, 0.05, None) - keep) < 2e-4:
            break
    else:
        pytest.fail("no roll brings the ball to the limit's distance")
    assert (SHOULDER_Y - TORSO_Y - HAND) * size > 0.013
    tip = next(i for i, k in enumerate(m.keypoints) if k.source == "hand")
    run = SimpleNamespace(model=model, map=m, qpos=np.array([rest, pressed]),
                          robot_points=np.zeros((2, len(m.keypoints), 3)),
                          collision_pairs=[(n["torso"], n["hand"])])  # fmt: skip
    held, nearest = held_by(run, tip)
    assert held.tolist() == [False, True]
    assert nearest[1] == f"{n['torso']}|{n['hand']}"
    knee = next(i for i, k in enumerate(m.keypoints) if k.source == "knee0")
    assert held_by(run, knee)[0].tolist() == [False, False]
