"""Levenberg–Marquardt's damped step of the POE loop (:mod:`treeik.solvers._newton_kernels`),
compiled with it: (JᵀJ + μI)⁻¹ Jᵀ r by a Cholesky factorisation of the Gram matrix built on the
stacked Jacobian's non-zero pattern, with the loop's small active set at joint limits.

Plain functions that Numba can compile (this module imports no Numba; see
:mod:`treeik.solvers.newton_jit`); :func:`sparsity` is NumPy, run once per problem.
"""

import math

import numpy as np

from treeik.solvers._newton_kernels_lstsq import (
    ACTIVE_SET_ROUNDS,
    active_step,
    all_finite,
    block_held,
    block_pushed,
)


def sparsity(mask: np.ndarray, pos_only: np.ndarray) -> tuple:
    """Where the stacked Jacobian can be non-zero, for :func:`gram` and :func:`damped_solve`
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


def damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d):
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
        if not all_finite(y):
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
    if not all_finite(y):
        return False
    _jt_dot(J, y, cptr, crow, blocked, d)
    return all_finite(d)


def lm_active_step(
    theta: np.ndarray, J: np.ndarray, r: np.ndarray, mu: float, lower: np.ndarray,
    upper: np.ndarray, clamp: bool, A: np.ndarray, b: np.ndarray, rcond: float,
    G0: np.ndarray, pattern: tuple, tall: bool,
) -> np.ndarray:  # fmt: skip
    """LM's step (JᵀJ + μI)⁻¹ Jᵀ r with :func:`active_step`'s small active set at the limits,
    by :func:`damped_solve` (``G0``: :func:`gram` of J on ``pattern``, :func:`sparsity`);
    the QR of [J; √μ I] (into ``A``, ``b``) where that fails."""
    n = theta.shape[0]
    k = G0.shape[0]
    blocked = np.zeros(n, dtype=np.bool_)
    if clamp:
        block_held(lower, upper, blocked)
    d = np.empty(n)
    G, y = np.empty((k, k)), np.empty(k)
    if not (all_finite(r) and all_finite(J.ravel())):
        ok = False  # the pattern would skip the NaNs of inf × 0: leave overflow to the QR
    else:
        ok = damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d)
    if not ok:
        _lm_system(J, r, mu, A, b)
        return active_step(theta, A, b, lower, upper, clamp, rcond)
    if not clamp:
        return d
    for _ in range(ACTIVE_SET_ROUNDS):
        if not block_pushed(theta, d, lower, upper, blocked):
            break
        if not damped_solve(J, r, mu, blocked, G0, pattern, tall, G, y, d):
            _lm_system(J, r, mu, A, b)
            return active_step(theta, A, b, lower, upper, clamp, rcond)
    return d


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


#: The functions of this module the loop calls, for Numba to compile with it.
JITABLE = (gram, _jt_dot, damped_solve, lm_active_step, _lm_system)
