"""The collision limit's per-tick loops: plain Python that Numba compiles
(:mod:`treeik.solvers.collision_jit`), their only implementation.

Plain loops over all watched pairs at once, on the arrays of a ``mujoco.MjData`` after
``mj_kinematics`` (+ ``mj_comPos`` for the rows):

* :func:`lower_bounds`: the broad phase of
  :class:`~treeik.solvers.collision_broadphase.BroadPhase` (bounding spheres, then oriented
  boxes, a plane's half space);
* :func:`to_measure`: which pairs need ``mj_geomDistance`` now: those whose bound is within
  the detection distance, less those a distance kept from an earlier measurement still proves
  beyond it (:func:`moved` and :func:`relative_moved`, bounds on how far the geoms moved
  since, in the world and in each other's frame);
* :func:`distances`: ``mj_geomDistance`` of those pairs, MuJoCo's C function called from the
  compiled loop (no Python call per pair; uncompiled, through one ctypes function);
* :func:`keep`: the measured distances and poses that :func:`to_measure` reads next time;
* :func:`measure`: these four in one call (a tick's measurement, no Python between them);
* :func:`grid_distances` and :func:`clip_minimum`: a pair's distances over a grid of joint
  angles (:mod:`treeik.solvers.collision_reach`) and pairs' smallest distance over a clip (the
  retarget metrics'), the geoms' poses written into an ``MjData`` (no kinematics);
* :func:`unsure`: which pairs :func:`to_measure` left out (proved farther than their floor,
  not beyond the detection distance) a step might take past their rows;
* :func:`rows`: the limit's rows ``∓ n·(J_p2 − J_p1)`` of the pairs within the detection
  distance, from ``cdof`` (``mj_jac``'s formula), for
  :meth:`~treeik.solvers.collision_limit.WatchedLimit.compute_qp_inequalities`.

Without Numba (or before it is loaded) the same functions run as plain Python
(:func:`treeik.solvers.collision_jit.loops`).
"""

from __future__ import annotations

import ctypes
import functools
import math
from typing import Any

import numpy as np

#: Pair kinds of :func:`lower_bounds`: two bounded geoms; a plane and a bounded geom (the
#: plane first or second); a pair always measured (a height field: no bound).
BOUNDED, PLANE_FIRST, PLANE_SECOND, ALWAYS = 0, 1, 2, 3

#: ``mj_geomDistance``'s C signature with every pointer as an integer (the same registers on
#: every 64-bit ABI Numba targets): mjModel*, mjData*, geom1, geom2, distmax, mjtNum fromto[6].
_SIZE = ctypes.c_size_t
_GEOM_DISTANCE = ctypes.CFUNCTYPE(
    ctypes.c_double, _SIZE, _SIZE, ctypes.c_int, ctypes.c_int, ctypes.c_double, _SIZE
)


def _support(xmat: np.ndarray, g: int, half: np.ndarray, u0: float, u1: float, u2: float) -> float:
    """How far geom ``g``'s box (half sizes ``half[g]``) reaches from its centre along u [m]."""
    s = 0.0
    for k in range(3):
        # Column k of the row-major R: the box's axis k in the world.
        a = xmat[g, k] * u0 + xmat[g, 3 + k] * u1 + xmat[g, 6 + k] * u2
        s += abs(a) * half[g, k]
    return s


def _centre(
    xpos: np.ndarray, xmat: np.ndarray, offset: np.ndarray, g: int, out: np.ndarray
) -> None:
    """World position of geom ``g``'s box centre (``geom_aabb``'s offset in its frame)."""
    for i in range(3):
        out[i] = xpos[g, i] + (
            xmat[g, 3 * i] * offset[g, 0]
            + xmat[g, 3 * i + 1] * offset[g, 1]
            + xmat[g, 3 * i + 2] * offset[g, 2]
        )


