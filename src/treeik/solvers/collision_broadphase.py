"""The collision limit's broad phase: which watched pairs may be within a distance, at once.

:class:`BroadPhase` gives a lower bound on every pair's distance at one configuration from
public MuJoCo data only (``geom_xpos``, ``geom_xmat``, ``geom_rbound``, ``geom_aabb``), by one
loop over all pairs; ``mj_geomDistance`` then runs only for the pairs whose bound is within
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

The loop is :func:`treeik.solvers._collision_kernels.lower_bounds`, its only implementation:
compiled by Numba or run as plain Python (:func:`treeik.solvers.collision_jit.loops`), on the
arrays kept here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from treeik.solvers import _collision_kernels as ck

__all__ = ["BroadPhase"]


class BroadPhase:
    """Lower bounds [m] on the distances of the pairs ``(g1[k], g2[k])`` of one model."""

    def __init__(self, model: mujoco.MjModel, g1: np.ndarray, g2: np.ndarray):
        self.pair_g1 = np.ascontiguousarray(g1, dtype=np.int64)
        self.pair_g2 = np.ascontiguousarray(g2, dtype=np.int64)
        plane = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE
        free = (model.geom_rbound <= 0.0) & ~plane  # no bound: a height field, an SDF
        p1, p2 = plane[self.pair_g1], plane[self.pair_g2]
        #: Each pair's kind (:data:`~treeik.solvers._collision_kernels.BOUNDED`, ...).
        self.kind = np.full(self.pair_g1.size, ck.BOUNDED, dtype=np.int64)
        self.kind[p1 & ~p2] = ck.PLANE_FIRST
        self.kind[p2 & ~p1] = ck.PLANE_SECOND
        self.kind[free[self.pair_g1] | free[self.pair_g2] | (p1 & p2)] = ck.ALWAYS
        #: The two bounding radii of each pair [m]; per model geom its box (``geom_aabb``).
        self.rsum = model.geom_rbound[self.pair_g1] + model.geom_rbound[self.pair_g2]
        self.box_offset = np.ascontiguousarray(model.geom_aabb[:, :3])  # in the geom's frame
        self.box_half = np.ascontiguousarray(model.geom_aabb[:, 3:])

    def lower_bounds(
        self,
        data: mujoco.MjData,
        within: float = np.inf,
        fn: Callable[..., Any] = ck.lower_bounds,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Each pair's distance is at least this [m] at ``data``'s kinematics (−inf: no bound).
        The boxes are tested only on pairs whose spheres come ``within`` [m] (the others keep
        their spheres' bound, already above it). ``fn``: the kernel's entry, plain Python or
        compiled (:func:`~treeik.solvers.collision_jit.loops`); written to ``out`` if given."""
        if out is None:
            out = np.empty(self.pair_g1.size)
        fn(
            data.geom_xpos,
            data.geom_xmat,
            self.pair_g1,
            self.pair_g2,
            self.kind,
            self.rsum,
            self.box_offset,
            self.box_half,
            float(within),
            out,
        )
        return out
