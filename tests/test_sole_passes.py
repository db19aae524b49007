"""How many sole passes run and what their lowering may do (:mod:`treeik.retarget.feet`).

A pass's lowering of a floating foot is spread over neighbouring frames; spread onto a frame at
or in the floor it dug the foot in, and the pass after (or none, after the last) had to lift it
again: the hop clip's Kuavo S45 and Booster T1 heels ended 1.2-1.5 cm in the floor after a third
pass. Passes after :data:`~treeik.retarget.feet.MIN_SOLE_PASSES` run only while the soles are
not settled (:func:`~treeik.retarget.feet.soles_settled`)."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.model import load_model
from treeik.retarget.feet import (
    DEPTH_TOL_M,
    SETTLED_FLOATING,
    SETTLED_SKATING,
    sole_lift,
    soles_settled,
)
from treeik.retarget.floor import FloorHeights

FPS = 120.0
T = 80


def _fh(h: np.ndarray, speed: np.ndarray | None = None) -> FloorHeights:
    """One foot with one keypoint, its lowest point at heights ``h`` (T,)."""
    lowest = np.zeros((h.shape[0], 1, 3))
    lowest[:, 0, 2] = h
    return FloorHeights(
        lowest=h.copy(),
        feet=["foot"],
        foot_keypoints=[[0]],
        foot_lowest=lowest,
        foot_speed=np.zeros((h.shape[0], 1)) if speed is None else speed[:, None],
        geoms=np.zeros(0, dtype=int),
        geom_set="collision",
    )


def _down(a: int = 10, b: int = 70) -> np.ndarray:
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[a:b] = True
    return contacts


@pytest.mark.parametrize("floor", [0.0, -0.001, -0.004])
def test_the_lowering_never_takes_a_frame_below_its_own_height(floor: float) -> None:
    """A foot down from frame 10 to 69, 3 cm up until frame 39, then at (or just in) the
    floor: in a pass after the first two the frames at the floor are not lowered (a frame in
    it is lifted by its depth past DEPTH_TOL_M), and no frame is lowered by more than its
    height; the first two passes' spread still lowers them."""
    robot = load_model("humanoid")
    h = np.where(np.arange(T) < 40, 0.03, floor)
    args = (robot, np.zeros((T, robot.nq)), FPS, ["left_foot"], np.array([True]), _down(), _fh(h))
    lift = sole_lift(*args, capped=True)[:, 0]  # a pass after MIN_SOLE_PASSES
    assert np.all(lift >= -np.maximum(h, 0.0) - 1e-12)  # 1:1, no target below the floor
    assert lift[40:70].min() >= (-floor if floor < -DEPTH_TOL_M else 0.0) - 1e-12
    assert lift[20] < -0.01  # the floating frames are still lowered
    assert sole_lift(*args)[41, 0] < -0.005  # the first passes' spread: into the floor


def test_settled_soles() -> None:
    h = np.zeros(T)
    assert soles_settled(_fh(h), _down())
    dug = h.copy()
    dug[30] = -0.011  # one frame past the figures' 1 cm
    assert not soles_settled(_fh(dug), _down())
    speed = np.zeros(T)
    n = int(np.ceil(SETTLED_SKATING * T)) + 1  # skating near the floor
    speed[:n] = 0.2
    assert not soles_settled(_fh(h, speed), _down())
    speed[: n - 2] = 0.0
    assert soles_settled(_fh(h, speed), _down())
    up = h.copy()
    k = int(np.ceil(SETTLED_FLOATING * 60)) + 1  # of the 60 frames down, floating
    up[10 : 10 + k] = 0.015
    assert not soles_settled(_fh(up), _down())
    up[10 : 10 + k] = 0.0
    up[:10] = 0.015  # off the floor while up: not floating
    assert soles_settled(_fh(up), _down())
