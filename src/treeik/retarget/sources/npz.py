"""Keypoint files (:mod:`treeik.retarget.keypoints`): named points' positions, in metres."""

from __future__ import annotations

from treeik.retarget.keypoints import header_seconds, read_keypoints, write_keypoints
from treeik.retarget.sources import Source

SOURCE = Source(
    name="npz",
    doc="keypoint .npz (positions, optional orientations, fps; metres, Z up, wxyz)",
    read=read_keypoints,
    seconds=header_seconds,
    write=write_keypoints,
)
