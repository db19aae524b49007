"""Product-of-exponentials math in the style of Modern Robotics' ``core.py``.

Flat functions on plain NumPy arrays, with the book's conventions:

* twists and screw axes are 6-vectors in **[ω; v]** order (angular first);
* a screw list ``Slist`` / ``Blist`` is a 6×n array, one axis per column;
* ``exp3`` / ``exp6`` take exponential coordinates as vectors (ω̂θ, or Sθ), ``log3`` / ``log6``
  return vectors; units are radians and metres.

Unlike the report's ``matLog`` (which divides by sin θ) and Modern Robotics' ``MatrixLog3``
(``acos`` of the trace), ``log3`` and ``log6`` stay accurate as θ → 0 and θ → π.

Conversions to MuJoCo/mink's world, one place each: this module reorders twists between [ω; v]
and MuJoCo/mink's [v; ω] (:func:`omega_v_to_v_omega`, :func:`v_omega_to_omega_v`; nothing
else in treeik reorders them), and :func:`treeik.poe.kernels.point_rows` moves a Jacobian's
reference point from the world origin to a frame point (:func:`space_to_point_jacobian`,
:func:`point_to_space_jacobian` and the Newton loop's position-only rows all call it).

log3, log6, the serial-chain FK and space Jacobian run the kernels of :mod:`treeik.poe.kernels`,
the same code as the tree model and the Newton loop.
"""

from __future__ import annotations

import math

import numpy as np

from treeik.poe.kernels import (
    SERIES_ANGLE,
    SMALL_ANGLE,
    exp_prefix,
    log3_into,
    log6_into,
    point_rows,
    screw_scales,
    space_columns,
)

# Below SMALL_ANGLE [rad] series expansions replace the closed forms; below SERIES_ANGLE the
# coefficients that cancel catastrophically ((θ − sin θ)/θ³, (1 − (θ/2)cot(θ/2))/θ²) use
# their series; within NEAR_PI of π log3 takes the axis from the symmetric part of R.
_SERIES_ANGLE = SERIES_ANGLE


