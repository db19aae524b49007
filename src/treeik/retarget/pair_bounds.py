"""Lower bounds on the signed distances of geom pairs over a whole clip, never above them: the
collision limit's compiled broad phase run on every frame at once (:class:`ClipBroadPhase`)
and capsules about the geoms (:class:`PairBounds`). The metrics' pair minimum and the
self-penetration pass measure exactly only the pair-frames these cannot rule out.
"""

from __future__ import annotations

import weakref
from typing import Any

import mujoco
import numpy as np

from treeik.model import mesh_vertices
from treeik.solvers import collision_jit
from treeik.solvers.collision_broadphase import BroadPhase

__all__ = ["ROUNDING_M", "ClipBroadPhase", "PairBounds", "mesh_capsule", "segments_gap"]

ROUNDING_M = 1e-9  # [m] a distance bound's allowance for rounding (:class:`PairBounds`)
#: Pair-frames whose tiled arrays a :class:`ClipBroadPhase` keeps for the next clips (32 bytes
#: each, 48 a geom-frame: a 10 s clip's 99 pairs on the bundled humanoid 5.9 MB, a G1 hop
#: clip's 574 24 MB); a longer clip's are dropped when the next asks (:meth:`PairBounds.of`).
TILED_PAIR_FRAMES = 1 << 20


class ClipBroadPhase:
    """The collision limit's broad phase (:class:`~treeik.solvers.collision_broadphase.
    BroadPhase`: bounding spheres, then oriented boxes) of pairs ``(g1[k], g2[k])`` at every
    frame of a clip in one call of its compiled loop: frame t's geoms are rows
    ``t · ngeom ..`` of the stacked poses, its pairs shifted by as much."""

    def __init__(self, mj: mujoco.MjModel, g1: np.ndarray, g2: np.ndarray):
        self.ngeom = mj.ngeom
        self.one = BroadPhase(mj, g1, g2)
        self._tiled: tuple[int, tuple[np.ndarray, ...]] | None = None

    def _stacked(self, T: int) -> tuple[np.ndarray, ...]:
        """The pairs' arrays tiled over ``T`` frames, kept for the longest clip so far (a clip
        asks twice, a worker's next clips again; :meth:`trim`), a shorter clip's the first
        ``T`` frames' rows of them (the same entries)."""
        bp = self.one
        if self._tiled is not None and self._tiled[0] >= T:
            P, tiled = bp.pair_g1.size, self._tiled[1]
            return (*(a[: T * P] for a in tiled[:4]), *(a[: T * self.ngeom] for a in tiled[4:]))
        shift = (np.arange(T, dtype=np.int64) * self.ngeom)[:, None]
        tiled = (
            (shift + bp.pair_g1).ravel(), (shift + bp.pair_g2).ravel(),
            np.tile(bp.kind, T), np.tile(bp.rsum, T),
            np.tile(bp.box_offset, (T, 1)), np.tile(bp.box_half, (T, 1)),
        )  # fmt: skip
        self._tiled = T, tiled
        return tiled

    def trim(self) -> None:
        """Drop tiled arrays of more than :data:`TILED_PAIR_FRAMES` pair-frames (a long clip's,
        not to be held for the next clips)."""
        if self._tiled is not None and self._tiled[0] * self.one.pair_g1.size > TILED_PAIR_FRAMES:
            self._tiled = None

    def bounds(self, xpos: np.ndarray, xmat: np.ndarray, within: float) -> np.ndarray | None:
        """``(T, P)`` lower bounds [m] on the pairs' signed distances at geom poses
        ``(T, ngeom, 3)`` and ``(T, ngeom, 9)`` (boxes where the spheres come ``within`` [m]),
        or None while the kernels are not compiled (run as Python they would cost seconds)."""
        fns = collision_jit.kernels(None)
        if fns is None:
            return None
        T, P = xpos.shape[0], self.one.pair_g1.size
        out = np.empty(T * P)
        g1, g2, kind, rsum, offset, half = self._stacked(T)
        x, R = xpos.reshape(T * self.ngeom, 3), xmat.reshape(T * self.ngeom, 9)
        fns[0](x, R, g1, g2, kind, rsum, offset, half, float(within), out)
        return out.reshape(T, P)


