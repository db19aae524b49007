"""Numba kernels of :mod:`treeik.solvers.newton_jit` (imported only when Numba is used).

Module-level functions, so that Numba's on-disk cache finds them again in the next process.
"""

import math

import numba
import numpy as np

from treeik.poe.core import NEAR_PI, SMALL_ANGLE
from treeik.solvers.newton_jit import (
    ACTIVE_SET_ROUNDS,
    CONVERGED,
    ITERATION_LIMIT,
    NO_PROGRESS,
    NOT_FINITE,
    STALLED,
)

njit = numba.njit(cache=True, nogil=True)

# Unpivoted QR is trusted while every |R_jj| exceeds this share of the largest column norm
# (condition ≲ 1e5, forward error ≲ 1e-11); below, the SVD route decides the rank.
_QR_RANK_RATIO = 1e-5
# One-sided Jacobi: columns count as orthogonal once |cos| between them is below this; a
# sweep limit that is never reached on these sizes (convergence is quadratic).
_JACOBI_TOL = 1e-15
_JACOBI_SWEEPS = 60


@njit
def exp_prefix(S, k, prev, theta, P):
    """P_i = P_prev(i) · exp([S_i] θ_i) for every joint (parents come first)."""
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
            for r in range(3):
                for col in range(4):
                    acc = 0.0
                    for m in range(3):
                        acc += P[p, r, m] * E[m, col]
                    P[i, r, col] = acc
                P[i, r, 3] += P[p, r, 3]
            P[i, 3, :] = E[3, :]


@njit
def log6_error(Rd, pd, T, out):
    """[ω; v] of log6(T_d T⁻¹) into out (6,); returns the angle θ [rad]."""
    # Rerr = R_d Rᵀ, p_err = p_d − Rerr p
    R = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            R[a, b] = Rd[a, 0] * T[b, 0] + Rd[a, 1] * T[b, 1] + Rd[a, 2] * T[b, 2]
    px = pd[0] - (R[0, 0] * T[0, 3] + R[0, 1] * T[1, 3] + R[0, 2] * T[2, 3])
    py = pd[1] - (R[1, 0] * T[0, 3] + R[1, 1] * T[1, 3] + R[1, 2] * T[2, 3])
    pz = pd[2] - (R[2, 0] * T[0, 3] + R[2, 1] * T[1, 3] + R[2, 2] * T[2, 3])
    sx, sy, sz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    sin2 = math.sqrt(sx * sx + sy * sy + sz * sz)  # 2 sin θ
    cos_t = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    theta = math.atan2(0.5 * sin2, cos_t)
    if theta < SMALL_ANGLE:
        a = 0.5 + theta * theta / 12.0
        wx, wy, wz = a * sx, a * sy, a * sz
        kk = 1.0 / 12.0 + theta * theta / 720.0
    elif math.pi - theta > NEAR_PI:
        a = theta / sin2
        wx, wy, wz = a * sx, a * sy, a * sz
        half = 0.5 * theta
        kk = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    else:
        # Near π the skew part vanishes: ω̂ω̂ᵀ = (sym(R) − cos θ I) / (1 − cos θ).
        den = 1.0 - cos_t
        best, kcol = -1.0, 0
        for j in range(3):
            bjj = (R[j, j] - cos_t) / den
            if bjj > best:
                best, kcol = bjj, j
        ax = np.empty(3)
        for j in range(3):
            ax[j] = (0.5 * (R[j, kcol] + R[kcol, j]) - (cos_t if j == kcol else 0.0)) / den
        norm = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
        if ax[0] * sx + ax[1] * sy + ax[2] * sz < 0.0:
            norm = -norm
        wx, wy, wz = theta * ax[0] / norm, theta * ax[1] / norm, theta * ax[2] / norm
        half = 0.5 * theta
        kk = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    # v = (I − ½[ω] + k[ω]²) p with [ω]p = ω × p and [ω]²p = ω(ω·p) − θ²p
    cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    d = wx * px + wy * py + wz * pz
    t2 = theta * theta
    out[0], out[1], out[2] = wx, wy, wz
    out[3] = px - 0.5 * cx + kk * (wx * d - t2 * px)
    out[4] = py - 0.5 * cy + kk * (wy * d - t2 * py)
    out[5] = pz - 0.5 * cz + kk * (wz * d - t2 * pz)
    return theta


