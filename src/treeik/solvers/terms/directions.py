"""Segment directions as a QP objective: the unit vector between two frames' points, aimed at a
target direction (:class:`DirectionsTerm`, one compiled pass:
:mod:`treeik.solvers._qp_kernels_directions`).

A segment ``(a, b)`` is the vector d = p_b − p_a between two frames' origins (sites, bodies or
geoms); its direction is u = d / ‖d‖, with Jacobian J_u = (I − u uᵀ) (J_b − J_a) / ‖d‖ (J_a,
J_b the points' translational Jacobians, world frame). The term's error is e = u − û against
the target direction û (‖e‖ ≈ the angle between them [rad] while it is small), and it adds

    ‖w (J_u Δq + α e)‖²

to the objective: a limb's pointing, in [cost]/[rad], whatever the limb's length (a position
cost [cost]/[m] on a limb's end weighs a 10 cm limb's angle a tenth of a 1 m limb's).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from treeik.model import RobotModel
from treeik.solvers import _qp_kernels, qp_jit
from treeik.solvers.terms.base import ObjectiveTerm, Tick

__all__ = ["DirectionsTerm", "FramePoints"]


_KIND = {"site": _qp_kernels.SITE, "body": _qp_kernels.BODY, "geom": _qp_kernels.GEOM}


class FramePoints:
    """The frames' points: MuJoCo kind, id and body of each, and their world positions."""

    def __init__(self, model: RobotModel, frames: Sequence[str]):
        mj = self.mj = model.mj
        found = [model.frame(f) for f in frames]
        body_of = {"site": mj.site_bodyid, "geom": mj.geom_bodyid}
        bodies = [fr.id if fr.kind == "body" else int(body_of[fr.kind][fr.id]) for fr in found]
        self.kind = np.array([_KIND[fr.kind] for fr in found], dtype=np.int64)
        self.ids = np.array([fr.id for fr in found], dtype=np.int64)
        self.bodies = np.array(bodies, dtype=np.int64)
        self.found = found

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """``(n, 3)`` the frames' world positions [m]."""
        where = {"site": data.site_xpos, "body": data.xpos, "geom": data.geom_xpos}
        return np.array([where[fr.kind][fr.id] for fr in self.found]).reshape(-1, 3)


class _Aim(NamedTuple):
    """The segments a term aims with one set of targets (:meth:`DirectionsTerm._aim`)."""

    use: np.ndarray  # (L,) the segments aimed
    ends: np.ndarray  # (L, 2) the rows of their start's and end's target poses
    pairs: np.ndarray  # (L, 2) their points
    costs: np.ndarray  # (L,) their weights


