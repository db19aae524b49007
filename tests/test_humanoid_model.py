"""The bundled humanoid: structure, limits, a standing home pose, POE vs MuJoCo, and mink on it."""

from __future__ import annotations

import itertools

import mink
import mujoco
import numpy as np
import pytest

from treeik.model import RobotModel, frame_jacobian, frame_pose, load_model
from treeik.poe import PoeTree
from treeik.poe.core import point_to_space_jacobian

SITES = ("left_hand", "right_hand", "left_foot", "right_foot", "head", "pelvis")
FEET = ("left_foot", "right_foot")
N_CONFIGS = 200


@pytest.fixture(scope="module")
def humanoid() -> RobotModel:
    return load_model("humanoid")


def home_data(model: RobotModel) -> mujoco.MjData:
    """MjData at the home keyframe after ``mj_forward`` (positions and subtree CoMs)."""
    data = mujoco.MjData(model.mj)
    data.qpos[:] = model.keyframe("home")
    mujoco.mj_forward(model.mj, data)
    return data


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def inside_margin(hull: np.ndarray, p: np.ndarray) -> float:
    """Smallest distance from ``p`` to the edges of a CCW convex polygon; < 0 if outside [m]."""
    margins = []
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        edge = b - a
        normal = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)  # points inward
        margins.append(float(normal @ (p - a)))
    return min(margins)


# --------------------------------------------------------------------------- structure
def test_loads_as_bundled_model_with_a_free_root_and_25_to_35_hinges(humanoid):
    types = [j.type for j in humanoid.joints]
    assert types.count("free") == 1
    assert 25 <= types.count("hinge") <= 35
    assert set(types) == {"free", "hinge"}
    for site in SITES:
        assert humanoid.frame(site).kind == "site"
    assert humanoid.nq == 7 + types.count("hinge")


def test_root_is_the_first_body_in_worldbody(humanoid):
    """mink's ComTask reads ``subtree_com[1]``: body 1 must be the free-joint root."""
    mj = humanoid.mj
    assert mj.body(1).name == "pelvis"
    assert int(mj.body_parentid[1]) == 0
    assert int(mj.body_jntnum[1]) == 1
    assert int(mj.jnt_type[mj.body_jntadr[1]]) == mujoco.mjtJoint.mjJNT_FREE
    assert humanoid.joints[0].name == "root"
    # Every other body hangs below the pelvis, so subtree 1 is the whole robot.
    assert mj.body_subtreemass[1] == pytest.approx(mj.body_subtreemass[0])


def test_every_hinge_is_limited_and_home_lies_strictly_inside(humanoid):
    home = humanoid.keyframe("home")
    for j in humanoid.joints:
        if j.type != "hinge":
            continue
        assert j.range is not None, j.name
        lo, hi = j.range
        assert -np.pi <= lo < hi <= np.pi, j.name  # radians, not degrees
        assert lo < home[j.qpos_adr] < hi, j.name


def test_every_moving_body_has_positive_mass_and_the_total_is_human(humanoid):
    mj = humanoid.mj
    for b in range(1, mj.nbody):
        assert mj.body_mass[b] > 0, mj.body(b).name
        assert np.all(mj.body_inertia[b] > 0), mj.body(b).name
    assert 50.0 < mj.body_subtreemass[1] < 70.0  # [kg], a 1.6 m adult


def test_left_and_right_are_mirror_images_at_home(humanoid):
    data = home_data(humanoid)
    for left in ("left_hand", "left_foot"):
        right = left.replace("left", "right")
        pl, pr = data.site(left).xpos, data.site(right).xpos
        np.testing.assert_allclose(pl * [1, -1, 1], pr, atol=1e-12)
        assert pl[1] > 0.05  # the left side is +y
    assert humanoid.keyframe("home")[3:7].tolist() == [1.0, 0.0, 0.0, 0.0]  # wxyz, upright


