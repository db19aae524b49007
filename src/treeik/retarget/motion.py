"""A skeleton's motion in the world, and the one entry point that reads motion files.

:class:`Motion` is what every motion source becomes: joint names in hierarchy order, parent
indices, rest offsets, world positions and (when the source has them) world orientations per
frame, in MuJoCo's convention: Z up, metres, seconds, quaternions wxyz. Orientations are those of
the joints' own frames, which coincide with the world axes in the rest pose (all offsets laid out
with identity rotations), so ``positions[t, j] = positions[t, parent] + R(rotations[t, parent]) @
offsets[j]`` holds for every frame of a skeleton read from BVH.

:func:`load_motion` and :func:`save_motion` read and write the format the file's suffix names,
from the registry :mod:`treeik.retarget.sources`: ``.bvh`` (:mod:`treeik.retarget.bvh`) and
``.npz`` keypoint files (:mod:`treeik.retarget.keypoints`), or one's own.
Bad input raises :class:`~treeik.errors.MotionError` with one line naming file, line or key and
the reason.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik import atomic
from treeik.errors import MotionError, closest_first
from treeik.rotations import matrix_to_quat, quat_to_matrix

#: Frame rates a clip may have [Hz]: motion capture runs at 30-1,000 Hz. Sizes follow from the
#: rate (the contact blend window is ``blend_s * fps`` frames), so ``Frame Time: 1e-12`` would
#: otherwise allocate hundreds of GiB.
MIN_FPS, MAX_FPS = 1.0, 10_000.0
#: Largest distance of a joint from the origin [m] (after the unit scale): a clip beyond it is
#: not a body's motion, and its squares overflow in the solver.
MAX_POSITION_M = 1e4


def check_fps(fps: float, where: str) -> float:
    """``fps`` if it is within :data:`MIN_FPS` to :data:`MAX_FPS`, else a MotionError."""
    if not (math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise MotionError(
            f"{where}: {fps:.4g} frames per second is outside {MIN_FPS:g} to {MAX_FPS:,g} Hz"
        )
    return fps


def check_regular(path: Path) -> None:
    """MotionError unless ``path`` is missing (the reader says so) or a regular file: a device
    or a pipe named ``x.bvh`` (``/dev/zero``) would be read for ever."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return
    if not stat.S_ISREG(mode):
        raise MotionError(f"{path}: cannot read: not a regular file")


def far_frame(positions: np.ndarray) -> int | None:
    """The first frame of ``(T, ..., 3)`` positions with a point beyond :data:`MAX_POSITION_M`
    (or not finite), None if there is none."""
    P = np.asarray(positions, dtype=float)
    far = ~(np.abs(P) <= MAX_POSITION_M).reshape(P.shape[0], -1).all(axis=1) if P.size else P[:0]
    return int(np.argmax(far)) if far.any() else None


