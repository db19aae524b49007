"""The bundled models are faithful to the seed report (geometry, screws, home poses, ranges)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from treeik.model import load_model
from treeik.poe import PoeTree, screw_to_body

# The report's home poses of E1, E2, E3 ("Initial Configurations" in its MATLAB).
M1 = np.array([[1, 0, 0, 0], [0, 0, -1, 4], [0, 1, 0, 6], [0, 0, 0, 1]], float)
M2 = np.array([[1, 0, 0, 3], [0, -1, 0, -3], [0, 0, -1, 5], [0, 0, 0, 1]], float)
M3 = np.array([[1, 0, 0, 3], [0, 0, 1, -10], [0, -1, 0, 6], [0, 0, 0, 1]], float)

# The report's screw-axis list [w; v], J1..J9.
REPORT_SCREWS = {
    "J1": [1, 0, 0, 0, 0, 0],
    "J2": [1, 0, 0, 0, 2, 0],
    "J3": [1, 0, 0, 0, 5, 0],
    "J4": [0, 0, 1, 0, 0, 0],
    "J5": [1, 0, 0, 0, 6, -2],
    "J6": [0, 0, 0, 0, 1, 0],
    "J7": [0, 0, 1, -3, 0, 0],
    "J8": [0, 0, 1, 3, 6, 0],
    "J9": [0, 0, 0, 0, 6, 0],
}
# The values consistent with the report's link lengths and M2, M3 (see models/README.md).
CONSISTENT_J8 = [0, 0, 1, -3, -3, 0]
CONSISTENT_J9 = [0, 0, 0, 0, 1, 0]

# The report's goal and initial configurations (degrees; prismatic "degrees" too).
REPORT_CONFIGS = {
    "goal1": [10, 20, 30, 5, 45, 0, 0, 0, 0],
    "goal2": [10, 20, 30, 5, 0, 65, 12, 26, 0],
    "goal3": [25, 60, 38, 10, 0, 34, 11, 2, 100],
    "init1": [9, 18, 27, 4, 46, 0, 0, 0, 0],
    "init2": [9, 18, 27, 4, 0, 69, 10, 23, 0],
    "init3": [20, 55, 40, 12, 0, 30, 9, 4, 94],
}


def report_to_si(theta_deg: list[float]) -> np.ndarray:
    """Convert as the report's MATLAB does: hinge deg → rad; slide θ → deg2rad(θ)·‖v‖ [m]."""
    norms = {5: 1.0, 8: 6.0}  # J6 and J9: ‖v‖ of the report's listed axes
    return np.array([math.radians(t) * norms.get(i, 1.0) for i, t in enumerate(theta_deg)])


@pytest.fixture(scope="module")
def tree(seed_tree):
    return PoeTree(seed_tree)


def test_seed_tree_joints_types_and_edges(seed_tree, tree):
    assert tree.joint_names == [f"J{i}" for i in range(1, 10)]
    assert tree.joint_types == ["hinge"] * 5 + ["slide", "hinge", "hinge", "slide"]
    # The report's edges: J1→J2→J3→J4; J4→J5→E1; J4→J6→J7→J8→E2; J8→J9→E3.
    assert tree.chain_names("E1") == ["J1", "J2", "J3", "J4", "J5"]
    assert tree.chain_names("E2") == ["J1", "J2", "J3", "J4", "J6", "J7", "J8"]
    assert tree.chain_names("E3") == ["J1", "J2", "J3", "J4", "J6", "J7", "J8", "J9"]


def test_seed_tree_link_lengths(seed_tree):
    import mujoco

    data = mujoco.MjData(seed_tree.mj)
    mujoco.mj_kinematics(seed_tree.mj, data)
    at = {seed_tree.mj.joint(j).name: data.xanchor[j].copy() for j in range(seed_tree.mj.njnt)}
    at.update({s: data.site_xpos[seed_tree.frame(s).id].copy() for s in ("E1", "E2", "E3")})
    lengths = {
        ("J1", "J2"): 2, ("J2", "J3"): 3, ("J3", "J4"): 1, ("J4", "J5"): 2, ("J4", "J6"): 1,
        ("J6", "J7"): 2, ("J7", "J8"): 3, ("J8", "J9"): 6, ("J5", "E1"): 2, ("J8", "E2"): 1,
        ("J9", "E3"): 1,
    }  # fmt: skip
    for (a, b), length in lengths.items():
        assert np.linalg.norm(at[a] - at[b]) == pytest.approx(length, abs=1e-12), (a, b)


