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

Here: the stacked residual and Jacobian, the projection into the box and the loop itself; the
least-squares step and the active set are :mod:`treeik.solvers._newton_kernels_lstsq`, LM's
damped step on J's sparsity pattern :mod:`treeik.solvers._newton_kernels_lm`.
"""

import math

import numpy as np

from treeik.poe.kernels import exp_prefix, frame_poses, log6_error, point_rows, space_columns
from treeik.solvers import _newton_kernels_lm, _newton_kernels_lstsq
from treeik.solvers._newton_kernels_lm import (  # noqa: F401 - the solver's and tests' names
    damped_solve,
    gram,
    gram_is_tall,
    lm_active_step,
    sparsity,
)
from treeik.solvers._newton_kernels_lstsq import (  # noqa: F401 - lstsq: tests call it here
    ACTIVE_SET_ROUNDS,
    active_step,
    all_finite,
    lstsq,
)
from treeik.solvers.policy import stall_update

# Methods of :func:`loop`.
NEWTON, LM, BROYDEN = 0, 1, 2
# Status codes of :func:`loop`.
CONVERGED, ITERATION_LIMIT, NO_PROGRESS, STALLED, NOT_FINITE, SATURATED = 0, 1, 2, 3, 4, 5

#: LM gives up once μ exceeds this times its scale (max diag JᵀJ at the start).
MU_MAX_RATIO = 1e12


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
        if not math.isfinite(cost) and not all_finite(r):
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
    evaluate, _to_body, jacobian, _project, _converged, _dot, stall_update,
    *_newton_kernels_lstsq.JITABLE, *_newton_kernels_lm.JITABLE,
)  # fmt: skip
