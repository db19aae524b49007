"""Retargeting maps: which robot frame follows which source joint, read from TOML.

A map pairs robot frames (site, body or geom names, as everywhere in treeik) with source joints
of a skeleton::

    robot = "humanoid"           # the model the map was written for (shown in messages)
    dialect = "cmu"              # the source naming it expects (see :func:`detect_dialect`)
    rest = "qpos0"               # the robot's rest pose for alignment: "qpos0" or a keyframe
    up = [0.0, 0.0, 1.0]         # the robot's up axis in its file (default z; y for a y-up one)

    [[keypoints]]
    frame = "left_foot"          # robot frame
    source = "LeftFoot"          # source joint (BVH joint or keypoint name)
    offset = [-0.06, 0.0, 0.062] # [m], in the robot frame: the point that follows the joint
    position_cost = 1.0          # [cost]/[m]
    orientation_cost = 0.3       # [cost]/[rad]; 0: position only
    contact = true               # a foot point: held in place on the ground during stance
    heading = false              # true: the orientation target turns about the vertical only

A keypoint with both costs 0 is not a target: it only shapes the scaling chain (a hip or a
shoulder joint that the pelvis or chest pose already places, but whose bone lengths matter).

The robot point of a keypoint is the frame's origin moved by ``offset`` (in the frame's axes):
place it where the source joint sits on a human (an ankle joint, not the sole). Nothing else is
per robot or per dialect: scaling and rest-pose alignment are automatic
(:mod:`treeik.retarget.align`). Bundled maps cover the CMU and LAFAN1 naming dialects on the
bundled humanoid and on gymnasium's humanoid; :func:`bundled_map` picks one from the joint names
of the clip and the frames of the model.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.errors import FrameNotFoundError, MapError, TreeikError, closest_first
from treeik.model import RobotModel
from treeik.rotations import quat_to_matrix
from treeik.solvers.collision_reach import in_subtree
from treeik.tomlio import MAX_COST, MAX_MAGNITUDE, MAX_TOML_BYTES, check_number, read_toml

__all__ = [
    "DIALECTS",
    "Keypoint",
    "MapError",
    "RetargetMap",
    "bundled_map",
    "bundled_maps",
    "detect_dialect",
    "load_map",
    "robot_with_points",
]


#: Joint names that tell the naming dialects apart (any one of them decides).
DIALECTS: dict[str, tuple[str, ...]] = {
    "cmu": ("LeftToeBase", "LHipJoint", "LowerBack", "Neck1"),
    "lafan1": ("LeftToe", "Spine2"),
}

_KEYS = {"frame", "source", "offset", "position_cost", "orientation_cost", "contact", "heading"}
_TOP = {"robot", "dialect", "rest", "up", "keypoints", "description"}


@dataclass(frozen=True)
class Keypoint:
    """One robot frame following one source joint.

    Attributes:
        frame: robot frame spec (site, body or geom name, or ``kind:NAME``).
        source: source joint name.
        offset: ``(3,)`` the followed point in the frame's axes [m].
        position_cost: [cost]/[m].
        orientation_cost: [cost]/[rad] (0: position only, or when the source has no rotations).
        contact: a foot point (contact detection, held on the ground during stance).
        heading: the orientation target is the rest orientation turned about the vertical as
            the source joint turns (pitch and roll held at rest's):
            :func:`treeik.retarget.targets.heading_only`.
    """

    frame: str
    source: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_cost: float = 1.0
    orientation_cost: float = 0.0
    contact: bool = False
    heading: bool = False

    @property
    def name(self) -> str:
        """The robot-side name of this keypoint (its frame, plus the source when shared)."""
        return f"{self.frame}@{self.source}"


@dataclass(frozen=True)
class RetargetMap:
    """A parsed map (see the module docstring)."""

    keypoints: tuple[Keypoint, ...]
    robot: str = ""
    dialect: str = ""
    rest: str = "qpos0"
    source: str = "map"
    #: The robot's up axis in its own file's world (a unit vector): a free-floating robot
    #: drawn y-up (dm_control's CMU humanoid) is stood up, its base turned so this is +z.
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def check(self, model: RobotModel, joint_names: Sequence[str], where: str = "") -> None:
        """MapError naming the first keypoint whose frame or source joint does not exist."""
        for i, k in enumerate(self.keypoints):
            key = f"{self.source}: keypoints[{i}]"
            try:
                model.frame(k.frame)
            except FrameNotFoundError as exc:
                raise MapError(f"{key}.frame: {exc}") from None
            if k.source not in joint_names:
                raise MapError(
                    f"{key}.source: no joint {k.source!r} in {where or 'the motion'}; joints: "
                    f"{closest_first(k.source, joint_names)}"
                )
        if self.rest != "qpos0":
            try:
                model.keyframe(self.rest)
            except TreeikError as exc:
                raise MapError(f"{self.source}: rest: {exc}") from None


def _cost(value: object, key: str) -> float:
    """A keypoint's cost: the QP squares it, so 1e308 failed every tick (the robot unmoved)."""
    return check_number(value, key, MapError, low=0.0, high=MAX_COST)


def parse_map(data: Mapping[str, Any], source: str = "map") -> RetargetMap:
    """A map from a parsed TOML table; MapError naming ``source``, key and reason."""
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise MapError(f"{source}: unknown key {unknown[0]!r}; valid: {', '.join(sorted(_TOP))}")
    for key in ("robot", "dialect", "rest", "description"):
        if key in data and not isinstance(data[key], str):
            raise MapError(f"{source}: {key} must be a string, got {data[key]!r}")
    rows = data.get("keypoints")
    if not isinstance(rows, list) or not rows:
        raise MapError(f"{source}: keypoints must be a non-empty array of tables ([[keypoints]])")
    out: list[Keypoint] = []
    seen: set[tuple[str, str]] = set()
    for i, row in enumerate(rows):
        key = f"{source}: keypoints[{i}]"
        if not isinstance(row, Mapping):
            raise MapError(f"{key} must be a table, got {row!r}")
        bad = sorted(set(row) - _KEYS)
        if bad:
            raise MapError(f"{key}: unknown key {bad[0]!r}; valid: {', '.join(sorted(_KEYS))}")
        for name in ("frame", "source"):
            if not isinstance(row.get(name), str) or not row[name]:
                raise MapError(f"{key}.{name} must be a non-empty string, got {row.get(name)!r}")
        offset = row.get("offset", [0.0, 0.0, 0.0])
        if not isinstance(offset, list) or len(offset) != 3:
            raise MapError(f"{key}.offset must be 3 numbers [m], got {offset!r}")
        off = tuple(
            check_number(
                v, f"{key}.offset", MapError, low=-MAX_MAGNITUDE, high=MAX_MAGNITUDE, unit=" [m]"
            )
            for v in offset
        )
        contact = row.get("contact", False)
        if not isinstance(contact, bool):
            raise MapError(f"{key}.contact must be true or false, got {contact!r}")
        heading = row.get("heading", False)
        if not isinstance(heading, bool):
            raise MapError(f"{key}.heading must be true or false, got {heading!r}")
        k = Keypoint(
            frame=row["frame"],
            source=row["source"],
            offset=off,  # type: ignore[arg-type]
            position_cost=_cost(row.get("position_cost", 1.0), f"{key}.position_cost"),
            orientation_cost=_cost(row.get("orientation_cost", 0.0), f"{key}.orientation_cost"),
            contact=contact,
            heading=heading,
        )
        if k.heading and k.orientation_cost == 0:
            raise MapError(f"{key}.heading = true needs an orientation_cost > 0 [cost]/[rad]")
        if (k.frame, k.source) in seen:
            raise MapError(f"{key}: frame {k.frame!r} and source {k.source!r} are paired twice")
        seen.add((k.frame, k.source))
        out.append(k)
    sources = [k.source for k in out]
    dup = sorted({s for s in sources if sources.count(s) > 1})
    if dup:
        raise MapError(f"{source}: source joint {dup[0]!r} is mapped twice (one robot point each)")
    up = data.get("up", [0.0, 0.0, 1.0])
    if not isinstance(up, list) or len(up) != 3:
        raise MapError(f"{source}: up must be 3 numbers (the robot's up axis), got {up!r}")
    u = np.array([check_number(v, f"{source}: up", MapError, low=-1.0, high=1.0) for v in up])
    if abs(float(np.linalg.norm(u)) - 1.0) > 1e-3:
        raise MapError(f"{source}: up must be a unit vector, got {up!r}")
    return RetargetMap(
        keypoints=tuple(out),
        robot=data.get("robot", ""),
        dialect=data.get("dialect", ""),
        rest=data.get("rest", "qpos0"),
        source=source,
        up=tuple(float(x) for x in u / np.linalg.norm(u)),  # type: ignore[arg-type]
    )


#: Parsed map files by (path as given, digest of the bytes): ``retarget`` with the bundled
#: map parsed its TOML for every clip (~2 ms; reading and hashing it: ~20 µs). The bytes, not
#: the file's times, tell an edit: a rewrite within the clock's tick keeps its mtime.
_MAPS: dict[tuple[str, bytes], RetargetMap] = {}
_MAPS_KEPT = 64  # files


def load_map(path: str | Path) -> RetargetMap:
    """Read a TOML map file; MapError (one line: file, key, reason) on any problem. A file
    whose bytes were parsed before gives the same (immutable) map again."""
    key = None
    try:
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode) and st.st_size <= MAX_TOML_BYTES:
            key = (str(path), hashlib.blake2b(Path(path).read_bytes()).digest())
    except (OSError, ValueError):  # read_toml says why, in one line
        pass
    if key in _MAPS:
        return _MAPS[key]
    m = parse_map(read_toml(path, MapError, "map"), str(path))
    if key is not None:
        if len(_MAPS) >= _MAPS_KEPT:
            _MAPS.clear()
        _MAPS[key] = m
    return m


