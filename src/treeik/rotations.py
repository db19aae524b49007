"""Rotations: quaternion (w, x, y, z) ↔ 3×3 matrix, normalisation and Euler angles, in one place.

treeik writes quaternions scalar first (wxyz, as MuJoCo does); scipy's ``Rotation`` takes them
scalar last (xyzw). Every conversion treeik makes goes through this module, so that order is
handled here only (tests/test_rotations.py checks that no other module calls ``mju_quat2Mat``,
``mju_mat2Quat`` or ``scipy.spatial.transform.Rotation``).

Turns are written here once too: :func:`axis_angle_to_matrix` (Rodrigues' formula),
:func:`rotate_vectors` (its vector form) and the smallest turn taking one direction onto another
(:func:`shortest_axis_angle`, :func:`shortest_rotation`), with one rule for opposite directions,
and the best-fit rotation of several directions (:func:`best_rotation`, Kabsch).

One quaternion or one matrix goes through MuJoCo's own conversion (``mju_quat2Mat``,
``mju_mat2Quat``: about a microsecond, and the very numbers MuJoCo computes for qpos); stacks of
them (``(..., 4)``, ``(..., 3, 3)``) through vectorised NumPy. The two agree to 1e-15 (tested).
:func:`slerp` interpolates stacks of quaternions; Euler angles are scipy's.

>>> matrix_to_quat(quat_to_matrix(np.array([0.0, 0.0, 0.0, -1.0])))
array([0., 0., 0., 1.])
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = [
    "axis_angle_to_matrix",
    "cross_matrix",
    "euler_to_matrix",
    "matrix_to_euler",
    "matrix_to_quat",
    "normalize",
    "quat_to_matrix",
    "rotate_vectors",
    "shortest_axis_angle",
    "shortest_rotation",
    "slerp",
]

#: Axes, directions and cross products shorter than this have no direction.
_TINY = 1e-12


def normalize(wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions divided by their norms (each must be nonzero and finite).

    Raises:
        ValueError: a quaternion has a norm below 1e-9 or a non-finite entry.
    """
    q = np.asarray(wxyz, dtype=float)
    # np.linalg.norm of a vector, not the row-wise sum: the bits callers have always had
    norm = np.linalg.norm(q) if q.ndim == 1 else np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norm < 1e-9):
        raise ValueError("a quaternion has zero norm or a non-finite entry")
    return q / norm


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """``(..., 4)`` unit quaternions (w, x, y, z) → ``(..., 3, 3)`` rotation matrices.

    The quaternions must be unit (:func:`normalize` them first): they are read as given, and
    for a unit quaternion MuJoCo's expressions (one quaternion) and 1 − 2(y² + z²), ... (a
    stack) agree to 1e-15.

    >>> quat_to_matrix(np.array([np.cos(0.25 * np.pi), 0.0, 0.0, np.sin(0.25 * np.pi)])).round(12)
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    q = np.asarray(wxyz, dtype=float)
    if q.shape == (4,):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        return R.reshape(3, 3)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty((*w.shape, 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray, *, canonical: bool = True) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices → ``(..., 4)`` unit quaternions (w, x, y, z).

    ``canonical`` picks the sign with w ≥ 0 (q and −q are the same rotation); without it the
    sign is the conversion's own (MuJoCo's for one matrix), as a solver's target path reads it.
    Stacks use Shepperd's method: each matrix uses the largest of 1 + trace and
    1 + 2 R_ii − trace, so no division is by a small number.
    """
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3):
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R).reshape(9))
        return -quat if canonical and quat[0] < 0 else quat
    q = _shepperd(R)
    return np.where(q[..., :1] < 0.0, -q, q) if canonical else q