def test_seed_tree_homes_equal_report_M(tree):
    for name, M in (("E1", M1), ("E2", M2), ("E3", M3)):
        np.testing.assert_allclose(tree.frame(name).M, M, atol=1e-12, rtol=0)


def test_seed_tree_screws_match_report_J1_to_J7(tree):
    for i, name in enumerate(tree.joint_names[:7]):
        np.testing.assert_allclose(tree.S[:, i], REPORT_SCREWS[name], atol=1e-12, err_msg=name)


def test_seed_tree_J8_J9_are_the_consistent_values_not_the_reports(tree):
    np.testing.assert_allclose(tree.S[:, 7], CONSISTENT_J8, atol=1e-12)
    np.testing.assert_allclose(tree.S[:, 8], CONSISTENT_J9, atol=1e-12)
    # The report's J8 axis passes through (x, y) = (-6, 3): 9.5 m from J8 at (3, -3).
    w, v = np.array(REPORT_SCREWS["J8"][:3], float), np.array(REPORT_SCREWS["J8"][3:], float)
    point = np.cross(w, v)  # closest point of the axis to the origin (|w| = 1)
    np.testing.assert_allclose(point[:2], [-6, 3], atol=1e-12)
    # The report's J9 screw is not unit: |v| = 6.
    assert np.linalg.norm(REPORT_SCREWS["J9"][3:]) == 6


def test_report_M2_M3_contradict_the_reports_J8(tree):
    """With the report's J8 screw, E2 would not move like a point 1 m below J8."""
    from treeik.poe import fk_space

    S_report = tree.S.copy()
    S_report[:, 7] = REPORT_SCREWS["J8"]
    chain = [tree.joint_names.index(n) for n in tree.chain_names("E2")]
    theta = np.zeros(len(chain))
    theta[-1] = 0.5  # rotate J8 only
    T_ours = fk_space(M2, tree.S[:, chain], theta)
    T_report = fk_space(M2, S_report[:, chain], theta)
    # Ours: E2 turns about its own vertical axis and stays at (3, -3, 5).
    np.testing.assert_allclose(T_ours[:3, 3], [3, -3, 5], atol=1e-12)
    assert np.linalg.norm(T_report[:3, 3] - [3, -3, 5]) > 4.0


@pytest.mark.parametrize("name", sorted(REPORT_CONFIGS))
def test_report_configurations_lie_inside_the_ranges(seed_tree, name):
    q = report_to_si(REPORT_CONFIGS[name])
    lo, hi = seed_tree.lower_upper()
    assert np.all(q > lo) and np.all(q < hi), (q, lo, hi)


def test_seed_tree_home_keyframe_is_zero(seed_tree):
    np.testing.assert_array_equal(seed_tree.keyframe("home"), np.zeros(9))


def test_planar_2r_geometry_and_body_screws(planar_2r):
    tree = PoeTree(planar_2r)
    M = tree.frame("tool").M
    np.testing.assert_allclose(
        M, np.array([[1, 0, 0, 5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]), atol=1e-15
    )
    np.testing.assert_allclose(tree.S.T, [[0, 0, 1, 0, 0, 0], [0, 0, 1, 0, -3, 0]], atol=1e-15)
    # The report's body screws: B1 = [0 0 1 0 l1+l2 0], B2 = [0 0 1 0 l2 0].
    B = screw_to_body(tree.S, M)
    np.testing.assert_allclose(B.T, [[0, 0, 1, 0, 5, 0], [0, 0, 1, 0, 2, 0]], atol=1e-15)


def test_bundled_models_load():
    from treeik.model import bundled_models

    assert {"seed_tree", "planar_2r"} <= set(bundled_models())
    for name in bundled_models():
        model = load_model(name)
        assert model.nq >= model.nv >= 1
        assert model.mj.nkey >= 1


def test_frame_body_names_the_body_that_carries_a_site_geom_or_body():
    """``RobotModel.frame_body``: a site's and a geom's own body, a body itself, with or
    without its kind prefix; an unknown frame fails the same way ``frame`` does."""
    from treeik.errors import FrameNotFoundError

    m = load_model("humanoid")
    mj = m.mj
    site = mj.site(0).name
    geom = next(
        mj.geom(g).name for g in range(mj.ngeom) if mj.geom_bodyid[g] > 1 and mj.geom(g).name
    )
    assert m.frame_body(site) == int(mj.site_bodyid[0])
    assert m.frame_body(f"geom:{geom}") == int(mj.geom_bodyid[mj.geom(geom).id])
    assert m.frame_body("body:" + mj.body(3).name) == 3
    with pytest.raises(FrameNotFoundError):
        m.frame_body("no_such_frame")