@njit
def evaluate(S, k, prev, theta, last, M, Rd, pd, pos_only, ori_only, wrow, P, Tg, r, errs):
    """Residual r (weighted) and per-goal errors errs[g] = pos, rot, ‖ω‖, ‖v‖."""
    exp_prefix(S, k, prev, theta, P)
    tw = np.empty(6)
    row = 0
    for g in range(last.shape[0]):
        j = last[g]
        if j < 0:
            Tg[g, :, :] = M[g]
        else:
            for a in range(3):
                for b in range(4):
                    acc = 0.0
                    for m in range(3):
                        acc += P[j, a, m] * M[g, m, b]
                    Tg[g, a, b] = acc
                Tg[g, a, 3] += P[j, a, 3]
            Tg[g, 3, :] = M[g, 3, :]
        if pos_only[g]:
            ex = pd[g, 0] - Tg[g, 0, 3]
            ey = pd[g, 1] - Tg[g, 1, 3]
            ez = pd[g, 2] - Tg[g, 2, 3]
            pe = math.sqrt(ex * ex + ey * ey + ez * ez)
            r[row], r[row + 1], r[row + 2] = ex, ey, ez
            errs[g, 0], errs[g, 1], errs[g, 2], errs[g, 3] = pe, 0.0, 0.0, pe
            row += 3
            continue
        th = log6_error(Rd[g], pd[g], Tg[g], tw)
        for m in range(6):
            r[row + m] = tw[m]
        ex = pd[g, 0] - Tg[g, 0, 3]
        ey = pd[g, 1] - Tg[g, 1, 3]
        ez = pd[g, 2] - Tg[g, 2, 3]
        nw = math.sqrt(tw[0] * tw[0] + tw[1] * tw[1] + tw[2] * tw[2])
        nv = math.sqrt(tw[3] * tw[3] + tw[4] * tw[4] + tw[5] * tw[5])
        if ori_only[g]:
            errs[g, 0], errs[g, 3] = 0.0, 0.0
        else:
            errs[g, 0], errs[g, 3] = math.sqrt(ex * ex + ey * ey + ez * ez), nv
        errs[g, 1], errs[g, 2] = th, nw
        row += 6
    for m in range(r.shape[0]):
        r[m] *= wrow[m]


@njit
def jacobian(S, P, last, mask, pos_only, wrow, Tg, cols, J):
    """The weighted stacked space Jacobian, r(θ + s) ≈ r − J s."""
    n = S.shape[1]
    for i in range(n):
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
    row = 0
    for g in range(last.shape[0]):
        if pos_only[g]:
            bx, by, bz = Tg[g, 0, 3], Tg[g, 1, 3], Tg[g, 2, 3]
            for i in range(n):
                f = mask[g, i]
                wx, wy, wz = cols[0, i], cols[1, i], cols[2, i]
                J[row, i] = f * (cols[3, i] + wy * bz - wz * by)
                J[row + 1, i] = f * (cols[4, i] + wz * bx - wx * bz)
                J[row + 2, i] = f * (cols[5, i] + wx * by - wy * bx)
            row += 3
        else:
            for m in range(6):
                for i in range(n):
                    J[row + m, i] = mask[g, i] * cols[m, i]
            row += 6
    for m in range(J.shape[0]):
        for i in range(n):
            J[m, i] *= wrow[m]


@njit
def _all_finite(x):
    for v in x:
        if not math.isfinite(v):
            return False
    return True


@njit
def _householder(A, betas, diag):
    """QR of A (rows ≥ columns) in place: reflectors below and on the diagonal, R above it.

    Returns False when a column is (numerically) dependent on the previous ones: the
    unpivoted R then does not reveal the rank, and the caller takes the SVD route.
    """
    m, k = A.shape
    rmax = 0.0
    for j in range(k):
        s = 0.0
        for i in range(j, m):
            s += A[i, j] * A[i, j]
        norm = math.sqrt(s)
        if norm == 0.0:
            return False
        alpha = -norm if A[j, j] > 0.0 else norm  # the sign that avoids cancellation in v0
        v0 = A[j, j] - alpha
        vv = s - A[j, j] * A[j, j] + v0 * v0
        A[j, j] = v0
        betas[j] = 2.0 / vv
        diag[j] = alpha
        rmax = max(rmax, norm)
        for c in range(j + 1, k):
            dot = 0.0
            for i in range(j, m):
                dot += A[i, j] * A[i, c]
            f = betas[j] * dot
            for i in range(j, m):
                A[i, c] -= f * A[i, j]
    for j in range(k):
        if abs(diag[j]) <= _QR_RANK_RATIO * rmax:
            return False
    return True


@njit
def _reflect(A, betas, j, z):
    """z[j:] ← H_j z[j:], the j-th reflector stored in A[j:, j]."""
    dot = 0.0
    for i in range(j, A.shape[0]):
        dot += A[i, j] * z[i]
    f = betas[j] * dot
    for i in range(j, A.shape[0]):
        z[i] -= f * A[i, j]