#: Name of the free joint :func:`robot_with_points` gives a humanoid fixed to the world.
FLOATING_BASE = "floating_base"


def _jointless_root(mj: mujoco.MjModel) -> int | None:
    """The one named body on the world that carries the robot, when no joint moves it and the
    model has no free joint (else None)."""
    if any(int(t) == int(mujoco.mjtJoint.mjJNT_FREE) for t in mj.jnt_type):
        return None
    roots = [b for b in range(1, mj.nbody) if mj.body_parentid[b] == 0 and mj.body_jntnum[b] > 0]
    tops = [b for b in range(1, mj.nbody) if mj.body_parentid[b] == 0]
    moving = [b for b in tops if _has_joints_below(mj, b)]
    if roots or len(moving) != 1 or not mj.body(moving[0]).name:
        return None
    return moving[0]


def _has_joints_below(mj: mujoco.MjModel, body: int) -> bool:
    return any(mj.body_jntnum[b] > 0 and in_subtree(mj, b, body) for b in range(1, mj.nbody))


# ---------------------------------------------------------------------- bundled maps
def _maps_dir() -> Path:
    return Path(str(resources.files("treeik.retarget") / "maps"))


def bundled_maps() -> list[str]:
    """Names of the bundled maps, e.g. ``['gymnasium_humanoid.cmu', 'humanoid.cmu', ...]``."""
    return sorted(p.stem for p in _maps_dir().glob("*.toml"))


