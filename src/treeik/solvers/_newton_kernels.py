"""The one POE Newton loop and its variants, as plain functions that Numba can compile.

:func:`loop` runs every POE method — ``newton`` and ``damped`` (λ·J⁺·V_s steps), ``lm``
(Levenberg–Marquardt) and ``broyden`` (Broyden's "good" method) — on the stacked residual
and Jacobian of several frames of a joint tree, with the small active set at joint limits,
clamping, wrapping of unlimited hinges and the stall test of :mod:`treeik.solvers.policy`. The
tree FK, Jacobian columns and log6 are :mod:`treeik.poe.kernels`, the code
:class:`~treeik.poe.tree.PoeTree` runs.

This module imports no Numba: :mod:`treeik.solvers.newton_jit` compiles :func:`loop` (and
registers every function it calls), and the uncompiled path (``PoeSolver(..., jit=False)``,
``TREEIK_NO_JIT=1``, no Numba installed) calls these same functions as plain Python — the
compiled dispatcher's ``py_func`` is :func:`loop` itself. Written as loops over joints, goals
and matrix entries: on arrays this small NumPy spends its time in call overhead, compiled loops
take a few µs per update.
"""

import math

import numpy as np

from treeik.poe.kernels import exp_prefix, frame_poses, log6_error, point_rows, space_columns
from treeik.solvers.policy import stall_update

# Methods of :func:`loop`.
NEWTON, LM, BROYDEN = 0, 1, 2
# Status codes of :func:`loop`.
CONVERGED, ITERATION_LIMIT, NO_PROGRESS, STALLED, NOT_FINITE, SATURATED = 0, 1, 2, 3, 4, 5

#: Re-solves per step without the joints it pushes past a limit they sit on.
ACTIVE_SET_ROUNDS = 3
#: LM gives up once μ exceeds this times its scale (max diag JᵀJ at the start).
MU_MAX_RATIO = 1e12

# Unpivoted QR is trusted while every |R_jj| exceeds this share of the largest column norm
# (condition ≲ 1e5, forward error ≲ 1e-11); below, the SVD route decides the rank.
_QR_RANK_RATIO = 1e-5
# One-sided Jacobi: columns count as orthogonal once |cos| between them is below this; a
# sweep limit that is never reached on these sizes (convergence is quadratic).
_JACOBI_TOL = 1e-15
_JACOBI_SWEEPS = 60


def evaluate(
    S: np.ndarray, k: np.ndarray, prev: np.ndarray, theta: np.ndarray, last: np.ndarray,
    M: np.ndarray, Rd: np.ndarray, pd: np.ndarray, pos_only: np.ndarray, ori_only: np.ndarray,
    wrow: np.ndarray, body: bool, P: np.ndarray, Tg: np.ndarray, r: np.ndarray, errs: np.ndarray,
) -> None:  # fmt: skip
    """Residual r (weighted) and per-goal errors errs[g] = pos [m], rot [rad], ‖ω‖, ‖v‖.

    A full-pose goal's residual is its space error twist [ω; v] = log6(T_d T⁻¹) (with ``body``:
    the body twist [Ad_{T⁻¹}] of it, Modern Robotics' IKinBody); a position-only goal's is
    p_d − p. An orientation-only goal (``ori_only``) reports no position error.
    """
    exp_prefix(S, k, prev, theta, P)
    frame_poses(P, last, M, Tg)
    tw = np.empty(6)
    row = 0
    for g in range(last.shape[0]):
        ex = pd[g, 0] - Tg[g, 0, 3]
        ey = pd[g, 1] - Tg[g, 1, 3]
        ez = pd[g, 2] - Tg[g, 2, 3]
        pe = math.sqrt(ex * ex + ey * ey + ez * ez)
        if pos_only[g]:
            r[row], r[row + 1], r[row + 2] = ex, ey, ez
            errs[g, 0], errs[g, 1], errs[g, 2], errs[g, 3] = pe, 0.0, 0.0, pe
            row += 3
            continue
        th = log6_error(Rd[g], pd[g], Tg[g], tw)
        if body:
            _to_body(Tg[g], tw)
        for m in range(6):
            r[row + m] = tw[m]
        nw = math.sqrt(tw[0] * tw[0] + tw[1] * tw[1] + tw[2] * tw[2])
        nv = math.sqrt(tw[3] * tw[3] + tw[4] * tw[4] + tw[5] * tw[5])
        if ori_only[g]:
            errs[g, 0], errs[g, 3] = 0.0, 0.0
        else:
            errs[g, 0], errs[g, 3] = pe, nv
        errs[g, 1], errs[g, 2] = th, nw
        row += 6
    for m in range(r.shape[0]):
        r[m] *= wrow[m]


