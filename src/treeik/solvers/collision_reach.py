"""Pairs out of reach: a lower bound on a geom pair's distance over every configuration.

:class:`Reach` bounds it from the kinematic tree alone, and by sampling the joint ranges of
pairs with few hinges between them; :func:`~treeik.solvers.collision_pairs.select_pairs`
leaves out the pairs it proves never come within the detection distance.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from collections.abc import Callable

import mujoco
import numpy as np

from treeik.model import mesh_vertices
from treeik.rotations import axis_angle_to_matrix
from treeik.solvers import collision_jit

#: Pairs with at most this many limited hinges between them get :meth:`Reach._sampled`.
_SAMPLED_DOFS = 3
#: Grid points per joint of :meth:`Reach._sampled`, by the number of joints.
_SAMPLES = {1: 91, 2: 41, 3: 21}
#: Per model (its :func:`_fingerprint`): (geom a, geom b) → (lower bound [m], the ``need`` and
#: ``exact_to`` it was computed to: :meth:`Reach.lower_bound`). Keyed by content, not by the
#: object: a retarget works on its own copy of the model, and on a Unitree G1 the bounds cost
#: 1-3 s of every call.
_BOUNDS: dict[bytes, dict[tuple[int, int], tuple[float, float, float]]] = {}
#: Models whose bounds :data:`_BOUNDS` keeps (the oldest dropped first).
_MODELS_KEPT = 16
#: What the bounds read of a model: the tree, joints, geoms, meshes and the qpos0 they are
#: measured from.
_FIELDS = (
    "qpos0",
    "body_parentid",
    "body_weldid",
    "body_pos",
    "body_quat",
    "body_jntnum",
    "body_jntadr",
    "jnt_type",
    "jnt_bodyid",
    "jnt_qposadr",
    "jnt_pos",
    "jnt_axis",
    "jnt_range",
    "jnt_limited",
    "geom_type",
    "geom_bodyid",
    "geom_dataid",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_rbound",
    "geom_aabb",
    "mesh_vertadr",
    "mesh_vertnum",
    "mesh_vert",
    "mesh_graphadr",
    "mesh_graph",
    "mesh_face",
    "mesh_polyadr",
    "mesh_polynum",
    "mesh_polyvert",
    "geom_margin",
)


def _fingerprint(mj: mujoco.MjModel) -> bytes:
    """A digest of everything :class:`Reach` reads of ``mj`` (two equal models, one digest)."""
    digest = hashlib.blake2b(digest_size=20)
    for name in _FIELDS:
        if hasattr(mj, name):  # (the polygon fields are MuJoCo 3.2's)
            digest.update(np.ascontiguousarray(getattr(mj, name)).tobytes())
    for name in ("ccd_iterations", "ccd_tolerance"):
        digest.update(repr(getattr(mj.opt, name)).encode())
    return digest.digest()


#: [m]: mj_geomDistance reports distances up to this bound when asked for the closest pairs.
DISTMAX = 10.0


def in_subtree(mj: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(mj.body_parentid[body])
    return root == 0


class Reach:
    """A lower bound on a geom pair's distance over every configuration, from the kinematic
    tree alone (joint angles unbounded, slide joints within their range).

    Below the pair's lowest common weld C, each side hangs off the first joint of its path: that
    joint's anchor P is fixed in C's frame. Every point of the side's geom stays within R of P,
    R summed down the path: per jointed body, the distance from its last joint's anchor to the
    next body's first anchor (or to the geom's centre, plus its bounding radius), the distances
    between its own joints' anchors, and its slide joints' reach (each rotation keeps the
    distance to its anchor; the triangle inequality adds the rest). So the geoms are never closer
    than ``|P_A − P_B| − R_A − R_B``. A free joint on a path (or an unlimited slide) gives no
    bound. Distances are taken at ``qpos0``, between points of one rigid weld, which no
    configuration changes.
    """

    def __init__(self, mj: mujoco.MjModel):
        self.mj = mj
        self.data = mujoco.MjData(mj)
        mujoco.mj_kinematics(mj, self.data)
        self._key = b""  # the model's fingerprint, once asked
        # The grid's configurations: one MjData for every pair (a G1's took 0.3-0.7 ms to
        # make, 124 times a pair choice; each point sets every qpos before its kinematics).
        self._grid_data: mujoco.MjData | None = None
        self._sides: dict[tuple[int, int], tuple[np.ndarray, float]] = {}  # (g, top) -> _side
        self._points: dict[int, tuple[np.ndarray, float]] = {}  # g -> _geom_points at qpos0
        self._axis: dict[tuple[int, int], float] = {}  # (g, joint) -> _axis_lever
        self._turned: dict[tuple[int, int], np.ndarray] = {}  # (joint, n) -> _turns
        # A G1's pair choice asks ~1,200 bounds of its 73 geoms: each pair's walks up the tree
        # (its welds' common one, each side's path below it) cost more than its bound.
        self._tops: dict[tuple[int, int], int] = {}  # (weld, weld) -> _top
        self._paths: dict[tuple[int, int], list[int]] = {}  # (body, top) -> _path
        self._jntnum = mj.body_jntnum.tolist()
        self._plane = (mj.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).tolist()

    def _turns(self, j: int, values: np.ndarray) -> np.ndarray:
        """``(n, 9)`` hinge ``j``'s rotations (row-major, in the world at qpos0) to its ``values``
        [rad], the grid's ``n`` over its range (kept: a joint's grid serves every pair it moves)."""
        key = (j, values.size)
        if key not in self._turned:
            axis = np.broadcast_to(self.data.xaxis[j], (values.size, 3))
            turn = values - self.mj.qpos0[self.mj.jnt_qposadr[j]]
            self._turned[key] = axis_angle_to_matrix(axis, turn).reshape(values.size, 9)
        return self._turned[key]

    def _path(self, body: int, top: int) -> list[int]:
        """Jointed bodies from just below weld ``top`` down to ``body`` (top first; kept, not
        to be changed)."""
        key = (body, top)
        if key not in self._paths:
            self._paths[key] = self._path_of(body, top)
        return self._paths[key]

    def _path_of(self, body: int, top: int) -> list[int]:
        mj, out = self.mj, []
        while body != top and body > 0:
            if mj.body_jntnum[body] > 0:
                out.append(body)
            body = int(mj.body_parentid[body])
        return out[::-1]

    def _side(self, g: int, top: int) -> tuple[np.ndarray, float]:
        """(P, R) of geom ``g`` below weld ``top`` (P read-only: kept per geom and weld, a pair
        selection asks for each geom's hundreds of times)."""
        key = (g, top)
        if key not in self._sides:
            self._sides[key] = self._side_of(g, top)
        return self._sides[key]

    def _side_of(self, g: int, top: int) -> tuple[np.ndarray, float]:
        mj, d = self.mj, self.data
        path = self._path(int(mj.geom_bodyid[g]), top)
        if not path:
            return d.geom_xpos[g].copy(), float(mj.geom_rbound[g])
        radius = float(mj.geom_rbound[g])
        for i, body in enumerate(path):
            joints = range(mj.body_jntadr[body], mj.body_jntadr[body] + mj.body_jntnum[body])
            anchors = []
            for j in joints:
                kind = mj.jnt_type[j]
                if kind == mujoco.mjtJoint.mjJNT_FREE:
                    return d.geom_xpos[g].copy(), math.inf
                if kind == mujoco.mjtJoint.mjJNT_SLIDE:
                    if not mj.jnt_limited[j]:
                        return d.geom_xpos[g].copy(), math.inf
                    radius += float(np.max(np.abs(mj.jnt_range[j])))
                anchors.append(d.xanchor[j])
            for a0, a1 in itertools.pairwise(anchors):
                radius += float(np.linalg.norm(a1 - a0))
            last = i + 1 == len(path)
            nxt = d.geom_xpos[g] if last else d.xanchor[mj.body_jntadr[path[i + 1]]]
            radius += float(np.linalg.norm(nxt - anchors[-1]))
        return d.xanchor[mj.body_jntadr[path[0]]].copy(), radius

    def _levers(self, g: int, path: list[int]) -> list[tuple[int, float, float]]:
        """(joint, lever, tight lever) of each joint on geom ``g``'s ``path``: how far [m] g's
        points ever are from the joint's anchor (:meth:`_side`'s radius, j's body taken as the
        first of its own path) and from its axis (:meth:`_axis_lever`, at most the first)."""
        mj, d, out = self.mj, self.data, []
        for i, body in enumerate(path):
            first = int(mj.body_jntadr[body])
            for j in range(first, first + int(mj.body_jntnum[body])):
                _, lever = self._side(g, int(mj.body_parentid[body]))
                lever += float(np.linalg.norm(d.xanchor[j] - d.xanchor[first]))
                out.append((j, lever, min(lever, self._axis_lever(g, path, i, j))))
        return out

    def _top(self, a: int, b: int) -> int:
        """The lowest common weld of geoms ``a`` and ``b``'s bodies."""
        mj = self.mj
        wa, wb = int(mj.body_weldid[mj.geom_bodyid[a]]), int(mj.body_weldid[mj.geom_bodyid[b]])
        key = (wa, wb)
        if key not in self._tops:
            top = wa
            while not in_subtree(mj, wb, top):
                top = int(mj.body_weldid[mj.body_parentid[top]])
            self._tops[key] = top
        return self._tops[key]

    def _axis_lever(self, g: int, path: list[int], i: int, j: int) -> float:
        """How far [m] from hinge ``j``'s axis (on ``path[i]``) geom ``g``'s points ever are: with
        no joint left between, the farthest of the geom's own points (a mesh's hull vertices;
        else its centre's distance plus its bounding radius); else the next anchor's distance
        from the axis (fixed: both turn with j's body) plus how far the geom's points ever are
        from that anchor (anchor to anchor down the path, then the farthest point from the
        last); inf where a body on the way has several joints. At most :meth:`_sampled`'s
        lever (from the anchor, the geom by its bounding sphere), often far less: a G1's hip
        links about their own hip joints. The grid's pruning reads it; its slack keeps the
        lever (the bounds below the needs, and so the pairs chosen, are the same)."""
        key = (g, j)  # path[i:] is the same for every top above path[i]
        if key not in self._axis:
            self._axis[key] = self._axis_lever_of(g, path[i:], j)
        return self._axis[key]

    def _axis_lever_of(self, g: int, path: list[int], j: int) -> float:
        mj, d, i = self.mj, self.data, 0
        if any(mj.body_jntnum[body] != 1 for body in path):
            return math.inf
        if g not in self._points:  # (a pair selection asks for each geom's many times)
            self._points[g] = _geom_points(mj, d, g)
        points, radius = self._points[g]
        u, anchor = d.xaxis[j], d.xanchor[j]
        if i + 1 < len(path):  # down the path from the next anchor: the last one's points exact
            anchors = [d.xanchor[mj.body_jntadr[body]] for body in path[i + 1 :]]
            radius += float(np.sqrt(((points - anchors[-1]) ** 2).sum(axis=1)).max())
            radius += sum(float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(anchors))
            points = anchors[0][None]
        off = points - anchor
        off -= np.outer(off @ u, u)
        return float(np.sqrt((off * off).sum(axis=1)).max()) + radius

    def cached_bound(self, a: int, b: int, need: float, exact_to: float | None = None) -> float:
        """:meth:`lower_bound`, kept per model (a solver per test or per run asks again)."""
        upto = need if exact_to is None else max(exact_to, need)
        key = self._key = self._key or _fingerprint(self.mj)
        memo = _BOUNDS.get(key)
        if memo is None:
            while len(_BOUNDS) >= _MODELS_KEPT:
                del _BOUNDS[next(iter(_BOUNDS))]
            memo = _BOUNDS[key] = {}
        seen = memo.get((a, b))
        if seen is not None and (seen[1:] == (need, upto) or seen[0] <= seen[1] <= need):
            # A bound above exact_to was only shown above it (the grid's points bounded higher
            # unmeasured): it answers the same question; one at or below its need is what any
            # larger need gives (the tree's bound, the sampling given up).
            return seen[0]
        bound = self.lower_bound(a, b, need, upto)
        memo[(a, b)] = (bound, need, upto)
        return bound

    def lower_bound(
        self, a: int, b: int, need: float | None = None, exact_to: float | None = None
    ) -> float:
        """Never closer than this [m] (−inf: no bound; the sampling gives up, −inf, once it
        cannot exceed ``need``; a sampled bound above ``exact_to``, by default ``need``, is only
        shown to be above it, not as high as it could be: :func:`_grid_minimum`; without a need,
        as high as the grid shows): the larger of the reach bound and,
        for pairs with at most :data:`_SAMPLED_DOFS` limited hinges between them, the sampled
        one (:meth:`_sampled`)."""
        top = self._top(a, b)
        if self._plane[a] or self._plane[b]:
            return -math.inf  # a plane has no bounding sphere
        pa, ra = self._side(a, top)
        pb, rb = self._side(b, top)
        if math.isinf(ra) or math.isinf(rb):
            return -math.inf
        reach = float(np.linalg.norm(pa - pb)) - ra - rb
        if need is not None and reach > need:
            return reach
        upto = need if exact_to is None or need is None else max(exact_to, need)
        return max(reach, self._sampled(a, b, top, need, upto))

    def _sampled(
        self, a: int, b: int, top: int, need: float | None, exact_to: float | None
    ) -> float:
        """The pair's smallest distance on a grid over the joint ranges between the geoms, less
        how far a grid cell lets them move: a turn δ of hinge j moves a geom hanging off it by
        at most ``lever_j · δ`` (``lever_j``: :meth:`_side`'s radius from j's anchor), so no
        configuration is closer than ``grid minimum − Σ_j lever_j · h_j / 2`` (h_j: spacing).
        The grid's minimum is found exactly without measuring every point
        (:func:`_grid_minimum`, its steps from the tighter levers of :meth:`_axis_lever`)."""
        mj = self.mj
        paths = [(g, self._path(int(mj.geom_bodyid[g]), top)) for g in (a, b)]
        if sum(self._jntnum[body] for _, path in paths for body in path) > _SAMPLED_DOFS:
            return -math.inf
        sides = [self._levers(g, path) for g, path in paths]
        rows = sides[0] + sides[1]
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        if not rows or any(mj.jnt_type[j] != hinge or not mj.jnt_limited[j] for j, _, _ in rows):
            return -math.inf
        joints = [j for j, _, _ in rows]
        levers = [lever for _, lever, _ in rows]
        pruning = [tight for _, _, tight in rows]  # the grid's Lipschitz constants
        n = _SAMPLES[len(joints)]
        grids = [np.linspace(*mj.jnt_range[j], n) for j in joints]
        slack = sum(lv * (g[1] - g[0]) / 2 for lv, g in zip(levers, grids, strict=True))
        if self._grid_data is None:
            self._grid_data = mujoco.MjData(mj)
        per_step = [lv * (g[1] - g[0]) for lv, g in zip(pruning, grids, strict=True)]

        def enough(best: float) -> bool:  # a sample this close: no bound above need
            return need is not None and best - slack <= need

        def proven(low: np.ndarray) -> np.ndarray:  # points bounded this high: above exact_to
            if exact_to is None:
                return np.zeros_like(low, bool)
            return np.asarray(low - slack > exact_to)

        grid = _Grid((a, b), joints, [0] * len(sides[0]) + [1] * len(sides[1]), grids, enough)
        stops = (slack, -math.inf if need is None else need)  # enough's, for the compiled loop
        posed = grid.posed(self.data, self._grid_data, stops, self._turns)
        measure = posed or grid.stepped(self._grid_data)
        best = _grid_minimum(n, per_step, measure, (enough, proven))
        return -math.inf if enough(best) else best - slack


#: ``_Grid``'s measurement: (grid indices ``(m, k)``, their bounds ``(m,)``, the smallest so
#: far) → (the distances measured, in order, and the smallest).
Measure = Callable[[np.ndarray, np.ndarray, float], tuple[list[float], float]]


class _Grid:
    """A pair's distances at points of a grid over the hinges between its geoms (``joints``,
    moving geom ``side[c]`` of ``pair``; a side's top first), each hinge at its ``grids``
    values: measured in order until a point's bound is :data:`_PRUNE_MARGIN_M` above the
    smallest so far, or that smallest is ``enough`` (:meth:`Reach._sampled`'s rule)."""

    def __init__(self, pair: tuple[int, int], joints: list[int], side: list[int],
                 grids: list[np.ndarray], enough: Callable[[float], bool]):  # fmt: skip
        self.pair, self.joints, self.side, self.grids = pair, joints, side, grids
        self.enough = enough

    def stepped(self, data: mujoco.MjData) -> Measure:
        """From Python: each point's configuration through ``mj_kinematics`` (``data``), then
        ``mj_geomDistance``."""
        a, b = self.pair
        mj = data.model
        adr = [int(mj.jnt_qposadr[j]) for j in self.joints]
        fromto = np.zeros(6)

        def measure(idx: np.ndarray, bound: np.ndarray, best: float) -> tuple[list[float], float]:
            q = np.tile(mj.qpos0, (idx.shape[0], 1))
            for c, (i, grid) in enumerate(zip(adr, self.grids, strict=True)):
                q[:, i] = grid[idx[:, c]]
            got: list[float] = []
            for values, lb in zip(q, bound.tolist(), strict=True):
                if lb >= best + _PRUNE_MARGIN_M:
                    break  # the rest are bounded higher still
                data.qpos[:] = values
                mujoco.mj_kinematics(mj, data)
                got.append(mujoco.mj_geomDistance(mj, data, a, b, DISTMAX, fromto))
                best = min(best, got[-1])
                if self.enough(best):
                    break
            return got, best

        return measure

    def posed(
        self,
        rest: mujoco.MjData,
        data: mujoco.MjData,
        stops: tuple[float, float],
        turns: Callable[[int, np.ndarray], np.ndarray],
    ) -> Measure | None:
        """The compiled loop (:func:`~treeik.solvers._collision_kernels.grid_distances`): each
        point's two geom poses from their poses at qpos0 (``rest``) and the hinges' turns
        (``turns(j, values)``: hinge j's rotations to its grid ``values``, row-major), written
        into ``data`` (no kinematics: a G1's pair choice measures ~19,000 points); its
        ``stops`` (slack, need) are ``enough``'s. None without the compiled kernels."""
        fns, at = collision_jit.compiled_now(), collision_jit.geom_distance_c()
        if fns is None or at is None:
            return None
        mj = data.model
        rot = np.stack([turns(j, g) for j, g in zip(self.joints, self.grids, strict=True)])
        anchor = np.array([rest.xanchor[j] for j in self.joints])
        start = np.array([np.r_[rest.geom_xpos[g], rest.geom_xmat[g]] for g in self.pair])
        side, pair = np.array(self.side, dtype=np.int64), np.array(self.pair, dtype=np.int64)
        args = (at, mj._address, data._address, data.geom_xpos, data.geom_xmat, pair)
        limits = np.array([0.0, _PRUNE_MARGIN_M, *stops, DISTMAX])

        def measure(idx: np.ndarray, bound: np.ndarray, best: float) -> tuple[list[float], float]:
            out = np.empty(idx.shape[0])
            limits[0] = best
            k = fns[7](*args, np.ascontiguousarray(idx, dtype=np.int64), side, rot, anchor, start,
                       np.ascontiguousarray(bound, dtype=float), limits, out)  # fmt: skip
            got = out[:k].tolist()
            return got, min([best, *got])

        return measure


def _geom_points(mj: mujoco.MjModel, d: mujoco.MjData, g: int) -> tuple[np.ndarray, float]:
    """World points ``(N, 3)`` and a radius [m] about them holding geom ``g`` at ``d``: a mesh's
    hull vertices (MuJoCo's, else all of them) and 0, or its centre and bounding radius."""
    mesh = int(mj.geom_dataid[g])
    if mj.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or mesh < 0:
        return d.geom_xpos[g][None], float(mj.geom_rbound[g])
    verts = mesh_vertices(mj, mesh, hull=True)
    return d.geom_xpos[g] + verts @ d.geom_xmat[g].reshape(3, 3).T, 0.0


#: Strides of :func:`_grid_minimum`'s levels, coarsest first (the last is every point).
_STRIDES = (4, 2, 1)
#: [m]: a grid point is left unmeasured only if its bound is this far above the minimum found:
#: far more than ``mj_geomDistance``'s error (``ccd_tolerance``, 1e-6), so the minimum is
#: the one measuring every point gives, bit for bit.
_PRUNE_MARGIN_M = 1e-3


def _grid_minimum(
    n: int,
    per_step: list[float],
    measure: Measure,
    stops: tuple[Callable[[float], bool], Callable[[np.ndarray], np.ndarray]],
) -> float:
    """A lower bound on the smallest ``distance`` over the grid of ``n`` points on each of
    ``len(per_step)`` axes, measuring few of its points: the smallest so far as soon as it is
    ``enough`` (``stops[0]``); else the grid's minimum, or the lowest bound of the points left
    unmeasured because their bounds are ``proven`` (``stops[1]``: above what is needed), if
    that is lower.

    A pair's distance moves by at most ``per_step[j]`` [m] a grid step along axis j, so a
    point p is at least ``d(q) − Σ_j per_step[j] · |p_j − q_j|`` from any measured point q.
    The grid is measured coarse to fine (:data:`_STRIDES`, each level in scan order, then in
    the order of those bounds): a point is not measured if its bound lies
    :data:`_PRUNE_MARGIN_M` above the smallest distance met (it cannot be the minimum) or is
    proven (a Unitree G1's far pairs, their distance nearly flat over the grid, are shown
    out of reach without finding their minimum). So the result is below ``enough`` exactly
    when the grid's minimum is, and is that minimum bit for bit when no point is proven
    (``proven`` all False: no need). ``measure`` measures points (grid indices ``(m, k)``)
    in order, as :class:`_Grid` does."""
    enough, proven = stops
    k = len(per_step)
    shape = (n,) * k
    measured = np.full(shape, -np.inf)  # -inf: not measured (it bounds nothing)
    best, skipped = math.inf, False  # skipped: some point left unmeasured as proven
    for level, stride in enumerate(_STRIDES):
        idx, flat = _level_points(n, k, stride)
        if level:  # the points still unmeasured, by their bounds, lowest first
            bound = _bounds(measured, per_step).ravel()[flat]
            todo = (measured.ravel()[flat] == -np.inf) & (bound < best + _PRUNE_MARGIN_M)
            far = todo & proven(bound)
            skipped |= bool(far.any())
            todo &= ~far
            order = np.argsort(bound[todo], kind="stable")
            idx, flat, bound = idx[todo][order], flat[todo][order], bound[todo][order]
        else:
            bound = np.full(flat.size, -np.inf)
        got, best = measure(idx, bound, best)
        measured.flat[flat[: len(got)]] = got
        if enough(best):
            return best
    if skipped:  # the proven points' bounds, from every measured point
        low = _bounds(measured, per_step)[measured == -np.inf]
        best = min(best, float(low.min()))
    return best


#: (n, k, stride) → :func:`_level_points` (a G1's pair choice walks 124 grids of 3 shapes).
_LEVELS: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}