def lower_bounds(
    xpos: np.ndarray,
    xmat: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    kind: np.ndarray,
    rsum: np.ndarray,
    offset: np.ndarray,
    half: np.ndarray,
    within: float,
    out: np.ndarray,
) -> None:
    """Each pair's distance is at least ``out[k]`` [m] (−inf: no bound); boxes are tested only
    where the spheres come ``within`` [m]. ``xpos``/``xmat``: ``geom_xpos``/``geom_xmat``;
    ``offset``/``half``: ``geom_aabb``'s halves per geom; ``rsum``: the two bounding radii."""
    c1 = np.empty(3)
    c2 = np.empty(3)
    for k in range(g1.size):
        a, b, t = g1[k], g2[k], kind[k]
        if t == ALWAYS:
            out[k] = -math.inf
        elif t == BOUNDED:
            d0 = xpos[b, 0] - xpos[a, 0]
            d1 = xpos[b, 1] - xpos[a, 1]
            d2 = xpos[b, 2] - xpos[a, 2]
            spheres = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - rsum[k]
            out[k] = spheres
            if spheres <= within:
                _centre(xpos, xmat, offset, a, c1)
                _centre(xpos, xmat, offset, b, c2)
                u0, u1, u2 = c2[0] - c1[0], c2[1] - c1[1], c2[2] - c1[2]
                length = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
                scale = 1.0 / max(length, 1e-12)
                u0, u1, u2 = u0 * scale, u1 * scale, u2 * scale
                boxes = length - _support(xmat, a, half, u0, u1, u2)
                boxes -= _support(xmat, b, half, u0, u1, u2)
                out[k] = max(spheres, boxes)
        else:
            plane, other = (a, b) if t == PLANE_FIRST else (b, a)
            _centre(xpos, xmat, offset, other, c2)
            n0, n1, n2 = xmat[plane, 2], xmat[plane, 5], xmat[plane, 8]  # its z axis
            height = (
                (c2[0] - xpos[plane, 0]) * n0
                + (c2[1] - xpos[plane, 1]) * n1
                + (c2[2] - xpos[plane, 2]) * n2
            )
            out[k] = height - _support(xmat, other, half, n0, n1, n2)


def moved(
    xpos: np.ndarray, xmat: np.ndarray, g: int, rbound: float, x0: np.ndarray, R0: np.ndarray
) -> float:
    """How far any point of geom ``g`` (within ``rbound`` of its frame's origin) may have moved
    since it was at (``x0``, ``R0``) [m]: ``|Δx| + rbound · |R − R0|₂``, where a rotation by θ
    moves a point at radius r by 2 r sin(θ/2) and 4 sin²(θ/2) = 3 − tr(R0ᵀ R)."""
    d0, d1, d2 = xpos[g, 0] - x0[0], xpos[g, 1] - x0[1], xpos[g, 2] - x0[2]
    trace = 0.0
    for i in range(9):
        trace += xmat[g, i] * R0[i]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + rbound * math.sqrt(max(3.0 - trace, 0.0))


def _in_frame(R: np.ndarray, x: np.ndarray, y: np.ndarray, s: int) -> float:
    """Component ``s`` of ``Rᵀ (y − x)`` (R row-major 3×3): y in the frame (x, R)."""
    return R[s] * (y[0] - x[0]) + R[3 + s] * (y[1] - x[1]) + R[6 + s] * (y[2] - x[2])


