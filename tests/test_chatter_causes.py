"""scripts/chatter_causes.py: its ablations turn off every sole correction between them."""

from __future__ import annotations

from contextlib import ExitStack
from unittest import mock

import numpy as np

from chatter_causes import ABLATIONS  # scripts/, on the tests' path
from treeik.retarget import feet
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.samples import sample_clip


def test_the_ablations_together_leave_no_sole_correction() -> None:
    res = retarget(load_motion(sample_clip("cmu_12_01_walk_1s.bvh")), load_robot("humanoid"))
    args = (res.model, res.qpos, res.fps, res.frame_names, res.contact_keypoints, res.contacts)
    lift, shift, _ = feet.sole_corrections(*args, targets=res.keypoints)
    assert np.abs(lift).max() > 1e-3 and np.abs(shift).max() > 1e-3  # something to turn off
    with ExitStack() as stack:
        for patches, _ in ABLATIONS.values():
            for name, value in patches.items():
                assert hasattr(feet, name), name  # a renamed correction would go unpatched
                stack.enter_context(mock.patch.object(feet, name, value))
        lift, shift, _ = feet.sole_corrections(*args, targets=res.keypoints)
    # A correction none of the ablations turns off would be put down to "interaction".
    np.testing.assert_array_equal(lift, 0.0)
    np.testing.assert_array_equal(shift, 0.0)