def skew(omega: np.ndarray) -> np.ndarray:
    """The 3×3 skew-symmetric matrix [ω] with [ω] p = ω × p.

    >>> skew([1, 2, 3])
    array([[ 0., -3.,  2.],
           [ 3.,  0., -1.],
           [-2.,  1.,  0.]])
    """
    x, y, z = np.asarray(omega, dtype=float).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def unskew(so3: np.ndarray) -> np.ndarray:
    """The vector ω of a skew-symmetric matrix [ω].

    >>> unskew([[0, -3, 2], [3, 0, -1], [-2, 1, 0]])
    array([1., 2., 3.])
    """
    m = np.asarray(so3, dtype=float)
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def _as_vec3(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return unskew(a) if a.shape == (3, 3) else a.reshape(3)


def exp3(omega_theta: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([ω̂θ]) by Rodrigues' formula; accepts ω̂θ or its 3×3 [ω̂θ].

    Modern Robotics' ``MatrixExp3`` example:

    >>> exp3([1, 2, 3]).round(8)
    array([[-0.69492056,  0.71352099,  0.08929286],
           [-0.19200697, -0.30378504,  0.93319235],
           [ 0.69297817,  0.6313497 ,  0.34810748]])
    """
    w = _as_vec3(omega_theta)
    theta = math.sqrt(float(w @ w))
    W = skew(w)
    a, b = _sinc_coefficients(theta)
    return np.eye(3) + a * W + b * (W @ W)


def _sinc_coefficients(theta: float) -> tuple[float, float]:
    """sin θ/θ and (1 − cos θ)/θ², the latter as 2 sin²(θ/2)/θ² to avoid cancellation."""
    if theta < SMALL_ANGLE:
        return 1.0 - theta * theta / 6.0, 0.5 - theta * theta / 24.0
    half = math.sin(0.5 * theta) / theta
    return math.sin(theta) / theta, 2.0 * half * half


def log3(R: np.ndarray) -> np.ndarray:
    """Exponential coordinates ω̂θ (θ in [0, π]) of a rotation matrix.

    Modern Robotics' ``MatrixLog3`` example (a rotation by π):

    >>> log3([[0, 0, 1], [1, 0, 0], [0, 1, 0]]).round(8)
    array([1.20919958, 1.20919958, 1.20919958])
    >>> log3(np.eye(3))
    array([0., 0., 0.])
    """
    out = np.empty(3)
    log3_into(np.asarray(R, dtype=float), out)
    return out


def rp_to_trans(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The 4×4 transform [[R, p], [0, 1]]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(p, dtype=float).reshape(3)
    return T


def trans_to_rp(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of a 4×4 transform."""
    T = np.asarray(T, dtype=float)
    return T[:3, :3].copy(), T[:3, 3].copy()


def trans_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform, [[Rᵀ, −Rᵀp], [0, 1]].

    >>> trans_inv([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 3], [0, 0, 0, 1]])
    array([[ 1.,  0.,  0.,  0.],
           [ 0.,  0.,  1., -3.],
           [ 0., -1.,  0.,  0.],
           [ 0.,  0.,  0.,  1.]])
    """
    T = np.asarray(T, dtype=float)
    Rt = T[:3, :3].T
    out = np.eye(4)
    out[:3, :3] = Rt
    out[:3, 3] = -Rt @ T[:3, 3]
    return out + 0.0  # turns -0.0 into 0.0 for tidy output


def adjoint(T: np.ndarray) -> np.ndarray:
    """The 6×6 adjoint [Ad_T] = [[R, 0], [[p]R, R]] mapping [ω; v] twists.

    >>> adjoint([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 3], [0, 0, 0, 1]])[3:, :3]
    array([[0., 0., 3.],
           [3., 0., 0.],
           [0., 0., 0.]])
    """
    T = np.asarray(T, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = skew(p) @ R
    return Ad


def exp6(twist_theta: np.ndarray) -> np.ndarray:
    """Rigid transform exp([S]θ) of exponential coordinates Sθ = [ω; v]θ.

    Modern Robotics' ``MatrixExp6`` example:

    >>> exp6([1.57079632, 0, 0, 0, 2.35619449, 2.35619449]).round(6) + 0.0
    array([[ 1.,  0.,  0.,  0.],
           [ 0.,  0., -1.,  0.],
           [ 0.,  1.,  0.,  3.],
           [ 0.,  0.,  0.,  1.]])
    """
    xi = np.asarray(twist_theta, dtype=float).reshape(6)
    w, v = xi[:3], xi[3:]
    theta = math.sqrt(float(w @ w))
    W = skew(w)
    W2 = W @ W
    a, b = _sinc_coefficients(theta)
    if theta < _SERIES_ANGLE:
        t2 = theta * theta  # (θ − sin θ)/θ³ = 1/6 − θ²/120 + θ⁴/5040 − θ⁶/362880 + ...
        c = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0
    else:
        c = (theta - math.sin(theta)) / (theta**3)
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + a * W + b * W2
    T[:3, 3] = (np.eye(3) + b * W + c * W2) @ v
    return T


def log6(T: np.ndarray) -> np.ndarray:
    """Exponential coordinates Sθ = [ω; v]θ of a rigid transform (rotation angle in [0, π]).

    Modern Robotics' ``MatrixLog6`` example:

    >>> log6([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 3], [0, 0, 0, 1]]).round(8)
    array([1.57079633, 0.        , 0.        , 0.        , 2.35619449,
           2.35619449])
    """
    T = np.asarray(T, dtype=float)
    out = np.empty(6)
    log6_into(T[:3, :3], T[:3, 3], out)
    return out


def fk_space(M: np.ndarray, Slist: np.ndarray, thetalist: np.ndarray) -> np.ndarray:
    """T(θ) = e^[S1]θ1 ⋯ e^[Sn]θn M, screws in the space frame.

    Modern Robotics' ``FKinSpace`` example (3 joints):

    >>> M = [[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]]
    >>> Slist = np.array([[0, 0, 1, 4, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, -1, -6, 0, -0.1]]).T
    >>> fk_space(M, Slist, [np.pi / 2, 3, np.pi]).round(8) + 0.0
    array([[ 0.        ,  1.        ,  0.        , -5.        ],
           [ 1.        ,  0.        ,  0.        ,  4.        ],
           [ 0.        ,  0.        , -1.        ,  1.68584073],
           [ 0.        ,  0.        ,  0.        ,  1.        ]])
    """
    P = _chain_prefixes(Slist, thetalist)
    M = np.asarray(M, dtype=float)
    return P[-1] @ M if P.shape[0] else M.copy()


def fk_body(M: np.ndarray, Blist: np.ndarray, thetalist: np.ndarray) -> np.ndarray:
    """T(θ) = M e^[B1]θ1 ⋯ e^[Bn]θn, screws in the end-effector frame.

    Modern Robotics' ``FKinBody`` example:

    >>> M = [[-1, 0, 0, 0], [0, 1, 0, 6], [0, 0, -1, 2], [0, 0, 0, 1]]
    >>> Blist = np.array([[0, 0, -1, 2, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 1, 0, 0, 0.1]]).T
    >>> fk_body(M, Blist, [np.pi / 2, 3, np.pi]).round(8) + 0.0
    array([[ 0.        ,  1.        ,  0.        , -5.        ],
           [ 1.        ,  0.        ,  0.        ,  4.        ],
           [ 0.        ,  0.        , -1.        ,  1.68584073],
           [ 0.        ,  0.        ,  0.        ,  1.        ]])
    """
    B = np.asarray(Blist, dtype=float).reshape(6, -1)
    th = np.asarray(thetalist, dtype=float).reshape(-1)
    T = np.asarray(M, dtype=float).copy()
    for i in range(B.shape[1]):
        T = T @ exp6(B[:, i] * th[i])
    return T


def jacobian_space(Slist: np.ndarray, thetalist: np.ndarray) -> np.ndarray:
    """Space Jacobian J_s(θ): column i is [Ad_{e^[S1]θ1 ⋯ e^[S(i−1)]θ(i−1)}] S_i.

    Modern Robotics' ``JacobianSpace`` example:

    >>> Slist = np.array([[0, 0, 1, 0, 0.2, 0.2], [1, 0, 0, 2, 0, 3],
    ...                   [0, 1, 0, 0, 2, 1], [1, 0, 0, 0.2, 0.3, 0.4]]).T
    >>> jacobian_space(Slist, [0.2, 1.1, 0.1, 1.2]).round(8)
    array([[ 0.        ,  0.98006658, -0.09011564,  0.95749426],
           [ 0.        ,  0.19866933,  0.4445544 ,  0.28487557],
           [ 1.        ,  0.        ,  0.89120736, -0.04528405],
           [ 0.        ,  1.95218638, -2.21635216, -0.51161537],
           [ 0.2       ,  0.43654132, -2.43712573,  2.77535713],
           [ 0.2       ,  2.96026613,  3.23573065,  2.22512443]])
    """
    S = np.ascontiguousarray(Slist, dtype=float).reshape(6, -1)
    J = np.empty_like(S)
    space_columns(S, _chain_prefixes(S, thetalist), J)
    return J


def _chain_prefixes(Slist: np.ndarray, thetalist: np.ndarray) -> np.ndarray:
    """P_i = e^[S1]θ1 ⋯ e^[Si]θi of a serial chain: the tree FK with prev(i) = i − 1."""
    S = np.ascontiguousarray(Slist, dtype=float).reshape(6, -1)
    n = S.shape[1]
    th = np.asarray(thetalist, dtype=float).reshape(n)
    P = np.empty((n, 4, 4))
    exp_prefix(S, screw_scales(S), np.arange(n) - 1, th, P)
    return P


def jacobian_body(Blist: np.ndarray, thetalist: np.ndarray) -> np.ndarray:
    """Body Jacobian J_b(θ): column i is [Ad_{e^−[Bn]θn ⋯ e^−[B(i+1)]θ(i+1)}] B_i.

    Modern Robotics' ``JacobianBody`` example:

    >>> Blist = np.array([[0, 0, 1, 0, 0.2, 0.2], [1, 0, 0, 2, 0, 3],
    ...                   [0, 1, 0, 0, 2, 1], [1, 0, 0, 0.2, 0.3, 0.4]]).T
    >>> jacobian_body(Blist, [0.2, 1.1, 0.1, 1.2]).round(8)
    array([[-0.04528405,  0.99500417,  0.        ,  1.        ],
           [ 0.74359313,  0.09304865,  0.36235775,  0.        ],
           [-0.66709716,  0.03617541, -0.93203909,  0.        ],
           [ 2.32586047,  1.66809   ,  0.56410831,  0.2       ],
           [-1.44321167,  2.94561275,  1.43306521,  0.3       ],
           [-2.06639565,  1.82881722, -1.58868628,  0.4       ]])
    """
    B = np.asarray(Blist, dtype=float).reshape(6, -1)
    th = np.asarray(thetalist, dtype=float).reshape(-1)
    n = B.shape[1]
    J = B.copy()
    T = np.eye(4)
    for i in range(n - 2, -1, -1):
        T = T @ exp6(-B[:, i + 1] * th[i + 1])
        J[:, i] = adjoint(T) @ B[:, i]
    return J


def screw_to_body(Slist: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Body-frame screws B_i = [Ad_{M⁻¹}] S_i of space-frame screws."""
    return adjoint(trans_inv(M)) @ np.asarray(Slist, dtype=float).reshape(6, -1)


