"""The self-penetration figure's pairs and its collision pass.

:func:`self_penetrations` runs MuJoCo's collision (``mj_collision``, no margins) only at the
frames where some counted pair may be in contact: where the bounds of
:class:`~treeik.retarget.pair_bounds.PairBounds` put every counted pair's signed distance at
≥ 0, no pair can be deeper than the depth counted, so those frames are left out (on a 10 s
walk of the bundled humanoid or gymnasium's, every frame).
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Collection, Iterator
from contextlib import contextmanager

import mujoco
import numpy as np

from treeik.model import placement_stamp
from treeik.retarget.floor import COLLISION_FIELDS_LOCK
from treeik.retarget.pair_bounds import PairBounds
from treeik.solvers.collision_pairs import pair_exclusion, rest_data

__all__ = ["colliding_copy", "pair_name", "self_pairs", "self_penetrations"]

#: Per model: (judged geoms, rest pose, :func:`~treeik.model.placement_stamp`) →
#: :func:`self_pairs`'s mask and exclusions. A batch
#: worker's clips share one robot: its ~100 pair distances at rest were measured per clip.
_PAIRS: weakref.WeakKeyDictionary[
    mujoco.MjModel, dict[tuple[bytes, bytes, bytes], tuple[np.ndarray, list[tuple[str, str, str]]]]
] = weakref.WeakKeyDictionary()


def pair_name(mj: mujoco.MjModel, a: int, b: int) -> str:
    """``"geomA|geomB"`` (``geom<id>`` for an unnamed one)."""
    return f"{mj.geom(a).name or f'geom{a}'}|{mj.geom(b).name or f'geom{b}'}"


def self_pairs(
    mj: mujoco.MjModel, geoms: np.ndarray, q_rest: np.ndarray
) -> tuple[np.ndarray, list[tuple[str, str, str]]]:
    """``(ngeom, ngeom)`` mask of the pairs self-penetration counts, and the judged pairs left
    out with their reason: the collision limit's rule
    (:func:`~treeik.solvers.collision_pairs.pair_exclusion`); kept per model."""
    key = (
        np.asarray(geoms, dtype=np.int64).tobytes(),
        np.asarray(q_rest, dtype=float).tobytes(),
        placement_stamp(mj),
    )
    memo = _PAIRS.setdefault(mj, {})
    if key not in memo:
        memo[key] = _self_pairs(mj, geoms, q_rest)
    allowed, excluded = memo[key]
    return allowed.copy(), list(excluded)


def _self_pairs(
    mj: mujoco.MjModel, geoms: np.ndarray, q_rest: np.ndarray
) -> tuple[np.ndarray, list[tuple[str, str, str]]]:
    allowed = np.zeros((mj.ngeom, mj.ngeom), dtype=bool)
    excluded: list[tuple[str, str, str]] = []
    rest = rest_data(mj, q_rest)
    for i, a in enumerate(geoms.tolist()):
        for b in geoms[i + 1 :].tolist():
            reason = pair_exclusion(mj, a, b, rest)
            if reason is None:
                allowed[a, b] = allowed[b, a] = True
            else:
                na, nb = pair_name(mj, a, b).split("|")
                excluded.append((na, nb, reason))
    return allowed, excluded


def colliding_copy(mj: mujoco.MjModel, geoms: np.ndarray) -> mujoco.MjModel:
    """A copy of ``mj`` where every judged geom may touch every other (and nothing else), with
    no margins: ``mj_collision`` then reports exactly the touching and penetrating pairs."""
    out = copy.deepcopy(mj)
    _make_colliding(out, geoms)
    return out


#: The model's fields :func:`_make_colliding` sets (restored after :func:`_colliding`).
_SWITCHED = ("geom_contype", "geom_conaffinity", "body_contype", "body_conaffinity",
             "geom_margin", "geom_gap", "pair_margin")  # fmt: skip


def _make_colliding(out: mujoco.MjModel, geoms: np.ndarray) -> None:
    bodies = out.geom_bodyid[geoms]
    out.geom_contype[:] = 0
    out.geom_conaffinity[:] = 0
    out.geom_contype[geoms] = 1
    out.geom_conaffinity[geoms] = 1
    # MuJoCo's broad phase filters bodies first, by the union of their geoms' bits.
    out.body_contype[:] = 0
    out.body_conaffinity[:] = 0
    out.body_contype[bodies] = 1
    out.body_conaffinity[bodies] = 1
    out.geom_margin[:] = 0.0
    out.geom_gap[:] = 0.0
    out.pair_margin[:] = 0.0
    out.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


@contextmanager
def _colliding(mj: mujoco.MjModel, geoms: np.ndarray) -> Iterator[mujoco.MjModel]:
    """``mj`` itself as :func:`colliding_copy` makes it, put back as it was on leaving: the
    same contacts without the copy (a G1's, meshes and all, 74 MB and 43-49 ms of CPU, a
    ToddlerBot's 128 MB and 76-82 ms: once a process or worker, kept for its life). The
    switched fields are read elsewhere only by :func:`~treeik.retarget.floor.judged_geoms`,
    which waits for :data:`~treeik.retarget.floor.COLLISION_FIELDS_LOCK` (held here)."""
    with COLLISION_FIELDS_LOCK:
        saved = [getattr(mj, f).copy() for f in _SWITCHED]
        flags = int(mj.opt.disableflags)
        try:
            _make_colliding(mj, geoms)
            yield mj
        finally:
            for f, v in zip(_SWITCHED, saved, strict=True):
                getattr(mj, f)[:] = v
            mj.opt.disableflags = flags


def self_penetrations(
    mj: mujoco.MjModel,
    qpos: np.ndarray,
    geoms: np.ndarray,
    allowed: np.ndarray,
    poses: tuple[np.ndarray, np.ndarray],
    depth: float,
    apart: Collection[tuple[int, int]] = (),
) -> tuple[np.ndarray, dict[str, int], float]:
    """The frames ``(T,)`` of ``qpos`` ``(T, nq)`` where some ``allowed`` pair (mask of
    :func:`self_pairs`) of the judged ``geoms`` is deeper than ``depth`` [m] (>= 0), the frames
    per pair and the deepest [m]. ``poses``: every geom's world poses ``(T, ngeom, 3)``,
    ``(T, ngeom, 9)`` at those frames, where the bounds look first; ``apart``: pairs
    ``(a, b)``, ``a < b``, known to be at least 0 m apart at every frame (left out of them)."""
    T = qpos.shape[0]
    frames, pair_frames, deepest = np.zeros(T, dtype=bool), dict[str, int](), 0.0
    known = set(apart)
    a, b = np.nonzero(np.triu(allowed))
    pairs = [p for p in zip(a.tolist(), b.tolist(), strict=True) if p not in known]
    if not pairs or not T:
        return frames, pair_frames, deepest
    bounds = PairBounds.of(mj, pairs)
    # A pair bounded at >= 0 m apart is not in contact (mj_collision would report no depth).
    todo = np.unique(bounds.refined(*poses, bounds.lower(*poses, 0.0), 0.0)[0])
    if not todo.size:
        return frames, pair_frames, deepest
    data = mujoco.MjData(mj)
    kinematics, collision = mujoco.mj_kinematics, mujoco.mj_collision
    with _colliding(mj, geoms) as colliding:
        for t in todo.tolist():
            data.qpos[:] = qpos[t]
            kinematics(colliding, data)
            collision(colliding, data)
            n = data.ncon
            if n == 0:
                continue
            g = data.contact.geom[:n]
            deep = (data.contact.dist[:n] < -depth) & allowed[g[:, 0], g[:, 1]]
            if deep.any():
                frames[t] = True
                deepest = max(deepest, float(-data.contact.dist[:n][deep].min()))
                for p, q in {(min(p), max(p)) for p in g[deep].tolist()}:
                    key = pair_name(mj, p, q)
                    pair_frames[key] = pair_frames.get(key, 0) + 1
    return frames, pair_frames, deepest