def relative_moved(
    xa: np.ndarray,
    Ra: np.ndarray,
    xb: np.ndarray,
    Rb: np.ndarray,
    ra: float,
    rb: float,
    xa0: np.ndarray,
    Ra0: np.ndarray,
    xb0: np.ndarray,
    Rb0: np.ndarray,
) -> float:
    """How much two rigid geoms' distance may have changed between the poses (``xa0``,
    ``Ra0``, ``xb0``, ``Rb0``) and (``xa``, ``Ra``, ``xb``, ``Rb``) [m]: the smaller of
    :func:`moved`'s sum over both and the motion of one geom in the other's frame (the
    distance is the same in any frame; a body turning or walking with both geoms moves them
    far, one in the other's frame little). In a's frame b is at ``P = Raᵀ (xb − xa)`` turned by
    ``Q = Raᵀ Rb``, so its points (within ``rb`` of its origin) moved by at most
    ``|P − P0| + rb · |Q − Q0|₂``, and ``Q0ᵀ Q`` turns by the same angle as ``Rb0ᵀ Rb`` relative
    to ``Ra0ᵀ Ra``; the same in b's frame with ``ra``."""
    # tr(Q0ᵀ Q) = Σ_ij (Ra0ᵀ Rb0)_ij (Raᵀ Rb)_ij, both products column by column.
    trace = 0.0
    for i in range(3):
        for j in range(3):
            q = Ra[i] * Rb[j] + Ra[3 + i] * Rb[3 + j] + Ra[6 + i] * Rb[6 + j]
            q0 = Ra0[i] * Rb0[j] + Ra0[3 + i] * Rb0[3 + j] + Ra0[6 + i] * Rb0[6 + j]
            trace += q * q0
    turn = math.sqrt(max(3.0 - trace, 0.0))
    in_a = in_b = 0.0
    for s in range(3):
        d = _in_frame(Ra, xa, xb, s) - _in_frame(Ra0, xa0, xb0, s)
        in_a += d * d
        d = _in_frame(Rb, xb, xa, s) - _in_frame(Rb0, xb0, xa0, s)
        in_b += d * d
    return min(math.sqrt(in_a) + rb * turn, math.sqrt(in_b) + ra * turn)


def to_measure(
    lower: np.ndarray,
    within: float,
    xpos: np.ndarray,
    xmat: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    kind: np.ndarray,
    rbound: np.ndarray,
    kept: np.ndarray,
    kept_x: np.ndarray,
    kept_R: np.ndarray,
    idx: np.ndarray,
    minimum: np.ndarray,
    margin: float,
    low: float,
    per_motion: float,
    left: np.ndarray,
    left_lower: np.ndarray,
) -> int:
    """The pairs to measure now, written to ``idx[:n]``; returns n. A pair is measured when its
    bound ``lower`` is within ``within`` [m], unless the distance ``kept[k]`` measured at the
    geoms' poses ``kept_x[k]``/``kept_R[k]`` (two 3-vectors, two row-major 3×3 each), less
    how much it may have changed since, is still beyond ``within``: then so is the pair (the
    distance between two rigid shapes changes by at most the sum of their points'
    displacements, :func:`moved`, or by one's displacement in the other's frame,
    :func:`relative_moved`). Only two bounded geoms (``kind`` BOUNDED) reuse a distance: a
    plane's points have no radius.

    A pair proved beyond its floor (≤ ``within``) but not beyond ``within`` is *left out*
    instead of measured: appended to ``left`` with that bound in ``left_lower`` (their number
    is ``left[-1]``, the last slot); :func:`unsure` then checks that a step keeps its row.
    Pair k's floor is ``minimum[k] + margin`` [m], or less for a pair that moved little since
    its kept distance: ``minimum[k] + low + per_motion · m`` (m: that bound on the change) when
    that is lower, so a pair resting near its minimum (two links a joint apart that hardly
    turns) is left out while a step's motion, which :func:`unsure` bounds alike, is small
    beside its slack. ``margin`` and ``low`` inf: nothing left out."""
    n = 0
    n_left = 0
    for k in range(g1.size):
        bound = lower[k]
        if bound > within:
            continue
        thr = min(within, minimum[k] + margin)
        lo = min(thr, minimum[k] + low)
        if kept[k] > lo and kind[k] == BOUNDED:
            a, b = g1[k], g2[k]
            slack = kept[k] - thr
            m = moved(xpos, xmat, a, rbound[a], kept_x[k, 0], kept_R[k, 0])
            if m < slack:
                m += moved(xpos, xmat, b, rbound[b], kept_x[k, 1], kept_R[k, 1])
            if m >= slack:
                x0, R0 = kept_x[k], kept_R[k]
                m = relative_moved(
                    xpos[a], xmat[a], xpos[b], xmat[b], rbound[a], rbound[b],
                    x0[0], R0[0], x0[1], R0[1],
                )  # fmt: skip
            # Proved beyond thr, or beyond lo + per_motion · m (the lower floor), if m < need.
            need = max(slack, (kept[k] - lo) / (1.0 + per_motion))
            if m < need:
                bound = max(bound, kept[k] - m)
                thr = min(thr, lo + per_motion * m)
        if bound > within:
            continue
        if bound > thr:
            left[n_left] = k
            left_lower[n_left] = bound
            n_left += 1
            continue
        idx[n] = k
        n += 1
    left[left.size - 1] = n_left
    return n


