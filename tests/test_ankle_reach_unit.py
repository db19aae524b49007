"""The reach of an ankle's hinges (:func:`~treeik.retarget.targets.reachable_feet`), on one
foot frame whose shin leans sideways over a level foot target, and of a swinging toe
(:func:`~treeik.retarget.targets.swinging_feet`) turned out of its knee's plane (issue 23
item 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import treeik.retarget.targets as targets
from treeik.retarget.align import AnkleChain
from treeik.retarget.ankle_fit import ANKLE_CLEAR_SHARE
from treeik.retarget.targets import reachable_feet, swinging_feet


def _chain() -> AnkleChain:
    """An ankle pitch (y) then roll (x) of ±0.3 rad under a vertical shin, foot frame = world."""
    return AnkleChain(
        ankle=1, knee=0, foot=(1,), axes=np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
        low=np.array([-0.3, -0.3]), high=np.array([0.3, 0.3]), shin=np.array([0.0, 0.0, 1.0]),
        rest_rotation=np.eye(3), toe=np.array([0.15, 0.0, 0.0]),
    )  # fmt: skip


def test_a_level_foot_under_a_leaned_shin_is_turned_into_the_ankles_reach() -> None:
    """Shins leaned sideways by 0 to 0.6 rad over level foot targets: the roll the targets then
    ask of the ankle (the shin's lean seen from the foot) stays within the range less the
    clearance, grows monotonically and smoothly with the lean, and is the lean itself while
    well inside the range; a foot without an orientation target is left alone."""
    c = _chain()
    lean = np.linspace(0.0, 0.6, 121)
    T = lean.size
    positions = np.zeros((T, 2, 3))
    positions[:, 0] = np.stack([np.zeros(T), -np.sin(lean), np.cos(lean)], axis=-1)  # knee
    rotations = np.tile(np.eye(3), (T, 2, 1, 1))
    oriented = np.ones((T, 2))
    oriented[-1] = 0.0  # the last frame: no orientation target
    reachable_feet((c,), positions, rotations, oriented)
    shin = np.einsum("tji,tj->ti", rotations[:, 1], positions[:, 0])  # in the foot's frame
    roll = np.arctan2(-shin[:, 1], shin[:, 2])[:-1]
    assert np.abs(roll).max() <= 0.3 - ANKLE_CLEAR_SHARE * 0.6 + 1e-9, np.abs(roll).max()
    assert np.all(np.diff(roll) > 0) and np.abs(np.diff(roll, 2)).max() < 1e-3
    inside = lean[:-1] < 0.1
    assert np.allclose(roll[inside], lean[:-1][inside], atol=1e-9)
    assert np.abs(shin[:-1, 0]).max() < 1e-9  # turned about the roll axis only
    assert np.array_equal(rotations[-1, 1], np.eye(3))


def test_reach_with_the_whole_orientation_cost_on_swinging_feet_is_finite(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the swinging foot's orientation share at 1.0 (no setting reaches it) a foot's cost
    no longer tells swinging from planted: every target stays finite (it divided 0 by 0) and
    the rolls are still kept in reach."""
    monkeypatch.setattr(targets, "SWING_ORIENTATION_SHARE", 1.0)
    c = _chain()
    lean = np.linspace(0.0, 0.6, 61)
    T = lean.size
    positions = np.zeros((T, 2, 3))
    positions[:, 0] = np.stack([np.zeros(T), -np.sin(lean), np.cos(lean)], axis=-1)
    rotations = np.tile(np.eye(3), (T, 2, 1, 1))
    oriented = np.ones((T, 2))
    oriented[::2] = 0.7  # frames with part of the cost
    reachable_feet((c,), positions, rotations, oriented)
    assert np.isfinite(rotations).all()
    shin = np.einsum("tji,tj->ti", rotations[:, 1], positions[:, 0])
    roll = np.arctan2(-shin[:, 1], shin[:, 2])
    assert np.abs(roll).max() <= 0.3 - ANKLE_CLEAR_SHARE * 0.6 + 1e-9, np.abs(roll).max()


def _leg() -> AnkleChain:
    """Hip 0, knee 1, ankle 2, toe 3: an ankle pitch (y) then a roll (x) of ±15° under a
    vertical shin, the toe 12 cm ahead of the ankle and 5 cm below the roll's axis."""
    roll = math.radians(15.0)
    return AnkleChain(
        ankle=2, knee=1, foot=(2, 3), axes=np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
        low=np.array([-0.6, -roll]), high=np.array([0.6, roll]), shin=np.array([0.0, 0.0, 1.0]),
        rest_rotation=np.eye(3), toe=np.array([0.12, 0.0, -0.05]), hip=0,
    )  # fmt: skip


def test_a_swinging_toe_turned_out_of_the_knees_plane_is_kept_within_the_rolls_reach() -> None:
    """A bent leg (knee 40° ahead of the hip-ankle line) whose toe target turns out of the
    knee's plane by -40° to 40° (about the shin): off the floor, the toe's turn stays within
    what the ±15° roll gives the toe (the rest foot rolled to a stop: 6.2°), grows
    monotonically with the target's, keeps it within 2 % up to 1°, and the toe keeps its
    distance from the ankle and its height along the shin; a planted toe is left alone."""
    c = _leg()
    out = np.radians(np.linspace(-40.0, 40.0, 161))
    T = out.size
    bend = math.radians(40.0)
    positions = np.zeros((T, 4, 3))
    positions[:, 1] = [0.0, 0.0, 0.4]  # knee, the shin vertical
    positions[:, 0] = [-0.4 * math.sin(bend), 0.0, 0.4 + 0.4 * math.cos(bend)]  # hip behind
    toe = np.array([0.12, 0.0, -0.05])
    cos, sin = np.cos(out), np.sin(out)
    positions[:, 3] = np.stack([0.12 * cos, 0.12 * sin, np.full(T, -0.05)], axis=-1)
    before = positions.copy()
    rotations = np.tile(np.eye(3), (T, 4, 1, 1))
    oriented = np.zeros((T, 4))
    oriented[-1, 2] = 1.0  # the last frame planted
    wants = np.array([False, False, True, False])
    swinging_feet((c,), positions, np.tile(np.eye(3), (4, 1, 1)), rotations, oriented, wants)
    d = positions[:, 3] - positions[:, 2]
    turned = np.arctan2(d[:, 1], d[:, 0])[:-1]
    stop = math.atan2(0.05 * math.sin(math.radians(15.0)), 0.12)  # rolled to a stop
    assert math.degrees(stop) == pytest.approx(6.15, abs=0.01)
    assert np.abs(turned).max() <= stop, np.degrees(np.abs(turned).max())
    assert np.all(np.diff(turned) > 0)
    small = np.abs(out[:-1]) <= math.radians(1.0)
    assert np.allclose(turned[small], out[:-1][small], rtol=0.02)
    assert np.allclose(np.linalg.norm(d, axis=-1), np.linalg.norm(toe), atol=1e-12)
    assert np.allclose(d[:, 2], -0.05, atol=1e-12)
    assert np.array_equal(positions[-1], before[-1])
    assert np.array_equal(positions[:, :3], before[:, :3])
