"""treeik.poe.core against pip modern_robotics, and its accuracy near θ = 0 and θ = π."""

from __future__ import annotations

import math

import modern_robotics as mr
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from treeik.poe import core

RNG = np.random.default_rng(20230505)


def random_rotation(rng: np.random.Generator, angle: float | None = None) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0, math.pi) if angle is None else angle
    return core.exp3(axis * theta)


def random_transform(rng: np.random.Generator) -> np.ndarray:
    return core.rp_to_trans(random_rotation(rng), rng.normal(size=3))


def random_screws(rng: np.random.Generator, n: int) -> np.ndarray:
    S = np.zeros((6, n))
    for i in range(n):
        if rng.random() < 0.2:
            v = rng.normal(size=3)
            S[3:, i] = v / np.linalg.norm(v)
        else:
            w = rng.normal(size=3)
            w /= np.linalg.norm(w)
            S[:3, i] = w
            S[3:, i] = -np.cross(w, rng.normal(size=3))
    return S


def test_exp3_log3_match_modern_robotics():
    for _ in range(200):
        w = RNG.normal(size=3) * 1.5
        np.testing.assert_allclose(core.exp3(w), mr.MatrixExp3(mr.VecToso3(w)), atol=1e-12)
        R = random_rotation(RNG, angle=RNG.uniform(0.01, 3.0))
        np.testing.assert_allclose(core.log3(R), mr.so3ToVec(mr.MatrixLog3(R)), atol=1e-9)


def test_exp6_log6_adjoint_inverse_match_modern_robotics():
    for _ in range(200):
        xi = RNG.normal(size=6)
        np.testing.assert_allclose(core.exp6(xi), mr.MatrixExp6(mr.VecTose3(xi)), atol=1e-12)
        T = core.rp_to_trans(random_rotation(RNG, angle=RNG.uniform(0.01, 3.0)), RNG.normal(size=3))
        np.testing.assert_allclose(core.log6(T), mr.se3ToVec(mr.MatrixLog6(T)), atol=1e-8)
        np.testing.assert_allclose(core.adjoint(T), mr.Adjoint(T), atol=1e-14)
        np.testing.assert_allclose(core.trans_inv(T), mr.TransInv(T), atol=1e-14)


def test_pure_translation():
    T = core.rp_to_trans(np.eye(3), [1.0, -2.0, 3.0])
    np.testing.assert_array_equal(core.log6(T), [0, 0, 0, 1, -2, 3])
    np.testing.assert_array_equal(core.exp6([0, 0, 0, 1, -2, 3]), T)


@pytest.mark.parametrize("n", [1, 3, 6, 9])
def test_chain_functions_match_modern_robotics(n):
    for _ in range(25):
        S = random_screws(RNG, n)
        M = random_transform(RNG)
        th = RNG.uniform(-3, 3, size=n)
        B = core.screw_to_body(S, M)
        np.testing.assert_allclose(core.fk_space(M, S, th), mr.FKinSpace(M, S, th), atol=1e-10)
        np.testing.assert_allclose(core.fk_body(M, B, th), mr.FKinBody(M, B, th), atol=1e-10)
        np.testing.assert_allclose(core.jacobian_space(S, th), mr.JacobianSpace(S, th), atol=1e-10)
        np.testing.assert_allclose(core.jacobian_body(B, th), mr.JacobianBody(B, th), atol=1e-10)
        # Space and body forms describe the same motion.
        np.testing.assert_allclose(core.fk_space(M, S, th), core.fk_body(M, B, th), atol=1e-10)


unit = st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 1e-3)


@settings(max_examples=400, deadline=None)
@given(
    axis=unit,
    theta=st.one_of(
        st.floats(0, 1e-5),
        st.floats(1e-5, math.pi - 1e-3),
        st.floats(math.pi - 1e-3, math.pi),
    ),
)
def test_exp3_log3_round_trip_including_near_0_and_pi(axis, theta):
    w = np.array(axis) / np.linalg.norm(axis) * theta
    R = core.exp3(w)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    w_back = core.log3(R)
    # Exponential coordinates are unique for θ < π; at θ = π, ±axis give the same rotation.
    np.testing.assert_allclose(core.exp3(w_back), R, atol=1e-13)
    if theta < math.pi - 1e-7:
        np.testing.assert_allclose(w_back, w, atol=1e-12 + 1e-12 / max(math.pi - theta, 1e-9))
    assert np.linalg.norm(w_back) == pytest.approx(theta, abs=1e-12)