def detect_dialect(joint_names: Sequence[str]) -> str | None:
    """``"cmu"`` or ``"lafan1"`` from a skeleton's joint names, None when neither matches."""
    names = set(joint_names)
    for dialect, markers in DIALECTS.items():
        if any(m in names for m in markers):
            return dialect
    return None


def _frames_exist(model: RobotModel, m: RetargetMap) -> bool:
    # find_frame, not frame: a candidate's miss builds no message (difflib's closest names)
    return all(model.find_frame(k.frame) is not None for k in m.keypoints)


def bundled_map(model: RobotModel, joint_names: Sequence[str], source: str = "") -> RetargetMap:
    """The bundled map for this robot and this skeleton's naming dialect.

    The dialect comes from the joint names (:func:`detect_dialect`); among the bundled maps of
    that dialect, the first whose frames all exist in ``model`` is the robot's.

    Raises:
        MapError: no dialect recognised, or no bundled map fits the model (pass a map file).
    """
    where = source or "the motion"
    dialect = detect_dialect(joint_names)
    if dialect is None:
        markers = ", ".join(f"{d}: {'/'.join(m)}" for d, m in DIALECTS.items())
        raise MapError(
            f"{where}: joint names match no known dialect (looked for {markers}); pass a map "
            "file (--map) that names this skeleton's joints"
        )
    for name in bundled_maps():
        if not name.endswith("." + dialect):
            continue
        m = load_map(_maps_dir() / f"{name}.toml")
        if _frames_exist(model, m):
            return m
    raise MapError(
        f"{where}: no bundled {dialect} map fits model {model.name!r} (bundled maps: "
        f"{', '.join(bundled_maps())}); write one for this robot (docs/retargeting.md) and "
        "pass it with --map"
    )


