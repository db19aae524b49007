"""``matrix_to_quat_each``: MuJoCo's ``mju_mat2Quat`` over a whole stack at once, to the bit
(the solver's orientation targets are those quaternions)."""

from __future__ import annotations

import mujoco
import numpy as np

from treeik.rotations import matrix_to_quat_each


def _mujoco(R9: np.ndarray) -> np.ndarray:
    out = np.zeros((R9.shape[0], 4))
    for i in range(R9.shape[0]):
        mujoco.mju_mat2Quat(out[i], R9[i])
    return out


def _stack() -> np.ndarray:
    """Rotations drawn uniformly (every case of the conversion), some off orthonormal (the
    normalisation's branch), arbitrary matrices, the zero matrix, NaN and inf entries, and
    axis-aligned turns whose diagonal entries tie."""
    rng = np.random.default_rng(24)
    q = rng.standard_normal((50_000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = np.empty((q.shape[0], 9))
    for i in range(q.shape[0]):
        mujoco.mju_quat2Mat(R[i], q[i])
    R[:2000] += 1e-6 * rng.standard_normal((2000, 9))
    R[2000:2500] = rng.standard_normal((500, 9))
    R[2500] = 0.0
    R[2501, 4] = np.nan
    R[2502, 3] = np.inf
    ties = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
            [[0.0, 1, 0], [1, 0, 0], [0, 0, -1]], [[0.0, 0, 1], [0, -1, 0], [1, 0, 0]]]  # fmt: skip
    for k, T in enumerate(ties):
        R[2510 + k] = np.asarray(T, dtype=float).ravel()
    return R


def test_the_stack_gives_mujoco_s_bits_matrix_by_matrix() -> None:
    R = _stack()
    want, got = _mujoco(R), matrix_to_quat_each(R)
    assert got.shape == want.shape
    both_nan = np.isnan(want) & np.isnan(got)
    assert np.all((got == want) | both_nan)
    assert np.array_equal(np.signbit(got)[~both_nan], np.signbit(want)[~both_nan])  # -0.0 too
    cases = {int(np.argmax(np.abs(w))) for w in want[2500:]}
    assert cases == {0, 1, 2, 3}  # every largest component met


def test_shapes_and_an_empty_stack() -> None:
    R = _stack()[:7]
    assert matrix_to_quat_each(R.reshape(7, 3, 3)).shape == (7, 4)
    assert np.array_equal(matrix_to_quat_each(R[0]), _mujoco(R[:1]))
    assert matrix_to_quat_each(np.zeros((0, 9))).shape == (0, 4)
