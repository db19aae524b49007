"""Load an MJCF model and name its frames; forward kinematics through MuJoCo.

A *model spec* is a path to an MJCF file or the name of a bundled model (``seed_tree``,
``planar_2r``, ...). A *frame spec* is a site, body or geom name, looked up in that order, or an
explicit ``site:NAME``, ``body:NAME`` or ``geom:NAME``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from treeik.errors import ConfigurationError, FrameNotFoundError, ModelError, closest_first
from treeik.resources import bundled_model, bundled_models
from treeik.resources import models_dir as models_dir  # re-exported: its old home
from treeik.rotations import matrix_to_quat, quat_to_matrix

FRAME_KINDS = ("site", "body", "geom")

_OBJ = {
    "site": mujoco.mjtObj.mjOBJ_SITE,
    "body": mujoco.mjtObj.mjOBJ_BODY,
    "geom": mujoco.mjtObj.mjOBJ_GEOM,
}
JOINT_TYPE_NAMES = {
    mujoco.mjtJoint.mjJNT_FREE: "free",
    mujoco.mjtJoint.mjJNT_BALL: "ball",
    mujoco.mjtJoint.mjJNT_SLIDE: "slide",
    mujoco.mjtJoint.mjJNT_HINGE: "hinge",
}


@dataclass(frozen=True)
class Frame:
    """A named frame of the model: a site, body or geom."""

    kind: str
    id: int
    name: str

    @property
    def spec(self) -> str:
        """The unambiguous ``kind:name`` form."""
        return f"{self.kind}:{self.name}"


@dataclass(frozen=True)
class JointInfo:
    """One MuJoCo joint: where its coordinates live and its range (``None`` if unlimited)."""

    id: int
    name: str
    type: str  # "free" | "ball" | "slide" | "hinge"
    qpos_adr: int
    dof_adr: int
    range: tuple[float, float] | None  # [rad] for hinges, [m] for slides


class RobotModel:
    """A compiled MuJoCo model with frame lookup, limits and forward kinematics.

    Args:
        mj_model: the compiled model.
        name: a display name.
        path: the MJCF file it came from, if any.
    """

    def __init__(self, mj_model: mujoco.MjModel, name: str = "model", path: Path | None = None):
        self.mj = mj_model
        self.name = name
        self.path = path
        self._frames: dict[str, Frame] = {}
        self.joints: list[JointInfo] = []
        for j in range(mj_model.njnt):
            limited = bool(mj_model.jnt_limited[j])
            rng = tuple(float(x) for x in mj_model.jnt_range[j]) if limited else None
            self.joints.append(
                JointInfo(
                    id=j,
                    name=mj_model.joint(j).name or f"joint{j}",
                    type=JOINT_TYPE_NAMES[int(mj_model.jnt_type[j])],
                    qpos_adr=int(mj_model.jnt_qposadr[j]),
                    dof_adr=int(mj_model.jnt_dofadr[j]),
                    range=rng,  # type: ignore[arg-type]
                )
            )
        # qpos address of each ball / free joint's quaternion (w, x, y, z).
        self._quats = [
            (j.name, j.qpos_adr + (3 if j.type == "free" else 0))
            for j in self.joints
            if j.type in ("ball", "free")
        ]

    # ------------------------------------------------------------------ sizes and names
    @property
    def nq(self) -> int:
        return int(self.mj.nq)

    @property
    def nv(self) -> int:
        return int(self.mj.nv)

    @property
    def qpos0(self) -> np.ndarray:
        """The reference configuration (copy)."""
        return self.mj.qpos0.copy()

    def names(self, kind: str) -> list[str]:
        """All non-empty names of one object kind (``site``, ``body``, ``geom``)."""
        count = {"site": self.mj.nsite, "body": self.mj.nbody, "geom": self.mj.ngeom}[kind]
        getter = {"site": self.mj.site, "body": self.mj.body, "geom": self.mj.geom}[kind]
        out = [getter(i).name for i in range(count)]
        return [n for n in out if n]

    def site_names(self) -> list[str]:
        return self.names("site")

    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    def default_frames(self) -> list[str]:
        """The frames commands use when none are given: every site."""
        return self.site_names()

    # ------------------------------------------------------------------ lookups
    def frame_body(self, spec: str) -> int:
        """The body that carries frame ``spec`` (a site's or a geom's body, or the body itself).

        Raises:
            FrameNotFoundError: no such frame.
        """
        frame = self.frame(spec)
        if frame.kind == "site":
            return int(self.mj.site_bodyid[frame.id])
        if frame.kind == "geom":
            return int(self.mj.geom_bodyid[frame.id])
        return frame.id

    def frame(self, spec: str) -> Frame:
        """Resolve a frame spec (``NAME`` or ``kind:NAME``) to a :class:`Frame`.

        Raises:
            FrameNotFoundError: no such frame; the message lists the valid names, closest first.
        """
        frame = self.find_frame(spec)
        if frame is not None:
            return frame
        if not isinstance(spec, str) or not spec:
            raise FrameNotFoundError(f"frame name must be a non-empty string, got {spec!r}")
        kinds, name = _frame_kinds(spec)
        valid = [n for k in kinds for n in self.names(k)]
        plural = {"site": "sites", "body": "bodies", "geom": "geoms"}
        where = plural.get(kinds[0], kinds[0]) if len(kinds) == 1 else "sites, bodies or geoms"
        raise FrameNotFoundError(
            f"unknown frame {spec!r} in model {self.name!r}; valid {where}: "
            f"{closest_first(name, valid)}"
        )

    def find_frame(self, spec: str) -> Frame | None:
        """:meth:`frame`'s frame, or None where it raises: no message is built (its closest
        names cost a difflib ratio per name), for callers that try candidates."""
        cached = self._frames.get(spec) if isinstance(spec, str) else None
        if cached is not None or not isinstance(spec, str) or not spec:
            return cached
        kinds, name = _frame_kinds(spec)
        for k in kinds:
            idx = mujoco.mj_name2id(self.mj, _OBJ[k], name)
            if idx >= 0:
                frame = self._frames[spec] = Frame(k, int(idx), name)
                return frame
        return None

    def joint(self, name: str) -> JointInfo:
        for j in self.joints:
            if j.name == name:
                return j
        raise ConfigurationError(
            f"unknown joint {name!r}; valid joints: {closest_first(name, self.joint_names())}"
        )

    def keyframe(self, name: str) -> np.ndarray:
        """qpos of a named keyframe."""
        for k in range(self.mj.nkey):
            if self.mj.key(k).name == name:
                return self.mj.key_qpos[k].copy()
        names = [self.mj.key(k).name for k in range(self.mj.nkey)]
        raise ConfigurationError(
            f"unknown keyframe {name!r}; valid keyframes: {', '.join(names) or '(none)'}"
        )

    def home_q(self) -> np.ndarray:
        """The ``home`` keyframe if the model has one, else qpos0."""
        for k in range(self.mj.nkey):
            if self.mj.key(k).name == "home":
                return self.mj.key_qpos[k].copy()
        return self.qpos0

    # ------------------------------------------------------------------ configurations
    def check_q(self, q: object, what: str = "q") -> np.ndarray:
        """Validate a qpos vector: length nq, finite, no zero-norm joint quaternion.

        Returns a float copy. (MuJoCo would silently read a zero quaternion as the identity.)
        """
        try:
            arr = np.array(q, dtype=float)
            if arr.ndim != 1:
                arr = arr.reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"{what} must be a list of numbers: {exc}") from None
        if arr.shape[0] != self.nq:
            raise ConfigurationError(
                f"{what} has {arr.shape[0]} values but model {self.name!r} has nq = {self.nq} "
                f"(joints: {', '.join(self.joint_names())})"
            )
        # A finite sum proves every value finite (NaN and ±inf propagate; an overflow of
        # finite values is looked at again). On a control tick's few dozen values a sum of
        # Python floats is cheaper than any NumPy reduction, and the quaternions read them too.
        values = arr.tolist()
        if not math.isfinite(sum(values)) and not np.all(np.isfinite(arr)):
            bad = [i for i, x in enumerate(values) if not math.isfinite(x)]
            raise ConfigurationError(f"{what} has non-finite values at indices {bad}")
        for name, adr in self._quats:
            w, x, y, z = values[adr : adr + 4]
            if w * w + x * x + y * y + z * z < 1e-18:
                raise ConfigurationError(
                    f"{what}: the quaternion of joint {name!r} (indices {adr}..{adr + 3}) has "
                    "zero norm, which is not a rotation"
                )
        return arr

    def lower_upper(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-qpos lower and upper bounds (±inf where unlimited or not a scalar joint)."""
        lo = np.full(self.nq, -np.inf)
        hi = np.full(self.nq, np.inf)
        for j in self.joints:
            if j.range is not None and j.type in ("hinge", "slide"):
                lo[j.qpos_adr], hi[j.qpos_adr] = j.range
        return lo, hi

    def limit_margin(self, q: np.ndarray) -> float:
        """Smallest distance to a joint limit [rad or m] over limited joints; < 0 if outside."""
        lo, hi = self.lower_upper()
        finite = np.isfinite(lo)
        if not np.any(finite):
            return math.inf
        return float(np.min(np.minimum(q[finite] - lo[finite], hi[finite] - q[finite])))

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: np.ndarray, frames: list[str] | None = None) -> dict[str, np.ndarray]:
        """World poses ``T_world_frame`` (4×4) of frames at ``q``, by ``mj_kinematics``."""
        q = self.check_q(q)
        frames = self.default_frames() if frames is None else frames
        resolved = [self.frame(f) for f in frames]
        data = mujoco.MjData(self.mj)
        data.qpos[:] = q
        mujoco.mj_kinematics(self.mj, data)
        return {spec: frame_pose(data, fr) for spec, fr in zip(frames, resolved, strict=True)}


