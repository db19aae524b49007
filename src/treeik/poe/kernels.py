"""The one implementation of tree FK, space-Jacobian columns and log3/log6, on plain arrays.

Scalar loops over joints and 3×3 / 4×4 entries, written in the subset of Python that Numba
compiles. :class:`~treeik.poe.tree.PoeTree` and :mod:`treeik.poe.core` run them as ordinary
Python; the POE Newton loop (:mod:`treeik.solvers._newton_kernels`) calls the very same
functions, compiled by :mod:`treeik.solvers.newton_jit` when Numba is there. This module
imports no Numba.

Twists are [ω; v] (Modern Robotics' order) throughout.
"""

from __future__ import annotations

import math

import numpy as np

# Below this angle [rad] log3 uses its series: θ/(2 sin θ) ≈ 1/2 + θ²/12.
SMALL_ANGLE = 1e-6
# Below this angle [rad] the coefficient of log6 that cancels catastrophically,
# (1 − (θ/2)cot(θ/2))/θ², uses its series, accurate to ~1e-24 there.
SERIES_ANGLE = 1e-2
# Within this distance of π [rad], log3 recovers the axis from the symmetric part of R.
NEAR_PI = 1e-3


def screw_scales(S: np.ndarray) -> np.ndarray:
    """‖ω_i‖ of every screw (6×n), 0 for a pure translation: the k of :func:`exp_prefix`."""
    return np.sqrt(S[0] * S[0] + S[1] * S[1] + S[2] * S[2])


def exp_prefix(
    S: np.ndarray, k: np.ndarray, prev: np.ndarray, theta: np.ndarray, P: np.ndarray
) -> None:
    """P_i = P_prev(i) · exp([S_i] θ_i) for every joint (parents come first) into P (n, 4, 4).

    ``k[i]`` = ‖ω_i‖ (:func:`screw_scales`): exp([S]θ) = exp([S/k] kθ), so Rodrigues' formula
    is exact for a screw of any pitch; ``prev[i]`` is the joint before i on its path to the
    root, −1 for none.
    """
    n = theta.shape[0]
    E = np.empty((4, 4))
    for i in range(n):
        E[:, :] = 0.0
        E[3, 3] = 1.0
        if k[i] > 0.0:
            t = k[i] * theta[i]
            wx, wy, wz = S[0, i] / k[i], S[1, i] / k[i], S[2, i] / k[i]
            vx, vy, vz = S[3, i] / k[i], S[4, i] / k[i], S[5, i] / k[i]
            s, c = math.sin(t), 1.0 - math.cos(t)
            # R = I + sin t [ω] + (1 − cos t)[ω]², [ω]² = ωωᵀ − I for a unit ω
            E[0, 0] = 1.0 + c * (wx * wx - 1.0)
            E[1, 1] = 1.0 + c * (wy * wy - 1.0)
            E[2, 2] = 1.0 + c * (wz * wz - 1.0)
            E[0, 1] = -s * wz + c * wx * wy
            E[1, 0] = s * wz + c * wx * wy
            E[0, 2] = s * wy + c * wx * wz
            E[2, 0] = -s * wy + c * wx * wz
            E[1, 2] = -s * wx + c * wy * wz
            E[2, 1] = s * wx + c * wy * wz
            # p = (t I + (1 − cos t)[ω] + (t − sin t)[ω]²) v
            g = t - s
            cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
            d = wx * vx + wy * vy + wz * vz
            E[0, 3] = t * vx + c * cx + g * (wx * d - vx)
            E[1, 3] = t * vy + c * cy + g * (wy * d - vy)
            E[2, 3] = t * vz + c * cz + g * (wz * d - vz)
        else:
            E[0, 0] = E[1, 1] = E[2, 2] = 1.0
            E[0, 3] = S[3, i] * theta[i]
            E[1, 3] = S[4, i] * theta[i]
            E[2, 3] = S[5, i] * theta[i]
        p = prev[i]
        if p < 0:
            P[i, :, :] = E
        else:
            compose(P[p], E, P[i])