def _to_body(T: np.ndarray, x: np.ndarray) -> None:
    """x ← [Ad_{T⁻¹}] x for a twist [ω; v]: ω' = Rᵀω, v' = Rᵀ(v − p × ω)."""
    wx, wy, wz = x[0], x[1], x[2]
    px, py, pz = T[0, 3], T[1, 3], T[2, 3]
    ux = x[3] - (py * wz - pz * wy)
    uy = x[4] - (pz * wx - px * wz)
    uz = x[5] - (px * wy - py * wx)
    for a in range(3):
        x[a] = T[0, a] * wx + T[1, a] * wy + T[2, a] * wz
        x[3 + a] = T[0, a] * ux + T[1, a] * uy + T[2, a] * uz


def jacobian(
    S: np.ndarray, P: np.ndarray, mask: np.ndarray, pos_only: np.ndarray, wrow: np.ndarray,
    body: bool, Tg: np.ndarray, cols: np.ndarray, J: np.ndarray,
) -> None:  # fmt: skip
    """The weighted stacked Jacobian J at the prefixes P, r(θ + s) ≈ r − J s."""
    n = S.shape[1]
    space_columns(S, P, cols)
    tw = np.empty(6)
    row = 0
    for g in range(Tg.shape[0]):
        if pos_only[g]:
            point_rows(cols, Tg[g, :3, 3], mask[g], J, row)
            row += 3
            continue
        for i in range(n):
            if body:
                for m in range(6):
                    tw[m] = cols[m, i]
                _to_body(Tg[g], tw)
                for m in range(6):
                    J[row + m, i] = mask[g, i] * tw[m]
            else:
                for m in range(6):
                    J[row + m, i] = mask[g, i] * cols[m, i]
        row += 6
    for m in range(J.shape[0]):
        for i in range(n):
            J[m, i] *= wrow[m]


def _all_finite(x):
    for v in x:
        if not math.isfinite(v):
            return False
    return True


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


def _reflect(A, betas, j, z):
    """z[j:] ← H_j z[j:], the j-th reflector stored in A[j:, j]."""
    dot = 0.0
    for i in range(j, A.shape[0]):
        dot += A[i, j] * z[i]
    f = betas[j] * dot
    for i in range(j, A.shape[0]):
        z[i] -= f * A[i, j]


