"""The QP's hot terms as plain loops: one source, run by Python or compiled by Numba.

:func:`frame_objective` (the frames term, :mod:`treeik.solvers.terms.frames`) adds mink's
objective (H, c) of one tick and :func:`joint_boxes` (``.boxes``) its box bounds (the segment
directions': :mod:`treeik.solvers._qp_kernels_directions`), from MjData after
``mj_kinematics`` + ``mj_comPos``: for every frame task mink's ``FrameTask`` error
e = log(T_frame⁻¹ T_target) ([v; ω], body frame) and Jacobian
−J_log(T_target⁻¹ T_frame) · Ad(R_frameᵀ) · J_world, the frame's world-aligned Jacobian built
from ``cdof`` as ``mj_jac`` builds it; the posture and CoM terms; and the intersection of the
configuration and velocity limits. The SE(3)
functions follow Solà, Deray and Atchuthan, "A micro Lie theory for state estimation in
robotics" (2018): the log (eq. 173), the SO(3) left Jacobian inverse (eq. 146) and the Q
block of the SE(3) Jacobian (eq. 180), with mink's small-angle branches (threshold 1e-10),
so Δq equals stock mink's to rounding.

Everything here is Numba-compilable (no Python objects, no BLAS) and also plain Python, which
runs it until a process has spent :data:`treeik.solvers.jit.PYTHON_BUDGET_S` in it (see
:mod:`treeik.solvers.qp_jit`).
"""

from __future__ import annotations

import math

import numpy as np

#: mink's small-angle threshold (``mink.lie.utils.get_epsilon`` for float64).
EPS = 1e-10
#: daqp's "no bound".
INF = 1e30

SITE, BODY, GEOM = 0, 1, 2


