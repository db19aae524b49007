"""Which geom pairs the collision limit watches: the setting, the candidates and the rule.

See :mod:`treeik.solvers.collision` for the setting's meaning. :func:`pair_exclusion` is the
one rule that leaves a pair of robot geoms out, shared by :func:`select_pairs` and the
self-penetration figure of :mod:`treeik.retarget.quality`.
"""

from __future__ import annotations

import itertools
import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from treeik.errors import SolverError, closest_first
from treeik.model import RobotModel, placement_stamp
from treeik.solvers import collision_jit
from treeik.solvers.collision_reach import DISTMAX, Reach, in_subtree
from treeik.tomlio import MAX_MAGNITUDE, check_number

#: [m]: robot geoms closer than this at the rest pose touch by design (:func:`pair_exclusion`).
TOUCH_M = 1e-3


@dataclass(frozen=True)
class CollisionSettings:
    """The ``collision`` setting of the QP solver.

    Attributes:
        pairs: ``"self"`` or a list of (side A, side B); a side is a geom name, a body name
            (its subtree's geoms) or a list of names.
        exclude: pairs (same form) to leave out.
        environment: names of geoms (or bodies) outside the robot to avoid: the floor,
            obstacles. With ``pairs = "self"`` each is paired with every robot geom.
        minimum_distance: distance to keep between the geoms of a pair [m] (>= 0).
        detection_distance: distance below which a pair is watched [m] (> minimum_distance).
        gain: share of the remaining gap a tick may close, in (0, 1] (mink's gain).
        closer: (side A, side B, distance [m]) triples: the pairs between A and B keep this
            distance (in [0, detection_distance)) instead of ``minimum_distance``.
    """

    pairs: str | Sequence[Any] = "self"
    exclude: Sequence[Any] = ()
    environment: Sequence[str] = ()
    minimum_distance: float = 0.01
    detection_distance: float = 0.05
    gain: float = 0.85
    closer: Sequence[Any] = ()

    @classmethod
    def from_value(cls, value: object) -> CollisionSettings:
        """A setting given as ``CollisionSettings``, a mapping of its fields, or ``"self"``."""
        if isinstance(value, CollisionSettings):
            return value
        if value == "self":
            return cls()
        if not isinstance(value, Mapping):
            raise SolverError(
                "QP setting collision must be 'self' or a table with keys pairs, exclude, "
                f"environment, minimum_distance, detection_distance, gain; got {value!r}"
            )
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(value) - names)
        if unknown:
            raise SolverError(
                f"QP setting collision: unknown key {unknown[0]!r}; valid: {', '.join(names)}"
            )
        return cls(**value)


@dataclass
class CollisionPairs:
    """The geom pairs chosen for one model and setting, with the ones left out and why."""

    pairs: list[tuple[int, int]]
    names: list[tuple[str, str]]
    dropped: list[tuple[str, str, str]] = field(default_factory=list)  # (a, b, reason)
    #: Per pair, the distance it keeps [m]: ``minimum_distance`` (its ``closer`` distance, for
    #: a pair between the sides of one), or for a pair resting inside it (but not touching),
    #: its distance at the start less :data:`TOUCH_M`.
    minimum: list[float] = field(default_factory=list)


#: Per model: (setting, start configuration, its :func:`~treeik.model.placement_stamp`) →
#: :func:`select_pairs`'s choice (a retarget batch worker builds a solver per clip on one
#: model: ~2 ms of pair distances each time).
_CHOSEN: weakref.WeakKeyDictionary[
    mujoco.MjModel, dict[tuple[str, bytes, bytes], CollisionPairs]
] = weakref.WeakKeyDictionary()


def _number(name: str, value: object, low: float, strict: bool) -> float:
    return check_number(
        value, f"QP setting collision.{name}", SolverError, low=low, high=MAX_MAGNITUDE,
        strict=strict, unit=" [m]" if name.endswith("distance") else "",
    )  # fmt: skip


def _geom_name(mj: mujoco.MjModel, g: int) -> str:
    return mj.geom(g).name or f"geom{g}"