class DirectionsTerm(ObjectiveTerm):
    """Segments between frames pointed along target directions (module docstring).

    The target of segment ``(a, b)`` is, each tick, the direction between the tick's position
    targets of frames ``a`` and ``b`` (a segment without both is left out that tick), or the
    directions given to :meth:`set_directions` (then no position target is needed).

    Args:
        model: the robot.
        segments: ``(a, b)`` frame names (``NAME`` or ``kind:NAME``) per segment.
        cost: weight w [cost]/[rad]: one for every segment, or one per segment (0: the
            segment adds nothing).
        gain: task gain α in (0, 1] (the solver's, so the term moves as its frame tasks do).
        jit: run the compiled kernel once the QP's assembly is loaded compiled (None, True)
            or always Python (False; :func:`treeik.solvers.qp_jit.directions`).
    """

    def __init__(
        self,
        model: RobotModel,
        segments: Sequence[tuple[str, str]],
        cost: float | Sequence[float],
        gain: float = 1.0,
        jit: bool | None = None,
    ):
        names = list(dict.fromkeys(f for seg in segments for f in seg))
        self.segments = [tuple(seg) for seg in segments]
        pairs = [[names.index(a), names.index(b)] for a, b in self.segments]
        self.pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        self.names, self.gain, self.jit = names, float(gain), jit
        self.costs = np.broadcast_to(np.asarray(cost, dtype=float), (len(self.segments),)).copy()
        self.cost = float(self.costs.max(initial=0.0))  # the largest: 0 when none is weighed
        self.points = FramePoints(model, names)
        self._directions: np.ndarray | None = None
        self._direction_poses = np.zeros((0, 7))  # row 0 at 0, row 1 + k: direction k
        #: Per set of targets (None: set_directions'): the segments aimed, their targets'
        #: columns, their pairs of points and their weights shaped for J_u and e.
        self._aims: dict[tuple[str, ...] | None, _Aim] = {}
        self._data: object = None  # the MjData whose views _views holds
        self._views: tuple[np.ndarray, ...] = ()

    def set_directions(self, directions: np.ndarray | None) -> None:
        """Aim every segment at ``directions`` ``(L, 3)`` (any length; None: back to the
        position targets' directions)."""
        if directions is None:
            self._directions = None
            return
        d = np.asarray(directions, dtype=float).reshape(len(self.segments), 3)
        self._directions = d / np.maximum(np.linalg.norm(d, axis=-1), 1e-12)[:, None]
        # as target poses whose positions run from row 0 (the origin) to each direction
        self._direction_poses = np.zeros((len(self.segments) + 1, 7))
        self._direction_poses[1:, 4:] = d  # (the kernel normalises)

    def angles(self, data: mujoco.MjData, q: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """``(L,)`` each segment's angle [rad] at ``q`` against ``directions`` ``(L, 3)``
        (unit vectors; ``data`` is set to ``q`` and its kinematics run)."""
        data.qpos[:] = q
        mujoco.mj_kinematics(self.points.mj, data)
        p = self.points.positions(data)
        d = p[self.pairs[:, 1]] - p[self.pairs[:, 0]]
        d /= np.maximum(np.linalg.norm(d, axis=-1), 1e-12)[:, None]
        return np.arccos(np.clip(np.einsum("li,li->l", d, directions), -1.0, 1.0))

    def _aim(self, specs: tuple[str, ...] | None, columns: list[int] | None) -> _Aim:
        """The segments aimed with the targets ``specs`` in ``columns`` (None: every segment,
        at :meth:`set_directions`'), made once per set of targets."""
        if columns is None or specs is None:
            use = np.arange(len(self.segments), dtype=np.int64)
            cols = np.stack((np.zeros_like(use), use + 1), axis=1)  # (_direction_poses' rows)
        else:
            column = {specs[i]: c for c, i in enumerate(columns)}
            take = [k for k, (a, b) in enumerate(self.segments) if a in column and b in column]
            use = np.array(take, dtype=np.int64)
            cols = np.array([[column[self.segments[k][0]], column[self.segments[k][1]]]
                             for k in take], dtype=np.int64).reshape(-1, 2)  # fmt: skip
        return _Aim(use, cols, self.pairs[use], self.costs[use])

    def _aimed(self, tick: Tick) -> tuple[_Aim, np.ndarray]:
        """(the segments aimed this tick, the target poses their ends index: the kernel
        normalises the direction between each segment's two)."""
        if self._directions is not None:
            aim = self._aims.get(None)
            if aim is None:
                aim = self._aims[None] = self._aim(None, None)
            return aim, self._direction_poses
        fs = tick.frames
        aim = self._aims.get(fs.specs)
        if aim is None:
            aim = self._aims[fs.specs] = self._aim(fs.specs, fs.frame_index)
        return aim, fs.target_wxyz_xyz

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        if self.cost <= 0.0:
            return 0.0
        aim, poses = self._aimed(tick)
        if not aim.use.size:
            return 0.0
        pts = self.points
        qp_jit.directions(self.jit)(
            pts.kind, pts.ids, pts.bodies, aim.pairs, poses, aim.ends, aim.costs, self.gain,
            *self._arrays(tick.configuration.data), H, c,
        )  # fmt: skip
        return 0.0

    def _arrays(self, data: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """The kernel's MjData arrays and model topology: views made once per MjData (each
        attribute read makes a new one)."""
        if data is not self._data:
            mj = self.points.mj
            self._views = (
                data.site_xpos, data.xpos, data.geom_xpos, data.cdof, data.subtree_com,
                mj.body_rootid, mj.body_dofnum, mj.body_dofadr, mj.body_parentid, mj.dof_parentid,
            )  # fmt: skip
            self._data = data
        return self._views

    def __repr__(self) -> str:
        return f"DirectionsTerm(segments={len(self.segments)}, cost={self.costs.tolist()})"
