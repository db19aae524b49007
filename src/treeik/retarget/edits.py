"""Edits of a retargeted clip: pull one robot frame at one time, blend, re-solve, save.

An :class:`Edit` says "at frame ``t0``, frame ``f`` should be at ``T_world_target``". Its offset
from the clip's own pose of ``f`` at ``t0`` (a translation and, for full-pose edits, a world
rotation) is spread over a window of ``±window_s`` seconds with cosine weights ``w(t) =
(1 + cos(π (t - t0) / h)) / 2`` (1 at ``t0``, 0 at the window's ends). Every frame inside the
window is re-solved with the retargeting QP (the pipeline's joint position and speed limits
and damping) by ticks until they stop moving, warm-started from the frame's own configuration
carrying the previous frame's change: the pulled frame aims at its own pose plus ``w(t)`` times
the offset, the other mapped frames hold their poses (full poses), except the pulled frame's
ancestors below the root (the elbow under a pulled hand), which give way; a posture task pulls
toward the frame's own configuration, so the joints the targets leave free stay as the clip had
them. A frame whose targets are its own poses is a fixed point of the tick, so the edit fades
out continuously at the window's ends, and frames outside the window are not touched at all.

:func:`load_clip` reads a ``motion.npz`` (:mod:`treeik.retarget.output`); :func:`save_edited`
writes the edited clip as ``motion_edited.npz`` (the same fields, ``robot_points`` moved with
their frames; stored uncompressed, like ``motion.npz``) and the edits as
``motion_edited.json``, each written to a temporary file and renamed into place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np

from treeik.atomic import stage_file
from treeik.errors import MotionError, TreeikError
from treeik.jsonio import dumps
from treeik.model import RobotModel, frame_pose, rotation_to_wxyz, wxyz_to_rotation
from treeik.npzio import write_npz
from treeik.retarget.pipeline import DEFAULT_JOINT_SPEED
from treeik.solvers.base import Target, pose_distance, validate_target
from treeik.solvers.qp import QPSolver

__all__ = [
    "CLIP_FIELDS",
    "DEFAULT_WINDOW_S",
    "Clip",
    "Edit",
    "EditResult",
    "EditSolver",
    "cosine_weights",
    "load_clip",
    "save_edited",
]

#: The fields of ``motion.npz`` (see :mod:`treeik.retarget.output`), all required here.
CLIP_FIELDS = (
    "qpos",
    "fps",
    "joint_names",
    "qpos_names",
    "frame_names",
    "source_names",
    "keypoints",
    "robot_points",
    "contacts",
)
DEFAULT_WINDOW_S = 0.25  # [s] half-width of an edit's blend window
EDITED_NAME = "motion_edited"
#: Re-solve: at most this many ticks per frame, until no coordinate moves more than STILL.
MAX_TICKS = 200
STILL = 1e-6  # [rad] or [m]
#: [cost]/[m], [cost]/[rad] of the pulled frame and of the held ones: both well above the
#: posture task's, which would otherwise lean the held frames (measured on a hand pull on the
#: 120 Hz walk: held frames 2.3 mm off with 1, 0.03 mm with 10; the pull reached to 0.05 mm).
PULL_COST = 10.0
HOLD_COST = 10.0


@dataclass
class Clip:
    """A retargeted clip as ``motion.npz`` holds it (shapes: T frames, K keypoints)."""

    qpos: np.ndarray  # (T, nq)
    fps: float
    joint_names: list[str]
    qpos_names: list[str]
    frame_names: list[str]  # robot frame of each keypoint
    source_names: list[str]
    keypoints: np.ndarray  # (T, K, 3) [m]
    robot_points: np.ndarray  # (T, K, 3) [m]
    contacts: np.ndarray  # (T, K) bool
    path: Path | None = None

    @property
    def n_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def mapped_frames(self) -> list[str]:
        """The robot frames of the keypoints, each once, in keypoint order."""
        return list(dict.fromkeys(self.frame_names))

    def check_model(self, model: RobotModel) -> None:
        """:class:`MotionError` unless ``model`` has this clip's joints and frames."""
        where = self.path or "motion"
        names = [j.name for j in model.joints]
        if names != self.joint_names or model.nq != self.qpos.shape[1]:
            raise MotionError(
                f"{where}: retargeted for joints {self.joint_names[:4]}... (nq "
                f"{self.qpos.shape[1]}); model {model.name!r} has {names[:4]}... (nq {model.nq})"
            )
        for f in self.mapped_frames:
            try:
                model.frame(f)
            except TreeikError:
                raise MotionError(f"{where}: frame {f!r} is not in model {model.name!r}") from None