# ---------------------------------------------------------------------- centre of mass
#: Reserved frame name of the robot's centre of mass: a position-only target (mink's
#: ComTask); a model frame literally named "com" stays reachable as site:com, body:com, ...
COM_FRAME = "com"


#: What a model's users change in place (joint ranges, body and geom placement and size,
#: contact bits, the reference pose): :func:`placement_stamp` reads these.
_PLACEMENT_FIELDS = (
    "qpos0", "jnt_range", "jnt_limited", "body_pos", "body_quat", "geom_pos", "geom_quat",
    "geom_size", "geom_contype", "geom_conaffinity", "geom_margin",
)  # fmt: skip


def _frame_kinds(spec: str) -> tuple[tuple[str, ...], str]:
    """The object kinds a frame spec names and the name to look up (``kind:NAME``: that kind)."""
    kind, _, name = spec.partition(":")
    if name and kind in FRAME_KINDS:
        return (kind,), name
    return FRAME_KINDS, spec


def placement_stamp(mj: mujoco.MjModel) -> bytes:
    """The bytes of the fields users change in place on a loaded model (domain randomisation,
    a narrowed range): with the model object as the key of a per-model cache, a model changed
    since is not served a stale answer. A few kB (the meshes are not read: ~3 MB on a
    Unitree G1, milliseconds to hash, where the caches save about that)."""
    return b"".join(np.ascontiguousarray(getattr(mj, f)).tobytes() for f in _PLACEMENT_FIELDS)


