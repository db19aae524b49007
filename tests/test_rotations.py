"""treeik.rotations: the one quaternion ↔ matrix conversion, checked against MuJoCo and scipy."""

from __future__ import annotations

import math
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from treeik.poe.core import exp3
from treeik.retarget.automap_rest import turn_to_z
from treeik.retarget.bvh import shortest_rotation as bvh_shortest_rotation
from treeik.rotations import (
    axis_angle_to_matrix,
    best_rotation,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
    normalize,
    quat_to_matrix,
    rotate_vectors,
    shortest_axis_angle,
    shortest_rotation,
    slerp,
)

SRC = Path(__file__).resolve().parents[1] / "src" / "treeik"


def _units(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _unit_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _mju_quat2mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def _mju_mat2quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.reshape(9))
    return q


def test_quat_to_matrix_is_mujocos_for_one_and_for_a_stack() -> None:
    Q = _unit_quats(2000)
    want = np.array([_mju_quat2mat(q) for q in Q])
    one = np.array([quat_to_matrix(q) for q in Q])
    assert np.array_equal(one, want)  # one quaternion: MuJoCo's own call, bit for bit
    stack = quat_to_matrix(Q.reshape(40, 50, 4))
    assert stack.shape == (40, 50, 3, 3)
    assert np.max(np.abs(stack.reshape(-1, 3, 3) - want)) < 1e-12


def test_wxyz_order_and_sign_convention() -> None:
    # (cos θ/2, sin θ/2 · axis) turns vectors by +θ about the axis (right hand): x → y about z
    a = 0.5 * math.pi
    for axis, (u, v) in {"x": (1, 2), "y": (2, 0), "z": (0, 1)}.items():
        q = np.zeros(4)
        q[0], q[1 + "xyz".index(axis)] = math.cos(a / 2), math.sin(a / 2)
        for R in (quat_to_matrix(q), quat_to_matrix(q[None])[0]):
            assert np.allclose(R @ np.eye(3)[u], np.eye(3)[v], atol=1e-15)
            assert np.allclose(R, euler_to_matrix(axis, a), atol=1e-15)
    # scipy's quaternions are scalar last: the same rotation once reordered
    Q = _unit_quats(200, seed=1)
    scipy_R = Rotation.from_quat(Q[:, [1, 2, 3, 0]]).as_matrix()
    assert np.max(np.abs(quat_to_matrix(Q) - scipy_R)) < 1e-12


def test_matrix_to_quat_round_trips_with_w_nonnegative() -> None:
    Q = _unit_quats(2000, seed=2)
    Q[:5] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0]]  # 180° turns
    R = quat_to_matrix(Q)
    canon = np.where(Q[:, :1] < 0, -Q, Q)
    stack = matrix_to_quat(R)
    one = np.array([matrix_to_quat(r) for r in R])
    for got in (stack, one):
        assert np.all(got[:, 0] >= 0)
        assert np.allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-15)
        # q and −q are one rotation; at w = 0 both signs are canonical
        err = np.minimum(np.abs(got - canon).max(axis=1), np.abs(got + canon).max(axis=1))
        assert err.max() < 1e-12
        assert np.max(np.abs(quat_to_matrix(got) - R)) < 1e-12
    # one matrix, not canonical: MuJoCo's quaternion bit for bit (a solver's target path)
    for r in R[:200]:
        assert np.array_equal(matrix_to_quat(r, canonical=False), _mju_mat2quat(r))


def test_normalize_and_its_errors() -> None:
    q = np.array([2.0, 0.0, 0.0, 0.0])
    assert np.array_equal(normalize(q), [1.0, 0.0, 0.0, 0.0])
    Q = np.random.default_rng(3).normal(size=(7, 4)) * 3
    assert np.allclose(np.linalg.norm(normalize(Q), axis=1), 1.0, atol=1e-15)
    for bad in ([0.0, 0.0, 0.0, 0.0], [1.0, math.nan, 0.0, 0.0], [[1, 0, 0, 0], [0, 0, 0, 0]]):
        with pytest.raises(ValueError, match="zero norm or a non-finite"):
            normalize(np.asarray(bad, dtype=float))


def test_slerp_is_scipys_along_the_short_arc() -> None:
    a, b = _unit_quats(300, seed=5), _unit_quats(300, seed=6)
    b[:20] = a[:20]  # equal ends: the near branch
    b[20:40] = -a[20:40]  # the same rotation written with the other sign: no turn at all
    u = np.random.default_rng(7).uniform(0.0, 1.0, 300)
    q = slerp(a, b, u)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert np.max(np.abs(slerp(a, b, np.zeros(300)) - a)) < 1e-12
    ends = slerp(a, b, np.ones(300))
    assert np.max(np.minimum(np.abs(ends - b).max(1), np.abs(ends + b).max(1))) < 1e-12
    for i in range(300):  # scipy's Slerp (scalar last) between the same two rotations
        keys = Rotation.from_quat(np.stack([a[i], b[i]])[:, [1, 2, 3, 0]])
        want = Slerp([0.0, 1.0], keys)(u[i]).as_matrix()
        assert np.max(np.abs(quat_to_matrix(q[i]) - want)) < 1e-12, i