@dataclass(frozen=True, eq=False)
class Motion:
    """A skeleton's motion in the world, MuJoCo convention: Z up, metres, wxyz.

    Attributes:
        joint_names: Hierarchy order (a parent before its children); BVH End Sites are named
            ``"<parent>_end"``.
        parents: Index of each joint's parent, -1 for a root.
        offsets: ``(J, 3)`` rest offset of each joint in its parent's frame [m] (a root's is its
            rest position in the world). For keypoint files without a hierarchy: the first
            frame's positions.
        positions: ``(T, J, 3)`` world positions [m].
        rotations: ``(T, J, 4)`` world orientations wxyz of the joints' frames (identity in the
            rest pose), or None for keypoint files without orientations.
        fps: Frames per second [1/s].
        source: Path or description, for error messages and metadata.

    The arrays are held float64, C-contiguous and read-only, however they were given.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray | None
    fps: float
    source: str

    def __post_init__(self) -> None:
        self._check(frames_checked=False)

    @classmethod
    def of_checked(
        cls,
        joint_names: tuple[str, ...],
        parents: tuple[int, ...],
        offsets: np.ndarray,
        positions: np.ndarray,
        rotations: np.ndarray | None,
        fps: float,
        source: str,
    ) -> Motion:
        """A Motion of frames a reader made and checked itself (BVH's forward kinematics):
        ``positions`` ``(T, J, 3)`` and ``rotations`` ``(T, J, 4)`` float64 and C-contiguous
        (as every Motion's arrays are), finite, within :data:`MAX_POSITION_M`, unit
        quaternions, owned by the new Motion (made read-only here, not copied). The
        skeleton's checks (names, parents, offsets, fps) and the frames' shapes and layout
        still run; the frames' copies and per-value checks, ~1 ms a 10 s clip at 120 Hz that
        the reader had just done, do not."""
        motion = object.__new__(cls)
        values = (joint_names, parents, offsets, positions, rotations, fps, source)
        for f, value in zip(dataclasses.fields(cls), values, strict=True):
            object.__setattr__(motion, f.name, value)
        motion._check(frames_checked=True)
        return motion

    def _check(self, frames_checked: bool) -> None:
        """Check and normalise the fields (MotionError naming the source); the frames only
        for their shapes with ``frames_checked``."""
        names, parents = tuple(self.joint_names), tuple(int(p) for p in self.parents)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "parents", parents)
        J = len(names)
        where = self.source or "motion"
        if J == 0:
            raise MotionError(f"{where}: no joints")
        if len(set(names)) != J:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise MotionError(f"{where}: joint names repeat: {', '.join(dup)}")
        if len(parents) != J:
            raise MotionError(f"{where}: {len(parents)} parents for {J} joints")
        for j, p in enumerate(parents):
            if not -1 <= p < j:
                raise MotionError(
                    f"{where}: joint {names[j]!r} has parent index {p} (must be -1 or an "
                    "earlier joint)"
                )
        offsets = _array(self.offsets, (J, 3), "offsets", where)
        if frames_checked:
            positions, rotations = self._owned_frames(J, where)
        else:
            positions, rotations = self._checked_frames(J, where)
        if not (isinstance(self.fps, (int, float, np.floating, np.integer))):
            raise MotionError(f"{where}: fps must be a number, got {self.fps!r}")
        fps = float(self.fps)
        if not (math.isfinite(fps) and fps > 0.0):
            raise MotionError(f"{where}: fps must be positive and finite, got {fps!r}")
        check_fps(fps, where)
        if far_frame(offsets[None]) is not None:
            raise MotionError(f"{where}: an offset is beyond {MAX_POSITION_M:g} m")
        t = None if frames_checked else far_frame(positions)
        if t is not None:
            raise MotionError(
                f"{where}: frame {t} has a position beyond {MAX_POSITION_M:g} m of the origin"
            )
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "rotations", rotations)
        object.__setattr__(self, "fps", fps)

    def _checked_frames(self, J: int, where: str) -> tuple[np.ndarray, np.ndarray | None]:
        """The frames copied to float64 and checked: shapes, finite, unit quaternions (the
        positions' bound is checked after the offsets', in :meth:`_check`)."""
        positions = _array(self.positions, (None, J, 3), "positions", where)
        T = positions.shape[0]
        if T == 0:
            raise MotionError(f"{where}: empty clip (0 frames)")
        rotations = self.rotations
        if rotations is not None:
            rotations = _array(rotations, (T, J, 4), "rotations", where)
            norms = np.linalg.norm(rotations, axis=-1)
            if np.any(np.abs(norms - 1.0) > 1e-6):
                raise MotionError(f"{where}: rotations are not unit quaternions")
        return positions, rotations

    def _owned_frames(self, J: int, where: str) -> tuple[np.ndarray, np.ndarray | None]:
        """The frames of :meth:`of_checked` as they are, their shapes and dtype checked (a
        reader's slip is a bug, said as the checked path says a bad shape), made read-only."""
        frames = [("positions", self.positions, 3)]
        if self.rotations is not None:
            frames.append(("rotations", self.rotations, 4))
        T = np.shape(self.positions)[0] if np.ndim(self.positions) == 3 else -1
        for what, a, width in frames:
            ok = isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
            if not (ok and a.shape == (T, J, width)):
                raise MotionError(
                    f"{where}: {what} has shape {np.shape(a)}, expected (T, {J}, {width}) "
                    "float64, C-contiguous"
                )
            a.setflags(write=False)
        if T == 0:
            raise MotionError(f"{where}: empty clip (0 frames)")
        return self.positions, self.rotations

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.positions.shape[0])

    @property
    def dt(self) -> float:
        """Time between frames [s]."""
        return 1.0 / self.fps

    @property
    def duration(self) -> float:
        """Time from the first to the last frame [s]."""
        return (self.n_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` time of each frame [s], the first at 0."""
        return np.arange(self.n_frames) / self.fps

    def index(self, name: str) -> int:
        """Index of a joint by name; MotionError listing the closest names if there is none."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise MotionError(
                f"{self.source}: no joint {name!r}; joints: {closest_first(name, self.joint_names)}"
            ) from None

    def children(self, j: int) -> list[int]:
        """Indices of joint ``j``'s children."""
        return [k for k, p in enumerate(self.parents) if p == j]

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` world positions of the rest pose (offsets chained, identity rotations) [m]."""
        rest = np.zeros((len(self.joint_names), 3))
        for j, p in enumerate(self.parents):
            rest[j] = self.offsets[j] + (rest[p] if p >= 0 else 0.0)
        return rest

    def slice(self, start_s: float | None = None, end_s: float | None = None) -> Motion:
        """The frames whose time lies in ``[start_s, end_s]`` [s] (None: the clip's start/end).

        Raises MotionError if ``start_s > end_s`` or if no frame remains.
        """
        for what, v in (("start", start_s), ("end", end_s)):
            if v is not None and not math.isfinite(v):
                raise MotionError(f"{self.source}: {what} time must be finite, got {v!r}")
        if start_s is not None and end_s is not None and start_s > end_s:
            raise MotionError(f"{self.source}: start {start_s:g} s is after end {end_s:g} s")
        t = self.times
        eps = 1e-9 * max(1.0, self.duration)  # a frame time printed as 1/fps still counts
        keep = np.ones(t.shape, bool)
        if start_s is not None:
            keep &= t >= start_s - eps
        if end_s is not None:
            keep &= t <= end_s + eps
        if not keep.any():
            span = f"{'the start' if start_s is None else f'{start_s:g} s'} and " + (
                "the end" if end_s is None else f"{end_s:g} s"
            )
            raise MotionError(
                f"{self.source}: no frame between {span} (the clip lasts {self.duration:g} s)"
            )
        idx = np.flatnonzero(keep)
        return Motion(
            self.joint_names,
            self.parents,
            self.offsets,
            self.positions[idx[0] : idx[-1] + 1],
            None if self.rotations is None else self.rotations[idx[0] : idx[-1] + 1],
            self.fps,
            self.source,
        )

    def __repr__(self) -> str:
        rot = "with rotations" if self.rotations is not None else "positions only"
        return (
            f"Motion({self.source!r}, {len(self.joint_names)} joints, {self.n_frames} frames "
            f"at {self.fps:g} Hz, {rot})"
        )


def _array(value: object, shape: tuple[int | None, ...], what: str, where: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=float, order="C")  # a copy anyway: C order costs nothing
    except (TypeError, ValueError):
        raise MotionError(f"{where}: {what} is not a numeric array") from None
    if a.ndim != len(shape) or any(
        s is not None and s != n for s, n in zip(shape, a.shape, strict=True)
    ):
        want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
        raise MotionError(f"{where}: {what} has shape {a.shape}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise MotionError(f"{where}: {what} has non-finite values (NaN or inf)")
    a.setflags(write=False)
    return a


#: ``(..., 4)`` unit quaternions wxyz → ``(..., 3, 3)`` rotation matrices (its old name).
quat_to_matrices = quat_to_matrix
#: ``(..., 3, 3)`` rotation matrices → ``(..., 4)`` unit quaternions wxyz with w ≥ 0 (its old name).
matrices_to_quat = matrix_to_quat


def load_motion(path: str | Path, **options: Any) -> Motion:
    """Read a motion file in the format its suffix names (:mod:`treeik.retarget.sources`):
    ``.bvh`` or ``.npz`` (keypoints), or a format registered with
    :func:`~treeik.retarget.sources.register_source`.

    Args:
        path: The file.
        options: Those the format takes (None: not given). BVH: ``scale`` (metres per file
            unit; overrides ``unit`` and the detection), ``unit`` (``"m"``, ``"cm"``, ``"mm"``,
            ``"inch"`` or ``"cmu"``, 0.0564 m; None detects it from the rest skeleton's size,
            :func:`treeik.retarget.bvh.detect_unit`), ``up`` (the file's up axis, ``"y"``, the
            usual, or ``"z"``). Keypoint files take none (they are in metres, Z up).

    Raises:
        MotionError: an unknown suffix, an option the format does not take, a bad file.
    """
    from treeik.retarget import sources

    path = Path(path)
    source = sources.for_path(path)
    given = {k: v for k, v in options.items() if v is not None}
    extra = [k for k in given if k not in source.options]
    if extra:
        takes = f"it takes {', '.join(source.options)}" if source.options else "it takes none"
        raise MotionError(f"{path}: {source.name} files take no option {extra[0]!r} ({takes})")
    return source.read(path, **given)


def save_motion(motion: Motion, path: str | Path, **options: Any) -> Path:
    """Write a motion in the format its suffix names (:mod:`treeik.retarget.sources`):
    ``.bvh`` (:func:`~treeik.retarget.bvh.write_bvh`: options ``order``, ``unit``/``scale``,
    ``up``, ``digits``) or ``.npz`` keypoints (none). Atomic.

    Raises:
        MotionError: an unknown suffix, a format treeik only reads, an option its writer
            does not take.
    """
    from treeik.retarget import sources

    path = Path(path)
    source = sources.for_path(path)
    if source.write is None:
        raise MotionError(f"{path}: {source.name} files are read, not written")
    try:
        inspect.signature(source.write).bind(motion, path, **options)
    except TypeError as exc:
        raise MotionError(f"{path}: writing {source.name}: {exc}") from None
    return source.write(motion, path, **options)


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through a temp file in the same folder and a rename, so a
    failure never leaves a half-written file (:func:`treeik.atomic.write_atomic`)."""
    return atomic.write_atomic(path, data)
