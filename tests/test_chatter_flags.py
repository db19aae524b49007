"""The chatter figure's frames (:func:`treeik.retarget.quality.chatter_flags`): a hinge reversing
faster than CHATTER_SPEED both ways within CHATTER_FRAMES frames, and nothing else."""

from __future__ import annotations

import numpy as np

from treeik.retarget.quality import CHATTER_FRAMES, CHATTER_SPEED, chatter_flags

FPS = 120.0


def _angles(speeds: list[float]) -> np.ndarray:
    """``(T, 1)`` angles [rad] moving at ``speeds`` [rad]/[s], one per frame step."""
    return np.concatenate([[0.0], np.cumsum(speeds) / FPS])[:, None]


def test_a_reversal_within_three_frames_flags_the_frames_between() -> None:
    # +6 rad/s for steps 0-4, -6 rad/s for steps 5-9: the pairs of steps up to 3 apart that
    # straddle the turn cover frames 3..7 (step s ends at frame s + 1).
    flags = chatter_flags(_angles([6.0] * 5 + [-6.0] * 5), FPS)
    assert flags.shape == (11, 1)
    assert np.flatnonzero(flags[:, 0]).tolist() == [3, 4, 5, 6, 7]


def test_slow_or_spread_reversals_are_not_chatter() -> None:
    below = 0.9 * CHATTER_SPEED
    assert not chatter_flags(_angles([below] * 5 + [-below] * 5), FPS).any()
    # fast both ways, but CHATTER_FRAMES + 1 steps apart (a pause of 3 frames between)
    pause = [0.0] * CHATTER_FRAMES
    assert not chatter_flags(_angles([6.0] * 5 + pause + [-6.0] * 5), FPS).any()
    # one step less apart: chatter
    assert chatter_flags(_angles([6.0] * 5 + pause[1:] + [-6.0] * 5), FPS).any()


def test_each_hinge_is_judged_on_its_own() -> None:
    a = _angles([6.0] * 5 + [-6.0] * 5)
    b = _angles([6.0] * 10)  # fast, one way
    flags = chatter_flags(np.hstack([a, b]), FPS)
    assert flags[:, 0].sum() == 5 and not flags[:, 1].any()