def mat2quat(R: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a row-major 3×3 rotation (9 entries), Shepperd's way,
    written into ``q`` (returned)."""
    tr = R[0] + R[4] + R[8]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q[0] = 0.25 * s
        q[1] = (R[7] - R[5]) / s
        q[2] = (R[2] - R[6]) / s
        q[3] = (R[3] - R[1]) / s
    elif R[0] > R[4] and R[0] > R[8]:
        s = math.sqrt(1.0 + R[0] - R[4] - R[8]) * 2.0
        q[0] = (R[7] - R[5]) / s
        q[1] = 0.25 * s
        q[2] = (R[1] + R[3]) / s
        q[3] = (R[2] + R[6]) / s
    elif R[4] > R[8]:
        s = math.sqrt(1.0 + R[4] - R[0] - R[8]) * 2.0
        q[0] = (R[2] - R[6]) / s
        q[1] = (R[1] + R[3]) / s
        q[2] = 0.25 * s
        q[3] = (R[5] + R[7]) / s
    else:
        s = math.sqrt(1.0 + R[8] - R[0] - R[4]) * 2.0
        q[0] = (R[3] - R[1]) / s
        q[1] = (R[2] + R[6]) / s
        q[2] = (R[5] + R[7]) / s
        q[3] = 0.25 * s
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n > 0.0:
        for i in range(4):
            q[i] /= n
    return q


def quat_mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b into ``out`` (returned; not a or b)."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    return out


def quat_rotate(q: np.ndarray, v: np.ndarray, out: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q: v + w t + u × t with t = 2 u × v, into ``out``
    (returned; not v)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out[0] = v[0] + w * tx + (y * tz - z * ty)
    out[1] = v[1] + w * ty + (z * tx - x * tz)
    out[2] = v[2] + w * tz + (x * ty - y * tx)
    return out


def inverse_multiply(a: np.ndarray, b: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """a⁻¹ · b of two poses (w, x, y, z, px, py, pz) into ``out`` (7,); ``tmp`` (≥ 13,) is
    scratch."""
    inv, neg_t, inv_t, rotated = tmp[:4], tmp[4:7], tmp[7:10], tmp[10:13]
    inv[0], inv[1], inv[2], inv[3] = a[0], -a[1], -a[2], -a[3]
    for i in range(3):
        neg_t[i] = -a[4 + i]
    quat_rotate(inv, neg_t, inv_t)
    quat_mul(inv, b, out[:4])
    quat_rotate(inv, b[4:], rotated)
    for i in range(3):
        out[4 + i] = rotated[i] + inv_t[i]
    return out


def skew(v: np.ndarray, S: np.ndarray) -> np.ndarray:
    """[v]×, written into the 3×3 ``S`` (returned). The helpers below write into buffers the
    caller allocates once: a tick's five frames made ~25 small arrays each (~0.25 µs)."""
    S[0, 0], S[0, 1], S[0, 2] = 0.0, -v[2], v[1]
    S[1, 0], S[1, 1], S[1, 2] = v[2], 0.0, -v[0]
    S[2, 0], S[2, 1], S[2, 2] = -v[1], v[0], 0.0
    return S


def mat3(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """A · B of 3×3 matrices, written into ``C`` (returned; not A or B)."""
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]
    return C


def se3_log(T: np.ndarray, ws: np.ndarray, out: np.ndarray) -> np.ndarray:
    """log of a pose (w, x, y, z, p) as a twist [v; ω] into ``out`` (6,) (eq. 173 with V⁻¹ in
    closed form); ``ws`` (≥ 2, 3, 3) is scratch."""
    w, x, y, z = T[0], T[1], T[2], T[3]
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    norm = math.sqrt(x * x + y * y + z * z)
    omega = out[3:]
    omega[0], omega[1], omega[2] = 0.0, 0.0, 0.0
    if norm >= EPS:
        angle = 2.0 * math.atan2(norm, w)
        omega[0], omega[1], omega[2] = angle * x / norm, angle * y / norm, angle * z / norm
    t2 = omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]
    theta = math.sqrt(t2)
    S = skew(omega, ws[0])
    S2 = mat3(S, S, ws[1])
    if t2 < EPS:
        coeff = 1.0 / 12.0
    else:
        half = 0.5 * theta
        coeff = (1.0 - 0.5 * theta * math.cos(half) / math.sin(half)) / t2
    for i in range(3):
        acc = T[4 + i]
        for j in range(3):
            acc += (-0.5 * S[i, j] + coeff * S2[i, j]) * T[4 + j]
        out[i] = acc
    return out


def so3_ljacinv(w: np.ndarray, S: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Left Jacobian inverse of SO(3) at ω into the 3×3 ``out`` (eq. 146); ``S`` scratch."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(t2)
    if theta < EPS:
        beta = (1.0 / 12.0) * (1.0 + t2 / 60.0 * (1.0 + t2 / 42.0 * (1.0 + t2 / 40.0)))
    else:
        beta = (1.0 / t2) * (1.0 - theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta))))
    skew(w, S)
    for i in range(3):
        for j in range(3):
            out[i, j] = beta * (w[i] * w[j] - (t2 if i == j else 0.0)) - 0.5 * S[i, j]
        out[i, i] += 1.0
    return out