def load_clip(path: str | Path) -> Clip:
    """Read a ``motion.npz`` written by ``treeik retarget``.

    Raises:
        MotionError: unreadable file, a missing field, or fields whose shapes disagree.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in CLIP_FIELDS if k not in z.files]
            if missing:
                raise MotionError(
                    f"{p}: not a retargeted motion.npz (missing {', '.join(missing)})"
                )
            d = {k: z[k] for k in CLIP_FIELDS}
    except MotionError:
        raise
    except (OSError, ValueError) as exc:
        raise MotionError(f"{p}: cannot read: {exc}") from None
    qpos = np.asarray(d["qpos"], dtype=float)
    if qpos.ndim != 2 or qpos.shape[0] == 0 or not np.all(np.isfinite(qpos)):
        raise MotionError(f"{p}: qpos must be a finite (T, nq) array with T > 0, got {qpos.shape}")
    T = qpos.shape[0]
    K = len(d["frame_names"])
    for key, shape in (("keypoints", (T, K, 3)), ("robot_points", (T, K, 3)), ("contacts", (T, K))):
        if d[key].shape != shape:
            raise MotionError(f"{p}: {key} has shape {d[key].shape}, expected {shape}")
    fps = float(d["fps"])
    if not (math.isfinite(fps) and fps > 0):
        raise MotionError(f"{p}: fps must be positive, got {fps}")
    return Clip(
        qpos=qpos,
        fps=fps,
        joint_names=[str(s) for s in d["joint_names"]],
        qpos_names=[str(s) for s in d["qpos_names"]],
        frame_names=[str(s) for s in d["frame_names"]],
        source_names=[str(s) for s in d["source_names"]],
        keypoints=np.asarray(d["keypoints"], dtype=float),
        robot_points=np.asarray(d["robot_points"], dtype=float),
        contacts=np.asarray(d["contacts"], dtype=bool),
        path=p,
    )


@dataclass(frozen=True)
class Edit:
    """Frame ``frame`` at clip frame ``index`` pulled to ``T_world_target`` (4×4).

    ``orientation`` False edits the position only (the target's rotation is not used).
    """

    frame: str
    index: int
    T_world_target: np.ndarray = field(repr=False)
    window_s: float = DEFAULT_WINDOW_S
    orientation: bool = False

    def to_json(self, fps: float) -> dict[str, Any]:
        return {
            "frame": self.frame,
            "index": self.index,
            "time_s": self.index / fps,
            "position": self.T_world_target[:3, 3],
            "wxyz": rotation_to_wxyz(self.T_world_target[:3, :3]),
            "orientation": self.orientation,
            "window_s": self.window_s,
        }


@dataclass(frozen=True)
class EditResult:
    """The clip's qpos after an edit; ``lo:hi`` the re-solved frames."""

    qpos: np.ndarray
    lo: int
    hi: int
    position_error: float  # [m] the pulled frame from its target at the edited frame
    rotation_error: float  # [rad] (reported also for position-only edits)
    ticks: int  # QP ticks spent on the window


def cosine_weights(n_frames: int, index: int, half: float) -> np.ndarray:
    """``(n_frames,)`` weights ``(1 + cos(π (t - index) / half)) / 2`` inside ``|t - index| <
    half`` frames, 0 outside."""
    t = np.arange(n_frames, dtype=float) - index
    w = np.zeros(n_frames)
    inside = np.abs(t) < half
    w[inside] = 0.5 * (1.0 + np.cos(np.pi * t[inside] / half))
    return w


def _rotation_power(R: np.ndarray, w: float) -> np.ndarray:
    """``R`` to the power ``w`` (the same axis, ``w`` times the angle)."""
    q = rotation_to_wxyz(R)
    q = q if q[0] >= 0 else -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-15:
        return np.eye(3)
    angle = 2.0 * math.atan2(s, float(q[0])) * w
    axis = q[1:] / s
    return wxyz_to_rotation(np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis]))