def robot_geoms(mj: mujoco.MjModel) -> np.ndarray:
    """Every geom of the robot, in id order: not on the world body, not a plane. A body welded
    to the world (a fixed-base robot's torso) is the robot's; the world body's own geoms (the
    floor, obstacles) are the environment."""
    # One mask over the model's arrays: a loop reading them geom by geom cost ~0.3 ms a call,
    # and a retargeted clip asks 7-8 times (its figures, passes and chatter repair).
    keep = (mj.geom_bodyid != 0) & (mj.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
    return np.flatnonzero(keep).astype(int)


def rest_data(mj: mujoco.MjModel, q_rest: np.ndarray) -> mujoco.MjData:
    """The kinematics at the rest pose ``q_rest``, as :func:`pair_exclusion` reads them."""
    data = mujoco.MjData(mj)
    data.qpos[:] = q_rest
    mujoco.mj_kinematics(mj, data)
    return data


def pair_exclusion(
    mj: mujoco.MjModel, a: int, b: int, rest: mujoco.MjData, touch: float = TOUCH_M
) -> str | None:
    """Why a pair of robot geoms is left out, or None: the one rule of the collision limit's
    ``"self"`` pairs and of the self-penetration figure (:mod:`treeik.retarget.quality`).

    In order: one of them is not a collision geom (contype and conaffinity 0: a visual geom);
    the file excludes their bodies (``<exclude>``); one body or weld; parent and child bodies
    (their geoms meet at the joint);
    closer than ``touch`` [m] (:data:`TOUCH_M`) at the rest pose ``rest`` (overlapping by
    design, such as a shoulder link sunk into the torso: no motion could undo it). A pair
    farther apart at rest, even inside ``minimum_distance``, is kept: the limit then lets it
    separate but not approach.
    """
    if not (_collides(mj, a) and _collides(mj, b)):
        return "contype/conaffinity: cannot collide"
    if _model_excluded(mj, a, b):
        return "excluded by the model (<exclude>)"
    why = _structural(mj, a, b)
    if why is not None:
        return why
    dist = mujoco.mj_geomDistance(mj, rest, a, b, max(touch, TOUCH_M), np.zeros(6))
    if dist < touch:
        return f"touching at the rest pose ({round(dist * 1000, 1) + 0.0:.1f} mm)"
    return None


def _collides(mj: mujoco.MjModel, g: int) -> bool:
    """A collision geom: some contype or conaffinity bit. Which bits match is the simulator's
    business (a file often sets them so the robot never touches itself in simulation); a hand
    inside the torso is wrong all the same, so any two collision geoms of the robot count."""
    return bool(mj.geom_contype[g] or mj.geom_conaffinity[g])


def _model_excluded(mj: mujoco.MjModel, a: int, b: int) -> bool:
    if not mj.nexclude:
        return False
    ba, bb = sorted((int(mj.geom_bodyid[a]), int(mj.geom_bodyid[b])))
    return bool(np.any(mj.exclude_signature == (ba << 16) + bb))


def _side(model: RobotModel, side: object, where: str) -> list[int]:
    """Geom ids of one side of a pair: a geom name, a body name (its subtree; ``body:NAME``
    where a geom shares the name) or a list."""
    mj = model.mj
    names = [side] if isinstance(side, str) else side
    if not isinstance(names, Sequence) or isinstance(names, str) or not names:
        raise SolverError(f"{where} must be a geom or body name or a list of them, got {side!r}")
    out: list[int] = []
    for name in names:
        if not isinstance(name, str):
            raise SolverError(f"{where}: expected a name, got {name!r}")
        body = name.removeprefix("body:")  # "body:NAME": the body, where a geom shares its name
        g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name) if body == name else -1
        if g >= 0:
            out.append(g)
            continue
        b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, body)
        if b < 0:
            geoms = [mj.geom(i).name for i in range(mj.ngeom) if mj.geom(i).name]
            bodies = [mj.body(i).name for i in range(mj.nbody) if mj.body(i).name]
            raise SolverError(
                f"{where}: no geom or body named {name!r}; geoms and bodies: "
                f"{closest_first(name, geoms + bodies)}"
            )
        sub = [i for i in range(mj.nbody) if in_subtree(mj, i, b)]
        out.extend(g for g in range(mj.ngeom) if mj.geom_bodyid[g] in sub)
    return sorted(set(out))


def _structural(mj: mujoco.MjModel, a: int, b: int) -> str | None:
    """Why mink leaves a pair out by structure, or None."""
    wa, wb = mj.body_weldid[mj.geom_bodyid[a]], mj.body_weldid[mj.geom_bodyid[b]]
    if wa == wb:
        return "same body or weld"
    pa, pb = mj.body_weldid[mj.body_parentid[wa]], mj.body_weldid[mj.body_parentid[wb]]
    if wa == pb or wb == pa:
        return "parent and child bodies"
    return None


def select_pairs(model: RobotModel, settings: CollisionSettings, q: np.ndarray) -> CollisionPairs:
    """The geom pairs to watch at start configuration ``q`` (see the module docstring); kept
    per model, setting and ``q`` (the caller gets its own copy).

    Raises:
        SolverError: unknown names, distances out of order, an empty pair set, or a named
            pair already penetrating at ``q`` (named in the message).
    """
    key = (repr(settings), np.asarray(q, dtype=float).tobytes(), placement_stamp(model.mj))
    memo = _CHOSEN.setdefault(model.mj, {})
    if key not in memo:
        memo[key] = _select_pairs(model, settings, q)
    c = memo[key]  # its lists copied; their tuples and floats are immutable
    return CollisionPairs(list(c.pairs), list(c.names), list(c.dropped), list(c.minimum))