def lstsq(J, r, rcond):
    """Minimum-norm least-squares x of J x ≈ r; all-zero columns of J get x = 0.

    Householder QR on the non-zero columns (of J, or of Jᵀ when there are fewer rows than
    columns): a few µs at these sizes, where ``np.linalg.lstsq`` spends ~10 µs on workspace
    queries and an SVD. Near rank deficiency (|R_jj| below _QR_RANK_RATIO of the largest
    column norm) a Jacobi SVD with the ``rcond`` cut-off takes over, as dgelsy's rank cut does
    in LAPACK.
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


def _finite_or_zero(d):
    """``d``, or no step if it overflowed (errors near float range): θ must stay finite."""
    if _all_finite(d):
        return d
    return np.zeros_like(d)


def _hold(lower: np.ndarray, upper: np.ndarray, blocked: np.ndarray) -> bool:
    """Block the joints held in place (a box of zero width: lower = upper); True if any."""
    held = False
    for i in range(lower.shape[0]):
        if lower[i] == upper[i]:
            blocked[i] = True
            held = True
    return held


def _blocked_lstsq(A: np.ndarray, b: np.ndarray, blocked: np.ndarray, rcond: float) -> np.ndarray:
    """The least-squares d of A d ≈ b without the blocked columns (d = 0 on them)."""
    Am = A.copy()
    for i in range(A.shape[1]):
        if blocked[i]:
            Am[:, i] = 0.0
    d = _finite_or_zero(lstsq(Am, b, rcond))
    for i in range(A.shape[1]):
        if blocked[i]:
            d[i] = 0.0
    return d


def active_step(
    theta: np.ndarray, A: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    clamp: bool, rcond: float,
) -> np.ndarray:  # fmt: skip
    """The least-squares step of A d ≈ b, re-solved without the joints it pushes past a limit
    they sit on (a small active set, a few rounds).

    Clamping alone lets Newton zig-zag: a joint pinned at its limit keeps taking its share of
    the step, which is then cut off. Dropping such joints lets the free joints make up for them.
    """
    n = theta.shape[0]
    blocked = np.zeros(n, dtype=np.bool_)
    if clamp and _hold(lower, upper, blocked):
        d = _blocked_lstsq(A, b, blocked, rcond)
    else:
        d = _finite_or_zero(lstsq(A, b, rcond))
    if not clamp:
        return d
    on_limit = False
    for i in range(n):
        if not blocked[i] and (theta[i] <= lower[i] or theta[i] >= upper[i]):
            on_limit = True
            break
    if not on_limit:
        return d
    for _ in range(ACTIVE_SET_ROUNDS):
        new = False
        for i in range(n):
            push = (theta[i] <= lower[i] and d[i] < 0.0) or (theta[i] >= upper[i] and d[i] > 0)
            if push and not blocked[i]:
                blocked[i] = True
                new = True
        if not new:
            break
        d = _blocked_lstsq(A, b, blocked, rcond)
    return d


def sparsity(mask: np.ndarray, pos_only: np.ndarray) -> tuple:
    """Where the stacked Jacobian can be non-zero, for :func:`gram` and :func:`_damped_solve`
    (NumPy, once per problem: the loop takes the result).

    Six compressed index lists (entries ``ptr[i]:ptr[i + 1]`` of ``idx``, ascending): the rows
    of each column, the columns of each row (a frame's rows are zero off its chain,
    :func:`jacobian` multiplies by ``mask``: on a humanoid the base columns fill 30 rows, a
    leg's only 6), and the *ancestors* of each joint: the joints before it that share a chain
    with it, where JᵀJ can be non-zero. On a tree these are its joints toward the root, and
    they share every chain through it: eliminating the joints leaves first creates no new
    non-zeros, so the Cholesky factor of JᵀJ keeps that pattern (a leg's joints never meet an
    arm's). Where that does not hold every earlier joint counts as an ancestor (dense).
    """
    on = np.asarray(mask) != 0.0
    n = on.shape[1]
    nz = on[np.repeat(np.arange(on.shape[0]), np.where(pos_only, 3, 6))]  # (m, n)

    def compressed(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ptr = np.concatenate([[0], np.cumsum(b.sum(axis=1))]).astype(np.int64)
        return ptr, np.ascontiguousarray(np.nonzero(b)[1], dtype=np.int64)

    cptr, crow = compressed(nz.T)
    rptr, rcol = compressed(nz)
    share = np.triu(on.T.astype(np.int64) @ on.astype(np.int64) > 0, 1)  # [c, j]: c < j
    # A tree when every joint's ancestors are its nearest ancestor's, plus that one: then,
    # by induction, the ancestors of every joint are ancestors of each other (no fill-in).
    tree = True
    for j in range(n):
        anc = np.flatnonzero(share[:, j])
        if anc.size and not np.array_equal(share[: anc[-1], j], share[: anc[-1], anc[-1]]):
            tree = False
    aptr, aidx = compressed((share if tree else np.triu(np.ones((n, n), dtype=bool), 1)).T)
    return cptr, crow, rptr, rcol, aptr, aidx


def gram_is_tall(m: int, n: int, pattern: tuple) -> bool:
    """Whether LM solves with JᵀJ (n × n, on the ancestor pattern) rather than J Jᵀ (m × m,
    dense): whichever needs fewer multiply-adds to build and factor (JᵀJ on the humanoid, 35
    joints and 30 rows: a third of the work; J Jᵀ on one long chain with a single frame)."""
    cptr, _, rptr, _, aptr, _ = pattern
    tall, wide = 0, m * m * m // 6
    for a in range(m):
        k = rptr[a + 1] - rptr[a]
        tall += k * (k + 1) // 2
    for i in range(n):
        k = cptr[i + 1] - cptr[i]
        wide += k * (k + 1) // 2
        k = aptr[i + 1] - aptr[i]
        tall += k * (k + 1) // 2
    return tall <= wide


def gram(J: np.ndarray, pattern: tuple, tall: bool, blocked: np.ndarray, G: np.ndarray) -> None:
    """The Gram matrix of J's unblocked columns into G: JᵀJ (n × n; the diagonal and, above
    it, each joint's column at its ancestors, see :func:`sparsity`) when ``tall``, else the
    upper triangle of J Jᵀ (m × m); the products over J's non-zero pattern only."""
    cptr, crow, rptr, rcol, aptr, aidx = pattern
    m, n = J.shape
    if tall:
        for j in range(n):
            G[j, j] = 0.0
            for p in range(aptr[j], aptr[j + 1]):
                G[aidx[p], j] = 0.0
        for i in range(m):
            for p in range(rptr[i], rptr[i + 1]):
                a = rcol[p]
                if blocked[a]:
                    continue
                v = J[i, a]
                for q in range(rptr[i], p + 1):
                    c = rcol[q]
                    if not blocked[c]:
                        G[c, a] += v * J[i, c]
    else:
        for c in range(m):
            for a in range(c, m):
                G[c, a] = 0.0
        for i in range(n):
            if blocked[i]:
                continue
            for p in range(cptr[i], cptr[i + 1]):
                a = crow[p]
                v = J[a, i]
                for q in range(cptr[i], p + 1):
                    c = crow[q]
                    G[c, a] += v * J[c, i]


def _jt_dot(J, v, cptr, crow, blocked, out):
    """out = Jᵀ v over J's column pattern (column c's rows crow[cptr[c]:cptr[c + 1]]); 0 on
    blocked columns."""
    for c in range(J.shape[1]):
        acc = 0.0
        if not blocked[c]:
            for p in range(cptr[c], cptr[c + 1]):
                acc += J[crow[p], c] * v[crow[p]]
        out[c] = acc


def _damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d):
    """d = (JᵀJ + μI)⁻¹ Jᵀ r on the unblocked columns of J (d_i = 0 on blocked ones), by
    Cholesky of a Gram matrix (see :func:`gram_is_tall`): JᵀJ + μI = U Uᵀ, eliminated leaves
    first on the ancestor pattern of :func:`sparsity`, or d = Jᵀ (J Jᵀ + μI)⁻¹ r (the same
    d) with J Jᵀ + μI = UᵀU. Returns False if the factorisation fails (μ too small for the
    rounding of the Gram matrix); then d is not set.

    ``G0`` is :func:`gram` of J with no column blocked, built once per Jacobian (rejected LM
    trials change only μ); ``G``, ``y`` are work arrays of its size. A fraction of the work of
    the QR of [J; √μ I] (65 × 35 on a humanoid): the damping μ > 0 keeps the Gram matrix
    positive definite, and LM needs no more accuracy than that.
    """
    cptr, crow, _, _, aptr, aidx = pattern
    m, n = J.shape
    if tall:
        # JᵀJ of the free columns: G0 without the blocked rows and columns.
        for j in range(n):
            G[j, j] = 0.0 if blocked[j] else G0[j, j] + mu
            for p in range(aptr[j], aptr[j + 1]):
                c = aidx[p]
                G[c, j] = 0.0 if blocked[j] or blocked[c] else G0[c, j]
            if blocked[j]:
                G[j, j] = mu
        _jt_dot(J, r, cptr, crow, blocked, y)
        # U Uᵀ, right-looking from the last joint: column j of U updates its ancestors'.
        for j in range(n - 1, -1, -1):
            if not G[j, j] > 0.0:
                return False
            ujj = math.sqrt(G[j, j])
            G[j, j] = ujj
            for p in range(aptr[j], aptr[j + 1]):
                G[aidx[p], j] /= ujj
            for p in range(aptr[j], aptr[j + 1]):
                c = aidx[p]
                f = G[c, j]
                for q in range(aptr[j], p + 1):
                    e = aidx[q]
                    G[e, c] -= G[e, j] * f
        for j in range(n - 1, -1, -1):  # U w = y
            y[j] /= G[j, j]
            for p in range(aptr[j], aptr[j + 1]):
                y[aidx[p]] -= G[aidx[p], j] * y[j]
        for j in range(n):  # Uᵀ x = w
            acc = y[j]
            for p in range(aptr[j], aptr[j + 1]):
                acc -= G[aidx[p], j] * y[aidx[p]]
            y[j] = acc / G[j, j]
        if not _all_finite(y):
            return False
        for a in range(n):
            d[a] = 0.0 if blocked[a] else y[a]
        return True
    any_blocked = False
    for i in range(n):
        if blocked[i]:
            any_blocked = True
            break
    if any_blocked:
        gram(J, pattern, False, blocked, G)
    else:
        for c in range(m):
            for a in range(c, m):
                G[c, a] = G0[c, a]
    for a in range(m):
        y[a] = r[a]
        G[a, a] += mu
    # In place: G's upper triangle becomes U with UᵀU = G; then y ← G⁻¹ y. Right-looking:
    # row j of U updates the rows below it entry by entry, independent operations along
    # contiguous rows (the dot products of the left-looking form wait on each addition).
    for j in range(m):
        if not G[j, j] > 0.0:
            return False
        ujj = math.sqrt(G[j, j])
        G[j, j] = ujj
        for a in range(j + 1, m):
            G[j, a] /= ujj
        for a in range(j + 1, m):
            f = G[j, a]
            for c in range(a, m):
                G[a, c] -= f * G[j, c]
        y[j] /= ujj  # Uᵀ z = y, by columns as well
        for a in range(j + 1, m):
            y[a] -= G[j, a] * y[j]
    for a in range(m - 1, -1, -1):  # U x = z
        acc = y[a]
        for i in range(a + 1, m):
            acc -= G[a, i] * y[i]
        y[a] = acc / G[a, a]
    if not _all_finite(y):
        return False
    _jt_dot(J, y, cptr, crow, blocked, d)
    return _all_finite(d)


def lm_active_step(
    theta: np.ndarray, J: np.ndarray, r: np.ndarray, mu: float, lower: np.ndarray,
    upper: np.ndarray, clamp: bool, A: np.ndarray, b: np.ndarray, rcond: float,
    G0: np.ndarray, pattern: tuple, tall: bool,
) -> np.ndarray:  # fmt: skip
    """LM's step (JᵀJ + μI)⁻¹ Jᵀ r with :func:`active_step`'s small active set at the limits,
    by :func:`_damped_solve` (``G0``: :func:`gram` of J on ``pattern``, :func:`sparsity`);
    the QR of [J; √μ I] (into ``A``, ``b``) where that fails."""
    n = theta.shape[0]
    k = G0.shape[0]
    blocked = np.zeros(n, dtype=np.bool_)
    if clamp:
        _hold(lower, upper, blocked)
    d = np.empty(n)
    G, y = np.empty((k, k)), np.empty(k)
    if not (_all_finite(r) and _all_finite(J.ravel())):
        ok = False  # the pattern would skip the NaNs of inf × 0: leave overflow to the QR
    else:
        ok = _damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d)
    if not ok:
        _lm_system(J, r, mu, A, b)
        return active_step(theta, A, b, lower, upper, clamp, rcond)
    if not clamp:
        return d
    for _ in range(ACTIVE_SET_ROUNDS):
        new = False
        for i in range(n):
            push = (theta[i] <= lower[i] and d[i] < 0.0) or (theta[i] >= upper[i] and d[i] > 0)
            if push and not blocked[i]:
                blocked[i] = True
                new = True
        if not new:
            break
        if not _damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d):
            _lm_system(J, r, mu, A, b)
            return active_step(theta, A, b, lower, upper, clamp, rcond)
    return d