def test_euler_round_trip() -> None:
    angles = np.random.default_rng(4).uniform(-1.2, 1.2, size=(100, 3))
    R = euler_to_matrix("ZXY", angles, degrees=False)
    assert np.max(np.abs(matrix_to_euler(R, "ZXY") - angles)) < 1e-12
    assert np.max(np.abs(matrix_to_euler(R, "ZXY", degrees=True) - np.degrees(angles))) < 1e-10


#: Modules allowed to convert rotations themselves, and why.
_ALLOWED = {
    "rotations.py": "the one place",
    # The QP's per-tick target update writes MuJoCo's quaternion in place into the tick's
    # buffer (a microsecond per target per tick); the QP core is being reworked (issue 26
    # item 1), which moves this line.
    "solvers/qp_problem.py": "hot path, in place",
}
_DIRECT = re.compile(r"mju_quat2Mat|mju_mat2Quat|scipy\.spatial\.transform|\bRotation\.from_")


def test_every_rotation_conversion_comes_from_treeik_rotations() -> None:
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel in _ALLOWED:
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if _DIRECT.search(line.split("#")[0]):
                offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "convert through treeik.rotations:\n" + "\n".join(offenders)


def _scipy_turns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """scipy's rotations taking each row of ``a`` onto ``b``'s (one pair: the smallest)."""
    return np.array(
        [Rotation.align_vectors(y[None], x[None])[0].as_matrix() for x, y in zip(a, b, strict=True)]
    )