def mesh_vertices(mj: mujoco.MjModel, mesh: int, *, hull: bool = False) -> np.ndarray:
    """Mesh ``mesh``'s vertices ``(N, 3)`` in its geom's frame (where MuJoCo centres a mesh);
    with ``hull``, those on the convex hull MuJoCo built of it (:func:`hull_vertex_ids`; the
    hull its distances are of) where it built one, else every vertex."""
    adr, num = int(mj.mesh_vertadr[mesh]), int(mj.mesh_vertnum[mesh])
    verts = np.asarray(mj.mesh_vert[adr : adr + num], dtype=float)
    ids = hull_vertex_ids(mj, mesh) if hull else None
    return verts if ids is None else verts[ids]


def hull_vertex_ids(mj: mujoco.MjModel, mesh: int) -> np.ndarray | None:
    """The indices into mesh ``mesh``'s vertices of the convex hull MuJoCo built of it (its
    ``mesh_graph``: numvert, numface, then numvert edge addresses, then numvert vertex ids),
    or None where it built none (a visual mesh, unless the model asks for hulls)."""
    g = int(mj.mesh_graphadr[mesh])
    if g < 0 or int(mj.mesh_graph[g]) <= 0:
        return None
    nv = int(mj.mesh_graph[g])
    return np.asarray(mj.mesh_graph[g + 2 + nv : g + 2 + 2 * nv])


