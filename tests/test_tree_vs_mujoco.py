"""The POE model derived from an MJCF agrees with MuJoCo and with finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from conftest import random_q
from poe_vs_mujoco import worst_differences
from treeik.errors import UnsupportedJointError
from treeik.model import RobotModel, frame_pose, load_model
from treeik.poe import PoeTree, core

N_CONFIGS = 1000


@pytest.mark.parametrize("fixture", ["seed_tree", "planar_2r", "offsets_model"])
def test_poe_fk_and_space_jacobian_equal_mujoco(fixture, request):
    """Every site, body and geom; ``scripts/poe_vs_mujoco.py`` prints these figures."""
    model: RobotModel = request.getfixturevalue(fixture)
    worst_T, worst_J = worst_differences(model, N_CONFIGS, seed=7)
    assert worst_T < 1e-10
    assert worst_J < 1e-10


@pytest.mark.parametrize("fixture", ["seed_tree", "offsets_model"])
def test_space_jacobian_equals_finite_differences(fixture, request):
    model: RobotModel = request.getfixturevalue(fixture)
    tree = PoeTree(model)
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(20):
        theta = tree.theta(random_q(model, rng))
        for spec in model.site_names():
            T = tree.fk(theta, spec)
            J = tree.jacobian_space(theta, spec)
            for i in range(tree.n):
                d = np.zeros(tree.n)
                d[i] = h
                # Central difference of T(θ) in the space frame: [V_s] ≈ Ṫ T⁻¹.
                dT = (tree.fk(theta + d, spec) - tree.fk(theta - d, spec)) / (2 * h)
                V = dT @ core.trans_inv(T)
                twist = np.concatenate([core.unskew(V[:3, :3]), V[:3, 3]])
                np.testing.assert_allclose(J[:, i], twist, atol=2e-7)


def test_geometric_jacobian_equals_space_jacobian_at_the_end_point(seed_tree):
    """The report's geometric Jacobian is the space Jacobian referred to p_n, rows [v; ω]."""
    tree = PoeTree(seed_tree)
    data = mujoco.MjData(seed_tree.mj)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = random_q(seed_tree, rng)
        data.qpos[:] = q
        mujoco.mj_kinematics(seed_tree.mj, data)
        for site in ("E1", "E2", "E3"):
            chain = list(tree.frame(site).chain)
            jids = [seed_tree.joint(tree.joint_names[i]).id for i in chain]
            kinds = ["revolute" if tree.joint_types[i] == "hinge" else "prismatic" for i in chain]
            p_end = data.site_xpos[seed_tree.frame(site).id]
            J_geo = core.jacobian_geometric(data.xaxis[jids].T, data.xanchor[jids].T, kinds, p_end)
            J_s = tree.jacobian_space(tree.theta(q), site)[:, chain]
            np.testing.assert_allclose(core.space_to_point_jacobian(J_s, p_end), J_geo, atol=1e-12)


def test_chains_follow_bodies_and_joint_order(offsets_model):
    tree = PoeTree(offsets_model)
    assert tree.chain_names("left_tip") == ["a1", "a2", "b_slide", "b_hinge", "l1", "l2", "l3"]
    assert tree.chain_names("right_tip") == ["a1", "a2", "b_slide", "b_hinge", "r1", "r2"]
    assert tree.chain_names("body:upper") == ["a1", "a2", "b_slide", "b_hinge"]
    assert tree.chain_names("geom:base_geom") == ["a1", "a2"]
    # The joint with ref = 0.3: qpos0 is 0.3 and θ = q − qpos0.
    adr = offsets_model.joint("b_hinge").qpos_adr
    assert offsets_model.qpos0[adr] == pytest.approx(0.3)
    assert tree.theta(offsets_model.qpos0)[tree.joint_names.index("b_hinge")] == 0.0