def compose(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A · B for rigid transforms (4×4; the last rows are [0 0 0 1])."""
    for r in range(3):
        for col in range(4):
            acc = 0.0
            for m in range(3):
                acc += A[r, m] * B[m, col]
            out[r, col] = acc
        out[r, 3] += A[r, 3]
    out[3, 0] = out[3, 1] = out[3, 2] = 0.0
    out[3, 3] = 1.0


def frame_poses(P: np.ndarray, last: np.ndarray, M: np.ndarray, T: np.ndarray) -> None:
    """T[g] = P[last[g]] · M[g]: world poses of frames from the joint prefixes (−1: fixed)."""
    for g in range(last.shape[0]):
        j = last[g]
        if j < 0:
            T[g, :, :] = M[g]
        else:
            compose(P[j], M[g], T[g])


def space_columns(S: np.ndarray, P: np.ndarray, cols: np.ndarray) -> None:
    """Space-Jacobian columns [Ad_{P_i}] S_i (6×n, rows [ω; v]) into ``cols``.

    In a tree the column of joint i is the same for every frame whose chain holds i; P_i ends
    in e^[S_i]θ_i, which fixes S_i, so [Ad_{P_i}] S_i = [Ad_{P_prev(i)}] S_i.
    """
    for i in range(S.shape[1]):
        wx = P[i, 0, 0] * S[0, i] + P[i, 0, 1] * S[1, i] + P[i, 0, 2] * S[2, i]
        wy = P[i, 1, 0] * S[0, i] + P[i, 1, 1] * S[1, i] + P[i, 1, 2] * S[2, i]
        wz = P[i, 2, 0] * S[0, i] + P[i, 2, 1] * S[1, i] + P[i, 2, 2] * S[2, i]
        px, py, pz = P[i, 0, 3], P[i, 1, 3], P[i, 2, 3]
        cols[0, i], cols[1, i], cols[2, i] = wx, wy, wz
        for a in range(3):
            cols[3 + a, i] = P[i, a, 0] * S[3, i] + P[i, a, 1] * S[4, i] + P[i, a, 2] * S[5, i]
        # Ad_P S: v' = R v + p × (R ω)
        cols[3, i] += py * wz - pz * wy
        cols[4, i] += pz * wx - px * wz
        cols[5, i] += px * wy - py * wx


def point_rows(cols: np.ndarray, p: np.ndarray, mask: np.ndarray, J: np.ndarray, row: int) -> None:
    """J[row:row + 3, i] = mask_i (v_i + ω_i × p): the velocity of the world point p per column.

    ``cols`` are space-Jacobian columns [ω; v] (6×n) with v the velocity of the point at the
    world origin; this is the one change of reference point of the POE code.
    """
    px, py, pz = p[0], p[1], p[2]
    for i in range(cols.shape[1]):
        f = mask[i]
        wx, wy, wz = cols[0, i], cols[1, i], cols[2, i]
        J[row, i] = f * (cols[3, i] + wy * pz - wz * py)
        J[row + 1, i] = f * (cols[4, i] + wz * px - wx * pz)
        J[row + 2, i] = f * (cols[5, i] + wx * py - wy * px)


def log3_into(R: np.ndarray, out: np.ndarray) -> float:
    """ω̂θ of a rotation matrix into out[0:3]; returns θ [rad] in [0, π].

    2 sin θ ω̂ comes from the skew part, cos θ from the trace, and atan2 gives θ accurately
    over all of [0, π] (Modern Robotics' ``acos`` loses half the digits near 0 and π). Near π
    the skew part vanishes and the axis comes from ω̂ω̂ᵀ = (sym(R) − cos θ I)/(1 − cos θ).
    """
    sx, sy, sz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    sin2 = math.sqrt(sx * sx + sy * sy + sz * sz)  # 2 sin θ
    cos_t = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    theta = math.atan2(0.5 * sin2, cos_t)
    if theta < SMALL_ANGLE:
        a = 0.5 + theta * theta / 12.0  # θ / (2 sin θ)
        out[0], out[1], out[2] = a * sx, a * sy, a * sz
        return theta
    if math.pi - theta > NEAR_PI:
        a = theta / sin2
        out[0], out[1], out[2] = a * sx, a * sy, a * sz
        return theta
    den = 1.0 - cos_t
    best, kcol = -1.0, 0
    for j in range(3):
        bjj = (R[j, j] - cos_t) / den
        if bjj > best:
            best, kcol = bjj, j
    ax, ay, az = 0.0, 0.0, 0.0
    for j in range(3):
        b = (0.5 * (R[j, kcol] + R[kcol, j]) - (cos_t if j == kcol else 0.0)) / den
        if j == 0:
            ax = b
        elif j == 1:
            ay = b
        else:
            az = b
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if ax * sx + ay * sy + az * sz < 0.0:  # the skew part still fixes the sign when θ < π
        norm = -norm
    out[0], out[1], out[2] = theta * ax / norm, theta * ay / norm, theta * az / norm
    return theta


def log6_into(R: np.ndarray, p: np.ndarray, out: np.ndarray) -> float:
    """Sθ = [ω; v]θ of the transform [[R, p], [0, 1]] into out[0:6]; returns θ [rad]."""
    theta = log3_into(R, out)
    wx, wy, wz = out[0], out[1], out[2]
    t2 = theta * theta
    if theta < SERIES_ANGLE:  # 1/12 + θ²/720 + θ⁴/30240 + θ⁶/1209600
        kk = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0 + t2 * t2 * t2 / 1209600.0
    else:
        half = 0.5 * theta
        kk = (1.0 - half * math.cos(half) / math.sin(half)) / t2
    px, py, pz = p[0], p[1], p[2]
    # v = (I − ½[ω] + k[ω]²) p with [ω]p = ω × p and [ω]²p = ω(ω·p) − θ²p
    cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    d = wx * px + wy * py + wz * pz
    out[3] = px - 0.5 * cx + kk * (wx * d - t2 * px)
    out[4] = py - 0.5 * cy + kk * (wy * d - t2 * py)
    out[5] = pz - 0.5 * cz + kk * (wz * d - t2 * pz)
    return theta


def log6_error(Rd: np.ndarray, pd: np.ndarray, T: np.ndarray, out: np.ndarray) -> float:
    """The space error twist log6(T_d T⁻¹) = [Ad_T] log6(T⁻¹ T_d) into out (6,); returns θ."""
    R = np.empty((3, 3))
    p = np.empty(3)
    for a in range(3):  # R_err = R_d Rᵀ, p_err = p_d − R_err p
        for b in range(3):
            R[a, b] = Rd[a, 0] * T[b, 0] + Rd[a, 1] * T[b, 1] + Rd[a, 2] * T[b, 2]
    for a in range(3):
        p[a] = pd[a] - (R[a, 0] * T[0, 3] + R[a, 1] * T[1, 3] + R[a, 2] * T[2, 3])
    return log6_into(R, p, out)


#: The functions above that the compiled loop calls (registered with Numba by newton_jit).
JITABLE = (
    exp_prefix,
    compose,
    frame_poses,
    space_columns,
    point_rows,
    log3_into,
    log6_into,
    log6_error,
)
