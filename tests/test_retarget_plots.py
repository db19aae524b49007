"""The retargeting plots tell their lines apart: every keypoint its own colour and dash, the
DoFs nearest their speed limits named in the legend (on the shipped CMU walk)."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.retarget import load_motion, retarget
from treeik.retarget.metrics import joint_speeds
from treeik.retarget.output import (
    NAMED_DOFS,
    dof_names,
    joint_speeds_figure,
    keypoint_errors_figure,
    pyplot,
)
from treeik.retarget.pipeline import RetargetResult
from treeik.retarget.samples import sample_clip


@pytest.fixture(scope="module")
def walk() -> RetargetResult:
    return retarget(load_motion(sample_clip()), "humanoid")


def test_keypoint_errors_plot_styles_every_keypoint_apart(walk: RetargetResult) -> None:
    fig = keypoint_errors_figure(walk)
    try:
        (ax,) = fig.axes
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert len(lines) == 13  # the CMU map's keypoints (was: 10 colours for 13 lines)
        styles = {(ln.get_color(), ln.get_linestyle()) for ln in lines}
        assert len(styles) == len(lines)
        legend = [t.get_text() for t in ax.get_legend().get_texts()]
        assert legend == [ln.get_label() for ln in lines]
    finally:
        pyplot().close(fig)


def test_joint_speeds_plot_names_the_dofs_nearest_their_limits(walk: RetargetResult) -> None:
    ratio = np.abs(joint_speeds(walk.model, walk.qpos, walk.fps)) / walk.speed_limits[None]
    peak = ratio.max(axis=0)
    names = dof_names(walk)
    assert len(names) == walk.model.nv
    fig = joint_speeds_figure(walk)
    try:
        (ax,) = fig.axes
        legend = [t.get_text() for t in ax.get_legend().get_texts()]
        nearest = np.argsort(-peak, kind="stable")[:NAMED_DOFS]
        for d in nearest:  # e.g. "right_ankle_roll (peak 1.00)", the one at its limit
            assert f"{names[d]} (peak {peak[d]:.2f})" in legend
        assert f"{walk.model.nv - NAMED_DOFS} other DoFs" in legend and "limit" in legend
        named = [ln for ln in ax.get_lines() if "(peak" in ln.get_label()]
        assert len({(ln.get_color(), ln.get_linestyle()) for ln in named}) == NAMED_DOFS
    finally:
        pyplot().close(fig)