def keep(
    idx: np.ndarray,
    dist: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    kept: np.ndarray,
    kept_x: np.ndarray,
    kept_R: np.ndarray,
) -> None:
    """Keep the distances ``dist`` [m] of the pairs ``idx``, measured at the current poses (a
    distance reported as the measurement's cap is a lower bound: the pair is at least that far
    apart, which is all :func:`to_measure` needs)."""
    for i in range(idx.size):
        k = idx[i]
        kept[k] = dist[i]
        for s in range(2):
            g = g1[k] if s == 0 else g2[k]
            for j in range(3):
                kept_x[k, s, j] = xpos[g, j]
            for j in range(9):
                kept_R[k, s, j] = xmat[g, j]


def rows(
    idx: np.ndarray,
    dist: np.ndarray,
    fromto: np.ndarray,
    normal: np.ndarray,
    cdof: np.ndarray,
    subtree_com: np.ndarray,
    ends: np.ndarray,
    chain: np.ndarray,
    minimum: np.ndarray,
    coefficients: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
) -> int:
    """The rows ``G Δq ≤ h`` of the pairs ``idx`` (distances ``dist`` [m], nearest points
    ``fromto`` K×6), as mink's ``CollisionAvoidanceLimit`` builds them: the normal
    ``p2 − p1`` signed (toward separation: reversed in penetration), each side's point
    velocity ``v + ω × r`` through ``cdof`` (r from its root body's subtree CoM), geom 2's
    minus geom 1's (side s of pair k: root body ``ends[k, s, 0]``, body ``b = ends[k, s, 1]``,
    moved by the DoFs ``chain[chain[b]:chain[b + 1]]``, in increasing order), and
    ``h = max(dist − minimum, 0) · rate + relaxation`` (``coefficients``: rate [1/s] and
    relaxation).

    A pair whose nearest points coincide has no normal: it takes ``normal[i]`` (a unit
    vector, the caller's; sign −1) if that is set (not NaN), else the row is not written and
    its index is returned (the first such; −1 when every row is written)."""
    rate, relaxation = coefficients[0], coefficients[1]
    for i in range(idx.size):
        k = idx[i]
        n0 = fromto[i, 3] - fromto[i, 0]
        n1 = fromto[i, 4] - fromto[i, 1]
        n2 = fromto[i, 5] - fromto[i, 2]
        norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        sign = -1.0 if dist[i] >= 0.0 else 1.0
        if norm < 1e-15:  # mjMINVAL
            if math.isnan(normal[i, 0]):
                return i
            n0, n1, n2, norm, sign = normal[i, 0], normal[i, 1], normal[i, 2], 1.0, -1.0
        scale = sign / norm
        n0, n1, n2 = n0 * scale, n1 * scale, n2 * scale
        G[i, :] = 0.0
        for s in range(2):
            root, body = ends[k, s, 0], ends[k, s, 1]
            w = -1.0 if s == 0 else 1.0
            r0 = fromto[i, 3 * s] - subtree_com[root, 0]
            r1 = fromto[i, 3 * s + 1] - subtree_com[root, 1]
            r2 = fromto[i, 3 * s + 2] - subtree_com[root, 2]
            # n·(v + ω × r) = n·v + ω·(r × n)
            m0 = r1 * n2 - r2 * n1
            m1 = r2 * n0 - r0 * n2
            m2 = r0 * n1 - r1 * n0
            for j in range(chain[body], chain[body + 1]):
                d = chain[j]
                G[i, d] += w * (
                    (cdof[d, 0] * m0 + cdof[d, 1] * m1 + cdof[d, 2] * m2)
                    + (cdof[d, 3] * n0 + cdof[d, 4] * n1 + cdof[d, 5] * n2)
                )
        h[i] = max(dist[i] - minimum[k], 0.0) * rate + relaxation
    return -1


