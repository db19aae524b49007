"""The reach of an ankle's hinges (:func:`~treeik.retarget.targets.reachable_feet`), on one
foot frame whose shin leans sideways over a level foot target (issue 23 item 3)."""

from __future__ import annotations

import numpy as np

from treeik.retarget.align import AnkleChain
from treeik.retarget.targets import ANKLE_CLEAR_SHARE, reachable_feet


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