class PairBounds:
    """Which pairs may be closer than a distance at a frame, from a bound that never exceeds a
    pair's signed distance: each geom lies inside a capsule (a segment and a radius about it:
    a sphere's, capsule's or cylinder's own; a box's or ellipsoid's along its longest axis; a
    mesh's :func:`mesh_capsule`), so a pair is at least as far apart as its two
    capsules (negative once they overlap, as a penetration's signed distance is); and at least
    as far as the broad phase's bound (:meth:`lower`). Bounds are lowered by
    :data:`ROUNDING_M` (two spheres' exact distance came out 1e-17 m below theirs). A plane
    (no bound) is always measured.
    """

    #: Meshes in their :func:`mesh_capsule` (True) or their bounding sphere only.
    mesh_capsules = True

    @classmethod
    def of(cls, mj: mujoco.MjModel, pairs: list[tuple[int, int]]) -> PairBounds:
        """The bounds of ``pairs`` on ``mj``, made once per model, pair list and the geom
        fields they read (:data:`_BOUND_FIELDS`): a batch worker's clips share them, the
        clip's tiled arrays with them (:class:`ClipBroadPhase`); read-only but for those."""
        memo = _BOUNDS.setdefault(mj, {})
        key = (cls, tuple((int(a), int(b)) for a, b in pairs),
               *(getattr(mj, f).tobytes() for f in _BOUND_FIELDS))  # fmt: skip
        if key not in memo:
            if len(memo) >= _BOUNDS_KEPT:  # a clip's own pair list (pairs shown apart left out)
                del memo[next(iter(memo))]
            memo[key] = cls(mj, pairs)
        memo[key].broad.trim()
        return memo[key]

    def __init__(self, mj: mujoco.MjModel, pairs: list[tuple[int, int]]):
        self.pairs = pairs
        ab = np.array(pairs, dtype=int).reshape(-1, 2)
        self.a, self.b = ab[:, 0], ab[:, 1]
        kind, size = mj.geom_type, mj.geom_size
        self.axis = np.zeros(mj.ngeom, dtype=int)  # the segment's local axis
        self.half = np.zeros(mj.ngeom)  # its half-length [m]
        self.radius = mj.geom_rbound.copy()  # [m]
        for g in np.unique(ab).tolist():  # the pairs' geoms: a G1's visual meshes never read
            k, sz = int(kind[g]), size[g]
            if k == _SPHERE:
                self.radius[g] = sz[0]
            elif k in (_CAPSULE, _CYLINDER):  # a cylinder lies inside its capsule
                self.axis[g], self.half[g], self.radius[g] = 2, sz[1], sz[0]
            elif k in (_BOX, _ELLIPSOID):
                i = int(np.argmax(sz))
                rest = np.delete(sz, i)
                self.axis[g], self.half[g] = i, sz[i]
                self.radius[g] = float(np.hypot(*rest) if k == _BOX else rest.max())
            elif k == _MESH and mj.geom_dataid[g] >= 0 and self.mesh_capsules:
                self.axis[g], self.half[g], self.radius[g] = mesh_capsule(mj, g)
        self.rbound = mj.geom_rbound[self.a] + mj.geom_rbound[self.b]  # (P,) [m]
        plane = (kind[self.a] == _PLANE) | (kind[self.b] == _PLANE)
        self.always = np.where(plane, -np.inf, 0.0)
        self.broad = ClipBroadPhase(mj, self.a, self.b)
        # Pairs of two geoms without a segment (spheres, meshes): their capsules are their
        # spheres, never above the broad phase's bound.
        self.segment = (self.half[self.a] + self.half[self.b]) > 0.0

    def spheres(self, geom_xpos: np.ndarray) -> np.ndarray:
        """``(T, P)`` the pairs' bounding spheres' gaps [m] (a looser bound, cheap) at geom
        positions ``(T, ngeom, 3)`` [m]."""
        gap = np.linalg.norm(geom_xpos[:, self.a] - geom_xpos[:, self.b], axis=-1)
        return gap - self.rbound - ROUNDING_M + self.always

    def bound(
        self, xpos: np.ndarray, xmat: np.ndarray, t: np.ndarray, p: np.ndarray, spheres: bool = True
    ) -> np.ndarray:
        """``(n,)`` the bound [m] of pairs ``p`` at frames ``t`` (``(n,)`` each), from geom poses
        ``(T, ngeom, 3)`` [m] and ``(T, ngeom, 9)``: the capsules', or the spheres' if higher
        (``spheres``; without, the capsules' alone)."""
        ends = []
        a, b = self.a[p], self.b[p]
        # Flat gathers of the same entries (a third of the cost of 3-index fancy indexing).
        x, R = xpos.reshape(-1, 3), xmat.reshape(-1)
        rows = 3 * np.arange(3)  # a row-major rotation's column k: entries k, 3 + k, 6 + k
        at = (t * xpos.shape[1] + a, t * xpos.shape[1] + b)  # rows of (frame, geom)
        for g, row in zip((a, b), at, strict=True):
            # Each geom's segment half-vector: column ``axis`` of its rotation.
            column = R.take((9 * row + self.axis.take(g))[:, None] + rows)
            ends += [x.take(row, axis=0), column * self.half.take(g)[:, None]]
        out = segments_gap(*ends) - self.radius.take(a) - self.radius.take(b)
        if spheres:
            gap = np.linalg.norm(ends[0] - ends[2], axis=-1)
            out = np.maximum(out, gap - self.rbound.take(p))
        return out - ROUNDING_M + self.always.take(p)

    def lower(self, xpos: np.ndarray, xmat: np.ndarray, within: float) -> np.ndarray:
        """``(T, P)`` the broad phase's bound (:class:`ClipBroadPhase`; boxes where the spheres
        come ``within`` [m]), or the spheres' (:meth:`spheres`) while its kernels are not
        compiled; lowered by :data:`ROUNDING_M`."""
        out = self.broad.bounds(xpos, xmat, within)
        return self.spheres(xpos) if out is None else out - ROUNDING_M

    def refined(
        self, xpos: np.ndarray, xmat: np.ndarray, lower: np.ndarray, below: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pair-frames ``(t, p)`` whose bound ``lower`` ``(T, P)`` [m] is below ``below``
        even after the capsules (:meth:`bound`, where a pair has a segment), and that bound."""
        t, p = np.nonzero(lower < below)
        bound = lower[t, p]
        s = np.flatnonzero(self.segment[p])
        bound[s] = np.maximum(self.bound(xpos, xmat, t[s], p[s], spheres=False), bound[s])
        keep = bound < below
        return t[keep], p[keep], bound[keep]


_G = mujoco.mjtGeom
_PLANE, _SPHERE, _CAPSULE = int(_G.mjGEOM_PLANE), int(_G.mjGEOM_SPHERE), int(_G.mjGEOM_CAPSULE)
_CYLINDER, _BOX, _ELLIPSOID = int(_G.mjGEOM_CYLINDER), int(_G.mjGEOM_BOX), int(_G.mjGEOM_ELLIPSOID)
_MESH = int(_G.mjGEOM_MESH)
#: Per model: :meth:`PairBounds.of`'s bounds, at most :data:`_BOUNDS_KEPT` pair lists.
_BOUNDS: weakref.WeakKeyDictionary[mujoco.MjModel, dict[tuple[Any, ...], PairBounds]] = (
    weakref.WeakKeyDictionary()
)
_BOUNDS_KEPT = 4
#: What a :class:`PairBounds` reads of its model (besides its meshes' vertices).
_BOUND_FIELDS = ("geom_type", "geom_size", "geom_rbound", "geom_aabb", "geom_dataid")
#: Per model: mesh geom → its :func:`mesh_capsule`.
_MESH_CAPSULES: weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, tuple[int, float, float]]] = (
    weakref.WeakKeyDictionary()
)
#: Half-lengths :func:`mesh_capsule` tries, as shares of the vertices' reach along the axis.
_HALF_SHARES = np.linspace(0.0, 1.0, 21)


def mesh_capsule(mj: mujoco.MjModel, g: int) -> tuple[int, float, float]:
    """(local axis, half-length [m], radius [m]) of a capsule about mesh geom ``g``'s vertices
    in its frame (where MuJoCo centres a mesh), its segment through the origin along the axis
    they reach farthest on: of the half-lengths tried (:data:`_HALF_SHARES` of that reach),
    the one of least volume; the radius the farthest vertex from the segment, so every vertex
    and their hull (what ``mj_geomDistance`` measures) lie inside. On a G1's links the pairs'
    bounds come 3x closer to their distances than the bounding sphere's (``geom_rbound``)."""
    memo = _MESH_CAPSULES.setdefault(mj, {})
    if g not in memo:
        mesh = int(mj.geom_dataid[g])
        # Its hull's vertices only (MuJoCo's, the hull its distances are of): the farthest
        # from the origin along an axis and from a segment are hull vertices (both
        # distances convex), so the same capsule from a G1 torso's 1,266 vertices instead
        # of 22,296 (bit for bit on ten robots; Qhull leaves out points within ~1e-9 m).
        V = mesh_vertices(mj, mesh, hull=True)
        axis = int(np.argmax(np.abs(V).max(axis=0)))
        along, across = V[:, axis], np.delete(V, axis, axis=1)
        halves = _HALF_SHARES * float(np.abs(along).max())
        # (H, N): each vertex's distance from each segment
        out = np.abs(along)[None] - halves[:, None]
        dist = np.sqrt(np.maximum(out, 0.0) ** 2 + (across**2).sum(axis=1)[None])
        radii = dist.max(axis=1)
        i = int(np.argmin(radii**2 * (2.0 * halves + 4.0 / 3.0 * radii)))
        memo[g] = axis, float(halves[i]), float(radii[i])
    return memo[g]


def segments_gap(c1: np.ndarray, h1: np.ndarray, c2: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """``(...)`` distance [m] between segments ``c ± h`` (centres and half-vectors ``(..., 3)``):
    the closest points' parameters clamped to the segments (Ericson, *Real-Time Collision
    Detection*, 5.1.9), a segment of length 0 a point."""
    d1, d2, r = 2.0 * h1, 2.0 * h2, (c1 - h1) - (c2 - h2)

    def dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("...i,...i->...", u, v)

    a, e, b, c, f = dot(d1, d1), dot(d2, d2), dot(d1, d2), dot(d1, r), dot(d2, r)
    tiny = 1e-18
    denom = a * e - b * b
    a_, e_ = np.maximum(a, tiny), np.maximum(e, tiny)
    s = np.where(denom > tiny, np.clip((b * f - c * e) / np.maximum(denom, tiny), 0.0, 1.0), 0.0)
    t = np.where(e > tiny, (b * s + f) / e_, 0.0)
    # t outside [0, 1]: clamp it and take s again for that end of the second segment.
    s = np.where(t < 0.0, np.clip(-c / a_, 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / a_, 0.0, 1.0), s)
    s = np.where(e > tiny, s, np.clip(-c / a_, 0.0, 1.0))  # a point second
    s = np.where(a > tiny, s, 0.0)  # a point first
    t = np.clip(t, 0.0, 1.0)
    gap = r + d1 * s[..., None] - d2 * t[..., None]
    return np.sqrt((gap * gap).sum(-1))