def unsure(
    dq: np.ndarray,
    cdof: np.ndarray,
    subtree_com: np.ndarray,
    xpos: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    ends: np.ndarray,
    chain: np.ndarray,
    rbound: np.ndarray,
    left: np.ndarray,
    left_lower: np.ndarray,
    minimum: np.ndarray,
    coefficients: np.ndarray,
    within: float,
    out: np.ndarray,
) -> int:
    """Which left-out pairs (``left``, each at least ``left_lower[i]`` [m] apart) the step
    ``dq`` might take past their rows of :func:`rows`; their positions in ``left`` go to
    ``out[:m]``, returns m. Row ``-n·(v_2(p_2) − v_1(p_1)) ≤ h`` (v: each body's point
    velocity times Δq from ``cdof`` at the step's start, p_1, p_2 the nearest points, ``h`` at
    least ``(left_lower − minimum)·rate + relaxation``) holds when
    ``|v_2(c) − v_1(c)| + |ω_2 − ω_1|·r_2 ≤`` that ``h``, with c geom 2's centre and r_2 its
    bounding radius: ``v_2(p_2) − v_1(p_1) = (v_2 − v_1)(p_2) + ω_1 × (p_2 − p_1)``, p_2 lies
    within r_2 of c, and n is along p_2 − p_1 for a pair apart (``left_lower`` > 0; else
    ``|ω_1|·within`` more: a pair beyond ``within`` has no row). The same with the sides
    swapped; the smaller of the two."""
    rate, relaxation = coefficients[0], coefficients[1]
    tw = np.empty((2, 6))  # each side's (ω, v at its root's subtree CoM) times Δq
    m = 0
    for i in range(left.size):
        k = left[i]
        for s in range(2):
            body = ends[k, s, 1]
            for c in range(6):
                tw[s, c] = 0.0
            for j in range(chain[body], chain[body + 1]):
                d = chain[j]
                for c in range(6):
                    tw[s, c] += dq[d] * cdof[d, c]
        best = math.inf
        for s in range(2):  # the centre of side s's geom; o: the other side
            o = 1 - s
            g = g1[k] if s == 0 else g2[k]
            gap = 0.0
            turn = 0.0
            for c in range(3):
                # v_s(x) − v_o(x) at x = the geom's centre: u + ω × (x − com) on each side
                rs0 = xpos[g, 0] - subtree_com[ends[k, s, 0], 0]
                rs1 = xpos[g, 1] - subtree_com[ends[k, s, 0], 1]
                rs2 = xpos[g, 2] - subtree_com[ends[k, s, 0], 2]
                ro0 = xpos[g, 0] - subtree_com[ends[k, o, 0], 0]
                ro1 = xpos[g, 1] - subtree_com[ends[k, o, 0], 1]
                ro2 = xpos[g, 2] - subtree_com[ends[k, o, 0], 2]
                if c == 0:
                    vs = tw[s, 3] + tw[s, 1] * rs2 - tw[s, 2] * rs1
                    vo = tw[o, 3] + tw[o, 1] * ro2 - tw[o, 2] * ro1
                elif c == 1:
                    vs = tw[s, 4] + tw[s, 2] * rs0 - tw[s, 0] * rs2
                    vo = tw[o, 4] + tw[o, 2] * ro0 - tw[o, 0] * ro2
                else:
                    vs = tw[s, 5] + tw[s, 0] * rs1 - tw[s, 1] * rs0
                    vo = tw[o, 5] + tw[o, 0] * ro1 - tw[o, 1] * ro0
                gap += (vs - vo) * (vs - vo)
                turn += (tw[s, c] - tw[o, c]) * (tw[s, c] - tw[o, c])
            bound = math.sqrt(gap) + math.sqrt(turn) * rbound[g]
            if left_lower[i] <= 0.0:  # p_2 − p_1 may not lie along n: ω_o × (p_2 − p_1) too
                bound += math.sqrt(tw[o, 0] ** 2 + tw[o, 1] ** 2 + tw[o, 2] ** 2) * within
            best = min(best, bound)
        allowed = max(left_lower[i] - minimum[k], 0.0) * rate + relaxation
        if not best * (1.0 + 1e-9) + 1e-15 < allowed:  # (NaN: unsure)
            out[m] = i
            m += 1
    return m


