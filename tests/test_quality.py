"""The geometry figures of a retargeted clip (treeik.retarget.quality) on real MuJoCo models,
against answers known by construction, and on the real pipeline's output."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from treeik.model import RobotModel, load_model
from treeik.retarget.floor import floor_heights, judged_geoms, lowest_points
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.quality import LIMBS, compute_quality
from treeik.retarget.samples import sample_clip

FPS = 100.0


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def quality(robot: RobotModel, qpos: np.ndarray, *, feet=(), down=None, fps=FPS, **kw):
    """compute_quality with one contact keypoint per foot body in ``feet`` (``down``: their
    contacts, default all down) and no limbs unless ``names``/``points``/``source`` given."""
    T, K = qpos.shape[0], len(feet)
    names = kw.pop("names", [f"foot{i}" for i in range(K)])
    frames = kw.pop("frames", list(feet))
    K = len(frames)
    is_contact = kw.pop("is_contact", np.ones(K, dtype=bool))
    contacts = down if down is not None else np.ones((T, K), dtype=bool)
    points = kw.pop("points", np.zeros((T, K, 3)))
    source = kw.pop("source", points)
    return compute_quality(robot, qpos, fps, frames=frames, names=names, is_contact=is_contact,
                           contacts=contacts, points=points, source=source, **kw)  # fmt: skip


def test_every_shape_s_lowest_point_is_mujocos_distance_to_the_floor():
    """Sphere, capsule, cylinder, ellipsoid, box and a mesh (one vertex inside its hull), tilted
    at random: the lowest point equals MuJoCo's own signed distance from the floor plane."""
    xml = """<mujoco><asset><mesh name="m" vertex="0 0 0  0.2 0.03 0  0.05 0.12 0.01  0.04 0.03 0.09
      0.13 0.08 0.05  0.1 0.1 -0.02  0.08 0.06 0.03"/></asset>
    <worldbody><geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="b" pos="0 0 1"><freejoint/>
      <geom type="sphere" size="0.05" pos="0.1 0 0"/>
      <geom type="capsule" size="0.03 0.1" pos="0 0.2 0" euler="30 20 10"/>
      <geom type="cylinder" size="0.04 0.08" pos="0 -0.2 0" euler="50 -20 10"/>
      <geom type="ellipsoid" size="0.04 0.08 0.12" pos="0.3 0 0" euler="10 70 10"/>
      <geom type="box" size="0.04 0.08 0.12" pos="-0.3 0 0" euler="10 70 40"/>
      <geom type="mesh" mesh="m" pos="0 0 0.3" euler="10 30 40"/>
      <geom type="mesh" mesh="m" pos="0.2 0.2 -0.3" euler="70 30 -40"/>
      <geom type="mesh" mesh="m" pos="-0.2 0.1 0.5" euler="0 90 0"/>
    </body></worldbody></mujoco>"""
    mj = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(mj)
    geoms = np.arange(1, mj.ngeom)
    rng = np.random.default_rng(3)
    T, G = 40, geoms.size
    xpos, xmat, want = np.empty((T, G, 3)), np.empty((T, G, 3, 3)), np.empty((T, G))
    ft = np.zeros(6)
    for t in range(T):
        d.qpos[:3] = [0.0, 0.0, rng.uniform(-0.2, 0.5)]
        d.qpos[3:] = Rotation.random(random_state=rng).as_quat(scalar_first=True)
        mujoco.mj_kinematics(mj, d)
        xpos[t], xmat[t] = d.geom_xpos[geoms], d.geom_xmat[geoms].reshape(-1, 3, 3)
        want[t] = [mujoco.mj_geomDistance(mj, d, 0, int(g), 10.0, ft) for g in geoms]
    got = lowest_points(mj, geoms, xpos, xmat)
    assert np.abs(got[..., 2] - want).max() < 1e-9
    assert (want < 0).any() and (want > 0).any()  # both sides of the floor were tried
    # Asked only for the minimum over all geoms and over the three meshes: the minima are
    # exact, the meshes that cannot be lowest are searched at fewer frames (a lower bound
    # stands in for them).
    groups = [np.arange(G), np.arange(G - 3, G)]
    fast = lowest_points(mj, geoms, xpos, xmat, groups)
    for cols in groups:
        assert np.abs(fast[:, cols, 2].min(axis=1) - want[:, cols].min(axis=1)).max() < 1e-9
    assert (fast[..., 2] <= want + 1e-9).all()
    assert (fast[..., 2] < want - 1e-3).sum() > T  # many mesh-frames were not searched