def _project(
    theta: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray, clamp: bool,
    wrap_idx: np.ndarray, wrap_ref: np.ndarray, cand: np.ndarray, taken: np.ndarray,
) -> bool:  # fmt: skip
    """cand = θ + d clamped into the box, unlimited hinges wrapped into (−π, π]; ``taken`` the
    step before wrapping. Returns whether any joint moved."""
    moved = False
    for i in range(theta.shape[0]):
        c = theta[i] + d[i]
        if clamp:
            c = min(max(c, lower[i]), upper[i])
        taken[i] = c - theta[i]
        if taken[i] != 0.0:
            moved = True
        cand[i] = c
    for w in range(wrap_idx.shape[0]):
        i = wrap_idx[w]
        qv = cand[i] + wrap_ref[w]
        cand[i] = math.pi - np.mod(math.pi - qv, 2.0 * math.pi) - wrap_ref[w]
    return moved


def _converged(errs: np.ndarray, tol_pos: float, tol_rot: float, twist: bool) -> bool:
    for g in range(errs.shape[0]):
        if twist:
            ok = errs[g, 3] <= tol_pos and errs[g, 2] <= tol_rot
        else:
            ok = errs[g, 0] <= tol_pos and errs[g, 1] <= tol_rot
        if not ok:
            return False
    return True