class EditSolver:
    """Re-solves windows of a clip on ``model`` with the retargeting QP's limits.

    Args:
        model: the robot (with the clip's joints).
        fps: the clip's frame rate [1/s] (one tick is one frame time).
        frames: the mapped frames (held, or pulled).
        joint_speed: hinge speed limit [rad]/[s], as :func:`~treeik.retarget.pipeline.retarget`.
        posture_cost: pull toward each frame's own configuration [cost]/[rad].
        backend: QP backend.
    """

    def __init__(
        self,
        model: RobotModel,
        fps: float,
        frames: Sequence[str],
        *,
        joint_speed: float = DEFAULT_JOINT_SPEED,
        base_speed: float = 5.0,
        base_angular_speed: float = 15.0,
        damping: float = 1e-3,
        posture_cost: float = 3e-2,
        backend: str = "daqp",
    ):
        self.model, self.fps = model, float(fps)
        self.frames = list(dict.fromkeys(frames))
        self._frame = {f: model.frame(f) for f in self.frames}
        # Each frame's own configuration as the posture target (set per frame): the joints the
        # targets leave free stay where the clip had them instead of wandering to another
        # branch of the arm from one frame to the next (measured: a shoulder's yaw jumping
        # 2.7 rad between two 120 Hz frames under a position-only hand pull).
        self._posture = mink.PostureTask(model.mj, cost=posture_cost)
        self.solver = QPSolver(
            model,
            backend=backend,
            dt=1.0 / self.fps,
            posture_cost=0.0,  # the posture is the per-frame task above
            damping=damping,
            velocity_limits=joint_speed,
            free_linear_velocity=base_speed,
            free_angular_velocity=base_angular_speed,
            restarts=0,
            tasks=[self._posture],
        )
        self._data = mujoco.MjData(model.mj)

    def body_of(self, frame: str) -> int:
        return self.model.frame_body(frame)

    def held(self, pulled: str) -> list[str]:
        """The frames that hold while ``pulled`` moves: all but it, those on its body, and its
        ancestors below the root body (their joints carry the pull)."""
        mj = self.model.mj
        b = self.body_of(pulled)
        ancestors = set()
        p = int(mj.body_parentid[b])
        while p > 0:
            if int(mj.body_parentid[p]) > 0:  # the root (a child of the world) holds
                ancestors.add(p)
            p = int(mj.body_parentid[p])
        return [
            f
            for f in self.frames
            if f != pulled and self.body_of(f) != b and self.body_of(f) not in ancestors
        ]

    def poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        self._data.qpos[:] = q
        mujoco.mj_kinematics(self.model.mj, self._data)
        return {f: frame_pose(self._data, fr) for f, fr in self._frame.items()}

    def pose(self, q: np.ndarray, frame: str) -> np.ndarray:
        self._data.qpos[:] = q
        mujoco.mj_kinematics(self.model.mj, self._data)
        return frame_pose(self._data, self._frame.get(frame) or self.model.frame(frame))

    def apply(self, qpos: np.ndarray, edit: Edit) -> EditResult:
        """``qpos`` ``(T, nq)`` with ``edit`` blended in and its window re-solved (a copy).

        Raises:
            TreeikError: an edit outside the clip, of an unknown frame, or a bad target.
        """
        q_in = np.asarray(qpos, dtype=float)
        T = q_in.shape[0]
        if not 0 <= edit.index < T:
            raise TreeikError(f"edit at frame {edit.index}: the clip has frames 0..{T - 1}")
        if edit.frame not in self._frame:
            raise TreeikError(
                f"edit of {edit.frame!r}: not a mapped frame ({', '.join(self.frames)})"
            )
        if not (math.isfinite(edit.window_s) and edit.window_s > 0):
            raise TreeikError(f"edit window must be > 0 s, got {edit.window_s}")
        goal = validate_target(Target(edit.frame, edit.T_world_target)).T_world_target
        half = max(edit.window_s * self.fps, 1.0)  # at least the edited frame itself
        w = cosine_weights(T, edit.index, half)
        inside = np.flatnonzero(w > 0)
        lo, hi = int(inside[0]), int(inside[-1]) + 1
        T0 = self.pose(q_in[edit.index], edit.frame)
        dp = goal[:3, 3] - T0[:3, 3]
        dR = goal[:3, :3] @ T0[:3, :3].T  # world-frame rotation offset
        held = self.held(edit.frame)
        out = q_in.copy()
        ticks = 0
        mj = self.model.mj
        v = np.zeros(self.model.nv)
        q_lo, q_hi = self.model.lower_upper()
        for t in range(lo, hi):
            poses = self.poses(q_in[t])
            pulled = poses[edit.frame].copy()
            pulled[:3, 3] += w[t] * dp
            if edit.orientation:
                pulled[:3, :3] = _rotation_power(dR, w[t]) @ pulled[:3, :3]
            targets = [
                Target(
                    edit.frame,
                    pulled,
                    position_only=not edit.orientation,
                    position_cost=PULL_COST,
                    orientation_cost=PULL_COST,
                )
            ] + [
                Target(f, poses[f], position_cost=HOLD_COST, orientation_cost=HOLD_COST)
                for f in held
            ]
            # Warm start: this frame's own configuration carrying the previous frame's change
            # (the window's first frame starts from its own: the frame before is unchanged).
            q = q_in[t].copy()
            if t > lo:
                mujoco.mj_differentiatePos(mj, v, 1.0, q_in[t - 1], out[t - 1])
                mujoco.mj_integratePos(mj, q, v, 1.0)
                q = np.clip(q, q_lo, q_hi)
            self._posture.set_target(q_in[t])  # a frame whose targets hold is a fixed point
            for _ in range(MAX_TICKS):
                q_next = self.solver.step(q, targets)
                ticks += 1
                moved = float(np.abs(q_next - q).max())
                q = q_next
                if moved < STILL:
                    break
            out[t] = q
        err = pose_distance(self.pose(out[edit.index], edit.frame), goal)
        return EditResult(out, lo, hi, float(err.position), float(err.rotation), ticks)

    def move_points(self, clip: Clip, qpos: np.ndarray) -> np.ndarray:
        """``clip.robot_points`` carried by their frames from ``clip.qpos`` to ``qpos`` (each
        point is fixed in its frame); rows whose configuration did not change are copied."""
        out = clip.robot_points.copy()
        changed = np.flatnonzero(np.any(qpos != clip.qpos, axis=1))
        for t in changed:
            before, after = self.poses(clip.qpos[t]), self.poses(qpos[t])
            for k, f in enumerate(clip.frame_names):
                local = np.linalg.solve(before[f], np.append(clip.robot_points[t, k], 1.0))
                out[t, k] = (after[f] @ local)[:3]
        return out