def _select_pairs(model: RobotModel, settings: CollisionSettings, q: np.ndarray) -> CollisionPairs:
    mj = model.mj
    min_d = _number("minimum_distance", settings.minimum_distance, 0.0, strict=False)
    det = _number("detection_distance", settings.detection_distance, 0.0, strict=True)
    _number("gain", settings.gain, 0.0, strict=True)
    if settings.gain > 1:
        raise SolverError(f"QP setting collision.gain must be in (0, 1], got {settings.gain!r}")
    if det <= min_d:
        raise SolverError(
            f"QP setting collision.detection_distance ({det} m) must exceed minimum_distance "
            f"({min_d} m): a pair is watched from the first to keep the second"
        )
    if isinstance(settings.environment, str) or not isinstance(settings.environment, Sequence):
        raise SolverError(
            f"collision.environment must be a list of geom or body names, got "
            f"{settings.environment!r}"
        )
    env = (
        _side(model, list(settings.environment), "collision.environment")
        if settings.environment
        else []
    )
    named = settings.pairs != "self"
    robot = robot_geoms(mj).tolist()
    if named:
        candidates = _expand(model, settings.pairs, "collision.pairs")
    else:
        candidates = list(itertools.combinations(robot, 2)) + [
            (r, e) for r in robot for e in env if r != e
        ]
    excluded = (
        set(_expand(model, settings.exclude, "collision.exclude")) if settings.exclude else set()
    )
    closer = _closer(model, settings.closer, det)
    rest = rest_data(mj, q)
    mine = set(robot)
    out = CollisionPairs([], [])
    reach = Reach(mj)
    # A pair within det at q, a configuration inside every range, is within reach: its bound
    # (over the ranges) is at most that distance. On a G1, 72 of the pair choice's 124 grids
    # of joint angles, ~1/5 of its CPU, each for a pair whose answer the start pose shows.
    seen = _in_ranges(mj, q)
    names = [_geom_name(mj, g) for g in range(mj.ngeom)]  # once a geom (a G1: 2,628 pairs)
    for a, b in dict.fromkeys((min(p), max(p)) for p in candidates if p[0] != p[1]):
        na, nb = names[a], names[b]
        if (a, b) in excluded:
            reason: str | None = "excluded"
        elif named:
            reason = (
                _structural(mj, a, b)
                if _collides(mj, a) and _collides(mj, b)
                else "contype/conaffinity: cannot collide"
            )
        elif a in mine and b in mine:
            reason = pair_exclusion(mj, a, b, rest)
        else:  # a robot geom and the environment: resting on it (the feet on the floor) too
            reason = pair_exclusion(mj, a, b, rest, touch=min_d)
        if reason is None:
            near = seen and _within(mj, rest, a, b, det)
            bound = -math.inf if near else reach.cached_bound(a, b, det)
            if bound > det:  # (as far as shown: above det, not as high as it could be)
                reason = f"out of reach: never closer than {bound * 1000:.0f} mm"
            elif not named and a in mine and b in mine:
                reason = _joint_stop(reach, a, b)
        if reason is None and named:
            _check_start(mj, rest, a, b, min_d, (na, nb))
        if reason is None:
            out.pairs.append((a, b))
            out.names.append((na, nb))
            dist = mujoco.mj_geomDistance(mj, rest, a, b, min_d, np.zeros(6))
            keep = closer.get((a, b), min_d)
            out.minimum.append(keep if dist >= keep else max(dist - TOUCH_M, 0.0))
        else:
            out.dropped.append((na, nb, reason))
    if not out.pairs:
        why = "; ".join(sorted({r for _, _, r in out.dropped})) or "no geoms"
        raise SolverError(f"collision: no geom pair left to watch ({why})")
    return out


def _in_ranges(mj: mujoco.MjModel, q: np.ndarray) -> bool:
    """Whether configuration ``q`` has every limited hinge and slide inside its range."""
    linear = (mj.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) | (
        mj.jnt_type == mujoco.mjtJoint.mjJNT_SLIDE
    )
    j = np.flatnonzero(linear & (mj.jnt_limited != 0))
    v = np.asarray(q, dtype=float)[mj.jnt_qposadr[j]]
    return bool(np.all((v >= mj.jnt_range[j, 0]) & (v <= mj.jnt_range[j, 1])))


def _within(mj: mujoco.MjModel, start: mujoco.MjData, a: int, b: int, det: float) -> bool:
    """Whether geoms ``a`` and ``b`` are closer than ``det`` [m] at ``start``'s kinematics."""
    return mujoco.mj_geomDistance(mj, start, a, b, det, np.zeros(6)) < det


