"""A foot's hold (:func:`treeik.retarget.feet.sole_slide`) across a short break between the
contacts of its keypoints (heel down, then toe down a frame later)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_retarget_quality_targets import _foot_model
from treeik.retarget.feet import BRIDGE_S, SLIDE_GIVE_BACK, SLIDE_MAX_M, sole_slide
from treeik.trajectories import smoothstep


@pytest.mark.parametrize("gap", [1, 2, 3])
def test_a_break_of_a_few_frames_between_heel_and_toe_contacts_keeps_the_hold(
    tmp_path: Path, gap: int
) -> None:
    """The heel keypoint is down in frames 10-29, the toe's from 30 + gap on, the sole 2 mm
    above the floor throughout, sliding 0.1 m/s: one hold from frame 8 (BAND_HOLD_S before the
    touchdown) across the break, the shift growing by the distance slid, frame after frame.
    Before, the second contact's hold began again from 0: its targets jumped back by the
    3 cm slid (the hop clip: the bundled humanoid's sole at 0.7 m/s in such a break)."""
    assert gap <= round(BRIDGE_S * 120.0)
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps, v = 80, 120.0, 0.1
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = v * t / fps
    q[:, 2] = 0.1 + 0.002 + 0.002  # the toe ball's bottom 2 mm above the floor
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[10:30, 0] = True
    contacts[30 + gap : 60, 1] = True
    out = sole_slide(model, q, fps, ["ankle", "toe"], np.array([True, True]), contacts)
    assert np.array_equal(out[:, 0], out[:, 1])  # one rigid foot: one shift
    x = out[:, 0, 0]
    give = SLIDE_GIVE_BACK / fps  # given back a frame
    held = np.minimum((v / fps - give) * np.arange(1, 62 - 8 + 1), SLIDE_MAX_M - give)
    assert x[8:62] == pytest.approx(-held, abs=1e-9)  # held through the break
    assert np.abs(np.diff(x[8:62])).max() <= v / fps + 1e-9  # no frame jumps in it


def test_a_break_with_the_sole_above_the_band_is_not_bridged(tmp_path: Path) -> None:
    """The same contacts, the sole 3 cm up in the break's frame (a step): two holds, the
    second one carrying on from the first's fade-out."""
    model = _foot_model(tmp_path, visual_below=0.0)
    T, fps, v = 80, 120.0, 0.1
    t = np.arange(T)
    q = np.tile(model.qpos0, (T, 1))
    q[:, 0] = v * t / fps
    q[:, 2] = 0.1 + 0.004
    q[30, 2] += 0.03
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[10:30, 0] = True
    contacts[31:60, 1] = True
    x = sole_slide(model, q, fps, ["ankle", "toe"], np.array([True, True]), contacts)[:, 0, 0]
    give = SLIDE_GIVE_BACK / fps  # given back a frame
    assert x[29] == pytest.approx(-(v / fps - give) * 22, abs=1e-9)  # the first hold, from 8
    fade = 1.0 - smoothstep(1 / (2 * round(0.05 * fps) + 1))  # feet.SLIDE_FADE, LIFT_SMOOTH_S
    assert x[30] == pytest.approx(x[29] * fade, abs=1e-12)  # not held: fading out
    # the second carries on from there (before: from 0, its targets jumping back in a frame)
    assert x[31] == pytest.approx(x[30] - (v / fps - give), abs=1e-9)