@functools.cache
def _c_function(address: int) -> Any:
    """The ctypes function at ``address`` (made once: a ctypes function costs ~3 µs to make,
    as much as a distance)."""
    return _GEOM_DISTANCE(address)


def geom_distance(
    address: int, model: int, data: int, g1: int, g2: int, distmax: float, fromto: int
) -> float:
    """``mj_geomDistance(model, data, g1, g2, distmax, fromto)`` of the C function at
    ``address`` (every pointer an integer). In Python, through ctypes; compiled, a direct call
    (:func:`treeik.solvers.collision_jit.register_geom_distance`): an address, unlike a ctypes
    function, is an argument a kernel built ahead of time can take."""
    return float(_c_function(address)(model, data, g1, g2, distmax, fromto))


def distances(
    geom_distance_at: int,
    model: int,
    data: int,
    g1: np.ndarray,
    g2: np.ndarray,
    idx: np.ndarray,
    distmax: np.ndarray,
    dist: np.ndarray,
    fromto: np.ndarray,
) -> None:
    """``mj_geomDistance`` of the pairs ``idx`` (pair k up to ``distmax[k]`` [m]) into ``dist``
    and ``fromto`` (K×6), called from the loop: ``geom_distance_at`` is the address of MuJoCo's
    C function, ``model`` and ``data`` those of the structs."""
    for i in range(idx.size):
        k = idx[i]
        ptr = fromto[i:].ctypes.data
        dist[i] = geom_distance(geom_distance_at, model, data, g1[k], g2[k], distmax[k], ptr)


def near_first(idx: np.ndarray, dist: np.ndarray, fromto: np.ndarray, within: float) -> int:
    """Move the measurements within ``within`` [m] (``dist ≤ within − 1e-12``: a distance at
    the cap is beyond) to the front of ``idx``, ``dist`` and ``fromto``, in order; returns
    their number."""
    n = 0
    for i in range(idx.size):
        if dist[i] <= within - 1e-12:
            idx[n], dist[n] = idx[i], dist[i]
            for j in range(6):
                fromto[n, j] = fromto[i, j]
            n += 1
    return n