@njit
def lstsq(J, r, rcond):
    """Minimum-norm least-squares x of J x ≈ r; all-zero columns of J get x = 0.

    Householder QR on the non-zero columns (of J, or of Jᵀ when there are fewer rows than
    columns): a few µs at these sizes, where ``np.linalg.lstsq`` spends ~10 µs on workspace
    queries and an SVD. Near rank deficiency (|R_jj| below _QR_RANK_RATIO of the largest
    column norm) a Jacobi SVD with the ``rcond`` cut-off takes over, as dgelsy's rank cut does
    in the NumPy loop.
    """
    m, n = J.shape
    if not (_all_finite(r) and _all_finite(J.ravel())):
        return np.zeros(n)  # no step from overflowed numbers (LAPACK would reject them)
    cols = np.empty(n, dtype=np.int64)
    k = 0
    for c in range(n):
        for i in range(m):
            if J[i, c] != 0.0:
                cols[k] = c
                k += 1
                break
    x = np.zeros(n)
    if k == 0:
        return x
    if m >= k:
        A = np.empty((m, k))
        for i in range(m):
            for c in range(k):
                A[i, c] = J[i, cols[c]]
        betas, diag = np.empty(k), np.empty(k)
        if _householder(A, betas, diag):
            b = r.copy()
            for j in range(k):
                _reflect(A, betas, j, b)
            for j in range(k - 1, -1, -1):  # R y = (Qᵀ b)[:k]
                acc = b[j]
                for c in range(j + 1, k):
                    acc -= A[j, c] * x[cols[c]]
                x[cols[j]] = acc / diag[j]
            return x
    else:
        # J_k = (Q R)ᵀ = Rᵀ Qᵀ: the minimum-norm solution is Q [R⁻ᵀ r; 0].
        A = np.empty((k, m))
        for c in range(k):
            for i in range(m):
                A[c, i] = J[i, cols[c]]
        betas, diag = np.empty(m), np.empty(m)
        if _householder(A, betas, diag):
            z = np.zeros(k)
            for j in range(m):
                acc = r[j]
                for i in range(j):
                    acc -= A[i, j] * z[i]
                z[j] = acc / diag[j]
            for j in range(m - 1, -1, -1):
                _reflect(A, betas, j, z)
            for c in range(k):
                x[cols[c]] = z[c]
            return x
    return _jacobi_lstsq(J, r, rcond)


@njit
def _jacobi_lstsq(J, r, rcond):
    """Minimum-norm least squares by a one-sided Jacobi SVD, singular values below
    ``rcond`` × the largest cut (the rank-deficient case: a robot whose axes leave a rotation
    uncontrolled has dependent rows in every Jacobian).

    Hestenes' method on the taller orientation A (rows ≥ columns) of J: plane rotations V
    make A V = W with orthogonal columns, σ_i = ‖W_i‖. Jacobi's SVD is as accurate as
    LAPACK's on these sizes and needs no workspace queries.
    """
    m, n = J.shape
    wide = m < n
    A = J.T.copy() if wide else J.copy()  # (p, q), p ≥ q
    p, q = A.shape
    V = np.eye(q)
    norms = np.zeros(q)  # squared column norms, updated with each rotation
    for i in range(q):
        for k in range(p):
            norms[i] += A[k, i] * A[k, i]
    # A column this small is numerically zero (a null direction): rotating it against the
    # others only stirs rounding noise, and the orthogonality test would never pass.
    tiny = _JACOBI_TOL * _JACOBI_TOL * norms.sum()
    for sweep in range(_JACOBI_SWEEPS):
        rotated = False
        for i in range(q - 1):
            for j in range(i + 1, q):
                a, b = norms[i], norms[j]
                if a <= tiny or b <= tiny:
                    continue
                c = 0.0
                for k in range(p):
                    c += A[k, i] * A[k, j]
                if c == 0.0 or abs(c) <= _JACOBI_TOL * math.sqrt(a * b):
                    continue
                rotated = True
                zeta = (b - a) / (2.0 * c)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for k in range(p):
                    x, y = A[k, i], A[k, j]
                    A[k, i], A[k, j] = cs * x - sn * y, sn * x + cs * y
                for k in range(q):
                    x, y = V[k, i], V[k, j]
                    V[k, i], V[k, j] = cs * x - sn * y, sn * x + cs * y
                norms[i], norms[j] = a - t * c, b + t * c
        if not rotated:
            break
        if sweep % 4 == 3:  # the running norms drift by rounding: refresh them now and then
            for i in range(q):
                acc = 0.0
                for k in range(p):
                    acc += A[k, i] * A[k, i]
                norms[i] = acc
    sigma = np.empty(q)
    for i in range(q):
        acc = 0.0
        for k in range(p):
            acc += A[k, i] * A[k, i]
        sigma[i] = math.sqrt(acc)
    cut = rcond * sigma.max() if q else 0.0
    # Wide: Jᵀ = W Vᵀ, so J = V Wᵀ; tall: J = W Vᵀ. Either way J⁺ r = Σ_i R_i (L_iᵀ r) / σ_i²
    # with (L, R) = (V, W) or (W, V); L has J's rows, R its columns.
    left, right = (V, A) if wide else (A, V)
    x = np.zeros(n)
    for i in range(q):
        if sigma[i] > cut and sigma[i] > 0.0:
            f = 0.0
            for k in range(m):
                f += left[k, i] * r[k]
            f /= sigma[i] * sigma[i]
            for k in range(n):
                x[k] += f * right[k, i]
    return x