def is_com(frame: str) -> bool:
    """True for the reserved centre-of-mass frame name ``com``."""
    return frame == COM_FRAME


def com_body(model: RobotModel) -> int:
    """The body whose subtree CoM is the robot's (always 1, as mink's ``ComTask`` assumes).

    Raises:
        ModelError: body 1 (worldbody's first child) is not the root of every articulated
            body, or its subtree has no mass: a CoM target would not be the robot's CoM.
    """
    mj = model.mj
    if mj.nbody < 2:
        raise ModelError(f"model {model.name!r} has no bodies: no centre of mass to target")
    articulated = np.zeros(mj.nbody, dtype=bool)
    for b in range(1, mj.nbody):  # MuJoCo orders bodies parent-first
        articulated[b] = mj.body_dofnum[b] > 0 or articulated[mj.body_parentid[b]]
    outside = [b for b in range(1, mj.nbody) if articulated[b] and mj.body_rootid[b] != 1]
    first = mj.body(1).name or "body 1"
    if outside:
        roots = list(dict.fromkeys(mj.body(int(mj.body_rootid[b])).name for b in outside))
        raise ModelError(
            f"model {model.name!r}: a centre-of-mass target needs the robot's root body first "
            f"in worldbody (mink's ComTask reads subtree_com[1], the subtree of {first!r}), but "
            f"the articulated bodies under {', '.join(map(repr, roots))} lie outside it; move "
            "the robot's root body to be worldbody's first child"
        )
    if not mj.body_subtreemass[1] > 0:
        raise ModelError(
            f"model {model.name!r}: the subtree of {first!r} has no mass: no centre of mass"
        )
    return 1


def com_position(model: RobotModel, data: mujoco.MjData) -> np.ndarray:
    """The robot's centre of mass [m], world frame, after ``mj_kinematics`` (copy).

    Runs ``mj_comPos`` on ``data``.
    """
    mujoco.mj_comPos(model.mj, data)
    return data.subtree_com[1].copy()


# ---------------------------------------------------------------------- equality constraints
_EQ_TYPE_NAMES = {
    mujoco.mjtEq.mjEQ_CONNECT: "connect",
    mujoco.mjtEq.mjEQ_WELD: "weld",
    mujoco.mjtEq.mjEQ_JOINT: "joint",
    mujoco.mjtEq.mjEQ_TENDON: "tendon",
    mujoco.mjtEq.mjEQ_FLEX: "flex",
}


@dataclass(frozen=True)
class Equality:
    """One MJCF ``<equality>`` constraint: its id, display name and type."""

    id: int
    name: str
    type: str  # connect, weld, joint, tendon, flex, ...
    active: bool  # active in the model's default state (``eq_active0``)


def equalities(model: RobotModel) -> list[Equality]:
    """The model's equality constraints, in id order (unnamed ones are ``equality<id>``)."""
    mj = model.mj
    return [
        Equality(
            id=i,
            name=mj.equality(i).name or f"equality{i}",
            type=_EQ_TYPE_NAMES.get(int(mj.eq_type[i]), f"type{int(mj.eq_type[i])}"),
            active=bool(mj.eq_active0[i]),
        )
        for i in range(mj.neq)
    ]