def measure(
    xpos: np.ndarray,
    xmat: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    kind: np.ndarray,
    rsum: np.ndarray,
    offset: np.ndarray,
    half: np.ndarray,
    broad: bool,
    within: float,
    rbound: np.ndarray,
    distmax: np.ndarray,
    kept: np.ndarray,
    kept_x: np.ndarray,
    kept_R: np.ndarray,
    geom_distance_at: int,
    model: int,
    data: int,
    lower: np.ndarray,
    idx: np.ndarray,
    dist: np.ndarray,
    fromto: np.ndarray,
    minimum: np.ndarray,
    margin: float,
    low: float,
    per_motion: float,
    left: np.ndarray,
    left_lower: np.ndarray,
) -> int:
    """One measurement in one call: the broad phase (:func:`lower_bounds` into ``lower``;
    without ``broad``, every pair), :func:`to_measure`'s pairs, their :func:`distances` (pair
    k up to ``distmax[k]``), :func:`keep` and :func:`near_first`. Returns n: the pairs within
    ``within`` [m] in ``idx[:n]``, their distances and nearest points in ``dist[:n]`` and
    ``fromto[:n]`` (each as long as the pairs); the pairs left out (``minimum``, ``margin``,
    ``low``, ``per_motion``) in ``left`` and ``left_lower``, as :func:`to_measure` writes them."""
    if broad:
        lower_bounds(xpos, xmat, g1, g2, kind, rsum, offset, half, within, lower)
    else:
        lower[:] = -math.inf
    m = to_measure(
        lower, within, xpos, xmat, g1, g2, kind, rbound, kept, kept_x, kept_R, idx, minimum,
        margin, low, per_motion, left, left_lower,
    )  # fmt: skip
    todo, d, ft = idx[:m], dist[:m], fromto[:m]
    distances(geom_distance_at, model, data, g1, g2, todo, distmax, d, ft)
    keep(todo, d, xpos, xmat, g1, g2, kept, kept_x, kept_R)
    return near_first(todo, d, ft, within)


def _pose_into(dx: np.ndarray, dR: np.ndarray, g: int, x: np.ndarray, R: np.ndarray) -> None:
    """Geom ``g``'s world pose (``x`` (3,), row-major ``R`` (9,)) into an ``MjData``'s
    ``geom_xpos``/``geom_xmat`` (``dx``/``dR``): all ``mj_geomDistance`` reads of a pair."""
    for j in range(3):
        dx[g, j] = x[j]
    for j in range(9):
        dR[g, j] = R[j]


def grid_distances(
    geom_distance_at: int,
    model: int,
    data: int,
    dx: np.ndarray,
    dR: np.ndarray,
    pair: np.ndarray,
    idx: np.ndarray,
    side: np.ndarray,
    rot: np.ndarray,
    anchor: np.ndarray,
    start: np.ndarray,
    bound: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
) -> int:
    """``mj_geomDistance`` (up to ``stops[4]`` [m]) of geoms ``pair`` at grid points ``idx``
    ``(m, K)``, in order, into ``out``; returns how many were measured. Column c of ``idx``
    indexes hinge c's turns ``rot[c]`` (row-major 3x3, about its world axis through
    ``anchor[c]`` at qpos0), which move geom ``side[c]`` (0: the first, 1: the second); a
    side's columns top first. A geom's pose at a point is its pose at qpos0 (``start[s]``:
    position, then rotation) turned by its side's hinges, lowest first (the product of
    exponentials: the pose ``mj_kinematics`` gives, up to rounding). It stops before a point
    whose ``bound[i] >= best + stops[1]`` (best: the smallest so far, from ``stops[0]``) and
    after a distance that sets best with ``best - stops[2] <= stops[3]``."""
    best, margin, slack, need, cap = stops[0], stops[1], stops[2], stops[3], stops[4]
    x, R, y, S = np.empty(3), np.empty(9), np.empty(3), np.empty(9)
    fromto = np.empty(6)
    for i in range(idx.shape[0]):
        if bound[i] >= best + margin:
            return i
        for s in range(2):
            for j in range(3):
                x[j] = start[s, j]
            for j in range(9):
                R[j] = start[s, 3 + j]
            for c in range(side.size - 1, -1, -1):
                if side[c] != s:
                    continue
                Q, p = rot[c, idx[i, c]], anchor[c]
                for r in range(3):
                    y[r] = p[r]
                    for k in range(3):
                        y[r] += Q[3 * r + k] * (x[k] - p[k])
                        S[3 * r + k] = (
                            Q[3 * r] * R[k] + Q[3 * r + 1] * R[3 + k] + Q[3 * r + 2] * R[6 + k]
                        )
                x[:] = y
                R[:] = S
            _pose_into(dx, dR, pair[s], x, R)
        d = geom_distance(geom_distance_at, model, data, pair[0], pair[1], cap, fromto.ctypes.data)
        out[i] = d
        if d < best:
            best = d
            if best - slack <= need:
                return i + 1
    return idx.shape[0]


