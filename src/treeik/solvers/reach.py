"""Which targets no configuration reaches: a frame farther from its chain's first joint than
the chain can stretch. No static search converges there: the POE solvers then skip the
two-level search (:func:`~treeik.solvers.search.trunk_outer`, ten times the plain restarts'
cost on the 60-joint, 8-frame tree), keeping the plain restarts, which still refine the best
effort; every solver says so in the result's message.

The bound: a hinge or ball joint turns everything after it about its anchor, so the distance
from one joint's anchor to the next joint's (and from the last anchor to the frame) is the
same at every configuration; a slide changes it by at most its travel. The chain's first
anchor does not move (no joint above it). So the frame stays within

    R = Σ |a_{i+1} − a_i| + |p_frame − a_last| + Σ_slides max(|lo|, |hi|)

of that anchor (measured at qpos0). A chain with a free joint (a floating base) or an
unlimited slide has no such bound.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from treeik.model import RobotModel, frame_pose, is_com
from treeik.solvers.base import Target


class ReachBound:
    """The reach bound of each target frame of one model (computed once per frame)."""

    def __init__(self, model: RobotModel):
        self.model = model
        self._data = mujoco.MjData(model.mj)
        self._data.qpos[:] = model.mj.qpos0
        mujoco.mj_kinematics(model.mj, self._data)
        #: frame spec -> (first anchor [m], radius [m]), or None: no bound.
        self._bounds: dict[str, tuple[tuple[float, ...], float] | None] = {}

    def bound(self, spec: str) -> tuple[tuple[float, ...], float] | None:
        """The fixed point and radius [m] the frame ``spec`` stays within; None if unbounded
        (a free joint or an unlimited slide on its chain) or fixed to the world."""
        if spec in self._bounds:
            return self._bounds[spec]
        mj, data = self.model.mj, self._data
        joints: list[int] = []  # the chain's joints, frame side first
        b = 0 if is_com(spec) else self.model.frame_body(spec)  # the centre of mass: no chain
        while b > 0:
            adr, num = int(mj.body_jntadr[b]), int(mj.body_jntnum[b])
            joints += reversed(range(adr, adr + num))
            b = int(mj.body_parentid[b])
        out: tuple[tuple[float, ...], float] | None = None
        if joints and all(mj.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE for j in joints):
            p = frame_pose(data, self.model.frame(spec))[:3, 3]
            anchors = [data.xanchor[j] for j in joints]
            radius = float(np.linalg.norm(p - anchors[0]))
            radius += sum(float(np.linalg.norm(a - c)) for a, c in itertools.pairwise(anchors))
            for j in joints:
                if mj.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:
                    lo, hi = mj.jnt_range[j] if mj.jnt_limited[j] else (-math.inf, math.inf)
                    q0 = float(mj.qpos0[mj.jnt_qposadr[j]])  # the anchors' configuration
                    radius += max(abs(float(lo) - q0), abs(float(hi) - q0))
            if math.isfinite(radius):
                out = (tuple(anchors[-1].tolist()), radius)
        self._bounds[spec] = out
        return out

    def beyond(self, targets: Sequence[Target], tol_pos: float) -> str | None:
        """Why the first target whose position lies out of its frame's reach by more than
        ``tol_pos`` [m] cannot be reached (None if every one may be)."""
        bounds = self._bounds
        for t in targets:
            spec = t.frame
            found = bounds[spec] if spec in bounds else self.bound(spec)
            if found is None or t.position_cost == 0.0:  # unbounded / position not judged
                continue
            anchor, radius = found
            T = t.T_world_target  # (plain floats: a few targets, where NumPy calls dominate)
            d = math.dist((T[0, 3], T[1, 3], T[2, 3]), anchor)
            # (a relative margin: FK and the bound round differently)
            if d > radius * (1.0 + 1e-9) + tol_pos:
                return (
                    f"target {spec!r} lies {d:.3g} m from its chain's first joint, which "
                    f"reaches {radius:.3g} m at most"
                )
        return None
