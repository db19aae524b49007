"""Segment directions as a QP objective: the unit vector between two frames' points, aimed at a
target direction (:class:`DirectionsTerm`), and its Jacobian (:func:`segment_directions`).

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
from treeik.solvers.terms.base import ObjectiveTerm, Tick

__all__ = ["DirectionsTerm", "FramePoints", "segment_directions"]


#: ``o @ _SKEW`` is ``−[o]×`` row by row (``(n, 9)``): ω × o = −[o]× ω, the skew matrix of
#: every point in one product (entries ±o_k exactly: a ±1 and zeros per column).
_SKEW = np.zeros((3, 9))
for _row, _col, _sign in ((2, 1, 1), (1, 2, -1), (0, 5, 1), (2, 3, -1), (1, 6, 1), (0, 7, -1)):
    _SKEW[_row, _col] = _sign


class FramePoints:
    """The frames' points and their translational Jacobians at one configuration.

    A point p on body b moves with DoF i (of b's chain) at cdof_lin,i + cdof_ang,i × (p − c),
    c the subtree centre of mass of b's root (MuJoCo's ``mj_jac``, from ``cdof``): every point
    and DoF in a few array operations (twelve ``mj_jac`` calls cost ~3 times as much).
    """

    def __init__(self, model: RobotModel, frames: Sequence[str]):
        mj = self.mj = model.mj
        found = [model.frame(f) for f in frames]
        body_of = {"site": mj.site_bodyid, "geom": mj.geom_bodyid}
        bodies = [fr.id if fr.kind == "body" else int(body_of[fr.kind][fr.id]) for fr in found]
        self.roots = np.array([mj.body_rootid[b] for b in bodies], dtype=np.int64)
        # each kind's points: (their rows, their ids) for one gather each (kinds with points)
        self.kinds = {
            kind: (np.array([k for k, fr in enumerate(found) if fr.kind == kind], dtype=np.int64),
                   np.array([fr.id for fr in found if fr.kind == kind], dtype=np.int64))
            for kind in ("site", "body", "geom") if any(fr.kind == kind for fr in found)
        }  # fmt: skip
        self.chain = np.zeros((len(found), model.nv), dtype=bool)  # DoFs that move each point
        for k, b in enumerate(bodies):
            while b > 0:
                a, n = mj.body_dofadr[b], mj.body_dofnum[b]
                self.chain[k, a : a + n] = True
                b = mj.body_parentid[b]
        self._chain = self.chain[:, None, :]
        self._p = np.zeros((len(found), 3))
        self._skew = np.zeros((len(found), 9))
        self._jac = np.zeros((len(found), 3, model.nv))
        self._data: object = None  # the MjData whose views _views holds
        self._views: tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], np.ndarray, np.ndarray]

    def _arrays(
        self, data: mujoco.MjData
    ) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
        """(each kind's (positions, rows, ids), ``cdof``, ``subtree_com``): views made once per
        MjData (each attribute read makes a new one)."""
        if data is not self._data:
            where = {"site": data.site_xpos, "body": data.xpos, "geom": data.geom_xpos}
            gathers = [(where[kind], rows, ids) for kind, (rows, ids) in self.kinds.items()]
            self._views = (gathers, data.cdof, data.subtree_com)
            self._data = data
        return self._views

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """``(n, 3)`` the frames' world positions [m]."""
        gathers = self._arrays(data)[0]
        if len(gathers) == 1:  # one kind (the retarget's points: sites): one gather in place
            return np.take(gathers[0][0], gathers[0][2], axis=0, out=self._p)
        for xpos, rows, ids in gathers:
            self._p[rows] = xpos[ids]
        return self._p

    def jacobians(self, data: mujoco.MjData, p: np.ndarray) -> np.ndarray:
        """``(n, 3, nv)`` the points' translational Jacobians (world frame; needs
        ``mj_comPos``)."""
        _, cdof, subtree_com = self._arrays(data)  # cdof (nv, 6): rotation, translation
        o = p - subtree_com[self.roots]
        S = np.matmul(o, _SKEW, out=self._skew).reshape(-1, 3, 3)  # ω × o = −[o]× ω
        J = np.matmul(S, cdof[:, :3].T, out=self._jac)
        J += cdof[:, 3:].T
        J *= self._chain
        return J


def segment_directions(
    p: np.ndarray, J: np.ndarray, pairs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segments' unit directions ``(L, 3)``, their Jacobians ``(L, 3, nv)`` and lengths
    ``(L,)`` [m], from points ``p`` ``(n, 3)``, their Jacobians ``J`` ``(n, 3, nv)`` and the
    segments ``pairs`` ``(L, 2)`` (start, end point; module docstring)."""
    a, b = pairs[:, 0], pairs[:, 1]
    d = p[b] - p[a]
    length = np.maximum(np.sqrt((d * d).sum(axis=1)), 1e-12)
    u = d / length[:, None]
    Jd = J[b] - J[a]
    Ju = Jd - u[:, :, None] * np.matmul(u[:, None, :], Jd)  # (I − u uᵀ) Jd
    Ju /= length[:, None, None]
    return u, Ju, length


class _Aim(NamedTuple):
    """The segments a term aims with one set of targets (:meth:`DirectionsTerm._aim`)."""

    use: np.ndarray  # (L,) the segments aimed
    start: np.ndarray  # (L,) the columns of their start's and end's targets
    end: np.ndarray
    pairs: np.ndarray  # (L, 2) their points
    w3: np.ndarray  # (L, 1, 1) their weights, for J_u
    w2: np.ndarray  # (L, 1) and for e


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
    """

    def __init__(
        self,
        model: RobotModel,
        segments: Sequence[tuple[str, str]],
        cost: float | Sequence[float],
        gain: float = 1.0,
    ):
        names = list(dict.fromkeys(f for seg in segments for f in seg))
        self.segments = [tuple(seg) for seg in segments]
        self.pairs = np.array([[names.index(a), names.index(b)] for a, b in self.segments])
        self.pairs = self.pairs.reshape(-1, 2).astype(np.int64)
        self.names, self.gain = names, float(gain)
        self.costs = np.broadcast_to(np.asarray(cost, dtype=float), (len(self.segments),)).copy()
        self.cost = float(self.costs.max(initial=0.0))  # the largest: 0 when none is weighed
        self.points = FramePoints(model, names)
        self._directions: np.ndarray | None = None
        #: Per set of targets (None: set_directions'): the segments aimed, their targets'
        #: columns, their pairs of points and their weights shaped for J_u and e.
        self._aims: dict[tuple[str, ...] | None, _Aim] = {}

    def set_directions(self, directions: np.ndarray | None) -> None:
        """Aim every segment at ``directions`` ``(L, 3)`` (any length; None: back to the
        position targets' directions)."""
        if directions is None:
            self._directions = None
            return
        d = np.asarray(directions, dtype=float).reshape(len(self.segments), 3)
        self._directions = d / np.maximum(np.linalg.norm(d, axis=-1), 1e-12)[:, None]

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
            cols = np.zeros((0, 2), dtype=np.int64)
        else:
            column = {specs[i]: c for c, i in enumerate(columns)}
            take = [k for k, (a, b) in enumerate(self.segments) if a in column and b in column]
            use = np.array(take, dtype=np.int64)
            cols = np.array([[column[self.segments[k][0]], column[self.segments[k][1]]]
                             for k in take], dtype=np.int64).reshape(-1, 2)  # fmt: skip
        w = self.costs[use]
        return _Aim(use, cols[:, 0], cols[:, 1], self.pairs[use], w[:, None, None], w[:, None])

    def _aimed(self, tick: Tick) -> tuple[_Aim, np.ndarray]:
        """(the segments aimed this tick, their target directions)."""
        if self._directions is not None:
            aim = self._aims.get(None)
            if aim is None:
                aim = self._aims[None] = self._aim(None, None)
            return aim, self._directions
        fs = tick.frames
        aim = self._aims.get(fs.specs)
        if aim is None:
            aim = self._aims[fs.specs] = self._aim(fs.specs, fs.frame_index)
        t = fs.target_wxyz_xyz[:, 4:]
        d = t[aim.end] - t[aim.start]
        return aim, d / np.maximum(np.sqrt((d * d).sum(axis=-1)), 1e-12)[:, None]

    def add_objective(self, tick: Tick, H: np.ndarray, c: np.ndarray) -> float:
        if self.cost <= 0.0:
            return 0.0
        aim, target = self._aimed(tick)
        if not aim.use.size:
            return 0.0
        data = tick.configuration.data
        p = self.points.positions(data)
        u, Ju, _ = segment_directions(p, self.points.jacobians(data, p), aim.pairs)
        WA = (aim.w3 * Ju).reshape(-1, Ju.shape[-1])  # (3L, nv) weighted J_u
        we = (aim.w2 * (u - target)).reshape(-1)
        H += WA.T @ WA
        c += self.gain * (we @ WA)
        return 0.0

    def __repr__(self) -> str:
        return f"DirectionsTerm(segments={len(self.segments)}, cost={self.costs.tolist()})"