def clip_minimum(
    geom_distance_at: int,
    model: int,
    data: int,
    dx: np.ndarray,
    dR: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    ngeom: int,
    frames: np.ndarray,
    pairs: np.ndarray,
    bound: np.ndarray,
    g1: np.ndarray,
    g2: np.ndarray,
    coherent: np.ndarray,
    rbound: np.ndarray,
    caps: np.ndarray,
    kept: np.ndarray,
    kept_x: np.ndarray,
    kept_R: np.ndarray,
) -> float:
    """The smallest signed distance [m] over the pair-frames ``(frames[i], pairs[i])`` (frames
    ascending) and ``caps[0]``, the smallest known; ``xpos``/``xmat``: every frame's geom poses
    stacked (frame t's geom g at row ``t · ngeom + g``). A pair-frame is left out when its
    ``bound`` is no lower than the smallest so far, or (a ``coherent`` pair: two bounded geoms)
    when the distance kept from its last measurement, less how far the geoms may have moved
    since (:func:`moved`, :func:`relative_moved`), is above it by more than 1e-9 m (rounding);
    else it is measured up to that smallest plus ``caps[1]`` [m] (MuJoCo stops early beyond:
    the cap, a lower bound, is kept) and kept (``kept``, ``kept_x``, ``kept_R`` per pair:
    ``kept`` −inf: none yet). The same minimum as every pair-frame measured, bit for bit."""
    best, extra = caps[0], caps[1]
    fromto = np.empty(6)
    for i in range(frames.size):
        if bound[i] >= best:
            continue
        k, t = pairs[i], frames[i]
        a, b = g1[k], g2[k]
        ra, rb = t * ngeom + a, t * ngeom + b
        if coherent[k] and kept[k] > best:
            slack = kept[k] - best - 1e-9
            m = moved(xpos, xmat, ra, rbound[a], kept_x[k, 0], kept_R[k, 0])
            if m < slack:
                m += moved(xpos, xmat, rb, rbound[b], kept_x[k, 1], kept_R[k, 1])
            if m >= slack:
                m = relative_moved(
                    xpos[ra], xmat[ra], xpos[rb], xmat[rb], rbound[a], rbound[b],
                    kept_x[k, 0], kept_R[k, 0], kept_x[k, 1], kept_R[k, 1],
                )  # fmt: skip
            if m < slack:
                continue
        _pose_into(dx, dR, a, xpos[ra], xmat[ra])
        _pose_into(dx, dR, b, xpos[rb], xmat[rb])
        d = geom_distance(geom_distance_at, model, data, a, b, best + extra, fromto.ctypes.data)
        kept[k] = d
        kept_x[k, 0], kept_x[k, 1] = xpos[ra], xpos[rb]
        kept_R[k, 0], kept_R[k, 1] = xmat[ra], xmat[rb]
        best = min(best, d)
    return best


#: The functions the entry points call (registered with Numba before compiling; geom_distance
#: is compiled as the call at its address, :func:`~treeik.solvers.collision_jit.
#: register_geom_distance`).
JITABLE = (_support, _centre, moved, _in_frame, relative_moved, lower_bounds, to_measure, keep,
           distances, near_first, unsure, _pose_into)  # fmt: skip