def _lm_system(J: np.ndarray, r: np.ndarray, mu: float, A: np.ndarray, b: np.ndarray) -> None:
    """[J; √μ I] d ≈ [r; 0]: its least-squares solution solves (JᵀJ + μI) d = Jᵀr."""
    m, n = J.shape
    s = math.sqrt(mu)
    A[:, :] = 0.0
    b[:] = 0.0
    for i in range(m):
        b[i] = r[i]
        for c in range(n):
            A[i, c] = J[i, c]
    for c in range(n):
        A[m + c, c] = s


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


def loop(
    method: int, S: np.ndarray, k: np.ndarray, prev: np.ndarray, last: np.ndarray,
    M: np.ndarray, Rd: np.ndarray, pd: np.ndarray, mask: np.ndarray, pos_only: np.ndarray,
    ori_only: np.ndarray, wrow: np.ndarray, body: bool, lower: np.ndarray, upper: np.ndarray,
    clamp: bool, wrap_idx: np.ndarray, wrap_ref: np.ndarray, theta0: np.ndarray,
    step_size: float, max_iter: int, tol_pos: float, tol_rot: float, twist: bool, rcond: float,
    mu0: float, stall_ring: np.ndarray, stall_drop: float, hist: np.ndarray, cptr: np.ndarray,
    crow: np.ndarray, rptr: np.ndarray, rcol: np.ndarray, aptr: np.ndarray, aidx: np.ndarray,
    tall: bool,
) -> tuple[np.ndarray, int, int, np.ndarray, np.ndarray, int]:  # fmt: skip
    """Iterate one POE method from θ0 (inside the box) until a stop; see the module docstring.

    Returns θ, iterations, status, the weighted residual and per-goal errors at θ, and how many
    rows of ``hist`` (iterates, θ0 first; zero rows: none kept) were filled. ``stall_ring`` of
    length w + 1 stops the loop once the cost fell by less than ``stall_drop`` over w
    iterations (length 1: never). Every iteration counts, rejected LM trials included.
    ``cptr`` … ``aidx`` are :func:`sparsity` of ``mask``, ``tall`` :func:`gram_is_tall` of it
    (LM's Gram matrix), computed once per problem (arrays, not a tuple: an ahead-of-time build
    takes arrays and scalars).
    """
    n, g, m = theta0.shape[0], last.shape[0], wrow.shape[0]
    pattern = (cptr, crow, rptr, rcol, aptr, aidx)
    P, P2 = np.empty((n, 4, 4)), np.empty((n, 4, 4))
    Tg, Tg2 = np.empty((g, 4, 4)), np.empty((g, 4, 4))
    r, r2 = np.empty(m), np.empty(m)
    errs, errs2 = np.empty((g, 4)), np.empty((g, 4))
    cols = np.empty((6, n))
    J = np.empty((m, n))
    B = np.empty((m, n))  # Broyden's Jacobian estimate
    A, b = np.empty((m + n, n)), np.empty(m + n)  # LM's augmented system
    G0 = np.empty((n, n)) if tall else np.empty((m, m))  # LM: J's Gram matrix, per Jacobian
    none_blocked = np.zeros(n, dtype=np.bool_)
    cand, taken, lin = np.empty(n), np.empty(n), np.empty(m)
    theta = theta0.copy()
    evaluate(S, k, prev, theta, last, M, Rd, pd, pos_only, ori_only, wrow, body, P, Tg, r, errs)
    cost = _dot(r, r)
    stall_update(stall_ring, 0, cost, stall_drop)
    nc = 1  # costs recorded (a Broyden retry with the true Jacobian records none)
    nh = 0
    if hist.shape[0] > 0:
        hist[0, :] = theta
        nh = 1
    mu, nu, scale = 0.0, 2.0, 1e-12
    fresh = True  # J (LM) or B (Broyden) is the true Jacobian at θ
    if method != NEWTON:
        jacobian(S, P, mask, pos_only, wrow, body, Tg, cols, J)
        if method == LM:
            gram(J, pattern, tall, none_blocked, G0)
        B[:, :] = J
        for c in range(n):
            scale = max(scale, _dot(J[:, c], J[:, c]))
        mu = mu0 * scale
    it = 0
    status = ITERATION_LIMIT
    while True:
        if _converged(errs, tol_pos, tol_rot, twist):
            status = CONVERGED
            break
        if it >= max_iter:
            break
        if not math.isfinite(cost) and not _all_finite(r):
            status = NOT_FINITE
            break
        it += 1
        if method == NEWTON:
            jacobian(S, P, mask, pos_only, wrow, body, Tg, cols, J)
            d = active_step(theta, J, r, lower, upper, clamp, rcond)
            if step_size != 1.0:
                d *= step_size
        elif method == LM:
            if not fresh:
                jacobian(S, P, mask, pos_only, wrow, body, Tg, cols, J)
                gram(J, pattern, tall, none_blocked, G0)
                fresh = True
            d = lm_active_step(theta, J, r, mu, lower, upper, clamp, A, b, rcond, G0, pattern, tall)
        else:
            d = active_step(theta, B, r, lower, upper, clamp, rcond)
        if not _project(theta, d, lower, upper, clamp, wrap_idx, wrap_ref, cand, taken):
            if method == BROYDEN and not fresh:  # the estimate may be what is stuck
                jacobian(S, P, mask, pos_only, wrow, body, Tg, cols, B)
                fresh = True
                continue
            status = NO_PROGRESS
            break
        evaluate(
            S, k, prev, cand, last, M, Rd, pd, pos_only, ori_only, wrow, body, P2, Tg2, r2, errs2
        )
        new_cost = _dot(r2, r2)
        accept = True
        if method == LM:
            # gain ratio ρ = actual / predicted decrease of the cost (Nielsen's μ update)
            for i in range(m):
                lin[i] = r[i] - _dot(J[i], taken)
            predicted = cost - _dot(lin, lin)
            rho = (cost - new_cost) / predicted if predicted > 0 else -1.0
            if rho > 0:
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                fresh = False
            else:
                accept = False
                mu *= nu
                nu *= 2.0
                if mu > MU_MAX_RATIO * scale:
                    status = SATURATED
                    break
        elif method == BROYDEN:
            if new_cost >= cost:  # restart from the true Jacobian at the new point
                jacobian(S, P2, mask, pos_only, wrow, body, Tg2, cols, B)
                fresh = True
            else:  # B ← B + (y − B s) sᵀ / (sᵀ s), y = r − r_new ≈ B s
                ss = _dot(taken, taken)
                for i in range(m):
                    f = (r[i] - r2[i] - _dot(B[i], taken)) / ss
                    for c in range(n):
                        B[i, c] += f * taken[c]
                fresh = False
        if accept:
            theta, cand = cand, theta
            P, P2 = P2, P
            Tg, Tg2 = Tg2, Tg
            r, r2 = r2, r
            errs, errs2 = errs2, errs
            cost = new_cost
        if nh < hist.shape[0]:
            hist[nh, :] = theta
            nh += 1
        stalled = stall_update(stall_ring, nc, cost, stall_drop)
        nc += 1
        if stalled:
            status = STALLED
            break
    return theta, it, status, r, errs, nh


#: Every function :func:`loop` calls, for Numba to compile with it (see newton_jit).
JITABLE = (
    evaluate, _to_body, jacobian, _all_finite, _householder, _reflect, lstsq, _jacobi_lstsq,
    _finite_or_zero, _hold, _blocked_lstsq, active_step, gram, _jt_dot, _damped_solve,
    lm_active_step, _project, _converged, _lm_system, _dot, stall_update,
)  # fmt: skip