def equality_residual(model: RobotModel, data: mujoco.MjData, ids: list[int]) -> float:
    """Largest |residual| of the given equality constraints at ``data.qpos`` [m] or [rad].

    Runs ``mj_kinematics``, ``mj_comPos`` and ``mj_makeConstraint`` on ``data``; 0 if ``ids``
    is empty. Connect and weld rows are in [m] (weld rotation rows in [rad] scaled by the
    constraint's torquescale), joint couplings in the joint's unit.
    """
    if not ids:
        return 0.0
    mujoco.mj_kinematics(model.mj, data)
    mujoco.mj_comPos(model.mj, data)
    mujoco.mj_makeConstraint(model.mj, data)
    n = data.nefc
    rows = (data.efc_type[:n] == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & np.isin(
        data.efc_id[:n], ids
    )
    return float(np.max(np.abs(data.efc_pos[:n][rows]), initial=0.0))


def frame_pose(data: mujoco.MjData, frame: Frame) -> np.ndarray:
    """``T_world_frame`` (4×4) read from MuJoCo data after kinematics."""
    T = np.eye(4)
    if frame.kind == "site":
        T[:3, :3] = data.site_xmat[frame.id].reshape(3, 3)
        T[:3, 3] = data.site_xpos[frame.id]
    elif frame.kind == "body":
        T[:3, :3] = data.xmat[frame.id].reshape(3, 3)
        T[:3, 3] = data.xpos[frame.id]
    else:
        T[:3, :3] = data.geom_xmat[frame.id].reshape(3, 3)
        T[:3, 3] = data.geom_xpos[frame.id]
    return T


def frame_jacobian(model: mujoco.MjModel, data: mujoco.MjData, frame: Frame) -> np.ndarray:
    """MuJoCo's world-aligned Jacobian of a frame's origin, 6×nv, rows [v; ω] (linear first)."""
    jac = np.zeros((6, model.nv))
    if frame.kind == "site":
        mujoco.mj_jacSite(model, data, jac[:3], jac[3:], frame.id)
    elif frame.kind == "body":
        mujoco.mj_jacBody(model, data, jac[:3], jac[3:], frame.id)
    else:
        mujoco.mj_jacGeom(model, data, jac[:3], jac[3:], frame.id)
    return jac


#: Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (:mod:`treeik.rotations`).
rotation_to_wxyz = matrix_to_quat
#: Rotation matrix of a unit quaternion (w, x, y, z) (:mod:`treeik.rotations`).
wxyz_to_rotation = quat_to_matrix


def load_model(spec: str | os.PathLike[str]) -> RobotModel:
    """Load a bundled model by name or an MJCF file by path.

    Raises:
        ModelError: ``spec`` is not a name or path, the file does not exist, cannot be read,
            or MuJoCo rejects it.
    """
    if not isinstance(spec, str | os.PathLike):
        raise ModelError(
            f"load_model: expected a bundled model name or an MJCF path, got "
            f"{type(spec).__name__} {' '.join(repr(spec).split())[:60]}"
        )
    text = os.fspath(spec)
    if isinstance(text, bytes):  # a PathLike may give bytes
        text = os.fsdecode(text)
    if not text.strip() or "\0" in text:
        raise ModelError(f"load_model: {text!r:.60} is not a model name or path")
    try:
        path = Path(text)
        path.exists()  # a name too long or not encodable for the OS fails here, not below
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise ModelError(f"load_model: {text!r:.60} is not a usable path: {reason}") from None
    if not path.suffix and not path.exists():
        candidate = bundled_model(text)
        if candidate is not None:
            path = candidate
        else:
            raise ModelError(
                f"unknown model {text!r}: not a file and not a bundled model; bundled models: "
                f"{', '.join(bundled_models()) or '(none found)'}"
            )
    if not path.exists():
        raise ModelError(f"model file not found: {path}")
    if not path.is_file():
        raise ModelError(f"model path is not a file: {path}")
    try:
        path.open("rb").close()
    except OSError as exc:
        raise ModelError(f"cannot read model file {path}: {exc.strerror or exc}") from None
    try:
        mj_model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        msg = " ".join(str(exc).split())
        raise ModelError(f"MuJoCo rejected {path}: {msg}") from None
    return RobotModel(mj_model, name=path.stem, path=path.resolve())