def jacobian_geometric(
    axes_world: np.ndarray, points_world: np.ndarray, kinds: list[str], p_end: np.ndarray
) -> np.ndarray:
    """The report's geometric Jacobian at point ``p_end``, rows [v; ω] (linear first).

    Revolute column: [z × (p_end − p); z]; prismatic column: [z; 0], with z the joint axis and p
    a point on it, both in the world frame at the current configuration.
    """
    z = np.asarray(axes_world, dtype=float).reshape(3, -1)
    p = np.asarray(points_world, dtype=float).reshape(3, -1)
    pe = np.asarray(p_end, dtype=float).reshape(3)
    J = np.zeros((6, z.shape[1]))
    for i, kind in enumerate(kinds):
        if kind == "revolute":
            J[:3, i] = np.cross(z[:, i], pe - p[:, i])
            J[3:, i] = z[:, i]
        else:
            J[:3, i] = z[:, i]
    return J


def space_to_point_jacobian(J_s: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Re-express a space Jacobian [ω; v_origin] as [v_p; ω] at the world point p.

    The linear velocity of point p is v_origin + ω × p; the rows are then swapped into
    MuJoCo's linear-first order. Inverse of :func:`point_to_space_jacobian`.
    """
    J = np.ascontiguousarray(J_s, dtype=float).reshape(6, -1)
    out = J.copy()
    point_rows(J, np.asarray(p, dtype=float).reshape(3), np.ones(J.shape[1]), out, 3)
    return omega_v_to_v_omega(out)


def point_to_space_jacobian(J_p: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A Jacobian [v_p; ω] at world point p (MuJoCo's ``mj_jacSite``) as a space Jacobian [ω; v]."""
    J = v_omega_to_omega_v(np.asarray(J_p, dtype=float).reshape(6, -1))
    out = J.copy()
    point_rows(J, -np.asarray(p, dtype=float).reshape(3), np.ones(J.shape[1]), out, 3)
    return out


def omega_v_to_v_omega(x: np.ndarray) -> np.ndarray:
    """Reorder a twist (6,) or twist matrix (6, n) from [ω; v] to [v; ω]."""
    a = np.asarray(x, dtype=float)
    return np.concatenate([a[3:6], a[0:3]], axis=0)


def v_omega_to_omega_v(x: np.ndarray) -> np.ndarray:
    """Reorder a twist (6,) or twist matrix (6, n) from [v; ω] to [ω; v]."""
    a = np.asarray(x, dtype=float)
    return np.concatenate([a[3:6], a[0:3]], axis=0)