def matrix_to_quat_each(R9: np.ndarray) -> np.ndarray:
    """``(N, 9)`` row-major rotation matrices → ``(N, 4)`` quaternions by MuJoCo's conversion,
    with its own sign and no checks: the same bits as ``matrix_to_quat(R, canonical=False)`` of
    each matrix (a retargeted clip's orientation targets: thousands a clip), all at once.

    ``mju_mat2Quat``'s steps over the whole stack: the case of the largest component (the
    trace, else the largest diagonal entry), its four components, then ``mju_normalize4``
    (left as is within ``mjMINVAL`` of unit length, else times the reciprocal of the norm,
    whose squares MuJoCo sums pairwise; the identity below ``mjMINVAL``). The loop over
    ``mju_mat2Quat`` cost ~0.6 µs a matrix, ~6 ms a 10 s clip (tests/test_rotations.py
    compares the bits)."""
    R9 = np.ascontiguousarray(R9, dtype=float).reshape(-1, 9)
    m = R9.T  # m[k]: entry k of every matrix
    tr = m[0] + m[4] + m[8]
    case = np.where(tr > 0, 0, np.where((m[0] > m[4]) & (m[0] > m[8]), 1,
                                        np.where(m[4] > m[8], 2, 3)))  # fmt: skip
    q = np.empty((R9.shape[0], 4))
    # (the component that is largest, 1 ± m0 ± m4 ± m8 under its root, the other three's
    # numerators in w, x, y, z order), as mju_mat2Quat writes each case
    cases = (
        (0, (1, 1, 1), ((7, -5), (2, -6), (3, -1))),
        (1, (1, -1, -1), ((7, -5), (1, 3), (2, 6))),
        (2, (-1, 1, -1), ((2, -6), (1, 3), (5, 7))),
        (3, (-1, -1, 1), ((3, -1), (2, 6), (5, 7))),
    )
    with np.errstate(all="ignore"):  # the other cases' roots and quotients are not kept
        for c, (s0, s4, s8), terms in cases:
            sel = case == c
            if not sel.any():
                continue
            a = m[:, sel]
            big = 0.5 * np.sqrt(1 + s0 * a[0] + s4 * a[4] + s8 * a[8])
            others = [0.25 * (a[i] + (a[j] if j > 0 else -a[-j])) / big for i, j in terms]
            others.insert(c, big)
            q[sel] = np.stack(others, axis=-1)
    sq = q * q
    norm = np.sqrt((sq[:, 0] + sq[:, 1]) + (sq[:, 2] + sq[:, 3]))
    far = np.abs(norm - 1.0) > mujoco.mjMINVAL
    with np.errstate(all="ignore"):
        q = np.where(far[:, None], q * (1.0 / norm)[:, None], q)
    q[norm < mujoco.mjMINVAL] = (1.0, 0.0, 0.0, 0.0)
    return q


def _shepperd(R: np.ndarray) -> np.ndarray:
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    d21, d02, d10 = (
        R[..., 2, 1] - R[..., 1, 2],
        R[..., 0, 2] - R[..., 2, 0],
        R[..., 1, 0] - R[..., 0, 1],
    )
    s01, s02, s12 = (
        R[..., 0, 1] + R[..., 1, 0],
        R[..., 0, 2] + R[..., 2, 0],
        R[..., 1, 2] + R[..., 2, 1],
    )
    cases = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cases, axis=-1)
    q = np.empty((*tr.shape, 4))
    # 4 q_i q_j products for each case, then divided by 4 q_k with q_k the largest component
    cand = [
        (1 + tr, d21, d02, d10),  # w largest
        (d21, 1 + m00 - m11 - m22, s01, s02),  # x
        (d02, s01, 1 - m00 + m11 - m22, s12),  # y
        (d10, s02, s12, 1 - m00 - m11 + m22),  # z
    ]
    for c, terms in enumerate(cand):
        sel = k == c
        if np.any(sel):
            big = np.sqrt(np.maximum(terms[c][sel], 1e-300))
            for i in range(4):
                q[sel, i] = terms[i][sel] / big
    q *= 0.5
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q


