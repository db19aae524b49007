"""The segment-direction objective of the QP as plain loops, compiled with the QP's assembly.

:func:`direction_objective` adds the term of :mod:`treeik.solvers.terms.directions` to H and c
from MjData after ``mj_kinematics`` + ``mj_comPos``, each point's Jacobian built as
:func:`treeik.solvers._qp_kernels.frame_jacobian` builds a frame's. Numba-compilable and plain
Python, like :mod:`treeik.solvers._qp_kernels` (:mod:`treeik.solvers.qp_jit` compiles both as
one kernel).
"""

from __future__ import annotations

import math

import numpy as np

from treeik.solvers._qp_kernels import BODY, SITE, frame_jacobian


def direction_objective(
    # points: kind (SITE/BODY/GEOM), id, body; segments aimed: (start, end) points (L, 2),
    # target poses (P, 7) (w, x, y, z, position) and the rows of each segment's start and end
    # target (L, 2), weights (L,) and the task gain
    kinds: np.ndarray, ids: np.ndarray, bodies: np.ndarray,
    pairs: np.ndarray, target_poses: np.ndarray, target_ends: np.ndarray,
    costs: np.ndarray, gain: float,
    # MjData arrays after mj_kinematics + mj_comPos, model topology, outputs
    site_xpos: np.ndarray, xpos: np.ndarray, geom_xpos: np.ndarray,
    cdof: np.ndarray, subtree_com: np.ndarray,
    body_rootid: np.ndarray, body_dofnum: np.ndarray, body_dofadr: np.ndarray,
    body_parentid: np.ndarray, dof_parentid: np.ndarray,
    H: np.ndarray, c: np.ndarray,
) -> None:  # fmt: skip
    """Add the segment-direction term (:mod:`treeik.solvers.terms.directions`) to H and c:
    per segment, u = d / ‖d‖ of d = p_b − p_a, J_u = (I − u uᵀ)(J_b − J_a) / ‖d‖ and
    H += w² J_uᵀ J_u, c += w² α J_uᵀ (u − û), over the columns of the two points' chains; û is
    the direction between the segment's two target positions, normalised here (in NumPy it was
    more than half the term's cost: nine array operations a tick on a few rows)."""
    nv, n = c.shape[0], kinds.shape[0]
    jac = np.empty((n, 6, nv))
    chains = np.empty((n, nv), dtype=np.int64)
    counts = np.empty(n, dtype=np.int64)
    p = np.empty((n, 3))
    for k in range(n):
        i = ids[k]
        if kinds[k] == SITE:
            pos = site_xpos[i]
        elif kinds[k] == BODY:
            pos = xpos[i]
        else:
            pos = geom_xpos[i]
        p[k, :] = pos
        counts[k] = frame_jacobian(
            pos, bodies[k], nv, cdof, subtree_com, body_rootid, body_dofnum, body_dofadr,
            body_parentid, dof_parentid, jac[k], chains[k],
        )  # fmt: skip
    jd = np.zeros((3, nv))  # J_b − J_a on the columns of the two chains
    wa = np.zeros((3, nv))  # w J_u
    cols = np.empty(nv, dtype=np.int64)
    seen = np.zeros(nv, dtype=np.bool_)
    u, we, aim = np.empty(3), np.empty(3), np.empty(3)
    for s in range(pairs.shape[0]):
        w = costs[s]
        if w == 0.0:
            continue
        a, b = pairs[s, 0], pairs[s, 1]
        m = 0
        for k in (b, a):
            for t in range(counts[k]):
                col = chains[k, t]
                if not seen[col]:
                    seen[col] = True
                    cols[m] = col
                    m += 1
                    jd[0, col] = jd[1, col] = jd[2, col] = 0.0
        for k, sign in ((b, 1.0), (a, -1.0)):
            for t in range(counts[k]):
                col = chains[k, t]
                for r in range(3):
                    jd[r, col] += sign * jac[k, r, col]
        d0, d1, d2 = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        length = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
        u[0], u[1], u[2] = d0 / length, d1 / length, d2 / length
        t0, t1 = target_ends[s, 0], target_ends[s, 1]
        for r in range(3):
            aim[r] = target_poses[t1, 4 + r] - target_poses[t0, 4 + r]
        norm = max(math.sqrt(aim[0] * aim[0] + aim[1] * aim[1] + aim[2] * aim[2]), 1e-12)
        for r in range(3):
            we[r] = w * (u[r] - aim[r] / norm)
        for t in range(m):
            col = cols[t]
            along = u[0] * jd[0, col] + u[1] * jd[1, col] + u[2] * jd[2, col]
            acc = 0.0
            for r in range(3):
                wa[r, col] = w * ((jd[r, col] - u[r] * along) / length)
                acc += we[r] * wa[r, col]
            c[col] += gain * acc
        for t in range(m):
            ca = cols[t]
            seen[ca] = False
            for v in range(t, m):
                cb = cols[v]
                acc = wa[0, ca] * wa[0, cb] + wa[1, ca] * wa[1, cb] + wa[2, ca] * wa[2, cb]
                H[ca, cb] += acc
                if ca != cb:
                    H[cb, ca] += acc
