"""Motion retargeting: human motion (BVH, keypoint files) onto MJCF humanoids."""

from treeik.retarget.motion import Motion, load_motion, save_motion

__all__ = ["Motion", "load_motion", "save_motion"]
