"""treeik.rotations: the one quaternion ↔ matrix conversion, checked against MuJoCo and scipy."""

from __future__ import annotations

import math
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from treeik.rotations import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
    normalize,
    quat_to_matrix,
    slerp,
)

SRC = Path(__file__).resolve().parents[1] / "src" / "treeik"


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