def test_the_humanoid_lowered_3cm_in_10_of_100_frames_penetrates_in_those(humanoid):
    T = 100
    q = np.tile(humanoid.qpos0, (T, 1))
    d = mujoco.MjData(humanoid.mj)
    d.qpos[:] = humanoid.qpos0
    mujoco.mj_kinematics(humanoid.mj, d)
    geoms, which = judged_geoms(humanoid.mj)
    assert which == "collision" and geoms.size == 16
    rest_low = min(mujoco.mj_geomDistance(humanoid.mj, d, humanoid.mj.geom("floor").id, int(g),
                                          10.0, np.zeros(6)) for g in geoms)  # fmt: skip
    assert abs(rest_low) < 1e-9  # the soles stand on the floor at qpos0
    q[10:20, 2] -= 0.03
    m = quality(humanoid, q, feet=("left_foot", "right_foot"))
    assert m["nonpenetration_share"] == pytest.approx(0.90)
    assert m["lowest_geom_min_m"] == pytest.approx(rest_low - 0.03, abs=1e-9)
    assert m["nonpenetration_all_geoms_share"] == pytest.approx(0.90)
    assert m["nonfloating_share"] == 1.0 and m["foot_down_frames"] == T
    # Lowered by 0.9 cm only: still within the band.
    q[10:20, 2] += 0.021
    assert quality(humanoid, q, feet=("left_foot",))["nonpenetration_share"] == 1.0


def _foot_model(kind: str) -> RobotModel:
    """A free foot with a box or a mesh sole (an off-centre wedge), over a floor."""
    shape = (
        '<geom name="sole" type="box" size="0.1 0.04 0.02" pos="0.03 0 0.02"/>'
        if kind == "box"
        else '<geom name="sole" type="mesh" mesh="wedge" pos="0.03 0 0"/>'
    )
    xml = f"""<mujoco><asset><mesh name="wedge" vertex="-0.1 -0.04 0  0.12 -0.04 0  -0.1 0.04 0
      0.12 0.04 0  -0.1 -0.04 0.06  -0.1 0.04 0.06  0.0 0.0 0.02"/></asset>
    <worldbody><geom name="floor" type="plane" size="5 5 0.1"/>
      <body name="foot"><freejoint/>{shape}
        <geom name="look" type="sphere" size="0.2" contype="0" conaffinity="0" pos="0 0 0.5"/>
      </body></worldbody></mujoco>"""
    return RobotModel(mujoco.MjModel.from_xml_string(xml), name=f"{kind}_foot")


def _sole_vertices(kind: str) -> np.ndarray:
    """The sole's corners in the foot body's frame, as the MJCF above writes them."""
    if kind == "box":
        c = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.04, 0.04) for z in (-0.02, 0.02)])
        return c + np.array([0.03, 0.0, 0.02])
    v = [[-0.1, -0.04, 0], [0.12, -0.04, 0], [-0.1, 0.04, 0], [0.12, 0.04, 0], [-0.1, -0.04, 0.06],
         [-0.1, 0.04, 0.06]]  # fmt: skip
    return np.array(v, dtype=float) + np.array([0.03, 0.0, 0.0])


