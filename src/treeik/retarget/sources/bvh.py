"""BVH motion capture files (:mod:`treeik.retarget.bvh`): read whole or streamed, written."""

from __future__ import annotations

from pathlib import Path

from treeik.retarget.bvh import open_bvh_stream, read_bvh, write_bvh
from treeik.retarget.sources import Source


def _seconds(path: Path) -> float:
    """``Frames`` x ``Frame Time``, from the header the streaming reader checks."""
    head = open_bvh_stream(path)
    return head.n_frames * head.dt


SOURCE = Source(
    name="bvh",
    doc="BVH motion capture (hierarchy and channels; unit detected, Y up by default)",
    read=read_bvh,
    seconds=_seconds,
    options=("scale", "unit", "up"),
    write=write_bvh,
    stream=open_bvh_stream,
)
