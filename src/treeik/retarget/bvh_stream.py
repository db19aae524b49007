"""A BVH file read in blocks of frames (:func:`open_bvh_stream`): the header parsed once, the
frame rows read from their byte offset on, checked as :func:`~treeik.retarget.bvh.read_bvh`
checks them."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh_fk import to_motion
from treeik.retarget.bvh_frames import frame_rows, motion_header
from treeik.retarget.bvh_hierarchy import Joint, Lines, parse_hierarchy
from treeik.retarget.bvh_units import checked_scale, up_frame
from treeik.retarget.motion import Motion, check_regular


@dataclass
class BVHStream:
    """A BVH file read in blocks of frames (:func:`open_bvh_stream`): its hierarchy and rate
    from the header, its frames from :meth:`blocks`, never all in memory at once."""

    path: Path
    joints: list[Joint]
    n_frames: int
    dt: float
    scale: float
    C: np.ndarray
    n_channels: int
    first_line: int  # the line number of the first frame's row is at least this
    _offset: int  # byte offset of the first frame row

    @property
    def fps(self) -> float:
        return 1.0 / self.dt

    def blocks(self, block_frames: int) -> Iterator[np.ndarray]:
        """The channel rows ``(n, channels)`` of consecutive frames, ``block_frames`` at a
        time, checked as :func:`~treeik.retarget.bvh.read_bvh` checks them (one line naming
        the bad row)."""
        where = str(self.path)
        rows: list[str] = []
        nums: list[int] = []
        seen = 0
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            n = self.first_line - 1
            for raw in fh:
                n += 1
                r = raw.decode("utf-8", errors="replace").strip()
                if not r:
                    continue
                if seen >= self.n_frames:
                    self._block(rows, nums)  # a bad row before this line is named first
                    raise MotionError(
                        f"{where}:{n}: lines after the {self.n_frames} declared frames"
                    )
                rows.append(r)
                nums.append(n)
                seen += 1
                if len(rows) == block_frames:
                    yield self._block(rows, nums)
                    rows, nums = [], []
            if seen < self.n_frames:
                self._block(rows, nums)
                raise MotionError(
                    f"{where}:{n}: {seen} frames, fewer than the {self.n_frames} declared"
                )
        if rows:
            yield self._block(rows, nums)

    def _block(self, rows: list[str], nums: list[int]) -> np.ndarray:
        """The rows ``rows`` (stripped lines ``nums``) parsed and checked as
        :func:`~treeik.retarget.bvh.read_bvh` parses and checks its rows
        (:func:`~treeik.retarget.bvh_frames.frame_rows`: the same doubles, the same error)."""
        if not rows:
            return np.zeros((0, self.n_channels))
        return frame_rows(Lines(self.path, ""), list(zip(nums, rows, strict=True)), self.n_channels)

    def motion(self, data: np.ndarray, first_frame: int = 0) -> Motion:
        """The :class:`Motion` of channel rows ``data`` (frames from ``first_frame`` on):
        the same numbers as those frames of :func:`~treeik.retarget.bvh.read_bvh`'s motion."""
        lines = [self.first_line + first_frame + i for i in range(len(data))]  # about
        return to_motion(self.path, self.joints, data, self.dt, self.scale, self.C, lines)


def open_bvh_stream(
    path: str | Path, *, scale: float | None = None, unit: str | None = None, up: str = "y"
) -> BVHStream:
    """Read a BVH file's header (hierarchy, frame count, rate); its frames come in blocks
    from :meth:`BVHStream.blocks`: for clips too long to hold whole (an hour at 120 Hz).

    Raises:
        MotionError: one line naming the file, the line and the reason.
    """
    path = Path(path)
    C = up_frame(up)
    check_regular(path)
    head: list[str] = []
    offset = 0
    try:
        with open(path, "rb") as fh:
            seen = 0  # of "MOTION", "Frames:", "Frame Time:"
            for raw in fh:
                offset += len(raw)
                line = raw.decode("utf-8-sig" if not head else "utf-8", errors="replace")
                head.append(line.rstrip("\r\n"))
                s = line.strip()
                if seen == 0 and s.upper() == "MOTION":
                    seen = 1
                elif seen and s:
                    seen += 1
                    if seen == 3:
                        break
    except OSError as exc:
        raise MotionError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = Lines(path, "\n".join(head))
    if not lines.items:
        raise MotionError(f"{path}: empty file")
    joints = parse_hierarchy(lines)
    n_frames, dt = motion_header(lines)
    sc = checked_scale(lines, joints, unit, scale)
    return BVHStream(
        path, joints, n_frames, dt, sc, C, sum(len(j.channels) for j in joints),
        len(head) + 1, offset,
    )  # fmt: skip