@pytest.mark.parametrize("kind", ["box", "mesh"])
def test_a_tilted_box_or_mesh_foot_lowered_and_raised_by_known_amounts(kind):
    """The foot tilted 0.3 rad, its lowest corner put at +5 mm, then at −15 mm for 7 frames
    (penetration) and at +15 mm for 11 frames while down (floating); from the corners the
    MJCF gives, not from MuJoCo's recentred mesh."""
    robot = _foot_model(kind)
    T = 60
    R = Rotation.from_euler("xyz", [0.1, 0.3, 0.2])
    low0 = float(R.apply(_sole_vertices(kind))[:, 2].min())
    height = np.full(T, 0.005)
    height[5:12] = -0.015
    height[30:41] = 0.015
    q = np.zeros((T, 7))
    q[:, 2] = height - low0
    q[:, 3:] = R.as_quat(scalar_first=True)
    m = quality(robot, q, feet=("foot",))
    assert m["geometry_geom_set"] == "collision" and m["geometry_geoms"] == 1  # not "look"
    assert m["nonpenetration_share"] == pytest.approx((T - 7) / T)
    # MuJoCo keeps mesh vertices in float32: 1e-7 m.
    assert m["lowest_geom_min_m"] == pytest.approx(-0.015, abs=1e-9 if kind == "box" else 1e-7)
    assert m["nonfloating_share"] == pytest.approx((T - 11) / T)
    # Raised frames while the source's foot is up do not count as floating.
    down = np.ones((T, 1), dtype=bool)
    down[30:41] = False
    m = quality(robot, q, feet=("foot",), down=down)
    assert m["nonfloating_share"] == 1.0 and m["foot_down_frames"] == T - 11
    # Feet within 2 cm all the time, none moving: no skating.
    assert m["foot_near_floor_frames"] == T and m["nonskating_share"] == 1.0