FLOATING = """
<mujoco model="floating">
  <compiler angle="radian"/>
  <worldbody>
    <body name="pelvis" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.1 0.1"/>
      <body name="arm" pos="0.2 0 0">
        <joint name="shoulder" type="ball"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="forearm" pos="0.3 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <site name="hand" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_free_and_ball_joints_are_locked_at_the_reference():
    model = RobotModel(mujoco.MjModel.from_xml_string(FLOATING), name="floating")
    tree = PoeTree(model)
    assert tree.joint_names == ["elbow"]
    assert [j.name for j in tree.locked] == ["root", "shoulder"]
    assert tree.chain_names("hand") == ["elbow"]
    q = model.qpos0
    q[model.joint("elbow").qpos_adr] = 0.7
    np.testing.assert_allclose(
        tree.fk(tree.theta(q), "hand"), model.fk(q, ["hand"])["hand"], atol=1e-12
    )

    moved = q.copy()
    moved[0] += 0.5  # the floating base moves
    with pytest.raises(UnsupportedJointError, match="'root'"):
        tree.theta(moved)
    # A POE model built at that reference holds the base there and agrees with MuJoCo again.
    tree2 = PoeTree(model, q_ref=moved)
    q2 = moved.copy()
    q2[model.joint("elbow").qpos_adr] = -0.4
    np.testing.assert_allclose(
        tree2.fk(tree2.theta(q2), "hand"), model.fk(q2, ["hand"])["hand"], atol=1e-12
    )


@pytest.mark.parametrize("name", ["floating", "humanoid"])
def test_free_base_coordinates_agree_with_mujoco(name):
    """``free_base=True``: a free joint's 6 coordinates (world slides, XYZ Euler angles from the
    reference) give MuJoCo's FK at ``qpos(θ)``, and the POE space Jacobian equals central
    differences of MuJoCo's FK through ``qpos``, base columns included."""
    if name == "floating":
        model = RobotModel(mujoco.MjModel.from_xml_string(FLOATING), name="floating")
    else:
        model = load_model(name)
    q_ref = model.home_q()
    q_ref[:3] += [0.3, -0.2, 0.1]
    q_ref[3:7] = [np.cos(0.4), 0.0, np.sin(0.4), 0.0]  # turned 0.8 rad about y
    tree = PoeTree(model, q_ref, free_base=True)
    root = model.joints[0].name
    assert tree.joint_names[:6] == [f"{root}:{a}" for a in ("x", "y", "z", "rx", "ry", "rz")]
    assert [j.type for j in tree.locked] == (["ball"] if name == "floating" else [])
    data = mujoco.MjData(model.mj)
    rng = np.random.default_rng(5)
    frames = model.site_names()
    h = 1e-6

    def mj_fk(theta: np.ndarray, fr) -> np.ndarray:
        data.qpos[:] = tree.qpos(theta)
        mujoco.mj_kinematics(model.mj, data)
        return frame_pose(data, fr)

    for _ in range(5):
        theta = tree.theta(random_q(model, rng))
        theta[:6] = rng.uniform(-0.5, 0.5, 6)
        theta[3:6] *= 2.0  # up to a rad of base turn about each axis
        np.testing.assert_allclose(tree.theta(tree.qpos(theta)), theta, atol=1e-12)
        poses, jacs = tree.fk_jacobians(theta, frames)
        for spec in frames:
            fr = model.frame(spec)
            T = mj_fk(theta, fr)
            np.testing.assert_allclose(poses[spec], T, atol=1e-12)
            for i in range(tree.n):
                d = np.zeros(tree.n)
                d[i] = h
                V = (mj_fk(theta + d, fr) - mj_fk(theta - d, fr)) / (2 * h) @ core.trans_inv(T)
                twist = np.concatenate([core.unskew(V[:3, :3]), V[:3, 3]])
                np.testing.assert_allclose(jacs[spec][:, i], twist, atol=2e-7)


def test_base_coordinates_put_a_frame_fixed_to_the_base_at_a_pose():
    """``base_coordinates``: for a frame that only the free joint moves (a site on the pelvis, the
    pelvis body itself), the six coordinates that put it at a pose, in closed form: MuJoCo's FK
    of ``qpos`` of those coordinates gives that pose to 1e-12, for the base turned up to 1.5 rad
    from the reference. A frame further down the tree (a foot) has none."""
    model = load_model("humanoid")
    tree = PoeTree(model, model.home_q(), free_base=True)
    data = mujoco.MjData(model.mj)
    rng = np.random.default_rng(8)
    for spec in ("pelvis", "body:pelvis"):
        for _ in range(5):
            theta = tree.theta(random_q(model, rng))
            theta[:6] = rng.uniform(-1.5, 1.5, 6)
            T = tree.fk(theta, spec)
            found = tree.base_coordinates(spec, T)
            assert found is not None and found[0] == 0
            start = theta.copy()
            start[:6] = found[1]
            data.qpos[:] = tree.qpos(start)
            mujoco.mj_kinematics(model.mj, data)
            np.testing.assert_allclose(frame_pose(data, model.frame(spec)), T, atol=1e-12)
    assert tree.base_coordinates("left_foot", np.eye(4)) is None
    assert PoeTree(model, model.home_q()).base_coordinates("pelvis", np.eye(4)) is None
