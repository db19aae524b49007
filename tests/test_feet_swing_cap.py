"""A late sole pass lifts a swing foot to the clearance height at most (feet.sole_lift): in a
short swing the spread of its edge frames' lift (the frames near the floor) onto its middle,
already clear, faded to 0 toward its contacts, left the edges near the floor and lifted the
middle again each pass (a Booster T1's 9-frame swing on the hop clip: 10 mm a pass, its foot
55 mm up and its knee reversing at 15 rad/s, 3 chatter frames)."""

from __future__ import annotations

import numpy as np

from treeik.model import load_model
from treeik.retarget.feet import SWING_CLEARANCE_M, sole_lift
from treeik.retarget.floor import FloorHeights

FPS = 120.0
T = 60
SWING = slice(20, 29)  # 9 frames off the floor between two contacts


def _lift(capped: bool) -> tuple[np.ndarray, np.ndarray]:
    """The lift of one foot's keypoint over a short swing: 12 mm up at its first and last frame,
    55 mm in its middle, moving at 2 m/s; and the foot's heights."""
    h = np.zeros(T)
    h[SWING] = 0.012 + 0.043 * np.sin(np.linspace(0.0, np.pi, 9))
    speed = np.zeros(T)
    speed[SWING] = 2.0
    contacts = np.ones((T, 1), dtype=bool)
    contacts[SWING] = False
    lowest = np.zeros((T, 1, 3))
    lowest[:, 0, 2] = h
    fh = FloorHeights(lowest=h.copy(), feet=["foot"], foot_keypoints=[[0]], foot_lowest=lowest,
                      foot_speed=speed[:, None], geoms=np.zeros(0, dtype=int),
                      geom_set="collision")  # fmt: skip
    robot = load_model("humanoid")
    q = np.zeros((T, robot.nq))
    lift = sole_lift(robot, q, FPS, ["left_foot"], np.array([True]), contacts, fh, capped)
    return lift[:, 0], h


def test_a_late_pass_lifts_a_short_swing_to_the_clearance_at_most() -> None:
    """Capped, no frame's target rises past the clearance (its lowest point plus its lift) and
    the swing's middle, 55 mm up, is not lifted; before: 10.8 mm there (10 mm a pass on the T1)."""
    lift, h = _lift(capped=True)
    assert np.all(lift[SWING] <= np.maximum(SWING_CLEARANCE_M - h[SWING], 0.0) + 1e-12)
    assert lift[24] == 0.0
    assert np.all(lift[SWING] >= 0.0)
    assert lift[20] > 0.0 and lift[28] > 0.0  # the frames near the floor still are


def test_the_first_passes_keep_the_spread_lift() -> None:
    """Uncapped (the first two passes), the spread reaches the swing's middle as before: capping
    there too took a Booster T1's (t1_mocap) chatter on the hop clip from 0 to 6 frames."""
    lift, _ = _lift(capped=False)
    assert lift[24] > 0.002, lift[24]