def test_a_foot_sliding_on_the_floor_skates_one_rolling_over_its_edge_does_not():
    robot = _foot_model("box")
    T = 50
    q = np.zeros((T, 7))
    q[:, 3] = 1.0
    q[:, 0] = 0.2 * np.arange(T) / FPS  # 20 cm/s along x, sole on the floor
    q[30:, 0] = q[29, 0]  # then still
    m = quality(robot, q, feet=("foot",))
    # Frame t's speed is from t-1 to t (frame 0: to frame 1): frames 0..29 move.
    assert m["nonskating_share"] == pytest.approx(20 / 50)
    # Heel-off: a turn about the sole's front edge (x = 0.13, z = 0) moves the foot's origin
    # by up to 17 cm/s horizontally, but not the edge it stands on.
    angle = np.linspace(0.0, 1.0, T)
    edge = np.array([0.13, 0.0, 0.0])
    for t, a in enumerate(angle):
        Rt = Rotation.from_euler("y", a)  # heel up about the toe edge
        q[t, :3] = edge - Rt.apply(edge)
        q[t, 3:] = Rt.as_quat(scalar_first=True)
    origin_speed = np.linalg.norm(np.diff(q[:, :2], axis=0), axis=-1) * FPS
    assert origin_speed.max() > 0.15  # the body does move fast: a body-point test would fail
    m = quality(robot, q, feet=("foot",))
    assert m["nonpenetration_share"] == 1.0
    assert m["lowest_geom_min_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["nonskating_share"] == 1.0


def test_a_foot_is_its_contact_bodies_and_their_subtree():
    """Heel keypoint on the foot, toe keypoint on a toe body below it: one foot, judged on both
    bodies' geoms (the toe hangs 2 cm lower); the shin's geom above is not the foot's."""
    xml = """<mujoco><worldbody><geom name="floor" type="plane" size="5 5 0.1"/>
      <body name="shin" pos="0 0 0.5"><freejoint/>
        <geom name="shin" type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="foot" pos="0 0 -0.1"><joint name="ankle" axis="0 1 0" range="-1 1"/>
          <geom name="sole" type="box" size="0.08 0.04 0.02"/>
          <body name="toe" pos="0.1 0 0"><joint name="toe" axis="0 1 0" range="-1 1"/>
            <geom name="toe" type="sphere" size="0.04"/></body></body></body>
    </worldbody></mujoco>"""
    robot = RobotModel(mujoco.MjModel.from_xml_string(xml), name="toe_foot")
    T = 10
    q = np.tile(robot.qpos0, (T, 1))
    fh = floor_heights(robot, q, FPS, ["foot", "toe", "shin"], np.array([True, True, False]))
    assert fh.feet == ["foot"] and fh.foot_keypoints == [[0, 1]]
    assert fh.foot_lowest[:, 0, 2] == pytest.approx(np.full(T, 0.5 - 0.1 - 0.04))
    assert fh.lowest == pytest.approx(np.full(T, 0.36))


def test_a_joint_held_at_995_permille_of_its_range_is_infeasible_at_985_not(humanoid):
    T, k = 80, 13
    mj = humanoid.mj
    j = mj.joint("left_ankle_roll")
    lo, hi = mj.jnt_range[j.id]
    # Every hinge mid-range, but this one.
    mid = humanoid.qpos0.copy()
    for i in range(1, mj.njnt):
        mid[mj.jnt_qposadr[i]] = mj.jnt_range[i].mean()
    q = np.tile(mid, (T, 1))
    q[20 : 20 + k, j.qposadr[0]] = lo + 0.995 * (hi - lo)
    q[50:60, j.qposadr[0]] = lo + 0.985 * (hi - lo)  # inside the 98 %
    m = quality(humanoid, q)
    near = m["limit_near_share_each"]
    assert m["feasibility_share"] == pytest.approx((T - k) / T)
    assert near["left_ankle_roll"] == pytest.approx(k / T)
    assert set(near) == {mj.joint(i).name for i in range(1, mj.njnt)}  # every limited hinge
    assert sum(near.values()) == near["left_ankle_roll"]
    # qpos0 has the knees and elbows at 0, their lower limit: at it in every frame.
    m = quality(humanoid, np.tile(humanoid.qpos0, (T, 1)))
    assert m["feasibility_share"] == 0.0 and m["limit_near_share_each"]["left_knee"] == 1.0


def _with_speeds(robot: RobotModel, joint: str, v: np.ndarray, start: float) -> np.ndarray:
    """qpos at qpos0 with ``joint`` moving at speeds ``v`` [rad]/[s] (one per frame step)."""
    q = np.tile(robot.qpos0, (v.size + 1, 1))
    q[:, robot.mj.joint(joint).qposadr[0]] = start + np.concatenate([[0], np.cumsum(v)]) / FPS
    return q


def test_chatter_is_a_fast_reversal_within_three_frames(humanoid):
    v = np.zeros(79)
    v[20:40] = 6.0 * np.where(np.arange(20) % 2 == 0, 1.0, -1.0)  # ±6 rad/s, every frame
    m = quality(humanoid, _with_speeds(humanoid, "left_elbow", v, 1.2))
    assert m["chatter_frames"] == 19 and m["chatter_each"] == {"left_elbow": 19}  # frames 21..39
    assert m["chatter_share"] == pytest.approx(19 / 80)
    # A smooth swing peaking at 6 rad/s reverses slowly: no chatter.
    t = np.arange(200) / FPS
    smooth = np.diff(1.2 + 6.0 / (2 * np.pi) * np.sin(2 * np.pi * t)) * FPS
    assert np.abs(smooth).max() > 5.9
    m = quality(humanoid, _with_speeds(humanoid, "left_elbow", smooth, 1.2))
    assert m["chatter_frames"] == 0
    # +6, then −6 three steps later: a reversal; four steps later: not; 4.9 rad/s: too slow.
    for gap, speed, frames in ((3, 6.0, 3), (4, 6.0, 0), (3, 4.9, 0)):
        v = np.zeros(30)
        v[10], v[10 + gap] = speed, -speed
        got = quality(humanoid, _with_speeds(humanoid, "left_elbow", v, 1.2))["chatter_frames"]
        assert got == frames, (gap, speed)


def _arm_in_torso(robot: RobotModel) -> np.ndarray:
    q = robot.qpos0.copy()
    for name, value in (("right_shoulder_roll", -0.2), ("right_elbow", 1.5)):
        q[robot.mj.joint(name).qposadr[0]] = value
    return q


def test_an_arm_posed_into_the_torso_counts_its_frames_the_rest_pose_s_pairs_do_not(humanoid):
    mj = humanoid.mj
    T = 50
    q = np.tile(humanoid.qpos0, (T, 1))
    posed = _arm_in_torso(humanoid)
    q[10:25] = posed
    d = mujoco.MjData(mj)
    d.qpos[:] = posed
    mujoco.mj_kinematics(mj, d)
    a, b = mj.geom("abdomen_collision").id, mj.geom("right_forearm_collision").id
    depth = -mujoco.mj_geomDistance(mj, d, a, b, 1.0, np.zeros(6))
    assert depth > 0.02
    # The rest pose qpos0: the hanging forearms touch the pelvis there (0 mm) and are left
    # out with that reason; the forearm in the abdomen counts in its 15 frames only.
    m = quality(humanoid, q, q_rest=humanoid.qpos0)
    excluded = {(e[0], e[1]): e[2] for e in m["self_penetration_excluded"]}
    assert excluded[("pelvis_collision", "right_forearm_collision")].startswith("touching")
    assert excluded[("chest_collision", "right_upper_arm_collision")] == "parent and child bodies"
    assert excluded[("chest_collision", "abdomen_collision")] == "same body or weld"
    assert m["self_penetration_frames"] == 15
    assert m["self_penetration_share"] == pytest.approx(15 / T)
    assert m["self_penetration_pairs"]["abdomen_collision|right_forearm_collision"] == 15
    assert m["self_penetration_max_m"] == pytest.approx(depth, abs=1e-6)
    # With the posed arm as the rest pose, its pairs overlap by design: nothing counts.
    m = quality(humanoid, q, q_rest=posed)
    assert m["self_penetration_frames"] == 0
    reason = {(e[0], e[1]): e[2] for e in m["self_penetration_excluded"]}
    assert reason[("abdomen_collision", "right_forearm_collision")] == (
        f"touching at the rest pose ({-depth * 1000:.1f} mm)"
    )


def test_self_penetration_ignores_the_file_s_contype_conaffinity_choices():
    """Two arms whose collision geoms the file lets touch nothing (contype 1, conaffinity 0
    on both: MuJoCo would never report them) still count when they overlap."""
    xml = """<mujoco><worldbody>
      <body name="base"><geom type="box" size="0.05 0.05 0.05" contype="1" conaffinity="0"/>
        <body name="a1" pos="0 0.1 0"><joint name="j1" axis="0 0 1" range="-3 3"/>
          <geom name="a1" type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" contype="1"
                conaffinity="0"/></body>
        <body name="a2" pos="0 -0.1 0"><joint name="j2" axis="0 0 1" range="-3 3"/>
          <geom name="a2" type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" contype="1"
                conaffinity="0"/></body>
      </body></worldbody></mujoco>"""
    robot = RobotModel(mujoco.MjModel.from_xml_string(xml), name="arms")
    T = 20
    q = np.zeros((T, 2))
    # Both arms turned toward each other by 0.5 rad: they cross at x = 0.1 / tan(0.5).
    q[5:9] = [-0.5, 0.5]
    m = quality(robot, q)
    assert m["self_penetration_frames"] == 4 and list(m["self_penetration_pairs"]) == ["a1|a2"]
    assert m["self_penetration_max_m"] == pytest.approx(0.04, abs=1e-6)  # crossing: both radii


def test_limb_angles_against_a_known_rotation(humanoid):
    """Source limbs are the robot's turned by 10°, 20°, ... 80° (one angle per limb)."""
    rng = np.random.default_rng(5)
    T = 30
    names = sorted({j for pair in LIMBS.values() for j in pair})
    where = {n: i for i, n in enumerate(names)}
    points = rng.normal(size=(T, len(names), 3))
    source = points.copy()
    # Limbs share joints: build the source chain by chain from its start joint.
    for n, (a, b) in enumerate(LIMBS.values()):
        angle = math.radians(10.0 * (n + 1))
        u = points[:, where[b]] - points[:, where[a]]
        axis = np.cross(u, rng.normal(size=3))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        turned = Rotation.from_rotvec(axis * angle).apply(u)
        source[:, where[b]] = source[:, where[a]] + 2.5 * turned  # any length: directions only
    K = len(names)
    m = quality(humanoid, np.tile(humanoid.qpos0, (T, 1)), names=names, frames=["pelvis"] * K,
                is_contact=np.zeros(K, dtype=bool), points=points, source=source)  # fmt: skip
    each = m["limb_angle_mean_each_deg"]
    assert list(each) == list(LIMBS)
    for n, limb in enumerate(LIMBS):
        assert each[limb] == pytest.approx(10.0 * (n + 1), abs=1e-6), limb
        assert m["limb_angle_p95_each_deg"][limb] == pytest.approx(10.0 * (n + 1), abs=1e-6)
    assert m["limb_angle_mean_deg"] == pytest.approx(45.0, abs=1e-6)
    assert m["limb_angle_p95_deg"] == pytest.approx(80.0, abs=1e-6)


@pytest.mark.parametrize("robot", ["humanoid", "gymnasium_humanoid"])
def test_the_pipeline_reports_the_figures_checked_against_mujoco_and_the_bvh(robot):
    """The walk retargeted: the floor figures equal MuJoCo's distances from the floor plane of
    every judged geom, the limb angles the BVH's own joint positions against the robot's."""
    motion = load_motion(sample_clip())
    r = retarget(motion, robot)
    m = r.metrics
    mj = r.model.mj
    contact = {k.source for k in r.map.keypoints if k.contact}
    geoms, _ = judged_geoms(mj)
    floor = mj.geom("floor").id
    d = mujoco.MjData(mj)
    ft = np.zeros(6)
    low = np.empty(r.qpos.shape[0])
    for t, q in enumerate(r.qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(mj, d)
        low[t] = min(mujoco.mj_geomDistance(mj, d, floor, int(g), 10.0, ft) for g in geoms)
    assert m["nonpenetration_share"] == pytest.approx(float(np.mean(low >= -0.01)))
    assert m["lowest_geom_min_m"] == pytest.approx(float(low.min()), abs=1e-9)
    # Limb directions: the BVH's joints (after the calibration frames) against the robot's.
    skip = m["calibration_frames"]
    src = motion.positions[skip:]
    angles = []
    for a, b in LIMBS.values():
        i, j = r.source_names.index(a), r.source_names.index(b)
        u = r.robot_points[:, j] - r.robot_points[:, i]
        s = src[:, motion.index(b)] - src[:, motion.index(a)]
        cos = np.sum(u * s, axis=-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(s, axis=-1)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert m["limb_angle_mean_deg"] == pytest.approx(float(np.mean(angles)), abs=1e-9)
    assert 0.0 < m["limb_angle_mean_deg"] < 20.0
    for key in ("nonpenetration_share", "nonfloating_share", "nonskating_share",
                "feasibility_share", "self_penetration_share", "chatter_share"):  # fmt: skip
        assert 0.0 <= m[key] <= 1.0, key
    assert m["foot_down_frames"] > 0 and m["quality_s"] < 1.0
    # Heel and toe keypoints on one foot body make one foot.
    fh = floor_heights(r.model, r.qpos, r.fps, r.frame_names, r.contact_keypoints)
    assert fh.feet == ["left_foot", "right_foot"]
    assert [[r.source_names[i] for i in kp] for kp in fh.foot_keypoints] == [
        [s for s in r.source_names if s.startswith(side) and s in contact]
        for side in ("Left", "Right")
    ]