# Sign conventions (models/README.md): joint, site, what moves ("pos" or a site axis 0/1/2 = x/y/z)
# and the world direction it must move in when the joint increases from home.
X, Y, Z = np.eye(3)
SIGNS = [
    ("left_hip_pitch", "left_foot", "pos", X),  # flexion: foot forward
    ("right_hip_pitch", "right_foot", "pos", X),
    ("left_hip_roll", "left_foot", "pos", Y),  # abduction: away from the midline
    ("right_hip_roll", "right_foot", "pos", -Y),
    ("left_hip_yaw", "left_foot", 0, Y),  # external rotation: toes out
    ("right_hip_yaw", "right_foot", 0, -Y),
    ("left_knee", "left_foot", "pos", -X),  # flexion: foot backward
    ("right_knee", "right_foot", "pos", -X),
    ("left_ankle_pitch", "left_foot", 0, Z),  # dorsiflexion: toes up
    ("right_ankle_pitch", "right_foot", 0, Z),
    ("left_ankle_roll", "left_foot", 2, Y),  # inversion: sole faces the midline
    ("right_ankle_roll", "right_foot", 2, -Y),
    ("waist_yaw", "head", 0, Y),  # turn left
    ("waist_roll", "head", "pos", -Y),  # lean right
    ("waist_pitch", "head", "pos", X),  # bend forward
    ("neck_yaw", "head", 0, Y),  # look left
    ("neck_pitch", "head", 0, -Z),  # look down
    ("left_shoulder_pitch", "left_hand", "pos", X),  # flexion: arm forward
    ("right_shoulder_pitch", "right_hand", "pos", X),
    ("left_shoulder_roll", "left_hand", "pos", Y),  # abduction
    ("right_shoulder_roll", "right_hand", "pos", -Y),
    ("left_shoulder_yaw", "left_hand", "pos", Y),  # external rotation, elbow bent: hand out
    ("right_shoulder_yaw", "right_hand", "pos", -Y),
    ("left_elbow", "left_hand", "pos", X),  # flexion: hand forward
    ("right_elbow", "right_hand", "pos", X),
    ("left_wrist_roll", "left_hand", 1, X),  # pronation: palm (-y side) turns backward
    ("right_wrist_roll", "right_hand", 1, -X),  # palm (+y side) turns backward
    ("left_wrist_pitch", "left_hand", "pos", -Y),  # flexion: toward the palm
    ("right_wrist_pitch", "right_hand", "pos", Y),
]


def test_sign_conventions_of_every_hinge(humanoid):
    assert sorted(s[0] for s in SIGNS) == sorted(
        j.name for j in humanoid.joints if j.type == "hinge"
    )
    data = mujoco.MjData(humanoid.mj)

    def measure(q: np.ndarray, site: str, what: str | int) -> np.ndarray:
        data.qpos[:] = q
        mujoco.mj_kinematics(humanoid.mj, data)
        T = frame_pose(data, humanoid.frame(site))
        return T[:3, 3] if what == "pos" else T[:3, what]

    for joint, site, what, direction in SIGNS:
        q = humanoid.keyframe("home")
        before = measure(q, site, what)
        q[humanoid.joint(joint).qpos_adr] += 0.2
        change = measure(q, site, what) - before
        assert change @ direction > 0.3 * np.linalg.norm(change) > 0, joint


# --------------------------------------------------------------------------- home pose
def test_home_feet_flat_on_the_floor_and_head_at_human_height(humanoid):
    data = home_data(humanoid)
    for foot in FEET:
        T = frame_pose(data, humanoid.frame(foot))
        assert abs(T[2, 3]) <= 1e-6, foot  # sole on the floor [m]
        assert np.linalg.norm(T[:3, 2] - [0, 0, 1]) <= 1e-6, foot  # sole flat: z axis up
    assert 1.5 < data.site("head").xpos[2] < 1.7  # [m]
    # The knees are bent (not at the straight-leg singularity), the elbows relaxed.
    home = humanoid.keyframe("home")
    for name in ("left_knee", "right_knee"):
        assert home[humanoid.joint(name).qpos_adr] >= 0.2


def test_home_centre_of_mass_is_over_the_support_polygon(humanoid):
    data = home_data(humanoid)
    mj = humanoid.mj
    corners = []
    for foot in FEET:
        g = mj.geom(foot).id
        half = mj.geom_size[g]
        R = data.geom_xmat[g].reshape(3, 3)
        for sx in (-1, 1):
            for sy in (-1, 1):
                corners.append((data.geom_xpos[g] + R @ (half * [sx, sy, -1]))[:2])
    hull = convex_hull(np.array(corners))
    com = data.subtree_com[1]
    assert inside_margin(hull, com[:2]) > 0.03  # [m] well inside, not on the edge
    # The same point mink's ComTask uses.
    cfg = mink.Configuration(mj, humanoid.keyframe("home"))
    np.testing.assert_allclose(cfg.data.subtree_com[1], com, atol=1e-12)


def test_qpos0_also_stands_with_straight_legs(humanoid):
    data = mujoco.MjData(humanoid.mj)
    mujoco.mj_kinematics(humanoid.mj, data)
    for foot in FEET:
        assert abs(data.site(foot).xpos[2]) <= 1e-6
    assert 1.5 < data.site("head").xpos[2] < 1.7


