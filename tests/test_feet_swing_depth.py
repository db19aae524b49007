"""A swinging foot below the floor is lifted to the clearance height once: its lift is the
clearance plus its depth, not the clearance plus twice its depth (the depth was counted by the
below-floor lift and again by the clearance lift, an overshoot that fell back within short
swings and reversed the knee)."""

from __future__ import annotations

import numpy as np

from treeik.model import load_model
from treeik.retarget.feet import SWING_CLEARANCE_M, sole_lift
from treeik.retarget.floor import FloorHeights

FPS = 120.0
T = 80


def _heights(h: np.ndarray, speed: np.ndarray) -> FloorHeights:
    lowest = np.zeros((T, 1, 3))
    lowest[:, 0, 2] = h
    return FloorHeights(
        lowest=h.copy(),
        feet=["foot"],
        foot_keypoints=[[0]],
        foot_lowest=lowest,
        foot_speed=speed[:, None],
        geoms=np.zeros(0, dtype=int),
        geom_set="collision",
    )


def test_a_swinging_foot_below_the_floor_is_lifted_by_its_depth_once() -> None:
    robot = load_model("humanoid")
    depth = 0.015
    h = np.full(T, 0.05)
    h[30:50] = -depth  # swinging fast 1.5 cm into the floor (a first pass's foot)
    speed = np.full(T, 1.0)
    contacts = np.zeros((T, 1), dtype=bool)
    lift = sole_lift(
        robot,
        np.zeros((T, robot.nq)),
        FPS,
        ["left_foot"],
        np.array([True]),
        contacts,
        _heights(h, speed),
    )
    assert abs(lift[40, 0] - (SWING_CLEARANCE_M + depth)) < 1e-12, lift[40, 0]
    assert lift.max() <= SWING_CLEARANCE_M + depth + 1e-12


def test_a_planted_foot_below_the_floor_is_still_lifted_by_its_depth() -> None:
    robot = load_model("humanoid")
    h = np.full(T, 0.0)
    h[5:25] = -0.01  # planted, 1 cm into the floor
    speed = np.zeros(T)
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[:40] = True
    lift = sole_lift(
        robot,
        np.zeros((T, robot.nq)),
        FPS,
        ["left_foot"],
        np.array([True]),
        contacts,
        _heights(h, speed),
    )
    assert abs(lift[15, 0] - 0.01) < 1e-12, lift[15, 0]
