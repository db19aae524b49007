"""A clip's progress bar (``retarget(..., progress=True)``) counts every frame solved (the
first frame's static solve, each row the tracker follows, the sole passes' re-solves) and ends
at 100 %, though its total starts as an upper bound (``T x (1 + sole_passes)``)."""

from __future__ import annotations

import io
from typing import Any

import pytest

from treeik.progress import tqdm
from treeik.retarget import load_motion, pipeline, retarget
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip
from treeik.solvers.qp import QPSolver


@pytest.mark.parametrize("clip", ["walk", "sample"])
def test_the_bar_counts_the_frames_solved_and_ends_full(monkeypatch, clip: str) -> None:
    """Before: ``follow`` counted 64 rows at a time (a window's tail and short windows never),
    the first frame not at all, and the total stayed ``T x (1 + passes)``: the bar ended at
    60-80 % (n a multiple of 64)."""
    bars: list[tqdm] = []
    solved = {"rows": 0, "first": 0}

    def bar(total: int | None, **kw: Any) -> tqdm:  # the real bar, drawn into a buffer
        kw.pop("enabled")
        bars.append(tqdm(total=total, file=io.StringIO(), disable=False, **kw))
        return bars[-1]

    follow, first = QPSolver.follow, pipeline.first_frame

    def counted_follow(self: QPSolver, track: Any, *args: Any, **kw: Any) -> Any:
        solved["rows"] += len(track)
        return follow(self, track, *args, **kw)

    def counted_first(*args: Any, **kwargs: Any) -> Any:
        solved["first"] += 1
        return first(*args, **kwargs)

    monkeypatch.setattr(pipeline, "progress_bar", bar)
    monkeypatch.setattr(QPSolver, "follow", counted_follow)
    monkeypatch.setattr(pipeline, "first_frame", counted_first)
    if clip == "walk":
        motion = make_clip("walk", "cmu", fps=120, duration=2.0).motion
    else:
        motion = load_motion(sample_clip())
    res = retarget(motion, "humanoid", progress=True)
    (b,) = bars
    T = res.metrics["frames"]
    assert solved["rows"] > T  # the passes re-solved frames: the bar's total was a bound
    assert b.n == solved["rows"] + solved["first"]
    assert b.total == b.n  # 100 %
