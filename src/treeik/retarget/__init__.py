"""Motion retargeting: human motion (BVH, keypoint files) onto MJCF humanoids."""

from treeik.retarget.mapping import Keypoint, MapError, RetargetMap, bundled_map, load_map
from treeik.retarget.motion import Motion, load_motion, save_motion
from treeik.retarget.pipeline import RetargetResult, load_robot, retarget, retarget_file

__all__ = [
    "Keypoint",
    "MapError",
    "Motion",
    "RetargetMap",
    "RetargetResult",
    "bundled_map",
    "load_map",
    "load_motion",
    "load_robot",
    "retarget",
    "retarget_file",
    "save_motion",
]