def _joint_stop(reach: Reach, a: int, b: int) -> str | None:
    """Why a ``"self"`` pair of robot geoms is a joint stop, or None: the joints' ranges alone
    keep it from touching (:meth:`~treeik.solvers.collision_reach.Reach.lower_bound` above 0,
    in practice a pair of one limb with at most 3 hinges between them). The limit would only
    hold it at its margin inside those ranges: a Kuavo S45's shin capsule sunk into its ankle,
    6 mm above its foot's plate at rest and never under 0.6 mm at any ankle angle, stopped the
    ankle's pitch at 5 mm (the rest distance less 1 mm), its planted foot held 1-2 cm over the
    floor for 21 frames of the hop clip. Pairs with the environment keep their margin."""
    # Shown above 0, the bound as found up to TOUCH_M (a pair held 0.6 mm apart reads so),
    # beyond only as far as shown, the grid's far points left unmeasured: a G1's pair choice
    # measures 29,255 grid points so, 38,599 with every joint stop's figure found in full.
    bound = reach.cached_bound(a, b, 0.0, exact_to=TOUCH_M)
    if bound > 0:
        return f"joint stop: the joints' ranges keep it at least {bound * 1000:.1f} mm apart"
    return None


def _check_start(
    mj: mujoco.MjModel, start: mujoco.MjData, a: int, b: int, min_d: float, names: tuple[str, str]
) -> None:
    """A named pair inside ``min_d`` at the start is an error naming it."""
    dist = mujoco.mj_geomDistance(mj, start, a, b, DISTMAX, np.zeros(6))
    if dist < min_d:
        raise SolverError(
            f"collision pair ({names[0]}, {names[1]}) is {dist * 1000:.1f} mm apart at the start, "
            f"inside minimum_distance {min_d * 1000:.1f} mm: the limit can only stop "
            "it getting worse; move the start or exclude the pair"
        )


def _closer(model: RobotModel, closer: Sequence[Any], det: float) -> dict[tuple[int, int], float]:
    """(geom a, geom b), a < b → the distance its ``closer`` triple keeps."""
    where = "collision.closer"
    if isinstance(closer, str) or not isinstance(closer, Sequence):
        raise SolverError(f"{where} must be a list of (A, B, distance), got {closer!r}")
    out: dict[tuple[int, int], float] = {}
    for i, item in enumerate(closer):
        if not isinstance(item, Sequence) or isinstance(item, str) or len(item) != 3:
            raise SolverError(f"{where}[{i}] must be (A, B, distance), got {item!r}")
        keep = _number(f"closer[{i}] distance", item[2], 0.0, strict=False)
        if keep >= det:
            raise SolverError(
                f"{where}[{i}]: distance {keep} m must be under detection_distance ({det} m)"
            )
        for a, b in _expand(model, [item[:2]], where):
            out[(min(a, b), max(a, b))] = keep
    return out


def _expand(model: RobotModel, pairs: Sequence[Any], where: str) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    if not isinstance(pairs, Sequence) or isinstance(pairs, str):
        raise SolverError(f"{where} must be a list of pairs, got {pairs!r}")
    for i, pair in enumerate(pairs):
        if not isinstance(pair, Sequence) or isinstance(pair, str) or len(pair) != 2:
            raise SolverError(f"{where}[{i}] must be a pair (A, B), got {pair!r}")
        side_a = _side(model, pair[0], f"{where}[{i}][0]")
        side_b = _side(model, pair[1], f"{where}[{i}][1]")
        out.extend((a, b) for a in side_a for b in side_b if a != b)
    return out


def pair_distances(
    model: RobotModel,
    data: mujoco.MjData,
    pairs: Sequence[tuple[int, int]],
    distmax: float = DISTMAX,
) -> np.ndarray:
    """Signed distance of each pair [m] at ``data``'s kinematics, up to ``distmax`` [m] (a pair
    farther reads ``distmax``: MuJoCo stops early, 5x cheaper on a G1's mesh pairs): MuJoCo's
    ``mj_geomDistance``, called from the compiled loop once it is loaded (the same function,
    without a Python call per pair: a retarget's metrics measure every pair every frame)."""
    fns = collision_jit.kernels(None)
    c_distance = None if fns is None else collision_jit.geom_distance_c()
    if c_distance is not None and fns is not None and len(pairs):
        ids = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        n = ids.shape[0]
        dist, fromto = np.empty(n), np.empty((n, 6))
        g1, g2 = np.ascontiguousarray(ids[:, 0]), np.ascontiguousarray(ids[:, 1])
        mj = model.mj
        caps = np.full(n, distmax)
        fns[4](c_distance, mj._address, data._address, g1, g2, np.arange(n), caps, dist, fromto)
        return dist
    fromto = np.zeros(6)
    return np.array(
        [mujoco.mj_geomDistance(model.mj, data, a, b, distmax, fromto) for a, b in pairs]
    )