# ---------------------------------------------------------------------- robot points
def point_site(k: Keypoint) -> str | None:
    """Name of the site :func:`robot_with_points` adds for ``k`` (None without an offset)."""
    return None if not any(k.offset) else f"retarget_{k.frame.replace(':', '_')}_{k.source}"


def robot_with_points(model: RobotModel, m: RetargetMap, floating: bool = False) -> RobotModel:
    """``model`` with a site at each keypoint's offset point (same joints, same qpos layout).

    Keypoints without an offset use their frame as it is; without any offset this returns
    ``model`` itself. ``floating``: a model without a free joint whose world holds one root
    body without joints (dm_control's CMU humanoid: its walker code adds the free joint)
    gets a free joint on that body first, so a clip's root motion can move it (its qpos then
    starts with the 7 base coordinates).

    Raises:
        MapError: the map needs offset sites but the model has no MJCF file to add them to.
    """
    need = [k for k in m.keypoints if point_site(k) is not None]
    mj = model.mj
    root = _jointless_root(mj) if floating else None
    if not need and root is None:
        return model
    if model.path is None:
        raise MapError(
            f"{m.source}: keypoint offsets need the model's MJCF file (model {model.name!r} "
            "was not loaded from a file)"
        )
    spec = mujoco.MjSpec.from_file(str(model.path))
    if root is not None:
        spec.body(mj.body(root).name).add_freejoint(name=FLOATING_BASE)
    for k in need:
        frame = model.frame(k.frame)
        if frame.kind == "site":
            body = int(mj.site_bodyid[frame.id])
            pos, quat = mj.site_pos[frame.id], mj.site_quat[frame.id]
        elif frame.kind == "geom":
            body = int(mj.geom_bodyid[frame.id])
            pos, quat = mj.geom_pos[frame.id], mj.geom_quat[frame.id]
        else:
            body, pos, quat = frame.id, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        point = pos + quat_to_matrix(quat) @ np.asarray(k.offset)
        host = spec.worldbody if body == 0 else spec.body(mj.body(body).name)
        if host is None:
            raise MapError(f"{m.source}: frame {k.frame!r} is on an unnamed body")
        host.add_site(name=point_site(k), pos=point, quat=quat, size=[0.01, 0.01, 0.01], group=4)
    try:
        compiled = spec.compile()
    except Exception as exc:  # MuJoCo's ValueError with its compiler's message
        raise MapError(f"{m.source}: adding keypoint sites to {model.path}: {exc}") from None
    added = (7, 6) if root is not None else (0, 0)
    if compiled.nq != mj.nq + added[0] or compiled.nv != mj.nv + added[1]:  # pragma: no cover
        raise MapError(f"{m.source}: adding keypoint sites changed the model's coordinates")
    return RobotModel(compiled, name=model.name, path=model.path)