@njit
def _finite_or_zero(d):
    """``d``, or no step if it overflowed (errors near float range): θ must stay finite."""
    if _all_finite(d):
        return d
    return np.zeros_like(d)


@njit
def active_step(theta, J, r, lower, upper, clamp, rcond):
    d = _finite_or_zero(lstsq(J, r, rcond))
    n = theta.shape[0]
    if not clamp:
        return d
    on_limit = False
    for i in range(n):
        if theta[i] <= lower[i] or theta[i] >= upper[i]:
            on_limit = True
            break
    if not on_limit:
        return d
    blocked = np.zeros(n, dtype=np.bool_)
    Jm = J.copy()
    for _ in range(ACTIVE_SET_ROUNDS):
        new = False
        for i in range(n):
            push = (theta[i] <= lower[i] and d[i] < 0.0) or (theta[i] >= upper[i] and d[i] > 0)
            if push and not blocked[i]:
                blocked[i] = True
                new = True
        if not new:
            break
        for i in range(n):
            if blocked[i]:
                Jm[:, i] = 0.0
        d = _finite_or_zero(lstsq(Jm, r, rcond))
        for i in range(n):
            if blocked[i]:
                d[i] = 0.0
    return d


@njit
def loop(
    S, k, prev, last, M, Rd, pd, mask, pos_only, ori_only, wrow,
    lower, upper, clamp, wrap_idx, wrap_ref,
    theta0, step_size, max_iter, tol_pos, tol_rot, twist, rcond, stall_window,
):  # fmt: skip
    n = theta0.shape[0]
    g = last.shape[0]
    m = wrow.shape[0]
    P = np.empty((n, 4, 4))
    Tg = np.empty((g, 4, 4))
    cols = np.empty((6, n))
    J = np.empty((m, n))
    r = np.empty(m)
    errs = np.empty((g, 4))
    theta = theta0.copy()
    evaluate(S, k, prev, theta, last, M, Rd, pd, pos_only, ori_only, wrow, P, Tg, r, errs)
    costs = np.empty(max_iter + 1)
    costs[0] = r @ r
    it = 0
    status = ITERATION_LIMIT
    while True:
        done = True
        for q in range(g):
            if twist:
                ok = errs[q, 3] <= tol_pos and errs[q, 2] <= tol_rot
            else:
                ok = errs[q, 0] <= tol_pos and errs[q, 1] <= tol_rot
            if not ok:
                done = False
                break
        if done:
            status = CONVERGED
            break
        if it >= max_iter:
            break
        if not math.isfinite(costs[it]) and not _all_finite(r):
            status = NOT_FINITE
            break
        it += 1
        jacobian(S, P, last, mask, pos_only, wrow, Tg, cols, J)
        d = active_step(theta, J, r, lower, upper, clamp, rcond)
        if step_size != 1.0:
            d *= step_size
        moved = False
        for i in range(n):
            c = theta[i] + d[i]
            if clamp:
                c = min(max(c, lower[i]), upper[i])
            if c - theta[i] != 0.0:
                moved = True
            d[i] = c
        if not moved:
            status = NO_PROGRESS
            break
        for w in range(wrap_idx.shape[0]):
            i = wrap_idx[w]
            qv = d[i] + wrap_ref[w]
            d[i] = math.pi - np.mod(math.pi - qv, 2.0 * math.pi) - wrap_ref[w]
        theta = d
        evaluate(S, k, prev, theta, last, M, Rd, pd, pos_only, ori_only, wrow, P, Tg, r, errs)
        costs[it] = r @ r
        if stall_window > 0 and it >= stall_window and costs[it] > 0.99 * costs[it - stall_window]:
            status = STALLED
            break
    return theta, it, status, r, errs