def _turned_from(a: np.ndarray, angle: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of unit ``a`` turned by ``angle`` [rad] about random unit axes normal to them."""
    axis = _units(np.cross(a, np.random.default_rng(seed).normal(size=a.shape)))
    return axis, np.array([exp3(k * angle) @ x for k, x in zip(axis, a, strict=True)])


def _check_turns(R: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float) -> None:
    """``R`` are rotations (orthonormal, det 1) taking the directions of ``a`` onto ``b``'s."""
    assert np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max() < 1e-14
    assert np.abs(np.linalg.det(R) - 1.0).max() < 1e-14
    assert np.abs(np.einsum("...ij,...j->...i", R, _units(a)) - _units(b)).max() < tol


def test_shortest_rotation_is_scipys_on_random_and_small_turns() -> None:
    """Random pairs of any lengths, and turns of 1e-3 to 1e-12 rad and up to π − 1e-3: scipy's
    ``align_vectors`` rotation within 1e-12 (the smallest turn is unique there), the angle
    within 1e-12 and â onto b̂ within 1e-15."""
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    a, b = a * rng.uniform(1e-3, 1e3, (400, 1)), b * rng.uniform(1e-3, 1e3, (400, 1))
    R = shortest_rotation(a, b)
    _check_turns(R, a, b, 1e-15)
    assert np.abs(R - _scipy_turns(a, b)).max() < 1e-12
    axis, angle = shortest_axis_angle(a, b)
    assert np.allclose(axis_angle_to_matrix(axis, angle), R, rtol=0, atol=1e-14)
    want = np.arccos(np.clip(np.einsum("ti,ti->t", _units(a), _units(b)), -1, 1))
    assert np.abs(angle - want).max() < 1e-7  # arccos's own error near 0 and π: ~1e-8
    u = _units(rng.normal(size=(200, 3)))
    for theta in (1e-3, 1e-6, 1e-9, 1e-12, 1.0, 2.5, math.pi - 1e-3):
        _, v = _turned_from(u, theta, seed=int(-math.log10(theta) * 7) + 11)
        R = shortest_rotation(u, v)
        _check_turns(R, u, v, 1e-15)
        assert np.abs(R - _scipy_turns(u, v)).max() < 1e-12, theta
        assert np.abs(shortest_axis_angle(u, v)[1] - theta).max() < 1e-12, theta


def test_nearly_opposite_directions_are_turned_onto_each_other() -> None:
    """π − 1e-4 to π − 1e-11 rad apart, the turn's axis is ill-conditioned (scipy's is ~1e-16
    / sin θ off), but the rotation still takes â onto b̂ within 1e-14 with its angle within
    1e-12: a × b is taken as a × (b + a), which keeps its digits. The writer's
    :func:`~treeik.retarget.bvh.shortest_rotation` is this one too (it turned anything within
    ~4e-5 rad of opposite half a turn about an arbitrary axis, missing b̂ by up to 4e-5), and
    :func:`~treeik.retarget.automap_rest.turn_to_z` (identity within 2.6° of +z)."""
    u = _units(np.random.default_rng(9).normal(size=(300, 3)))
    for k in range(4, 12):
        _, v = _turned_from(u, math.pi - 10.0**-k, seed=100 + k)
        for turn in (shortest_rotation, bvh_shortest_rotation):
            _check_turns(turn(u, v), u, v, 1e-14)
        assert np.abs(shortest_axis_angle(u, v)[1] - (math.pi - 10.0**-k)).max() < 1e-12
    z = np.array([0.0, 0.0, 1.0])
    for up in (_units(np.array([0.01, 0.02, 1.0])), _units(np.array([0.01, -0.02, -1.0]))):
        assert np.abs(turn_to_z(up) @ up - z).max() < 1e-15


def test_opposite_directions_turn_half_a_turn_by_the_documented_rule() -> None:
    """Exactly opposite directions: the half turn 2nnᵀ − I about n = â × x̂ normalised, or
    â × ŷ within 1e-6 of ±x, whatever the lengths (a bone along ±z turns about ±y); its angle
    is π, as scipy's half turn's is."""
    rng = np.random.default_rng(2)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    near_x = _units(np.array([[1.0, 1e-8, 0.0], [-1.0, 0.0, 3e-7]]))
    for u in np.vstack([axes, near_x, _units(rng.normal(size=(50, 3)))]):
        n = np.cross(u, [1.0, 0.0, 0.0])
        n = np.cross(u, [0.0, 1.0, 0.0]) if np.linalg.norm(n) < 1e-6 else n
        n /= np.linalg.norm(n)
        want = 2.0 * np.outer(n, n) - np.eye(3)
        for a, b in ((u, -u), (3.0 * u, -0.2 * u)):
            R = shortest_rotation(a, b)
            assert np.abs(R - want).max() < 1e-15
            assert np.abs(R @ u + u).max() < 1e-15
            axis, angle = shortest_axis_angle(a, b)
            assert np.abs(axis - n).max() < 1e-15 and angle == math.pi
        # scipy's turn is a half turn too (about an axis of its own choosing)
        assert (
            abs(Rotation.from_matrix(_scipy_turns(u[None], -u[None])[0]).magnitude() - np.pi) < 1e-6
        )
    ez = np.eye(3)
    assert np.array_equal(shortest_rotation(ez[2], -ez[2]), np.diag([-1.0, 1.0, -1.0]))
    assert np.array_equal(shortest_rotation(-ez[0], ez[0]), np.diag([-1.0, -1.0, 1.0]))
    assert np.array_equal(turn_to_z(-ez[2]), np.diag([-1.0, 1.0, -1.0]))


def test_parallel_and_directionless_give_the_identity() -> None:
    """Parallel directions (any lengths) and a zero vector on either side: the identity, axis
    zero and angle 0; axis-aligned turns are exact (no trigonometry: a y-up model's frame)."""
    rng = np.random.default_rng(4)
    u = _units(rng.normal(size=(100, 3)))
    R = shortest_rotation(u, 7.0 * u)
    assert np.abs(R - np.eye(3)).max() < 1e-15
    assert np.abs(shortest_axis_angle(u, 0.5 * u)[1]).max() < 1e-15
    for a, b in ((np.zeros(3), u[0]), (u[0], np.zeros(3)), (np.zeros(3), np.zeros(3))):
        assert np.array_equal(shortest_rotation(a, b), np.eye(3))
        axis, angle = shortest_axis_angle(a, b)
        assert np.array_equal(axis, np.zeros(3)) and angle == 0.0
    ey, ez = np.eye(3)[1], np.eye(3)[2]
    assert np.array_equal(shortest_rotation(ey, ez), [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    # shapes broadcast: one direction onto a stack, and a stack of stacks
    assert shortest_rotation(ez, u).shape == (100, 3, 3)
    assert shortest_rotation(u.reshape(10, 10, 3), ez).shape == (10, 10, 3, 3)
    assert np.abs(shortest_rotation(ez, u) - shortest_rotation(np.tile(ez, (100, 1)), u)).max() == 0


def test_axis_angle_to_matrix_is_the_textbook_rodrigues() -> None:
    """Random axes of any length and angles within ±2π, tiny ones (1e-9) and π: poe's
    textbook ``exp3`` of the unit axis times the angle within 1e-14 (and scipy's
    ``from_rotvec``); a zero axis gives the identity. :func:`rotate_vectors` turns vectors as
    those matrices do (within 1e-14), broadcast, and a zero axis leaves them alone."""
    rng = np.random.default_rng(6)
    axis = rng.normal(size=(300, 3)) * rng.uniform(1e-6, 1e3, (300, 1))
    angle = np.concatenate([rng.uniform(-2 * np.pi, 2 * np.pi, 280), np.full(10, 1e-9),
                            np.full(10, np.pi)])  # fmt: skip
    R = axis_angle_to_matrix(axis, angle)
    want = np.array([exp3(k * t) for k, t in zip(_units(axis), angle, strict=True)])
    assert np.abs(R - want).max() < 1e-14
    rotvec = _units(axis) * angle[:, None]
    assert np.abs(R - Rotation.from_rotvec(rotvec).as_matrix()).max() < 1e-14
    assert np.array_equal(
        axis_angle_to_matrix(np.zeros((2, 3)), np.ones(2)), np.tile(np.eye(3), (2, 1, 1))
    )
    one = axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), angle)  # one axis, many angles
    assert np.abs(one - axis_angle_to_matrix(np.tile([0.0, 0.0, 1.0], (300, 1)), angle)).max() == 0
    v = rng.normal(size=(300, 3))
    turned = rotate_vectors(v, axis, angle)
    assert np.abs(turned - np.einsum("tij,tj->ti", R, v)).max() < 1e-12 * np.abs(v).max()
    # one axis for a stack (a hinge's matrix products), also on a view of frames-last storage
    stack = v[None].repeat(4, axis=0) * [[[1.0]], [[2.0]], [[-1.0]], [[0.5]]]  # (4, 300, 3)
    want = np.einsum("tij,stj->sti", axis_angle_to_matrix(axis[0], angle), stack)
    frames_last = np.ascontiguousarray(stack.transpose(0, 2, 1))  # (4, 3, 300)
    for vs in (stack, frames_last.transpose(0, 2, 1)):
        assert np.abs(rotate_vectors(vs, axis[0], angle) - want).max() < 1e-13
    per_row = rotate_vectors(stack, np.broadcast_to(axis[0], stack.shape), angle)
    assert np.abs(rotate_vectors(stack, axis[0], angle) - per_row).max() < 1e-14
    assert np.abs(rotate_vectors(v[0], axis[0], angle[0]) - want[0, 0]).max() < 1e-13
    assert np.array_equal(rotate_vectors(v, np.zeros(3), angle), v)


#: The cross-product matrix [k]× (``-k[2], k[1]``): a turn's matrix is built in treeik.rotations
#: only; poe keeps the textbook's own (on purpose), the compiled kernels theirs (no NumPy calls).
_CROSS_MATRIX = re.compile(r"-\s*\w+\[(\.\.\., |:, )?2\]\s*,\s*\w+\[(\.\.\., |:, )?1\]")
_OWN_CROSS_MATRIX = ("rotations.py", "solvers/_qp_kernels.py")


def test_turns_are_built_in_treeik_rotations_only() -> None:
    offenders = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if rel in _OWN_CROSS_MATRIX or rel.startswith("poe/"):
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if _CROSS_MATRIX.search(line.split("#")[0]):
                offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "turn through treeik.rotations:\n" + "\n".join(offenders)


def test_best_rotation_is_scipys_fit_and_never_a_reflection() -> None:
    """Kabsch against scipy's ``align_vectors`` on noisy rows, one set and a stack; rows
    that only a reflection fits still give a proper rotation; exact rows give R back."""
    rng = np.random.default_rng(5)
    R = Rotation.random(50, random_state=6)
    a = rng.normal(size=(50, 4, 3))
    b = np.einsum("tij,tkj->tki", R.as_matrix(), a) + rng.normal(scale=0.05, size=a.shape)
    got = best_rotation(a, b)
    for t in range(50):
        want, _ = Rotation.align_vectors(b[t], a[t])
        np.testing.assert_allclose(got[t], want.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(best_rotation(a[0], b[0]), got[0], atol=1e-14)
    exact = np.einsum("tij,tkj->tki", R.as_matrix(), a)
    np.testing.assert_allclose(best_rotation(a, exact), R.as_matrix(), atol=1e-12)
    mirrored = a * np.array([1.0, 1.0, -1.0])  # only a reflection maps a onto it exactly
    np.testing.assert_allclose(np.linalg.det(best_rotation(a, mirrored)), 1.0, atol=1e-12)
    turned = np.einsum("tij,kj->tki", R.as_matrix(), a[0])  # one rest set, 50 poses
    np.testing.assert_allclose(best_rotation(a[0], turned), R.as_matrix(), atol=1e-12)
