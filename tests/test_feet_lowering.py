"""A foot the source has down but that stands above the floor is lowered by LOWER_SHARE of its
height, not all of it: where the drop unpins a pitched foot, its lowest point falls further
than its targets (a Booster T1's heel, 10 cm behind its ankle, fell 51 mm for a 34 mm drop,
17 mm into the floor), and a full drop dug it in."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.model import load_model
from treeik.retarget.feet import BRIDGE_S, FLOAT_TOL_M, LOWER_PITCHED_SHARE, LOWER_SHARE, sole_lift
from treeik.retarget.floor import FloorHeights
from treeik.retarget.quality import FLOATING_M

FPS = 120.0
T = 80


def _lift(h: np.ndarray, contacts: np.ndarray | None = None) -> np.ndarray:
    """The lift of one foot keypoint at lowest-point heights ``h`` (T,), standing (speed 0)
    and down in the source from frame 10 to 69 (or where ``contacts`` ``(T, 1)`` has it)."""
    robot = load_model("humanoid")
    lowest = np.zeros((T, 1, 3))
    lowest[:, 0, 2] = h
    fh = FloorHeights(
        lowest=h.copy(),
        feet=["foot"],
        foot_keypoints=[[0]],
        foot_lowest=lowest,
        foot_speed=np.zeros((T, 1)),
        geoms=np.zeros(0, dtype=int),
        geom_set="collision",
    )
    if contacts is None:
        contacts = np.zeros((T, 1), dtype=bool)
        contacts[10:70] = True
    return sole_lift(
        robot, np.zeros((T, robot.nq)), FPS, ["left_foot"], np.array([True]), contacts, fh
    )[:, 0]


@pytest.mark.parametrize("height", [0.008, 0.02, 0.034])
def test_a_foot_standing_above_the_floor_is_lowered_by_a_share_of_its_height(
    height: float,
) -> None:
    assert 0.5 <= LOWER_SHARE < 1.0
    lift = _lift(np.full(T, height))
    assert lift[40] == pytest.approx(-LOWER_SHARE * height, abs=1e-12)
    # a foot falling 4/3 of its drop (a pitched foot levelling) ends on the floor, not in it
    assert height + lift.min() * 4 / 3 >= -1e-12
    assert lift[:10].max() <= 0.0 and abs(lift[0]) < 1e-12  # faded out before the contact


def test_a_foot_within_the_tolerance_is_not_lowered() -> None:
    assert np.abs(_lift(np.full(T, FLOAT_TOL_M - 1e-4))).max() == 0.0


def test_a_foot_on_its_heel_only_is_lowered_by_the_pitched_share() -> None:
    """A foot with heel and toe keypoints, 2 cm over the floor from frame 10 to 69 with its
    heel down throughout and its toe down from frame 40 on: on its heel only (pitched, the
    drop unpinning it falls further) it is lowered by LOWER_PITCHED_SHARE of the height, flat
    by LOWER_SHARE (before: LOWER_SHARE throughout, and the hop clip's Booster T1 and Kuavo S45
    heels ended 1.0-1.3 cm in the floor)."""
    assert 0.5 <= LOWER_PITCHED_SHARE < LOWER_SHARE
    robot = load_model("humanoid")
    h = np.full(T, 0.02)
    lowest = np.zeros((T, 1, 3))
    lowest[:, 0, 2] = h
    fh = FloorHeights(
        lowest=h.copy(),
        feet=["foot"],
        foot_keypoints=[[0, 1]],
        foot_lowest=lowest,
        foot_speed=np.zeros((T, 1)),
        geoms=np.zeros(0, dtype=int),
        geom_set="collision",
    )
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[10:70, 0] = True
    contacts[40:70, 1] = True
    frames, is_contact = ["left_foot", "left_foot"], np.array([True, True])
    lift = sole_lift(robot, np.zeros((T, robot.nq)), FPS, frames, is_contact, contacts, fh)
    assert lift[25] == pytest.approx([-LOWER_PITCHED_SHARE * 0.02] * 2, abs=1e-12)
    assert lift[60] == pytest.approx([-LOWER_SHARE * 0.02] * 2, abs=1e-12)


def test_a_contact_edge_floating_by_the_figures_is_lowered_by_its_whole_share() -> None:
    """A foot down from frame 10 to 69, 2 cm over the floor in its first and last two frames
    (coming down, lifting off) and 5 mm inside: the edge frames, floating by the figures'
    FLOATING_M, are lowered by their whole share in one pass (before: faded toward the
    contact's edges to 1/6-1/3 of it, and a Booster T1 ran a fourth pass on the hop clip for
    such frames); a foot under FLOATING_M there keeps the fade, and the air keeps its target."""
    h = np.full(T, 0.005)
    h[[10, 11, 68, 69]] = 0.02
    h[:10], h[70:] = 0.05, 0.05
    lift = _lift(h)
    for t in (10, 11, 68, 69):
        assert lift[t] == pytest.approx(-LOWER_SHARE * 0.02, abs=1e-12), t
    assert lift[:10].max() == lift[70:].max() == 0.0  # the air before and after: not lowered
    # the spread onto the frames inside, under FLOATING_M: still faded (3 of 6 frames in)
    assert -0.5 * LOWER_SHARE * 0.02 <= lift[12] < -LOWER_SHARE * 0.005
    under = _lift(np.where((np.arange(T) >= 10) & (np.arange(T) < 70), FLOATING_M - 1e-3, 0.05))
    assert under[10] == pytest.approx(-LOWER_SHARE * (FLOATING_M - 1e-3) / 6, abs=1e-12)


@pytest.mark.parametrize("gap", [1, 3, 10])
def test_a_break_of_a_contact_within_the_bridge_is_lowered_not_left_up(gap: int) -> None:
    """A foot down from frame 10 to 69 but for a break of ``gap`` frames at frame 40, 5 mm
    over the floor while down and 3 cm up in the break: a break of at most BRIDGE_S (3 frames
    at 120 Hz) is lowered by at least the pitched share of its height in each pass, as the
    contact is (before: left up, the target 2-3 cm up and down again within 3 frames, and a
    Booster T1's and a Unitree H1-2's knees reversed there, 3 chatter frames each on the hop
    clip); a longer break is a step and keeps its height."""
    assert round(BRIDGE_S * FPS) == 3
    h = np.full(T, 0.005)
    h[:10], h[70:], h[40 : 40 + gap] = 0.05, 0.05, 0.03
    contacts = np.zeros((T, 1), dtype=bool)
    contacts[10:70] = True
    contacts[40 : 40 + gap] = False
    lift = _lift(h, contacts)
    if gap <= 3:
        assert lift[40 : 40 + gap].max() <= -LOWER_PITCHED_SHARE * 0.03 + 1e-12
        # lowered at least as much as the contact frames either side: no step up in the lift
        assert lift[40 : 40 + gap].max() <= min(lift[39], lift[40 + gap]) + 1e-12
    else:
        assert lift[40 : 40 + gap].max() == 0.0
    assert lift[:10].max() == lift[70:].max() == 0.0  # the air before and after: not lowered