def slerp(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(N, 4)`` unit quaternions (any order of components) from ``a`` toward ``b`` by the
    fractions ``u`` ``(N,)`` along the shorter arc, at constant angular speed."""
    dot = np.sum(a * b, axis=-1)
    b = np.where(dot[:, None] < 0.0, -b, b)  # q and -q are one rotation: take the short way
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-9  # (nearly) equal: the weights' limit, 1 - u and u
    safe = np.where(near, 1.0, s)
    wa = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    wb = np.where(near, u, np.sin(u * theta) / safe)
    q = wa[:, None] * a + wb[:, None] * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def euler_to_matrix(order: str, angles: np.ndarray, *, degrees: bool = False) -> np.ndarray:
    """Rotation matrices of Euler angles ``(..., len(order))`` (scipy's convention: lower-case
    axes extrinsic, upper-case intrinsic)."""
    from scipy.spatial.transform import Rotation  # on use: a plain solve loads no SciPy

    return Rotation.from_euler(order, angles, degrees=degrees).as_matrix()


def matrix_to_euler(R: np.ndarray, order: str, *, degrees: bool = False) -> np.ndarray:
    """Euler angles ``(..., len(order))`` of rotation matrices (scipy's convention; at gimbal
    lock scipy warns and still returns angles that give the rotation)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_euler(order, degrees=degrees)


def axis_angle_to_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations by ``angle`` ``(...)`` [rad] about ``axis`` ``(..., 3)`` (any
    length; the identity where it has none), by Rodrigues' formula
    R = I + sin θ K + (1 − cos θ) K², K the cross-product matrix of the unit axis.

    >>> R = axis_angle_to_matrix(np.array([0.0, 0.0, 2.0]), np.array(0.5 * np.pi))
    >>> (R @ [1.0, 0.0, 0.0]).round(12)
    array([0., 1., 0.])
    """
    axis, angle = np.asarray(axis, dtype=float), np.asarray(angle, dtype=float)
    n = np.linalg.norm(axis, axis=-1)
    k = axis / np.maximum(n, _TINY)[..., None]
    angle = np.where(n > _TINY, angle, 0.0)
    return _rodrigues(k, np.sin(angle), 1.0 - np.cos(angle))


def rotate_vectors(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``(..., 3)``: vectors ``v`` turned by ``angle`` ``(...)`` [rad] about ``axis``
    ``(..., 3)`` (any length; unturned where it has none), broadcast together: Rodrigues'
    formula on vectors, v cos θ + (k × v) sin θ + k (k · v)(1 − cos θ) for the unit axis k,
    which skips building matrices for a few turns of many vectors.

    One axis ``(3,)`` for a stack of vectors ``(..., N, 3)`` (a hinge's, over a clip's frames)
    takes k × v and k (k · v) as two fixed matrix products over the stack, with the vectors'
    coordinates before N: a view of vectors stored frames last (``V.transpose(0, 2, 1)`` of
    ``(m, 3, T)``) is turned at the speed of contiguous arrays, and the result is such a view.
    """
    v, axis = np.asarray(v, dtype=float), np.asarray(axis, dtype=float)
    n = np.linalg.norm(axis, axis=-1)
    k = axis / np.maximum(n, _TINY)[..., None]
    angle = np.where(n > _TINY, angle, 0.0)
    cos, sin = np.cos(angle), np.sin(angle)
    if k.ndim == 1 and v.ndim >= 2:
        vt = np.swapaxes(v, -1, -2)  # (..., 3, N)
        cos, sin = (np.expand_dims(x, -2) if x.ndim else x for x in (cos, sin))
        out = vt * cos + (cross_matrix(k) @ vt) * sin + (np.outer(k, k) @ vt) * (1.0 - cos)
        return np.swapaxes(out, -1, -2)
    along = np.einsum("...i,...i->...", k, v)[..., None]
    cos, sin = cos[..., None], sin[..., None]
    return v * cos + np.cross(k, v) * sin + k * along * (1 - cos)


def shortest_axis_angle(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest turns taking the directions of ``a`` onto those of ``b`` (``(..., 3)``
    each, any lengths, broadcast together): unit axes ``(..., 3)`` and angles ``(...)``
    [rad, 0 to π].

    The axis is a × b normalised. Where the directions are opposite (|â × b̂| < 1e-12, â · b̂ <
    0) every axis normal to ``a`` gives a half turn; the one taken is â × x̂ normalised, or
    â × ŷ where ``a`` lies within 1e-6 of ±x: a bone along ±z turns about ±y, one along ±y
    about ∓z, one along ±x about ±z. Where either has no direction (or they are parallel) the
    axis is zero and the angle 0.

    >>> axis, angle = shortest_axis_angle(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -2.0]))
    >>> axis, round(float(angle), 12)
    (array([0., 1., 0.]), 3.14159265359)
    """
    k, s, _, c = _smallest_turn(a, b)
    return k, np.arctan2(s, c)


def shortest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)``: the rotations of :func:`shortest_axis_angle` (the same rule for
    opposite directions; the identity where either has no direction), as matrices.

    Rodrigues' formula with sin θ = |â × b̂| and 1 − cos θ from â · b̂ directly, without
    trigonometry: directions along the coordinate axes give exact matrices.

    >>> shortest_rotation(np.array([1.0, 0.0, 0.0]), np.array([0.0, 3.0, 0.0]))
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    k, s, versine, _ = _smallest_turn(a, b)
    return _rodrigues(k, s, versine)


def best_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)``: the rotation R minimising Σᵢ ‖R aᵢ − bᵢ‖² over the rows of ``a`` and
    ``b`` (``(..., K, 3)``, broadcast against each other; Kabsch: the SVD of Σ aᵢ bᵢᵀ, its
    last axis flipped where that would give a reflection). Two or more non-parallel rows
    determine it; with fewer the turn about their common direction is arbitrary.

    >>> a = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    >>> np.round(best_rotation(a, a @ shortest_rotation(a[0], a[1]).T), 12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    U, _, Vt = np.linalg.svd(np.swapaxes(a, -1, -2) @ b)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.ones((*d.shape, 3))
    D[..., 2] = np.where(d == 0.0, 1.0, d)
    return (np.swapaxes(Vt, -1, -2) * D[..., None, :]) @ np.swapaxes(U, -1, -2)


def _smallest_turn(
    a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit axes, sines, versines (1 − cos) and cosines of the turns of
    :func:`shortest_axis_angle`."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    shape = a.shape[:-1]
    a, b = a.reshape(-1, 3), b.reshape(-1, 3)  # rows, so that single turns index as stacks do
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    ua, ub = a / np.maximum(na, _TINY), b / np.maximum(nb, _TINY)
    c = np.clip(np.einsum("...i,...i->...", ua, ub), -1.0, 1.0)
    # â × b̂ = â × (b̂ ∓ â): the difference is short near no turn and near a half turn, where
    # b̂ × â itself would lose its digits to cancellation (sin θ small)
    v = np.cross(ua, ub - np.where(c[..., None] >= 0.0, ua, -ua))
    s = np.linalg.norm(v, axis=-1)
    k = v / np.maximum(s, 1e-300)[..., None]
    # 1 − cos θ = sin² θ / (1 + cos θ) keeps the digits of a small turn
    versine = np.where(c >= 0.0, s * s / (1.0 + np.abs(c)), 1.0 - c)
    some = (na[..., 0] > _TINY) & (nb[..., 0] > _TINY)
    half = some & (c < 0.0) & (s < _TINY)
    if np.any(half):
        k[half], s[half], versine[half] = _half_turn_axis(ua[half]), 0.0, 2.0
    if not np.all(some):
        k[~some], s[~some], versine[~some], c[~some] = 0.0, 0.0, 0.0, 1.0
    return k.reshape(*shape, 3), s.reshape(shape), versine.reshape(shape), c.reshape(shape)


def _half_turn_axis(u: np.ndarray) -> np.ndarray:
    """``(N, 3)`` unit axes normal to unit ``u`` ``(N, 3)``: u × x̂, or u × ŷ near ±x."""
    n = np.cross(u, [1.0, 0.0, 0.0])
    near_x = np.linalg.norm(n, axis=-1) < 1e-6
    n[near_x] = np.cross(u[near_x], [0.0, 1.0, 0.0])
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _rodrigues(k: np.ndarray, sin: np.ndarray, versine: np.ndarray) -> np.ndarray:
    """I + sin θ K + (1 − cos θ) K² for unit (or zero) axes ``k`` ``(..., 3)``."""
    shape = np.broadcast_shapes(k.shape[:-1], np.shape(sin), np.shape(versine))
    K = cross_matrix(np.broadcast_to(k, (*shape, 3)))
    s, c = np.asarray(sin)[..., None, None], np.asarray(versine)[..., None, None]
    return np.eye(3) + s * K + c * (K @ K)


def cross_matrix(k: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)``: the matrices K of k × (K v = k × v) for ``k`` ``(..., 3)``.

    >>> cross_matrix(np.array([1.0, 2.0, 3.0])) @ [0.0, 0.0, 1.0]
    array([ 2., -1.,  0.])
    """
    K = np.zeros((*k.shape, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    return K