def _level_points(n: int, k: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """One level of :func:`_grid_minimum`: the grid indices ``(m, k)`` of every ``stride``-th
    point on each of ``k`` axes of ``n`` (and the last), in scan order, and their flat indices
    (kept: not to be written; writeable, as the compiled grid's built signature takes them)."""
    key = (n, k, stride)
    if key not in _LEVELS:
        axis = np.unique(np.r_[np.arange(0, n, stride), n - 1])
        idx = np.stack(np.meshgrid(*[axis] * k, indexing="ij"), axis=-1).reshape(-1, k)
        flat = np.ravel_multi_index(idx.T, (n,) * k)  # scan order (row-major)
        _LEVELS[key] = idx, flat
    return _LEVELS[key]


def _bounds(measured: np.ndarray, per_step: list[float]) -> np.ndarray:
    """Each grid point's lower bound ``max_q measured(q) − Σ_j per_step[j] · |p_j − q_j|`` (a
    weighted L1 distance transform, axis by axis: ``max_{l ≤ i} (m_l + l w) − i w`` and its
    mirror, running maxima; the sweeps' bounds to rounding)."""
    out = measured
    for axis, w in enumerate(per_step):
        view = np.moveaxis(out, axis, 0)
        ramp = (w * np.arange(view.shape[0])).reshape(-1, *(1,) * (view.ndim - 1))
        ahead = np.maximum.accumulate(view + ramp, axis=0) - ramp
        behind = np.maximum.accumulate((view - ramp)[::-1], axis=0)[::-1] + ramp
        out = np.moveaxis(np.maximum(ahead, behind), 0, axis)
    return out