def se3_q(c: np.ndarray, ws: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The Q block of the SE(3) left Jacobian at the twist c = [v; ω] (eq. 180) into the 3×3
    ``Q``; ``ws`` (≥ 7, 3, 3) is scratch."""
    w = c[3:]
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    theta = math.sqrt(t2)
    if t2 < EPS:
        B = 1.0 / 6.0 + t2 / 120.0
        C = -1.0 / 24.0 + t2 / 720.0
        D = -1.0 / 60.0
    else:
        t4 = t2 * t2
        st, ct = math.sin(theta), math.cos(theta)
        B = (theta - st) / (t2 * theta)
        C = (1.0 - 0.5 * t2 - ct) / t4
        D = (2.0 * theta - 3.0 * st + theta * ct) / (2.0 * t4 * theta)
    V, W = skew(c[:3], ws[0]), skew(w, ws[1])
    VW = mat3(V, W, ws[2])
    WVW = mat3(VW.T, W, ws[3])  # (V W)ᵀ = W V for skew matrices
    VWW = mat3(VW, W, ws[4])
    WVWW = mat3(WVW, W, ws[5])
    WWVW = mat3(W, WVW, ws[6])
    for i in range(3):
        for j in range(3):
            Q[i, j] = (
                0.5 * V[i, j]
                + B * (VW[j, i] + VW[i, j] + WVW[i, j])
                - C * (VWW[i, j] - VWW[j, i] - 3.0 * WVW[i, j])
                + D * (WVWW[i, j] + WWVW[i, j])
            )
    return Q


#: Scratch 3×3 matrices :func:`se3_ljacinv` needs (its callers allocate them once).
LJACINV_SCRATCH = 11


def se3_ljacinv(neg: np.ndarray, ws: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Left Jacobian inverse of SE(3) at the twist ``neg`` = [v; ω] into the 6×6 ``out``: the
    right Jacobian inverse of the log at T is J_r⁻¹(log T) = J_l⁻¹(−log T) (eq. 179-180);
    ``ws`` (:data:`LJACINV_SCRATCH`, 3, 3) is scratch."""
    out[:, :] = 0.0
    if neg[3] * neg[3] + neg[4] * neg[4] + neg[5] * neg[5] < EPS:
        for i in range(6):
            out[i, i] = 1.0
        return out
    lji = so3_ljacinv(neg[3:], ws[7], ws[8])
    upper = mat3(lji, mat3(se3_q(neg, ws, ws[9]), lji, ws[10]), ws[7])
    for i in range(3):
        for j in range(3):
            out[i, j] = lji[i, j]
            out[3 + i, 3 + j] = lji[i, j]
            out[i, 3 + j] = -upper[i, j]
    return out


def frame_jacobian(
    point: np.ndarray,
    body: int,
    nv: int,
    cdof: np.ndarray,
    subtree_com: np.ndarray,
    body_rootid: np.ndarray,
    body_dofnum: np.ndarray,
    body_dofadr: np.ndarray,
    body_parentid: np.ndarray,
    dof_parentid: np.ndarray,
    jac: np.ndarray,
    chain: np.ndarray,
) -> int:
    """World-aligned Jacobian [v; ω] (6×nv) of ``point`` on ``body``, as ``mj_jac``: each DoF
    up the chain contributes its motion ``cdof`` = [ω; v at the subtree CoM] moved to the point.

    Only the chain's columns are written (the others are zero); their DoF indices go to
    ``chain``, and their count is returned.
    """
    count = 0
    r = body_rootid[body]
    off0 = point[0] - subtree_com[r, 0]
    off1 = point[1] - subtree_com[r, 1]
    off2 = point[2] - subtree_com[r, 2]
    while body > 0 and body_dofnum[body] == 0:
        body = body_parentid[body]
    if body == 0:
        return count
    i = body_dofadr[body] + body_dofnum[body] - 1
    while i >= 0:
        chain[count] = i
        count += 1
        wx, wy, wz = cdof[i, 0], cdof[i, 1], cdof[i, 2]
        jac[0, i] = cdof[i, 3] + wy * off2 - wz * off1
        jac[1, i] = cdof[i, 4] + wz * off0 - wx * off2
        jac[2, i] = cdof[i, 5] + wx * off1 - wy * off0
        jac[3, i], jac[4, i], jac[5, i] = wx, wy, wz
        i = dof_parentid[i]
    return count


def frame_objective(
    # frames: kind (SITE/BODY/GEOM), id, body, target (n, 7) and weights (n, 6)
    kinds: np.ndarray,
    ids: np.ndarray,
    bodies: np.ndarray,
    targets: np.ndarray,
    position_only: np.ndarray,
    cost: np.ndarray,
    gain: float,
    lm_damping: float,
    # MjData arrays after mj_kinematics + mj_comPos
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    geom_xpos: np.ndarray,
    geom_xmat: np.ndarray,
    cdof: np.ndarray,
    subtree_com: np.ndarray,
    # model topology
    body_rootid: np.ndarray,
    body_dofnum: np.ndarray,
    body_dofadr: np.ndarray,
    body_parentid: np.ndarray,
    dof_parentid: np.ndarray,
    # CoM task: has_com, its cost, target [m] and Jacobian (3, nv) from mj_jacSubtreeCom
    has_com: bool,
    com_cost: float,
    com_target: np.ndarray,
    com_jac: np.ndarray,
    # posture: weight² per DoF (0 on free DoFs), error q ⊖ q_posture, gain (0: off)
    post_w2: np.ndarray,
    post_err: np.ndarray,
    post_gain: float,
    damping: float,
    # outputs
    W: np.ndarray,
    neg_we: np.ndarray,
    H: np.ndarray,
    c: np.ndarray,
    err_out: np.ndarray,
) -> float:
    """Add the frame, CoM and posture tasks and the damping to H and c; returns the frame
    and CoM tasks' Levenberg–Marquardt μ (the frames term of the QP, one compiled pass).

    Rows of W are the weighted task Jacobians and neg_we minus the weighted errors (the
    frames', then the CoM's): H += WᵀW + diag(damping + posture weight²), c += WᵀΔ + posture.
    ``err_out`` (n, 6) receives each frame's error e.
    """
    nv = c.shape[0]
    n = kinds.shape[0]
    jac = np.empty((6, nv))
    chain = np.empty(nv, dtype=np.int64)
    frame = np.empty(7)
    R = np.empty((3, 3))
    local = np.empty(6)
    ws = np.empty((LJACINV_SCRATCH, 3, 3))
    tmp = np.empty(13)
    rel = np.empty(7)
    target = np.empty(7)
    e = np.empty(6)
    jlog = np.empty((6, 6))
    on = np.empty(6, dtype=np.int64)  # a frame's rows of a non-zero weight
    mu = 0.0
    for f in range(n):
        k, i = kinds[f], ids[f]
        if k == SITE:
            pos, mat = site_xpos[i], site_xmat[i]
        elif k == BODY:
            pos, mat = xpos[i], xmat[i]
        else:
            pos, mat = geom_xpos[i], geom_xmat[i]
        mat2quat(mat, frame[:4])
        frame[4:] = pos
        target[:] = targets[f]
        if position_only[f]:
            target[:4] = frame[:4]  # the error is then a pure translation
        se3_log(inverse_multiply(frame, target, rel, tmp), ws, e)
        # mink's jlog(T_target⁻¹ T_frame) = J_l⁻¹(−log(T_target⁻¹ T_frame)) = J_l⁻¹(e): the
        # log of the inverse pose is −e, so e itself (not a second product and log; the same
        # Δq to ~1e-16, 5 frames: ~1.5 µs a tick).
        se3_ljacinv(e, ws, jlog)
        m = frame_jacobian(
            pos,
            bodies[f],
            nv,
            cdof,
            subtree_com,
            body_rootid,
            body_dofnum,
            body_dofadr,
            body_parentid,
            dof_parentid,
            jac,
            chain,
        )
        for a in range(3):
            for b in range(3):
                R[a, b] = mat[3 * a + b]
        r0 = 6 * f
        for a in range(6):
            err_out[f, a] = e[a]
            neg_we[r0 + a] = gain * cost[f, a] * e[a]
            mu += neg_we[r0 + a] * neg_we[r0 + a]
        W[r0 : r0 + 6, :] = 0.0
        # The rows of a weight of 0 (a position-only target's orientation: most of a
        # humanoid's frames) stay 0 and are left out of H and c: their terms are ±0, which
        # change no sum, so H and c keep their bits with half the work on such a frame.
        rows_on = 0
        for a in range(6):
            if cost[f, a] != 0.0:
                on[rows_on] = a
                rows_on += 1
        # W rows: −C · jlog · Ad(Rᵀ) · jac, with Ad(Rᵀ) = blockdiag(Rᵀ, Rᵀ); only the
        # chain's columns are non-zero, so only they enter H and c.
        for t in range(m):
            col = chain[t]
            for a in range(3):
                local[a] = R[0, a] * jac[0, col] + R[1, a] * jac[1, col] + R[2, a] * jac[2, col]
                local[3 + a] = R[0, a] * jac[3, col] + R[1, a] * jac[4, col] + R[2, a] * jac[5, col]
            acc_c = 0.0
            for s in range(rows_on):
                a = on[s]
                acc = 0.0
                for b in range(6):
                    acc += jlog[a, b] * local[b]
                W[r0 + a, col] = -cost[f, a] * acc
                acc_c += neg_we[r0 + a] * W[r0 + a, col]
            c[col] += acc_c
        for t in range(m):
            ca = chain[t]
            for u in range(t, m):
                cb = chain[u]
                acc = 0.0
                for s in range(rows_on):
                    a = on[s]
                    acc += W[r0 + a, ca] * W[r0 + a, cb]
                H[ca, cb] += acc
                if ca != cb:
                    H[cb, ca] += acc
    rows = 6 * n
    if has_com:
        # mink's ComTask: e = subtree_com[1] − c*, J = mj_jacSubtreeCom(body 1).
        for a in range(3):
            for col in range(nv):
                W[rows + a, col] = com_cost * com_jac[a, col]
            neg_we[rows + a] = com_cost * gain * (subtree_com[1, a] - com_target[a])
            mu += neg_we[rows + a] * neg_we[rows + a]
        for a in range(nv):
            for b in range(a, nv):
                acc = 0.0
                for r in range(rows, rows + 3):
                    acc += W[r, a] * W[r, b]
                H[a, b] += acc
                if a != b:
                    H[b, a] += acc
            acc = 0.0
            for r in range(rows, rows + 3):
                acc += neg_we[r] * W[r, a]
            c[a] += acc
    mu *= lm_damping
    post_on = post_gain != 0.0
    for a in range(nv):
        H[a, a] += damping + post_w2[a]
        if post_on:
            c[a] += post_w2[a] * post_err[a] * post_gain
    return mu


def joint_boxes(
    q: np.ndarray,
    vstep: np.ndarray,
    cfg_lo: np.ndarray,
    cfg_hi: np.ndarray,
    dof_qadr: np.ndarray,
    limit_gain: float,
    lb: np.ndarray,
    ub: np.ndarray,
) -> None:
    """Narrow lb, ub to the configuration limits' share of the distance left (mink's
    ``ConfigurationLimit``, hinge and slide) within the velocity step (``VelocityLimit``).

    ``vstep`` per DoF (INF: none), ``cfg_lo``/``cfg_hi`` per DoF (±inf: none), ``dof_qadr``
    the qpos address of a limited DoF (-1: none).
    """
    for d in range(lb.shape[0]):
        qd = q[dof_qadr[d]] if dof_qadr[d] >= 0 else 0.0
        ub[d] = min(ub[d], vstep[d], limit_gain * (cfg_hi[d] - qd))
        lb[d] = max(lb[d], -vstep[d], limit_gain * (cfg_lo[d] - qd))


#: Every function :func:`frame_objective` calls, registered with Numba before it compiles.
JITABLE = (
    mat2quat,
    quat_mul,
    quat_rotate,
    inverse_multiply,
    skew,
    mat3,
    se3_log,
    so3_ljacinv,
    se3_q,
    se3_ljacinv,
    frame_jacobian,
)


def hold_bounds(
    H: np.ndarray,
    c: np.ndarray,
    G: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    box_flags: np.ndarray,
    out: np.ndarray,
    x: np.ndarray,
    free: np.ndarray,
) -> int:
    """The QP with the DoFs flagged ``upper`` (1) or ``lower`` (3) held at those bounds.

    Writes the free DoFs' problem into the flat buffer ``out`` (at least nv² + nv + m·nv +
    2 (nv + m)): H_FF (n×n, row-major), c_F + H_FB x_B (n), G_F (m×n), upper then lower bounds
    (n + m each: their box, then the rows shifted by G_B x_B); x (nv) with the held values in
    place, their indices F into ``free``; returns n. An empty box (some lb > ub) holds
    nothing: F is every DoF. (Buffers, not new arrays: returning seven arrays cost 1.8 µs.)
    """
    nv, m = c.shape[0], G.shape[0]
    held = box_flags
    for j in range(nv):
        if lb[j] > ub[j]:  # an empty box: infeasible, no DoF held (the full solve says so)
            held = np.zeros(nv, dtype=box_flags.dtype)
            break
    n = 0
    for j in range(nv):
        x[j] = 0.0
        if held[j] == 1:
            x[j] = ub[j]
        elif held[j] == 3:
            x[j] = lb[j]
        else:
            free[n] = j
            n += 1
    o_c, o_g = n * n, n * n + n
    o_bu = o_g + m * n
    o_bl = o_bu + n + m
    for a in range(n):
        fa = free[a]
        acc = c[fa]
        for j in range(nv):
            if held[j] == 1 or held[j] == 3:
                acc += H[fa, j] * x[j]
        out[o_c + a] = acc
        for b in range(n):
            out[a * n + b] = H[fa, free[b]]
        out[o_bu + a], out[o_bl + a] = ub[fa], lb[fa]
    for r in range(m):
        shift = 0.0
        for j in range(nv):
            if held[j] == 1 or held[j] == 3:
                shift += G[r, j] * x[j]
        for a in range(n):
            out[o_g + r * n + a] = G[r, free[a]]
        out[o_bu + n + r], out[o_bl + n + r] = hi[r] - shift, lo[r] - shift
    return n


def held_bounds_optimal(
    H: np.ndarray,
    c: np.ndarray,
    G: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
    free: np.ndarray,
    sense: np.ndarray,
    box_flags: np.ndarray,
    flags: np.ndarray,
    x_free: np.ndarray,
) -> bool:
    """KKT test of the held bounds at x (its free DoFs ``free`` set to ``x_free`` first), and
    the next start's active set.

    ``lam`` holds the free problem's multipliers (its box, then the rows: μ). The held bounds
    are optimal when r = (H x + c + Gᵀ μ)_j ≤ 0 at an upper bound and ≥ 0 at a lower one
    (their multipliers −r, r are then ≥ 0). ``flags`` receives daqp's sense flags of the
    active set at x: the held bounds, the free problem's active bounds and rows (1 upper,
    3 lower; equality rows keep ``sense``).
    """
    nv, m, n = c.shape[0], G.shape[0], free.shape[0]
    for a in range(n):
        x[free[a]] = x_free[a]
    for j in range(nv):
        flag = box_flags[j]
        flags[j] = flag if flag == 1 or flag == 3 else 0
        if flag != 1 and flag != 3:
            continue
        r = c[j]
        for k in range(nv):
            r += H[j, k] * x[k]
        for i in range(m):
            r += G[i, j] * lam[n + i]
        if (flag == 1 and r > 0.0) or (flag == 3 and r < 0.0):
            return False
    for a in range(n + m):
        j = free[a] if a < n else nv + a - n
        if a >= n and sense[j] != 0:
            flags[j] = sense[j]
        elif lam[a] > 0.0:
            flags[j] = 1
        elif lam[a] < 0.0:
            flags[j] = 3
        else:
            flags[j] = 0
    return True
