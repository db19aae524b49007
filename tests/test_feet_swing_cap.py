"""A swing's clearance lift rises and falls within the swing between two contacts: in a short
one it is scaled down to what a bump of SWING_ACCEL can do in that time (a 5-frame skim of
GMR's G1, lifted 18 mm and dropped again, reversed its knee at 6 rad/s); a long swing keeps
the full clearance, and a swing open at the clip's end is not capped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from treeik.model import load_model
from treeik.retarget.feet import SWING_ACCEL, SWING_CLEARANCE_M, sole_lift
from treeik.retarget.quality import FloorHeights

FPS = 120.0
T = 120
HEIGHT = 0.005  # the sole's lowest point, skimming at 1 m/s whenever the source has it up


def _lift(contacts: np.ndarray) -> np.ndarray:
    robot = load_model("humanoid")
    h = np.full(T, HEIGHT)
    lowest = np.zeros((T, 1, 3))
    lowest[:, 0, 2] = h
    fh = FloorHeights(
        lowest=h.copy(),
        feet=["foot"],
        foot_keypoints=[[0]],
        foot_lowest=lowest,
        foot_speed=np.full((T, 1), 1.0),
        geoms=np.zeros(0, dtype=int),
        geom_set="collision",
    )
    return sole_lift(
        robot, np.zeros((T, robot.nq)), FPS, ["left_foot"], np.array([True]), contacts, fh
    )[:, 0]


def test_a_short_swing_is_lifted_at_most_what_it_can_rise_and_fall() -> None:
    contacts = np.ones((T, 1), dtype=bool)
    contacts[30:36] = False  # a 6-frame skim between two contacts
    contacts[60:100] = False  # a 40-frame swing
    lift = _lift(contacts)
    D = 7 / FPS  # from the last frame down to the next
    cap = SWING_ACCEL * D * D / (2 * math.pi**2)
    assert 0.005 < cap < 0.01  # well short of the clearance (20 mm above this sole)
    assert lift[30:36].max() == pytest.approx(cap, rel=1e-9)
    assert lift[60:100].max() == pytest.approx(SWING_CLEARANCE_M - HEIGHT, abs=1e-12)
    # the same profile scaled: it still rises once and falls once
    short = lift[30:36]
    assert np.all(np.diff(short[:3]) > 0) and np.all(np.diff(short[3:]) < 0)


def test_a_swing_open_at_the_end_of_the_clip_is_not_capped() -> None:
    contacts = np.ones((T, 1), dtype=bool)
    contacts[T - 6 :] = False
    lift = _lift(contacts)
    assert lift[-1] == pytest.approx(SWING_CLEARANCE_M - HEIGHT, rel=0.2)
    assert lift[-1] > 0.015