@settings(max_examples=400, deadline=None)
@given(
    axis=unit,
    theta=st.one_of(st.floats(0, 1e-5), st.floats(1e-5, 3.0), st.floats(3.0, math.pi)),
    p=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
)
def test_exp6_log6_round_trip_including_near_0_and_pi(axis, theta, p):
    w = np.array(axis) / np.linalg.norm(axis) * theta
    T = core.rp_to_trans(core.exp3(w), p)
    xi = core.log6(T)
    assert np.all(np.isfinite(xi))
    np.testing.assert_allclose(core.exp6(xi), T, atol=1e-11)


def test_log3_accuracy_close_to_pi():
    """MR's acos-based MatrixLog3 loses about half the digits near π; log3 keeps them."""
    axis = np.array([0.48, -0.6, 0.64])
    for eps in (1e-4, 1e-7, 1e-10, 0.0):
        theta = math.pi - eps
        w = core.log3(core.exp3(axis * theta))
        assert np.linalg.norm(w) == pytest.approx(theta, abs=2e-15 * 8)
        if eps > 0:
            np.testing.assert_allclose(w, axis * theta, atol=1e-9)


def test_log3_of_tiny_rotation_is_exact_to_first_order():
    w = np.array([1e-9, -2e-9, 3e-10])
    np.testing.assert_allclose(core.log3(core.exp3(w)), w, rtol=1e-9, atol=1e-24)
    np.testing.assert_array_equal(core.log3(np.eye(3)), np.zeros(3))


def test_twist_reordering_is_an_involution():
    x = np.arange(6.0)
    np.testing.assert_array_equal(core.omega_v_to_v_omega(x), [3, 4, 5, 0, 1, 2])
    np.testing.assert_array_equal(core.v_omega_to_omega_v(core.omega_v_to_v_omega(x)), x)
    J = RNG.normal(size=(6, 4))
    p = RNG.normal(size=3)
    np.testing.assert_allclose(
        core.point_to_space_jacobian(core.space_to_point_jacobian(J, p), p), J, atol=1e-14
    )


def test_exp6_and_log6_accurate_across_angle_decades():
    """No cancellation where the closed forms hand over to the series (θ from 1e-9 to 1)."""
    expm = pytest.importorskip("scipy.linalg").expm
    axis = np.array([0.36, 0.48, 0.8])
    v = np.array([0.3, -1.2, 2.0])
    for theta in np.logspace(-9, 0, 37):
        xi = np.concatenate([axis * theta, v])
        se3 = np.zeros((4, 4))
        se3[:3, :3] = core.skew(axis * theta)
        se3[:3, 3] = v
        np.testing.assert_allclose(core.exp6(xi), expm(se3), atol=2e-15, rtol=0)
        np.testing.assert_allclose(core.log6(expm(se3)), xi, atol=5e-15, rtol=0)


def test_one_log6_and_one_tree_fk_serve_core_tree_and_the_newton_loop():
    """core.log6 / log3, PoeTree's FK and Jacobian and the Newton loop run the same kernels
    (treeik.poe.kernels): the results are bit-for-bit theirs, and the solvers keep no copy."""
    import treeik.solvers._newton_kernels as loop_module
    import treeik.solvers.newton as newton
    from treeik.model import load_model
    from treeik.poe import kernels
    from treeik.poe.tree import PoeTree

    for _ in range(50):
        T = core.exp6(RNG.normal(size=6) * [3, 3, 3, 1, 1, 1])
        out = np.empty(6)
        kernels.log6_into(T[:3, :3], T[:3, 3], out)
        np.testing.assert_array_equal(core.log6(T), out)
    tree = PoeTree(load_model("seed_tree"))
    theta = RNG.uniform(-1, 1, tree.n)
    P = np.empty((tree.n, 4, 4))
    kernels.exp_prefix(tree.S, kernels.screw_scales(tree.S), tree.prev, theta, P)
    np.testing.assert_array_equal(tree.joint_transforms(theta), P)
    assert loop_module.log6_error is kernels.log6_error
    assert loop_module.exp_prefix is kernels.exp_prefix
    assert loop_module.space_columns is kernels.space_columns
    # the NumPy copies of the tree FK, log6 and the Newton loop are gone from the solvers
    for name in ("_Kernel", "_log6_parts", "_iterate_numpy", "_lstsq", "_active_step"):
        assert not hasattr(newton, name), name
