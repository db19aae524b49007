"""scripts/limb_causes.py: the frames that carry a limb's angle."""

from __future__ import annotations

import numpy as np
import pytest

from limb_causes import WINDOW, worst_window  # scripts/, on the tests' path


def test_the_worst_window_is_the_run_of_frames_with_the_largest_mean_angle() -> None:
    a = np.full(400, 2.0)
    a[10] = 90.0  # one frame far off: its window's mean is only 3.8
    a[200 : 200 + WINDOW] = 30.0
    start, mean = worst_window(a)
    assert start == 200 and mean == pytest.approx(30.0)
    a[300 : 300 + WINDOW // 2] = 50.0  # higher, but for half a window only: 26 there
    assert worst_window(a) == (200, pytest.approx(30.0))


def test_a_clip_shorter_than_the_window_is_one_window() -> None:
    assert worst_window(np.array([1.0, 3.0])) == (0, pytest.approx(2.0))