def _write_atomic(path: Path, write: Any) -> Path:
    """``write(fh)`` into a temporary file beside ``path``; returns the temporary path."""
    return stage_file(path, write)


def save_edited(
    clip: Clip,
    qpos: np.ndarray,
    edits: Sequence[Edit],
    folder: str | Path,
    *,
    robot_points: np.ndarray | None = None,
    name: str = EDITED_NAME,
) -> tuple[Path, Path]:
    """Write ``folder/<name>.npz`` (the clip's fields with ``qpos`` and ``robot_points``
    replaced) and ``folder/<name>.json`` (the edits); returns both paths.

    Both files are written in full to temporary files first, then renamed: a failure leaves
    neither half-written.
    """
    out = Path(folder)
    q = np.asarray(qpos, dtype=float)
    if q.shape != clip.qpos.shape or not np.all(np.isfinite(q)):
        raise TreeikError(f"edited qpos must be finite with shape {clip.qpos.shape}, got {q.shape}")
    edited = replace(
        clip, qpos=q, robot_points=clip.robot_points if robot_points is None else robot_points
    )
    npz, js = out / f"{name}.npz", out / f"{name}.json"

    def write_edited(fh: Any) -> None:  # motion.npz's file: stored, members in its order
        write_npz(
            fh,
            {
                "qpos": edited.qpos,
                "fps": np.float64(edited.fps),
                "joint_names": np.array(edited.joint_names),
                "qpos_names": np.array(edited.qpos_names),
                "frame_names": np.array(edited.frame_names),
                "source_names": np.array(edited.source_names),
                "keypoints": edited.keypoints,
                "robot_points": edited.robot_points,
                "contacts": edited.contacts,
            },
        )

    doc = {
        "source": str(clip.path) if clip.path else None,
        "fps": clip.fps,
        "frames": clip.n_frames,
        "edits": [e.to_json(clip.fps) for e in edits],
    }
    tmp_npz = _write_atomic(npz, write_edited)
    try:
        tmp_js = _write_atomic(js, lambda fh: fh.write((dumps(doc, indent=2) + "\n").encode()))
    except BaseException:
        tmp_npz.unlink()
        raise
    tmp_npz.replace(npz)
    tmp_js.replace(js)
    return npz, js
