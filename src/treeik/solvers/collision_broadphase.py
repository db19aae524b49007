"""The collision limit's broad phase: which watched pairs may be within a distance, at once.

:class:`BroadPhase` gives a lower bound on every pair's distance at one configuration from
public MuJoCo data only (``geom_xpos``, ``geom_xmat``, ``geom_rbound``, ``geom_aabb``), with
NumPy over all pairs; ``mj_geomDistance`` then runs only for the pairs whose bound is within
the detection distance. It only discards pairs that are farther apart than that distance, so
the rows are those of measuring every pair.

The bound is the larger of two, each a separating test:

* bounding spheres: ``|x_2 − x_1| − r_1 − r_2`` (mink's and MuJoCo's own filter);
* oriented boxes (each geom's ``geom_aabb``, a box in its own frame): projected on the line
  between the boxes' centres, box i reaches at most ``s_i = Σ_k h_ik |R_i[:, k] · u|`` from
  its centre, so the geoms are at least ``|c_2 − c_1| − s_1 − s_2`` apart. A link's mesh is
  long and thin: its sphere is loose (on a Unitree G1 the spheres of 569 pairs let ~133
  through at 0.15 m, the boxes ~3× fewer).

A plane (the floor) bounds the other geom by its half space, ``n · (c − x_plane) − s(n)``. A
geom without a bound (a height field: ``geom_rbound`` 0) is always measured.
"""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["BroadPhase"]


class BroadPhase:
    """Lower bounds [m] on the distances of the pairs ``(g1[k], g2[k])`` of one model."""

    def __init__(self, model: mujoco.MjModel, g1: np.ndarray, g2: np.ndarray):
        self.g1, self.g2 = np.asarray(g1, dtype=int), np.asarray(g2, dtype=int)
        geoms = np.union1d(self.g1, self.g2)
        #: Column of each pair's geoms in the per-geom arrays of :meth:`lower_bounds`.
        self._c1 = np.searchsorted(geoms, self.g1)
        self._c2 = np.searchsorted(geoms, self.g2)
        self._geoms = geoms
        self._rbound = model.geom_rbound[geoms].copy()
        self._offset = model.geom_aabb[geoms, :3].copy()  # box centre in the geom's frame
        self._half = model.geom_aabb[geoms, 3:].copy()
        plane = model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_PLANE
        free = (self._rbound <= 0.0) & ~plane  # no bound: a height field, an SDF
        p1, p2 = plane[self._c1], plane[self._c2]
        self._always = np.flatnonzero(free[self._c1] | free[self._c2] | (p1 & p2))
        self._plane = np.flatnonzero((p1 ^ p2) & ~(free[self._c1] | free[self._c2]))
        self._plane_is_1 = p1[self._plane]
        self._bounded = np.flatnonzero(~(p1 | p2) & ~(free[self._c1] | free[self._c2]))
        k = self._bounded
        self._rsum = self._rbound[self._c1[k]] + self._rbound[self._c2[k]]

    def lower_bounds(self, data: mujoco.MjData, within: float = np.inf) -> np.ndarray:
        """Each pair's distance is at least this [m] at ``data``'s kinematics (−inf: no bound).
        The boxes are tested only on pairs whose spheres come ``within`` [m] (the others keep
        their spheres' bound, already above it)."""
        x = data.geom_xpos[self._geoms]
        out = np.full(self.g1.size, -np.inf)
        k = self._bounded
        if k.size:
            c1, c2 = self._c1[k], self._c2[k]
            d = x[c2] - x[c1]
            spheres = np.sqrt((d * d).sum(axis=1)) - self._rsum
            out[k] = spheres
            near = np.flatnonzero(spheres <= within)
            if near.size:
                R = data.geom_xmat[self._geoms].reshape(-1, 3, 3)
                centre = x + np.matmul(R, self._offset[:, :, None])[:, :, 0]
                c1, c2 = c1[near], c2[near]
                u = centre[c2] - centre[c1]
                length = np.sqrt((u * u).sum(axis=1))
                u /= np.maximum(length, 1e-12)[:, None]
                boxes = length - self._support(R, c1, u) - self._support(R, c2, u)
                out[k[near]] = np.maximum(spheres[near], boxes)
        k = self._plane
        if k.size:
            R = data.geom_xmat[self._geoms].reshape(-1, 3, 3)
            centre = x + np.matmul(R, self._offset[:, :, None])[:, :, 0]
            plane = np.where(self._plane_is_1, self._c1[k], self._c2[k])
            other = np.where(self._plane_is_1, self._c2[k], self._c1[k])
            n = R[plane][:, :, 2]  # the plane's normal: its frame's z axis
            height = ((centre[other] - x[plane]) * n).sum(axis=1)
            out[k] = height - self._support(R, other, n)
        return out

    def _support(self, R: np.ndarray, cols: np.ndarray, u: np.ndarray) -> np.ndarray:
        """How far each box reaches from its centre along the unit vectors ``u`` [m]."""
        along = np.abs(np.matmul(u[:, None, :], R[cols])[:, 0, :])  # |R_iᵀ u|: the box's axes
        return (along * self._half[cols]).sum(axis=1)