# --------------------------------------------------------------------------- POE vs MuJoCo
def test_poe_at_home_reference_equals_mujoco_fk_and_jacobians(humanoid):
    """Base held at home, hinges random within their limits: POE == MuJoCo for every site."""
    tree = PoeTree(humanoid, q_ref=humanoid.home_q())
    assert tree.n == humanoid.nq - 7
    assert [j.name for j in tree.locked] == ["root"]
    frames = [f"site:{s}" for s in SITES]
    resolved = [humanoid.frame(f) for f in frames]
    lo, hi = humanoid.lower_upper()
    data = mujoco.MjData(humanoid.mj)
    rng = np.random.default_rng(8)
    worst_T = worst_J = 0.0
    for _ in range(N_CONFIGS):
        q = humanoid.home_q()
        q[tree.qpos_adr] = rng.uniform(lo[tree.qpos_adr], hi[tree.qpos_adr])
        data.qpos[:] = q
        mujoco.mj_kinematics(humanoid.mj, data)
        mujoco.mj_comPos(humanoid.mj, data)
        theta = tree.theta(q)
        poses, jacs = tree.fk_jacobians(theta, frames)
        for spec, fr in zip(frames, resolved, strict=True):
            T = frame_pose(data, fr)
            worst_T = max(worst_T, float(np.max(np.abs(tree.fk(theta, spec) - T))))
            worst_T = max(worst_T, float(np.max(np.abs(poses[spec] - T))))
            J_mj = point_to_space_jacobian(frame_jacobian(humanoid.mj, data, fr), T[:3, 3])
            worst_J = max(worst_J, float(np.max(np.abs(jacs[spec] - J_mj[:, tree.dof_adr]))))
    assert worst_T < 1e-10
    assert worst_J < 1e-10


def test_poe_chains_follow_the_limbs(humanoid):
    tree = PoeTree(humanoid, q_ref=humanoid.home_q())
    assert tree.chain_names("left_foot") == [
        "left_hip_pitch",
        "left_hip_roll",
        "left_hip_yaw",
        "left_knee",
        "left_ankle_pitch",
        "left_ankle_roll",
    ]
    arm = tree.chain_names("right_hand")
    assert arm[:3] == ["waist_yaw", "waist_roll", "waist_pitch"]
    assert arm[-3:] == ["right_elbow", "right_wrist_roll", "right_wrist_pitch"]
    assert tree.chain_names("pelvis") == []


# --------------------------------------------------------------------------- mink
def test_mink_moves_a_hand_toward_a_target_with_feet_and_com_held(humanoid):
    mj = humanoid.mj
    cfg = mink.Configuration(mj, humanoid.keyframe("home"))
    feet = {}
    tasks: list[mink.Task] = []
    for foot in FEET:
        task = mink.FrameTask(foot, "site", position_cost=10.0, orientation_cost=10.0)
        feet[foot] = cfg.get_transform_frame_to_world(foot, "site")
        task.set_target(feet[foot])
        tasks.append(task)
    com = mink.ComTask(cost=1.0)
    com.set_target(cfg.data.subtree_com[1].copy())
    hand = mink.FrameTask("left_hand", "site", position_cost=1.0, orientation_cost=0.0)
    start = cfg.get_transform_frame_to_world("left_hand", "site")
    target = mink.SE3.from_translation(start.translation() + np.array([0.10, 0.05, 0.08]))
    hand.set_target(target)
    posture = mink.PostureTask(mj, cost=1e-3)
    posture.set_target(cfg.q)
    tasks += [com, hand, posture]
    limits = [
        mink.ConfigurationLimit(mj, min_distance_from_limits=1e-3),
        mink.FreeJointVelocityLimit(mj, max_linear_velocity=1.0, max_angular_velocity=2.0),
    ]

    def hand_error() -> float:
        return float(np.linalg.norm(hand.compute_error(cfg)[:3]))

    errors = [hand_error()]
    dt = 0.02
    for _ in range(10):
        v = mink.solve_ik(cfg, tasks, dt, solver="daqp", damping=1e-6, limits=limits)
        cfg.integrate_inplace(v, dt)
        errors.append(hand_error())
    assert errors[0] > 0.1  # [m] the target is 14 cm away
    assert errors[-1] < 1e-4  # [m]
    # Strictly decreasing until it settles (the tiny posture cost leaves ~1e-6 m).
    settling = [e for e in errors if e > 1e-5]
    assert all(b < a for a, b in itertools.pairwise(settling))
    for foot, T in feet.items():
        moved = cfg.get_transform_frame_to_world(foot, "site").translation() - T.translation()
        assert np.linalg.norm(moved) < 1e-4, foot  # [m]
    assert np.linalg.norm(com.compute_error(cfg)) < 1e-4  # [m] CoM held over the feet
    assert humanoid.limit_margin(cfg.q) > 0
