"""The least-squares step of the POE loop (:mod:`treeik.solvers._newton_kernels`), compiled
with it: Householder QR, a one-sided Jacobi SVD for the rank-deficient case, and the small
active set at joint limits.

Plain functions that Numba can compile (this module imports no Numba; see
:mod:`treeik.solvers.newton_jit`). Written as loops over matrix entries: at these sizes
(tens of rows and columns) NumPy/LAPACK spend their time in call overhead and workspace queries.
:func:`all_finite` and :func:`block_held` are the helpers the loop's other kernel modules share
(public: they import them from here).
"""

import math

import numpy as np

#: Re-solves per step without the joints it pushes past a limit they sit on.
ACTIVE_SET_ROUNDS = 3

# Unpivoted QR is trusted while every |R_jj| exceeds this share of the largest column norm
# (condition ≲ 1e5, forward error ≲ 1e-11); below, the SVD route decides the rank.
_QR_RANK_RATIO = 1e-5
# One-sided Jacobi: columns count as orthogonal once |cos| between them is below this; a
# sweep limit that is never reached on these sizes (convergence is quadratic).
_JACOBI_TOL = 1e-15
_JACOBI_SWEEPS = 60


def all_finite(x):
    """True if every entry of the 1-D ``x`` is finite (the loop's, LM's and this module's
    test; a loop, not ``np.isfinite(x).all()``, which allocates)."""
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
    if not (all_finite(r) and all_finite(J.ravel())):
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
    if all_finite(d):
        return d
    return np.zeros_like(d)


def block_held(lower: np.ndarray, upper: np.ndarray, blocked: np.ndarray) -> bool:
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


def block_pushed(
    theta: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray, blocked: np.ndarray
) -> bool:
    """Block the joints that step ``d`` pushes further past a limit they sit on; True if it
    blocked any new one (the active set's one rule, for both steps: this and LM's)."""
    new = False
    for i in range(theta.shape[0]):
        push = (theta[i] <= lower[i] and d[i] < 0.0) or (theta[i] >= upper[i] and d[i] > 0)
        if push and not blocked[i]:
            blocked[i] = True
            new = True
    return new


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
    if clamp and block_held(lower, upper, blocked):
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
        if not block_pushed(theta, d, lower, upper, blocked):
            break
        d = _blocked_lstsq(A, b, blocked, rcond)
    return d


#: The functions of this module the loop calls, for Numba to compile with it.
JITABLE = (
    all_finite, _householder, _reflect, lstsq, _jacobi_lstsq, _finite_or_zero, block_held,
    _blocked_lstsq, block_pushed, active_step,
)  # fmt: skip
