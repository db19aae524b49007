"""A streamed retarget's plan in blocks (issue 24 item 4): its contact steps read a block of
frames at a time from the work folder, and give the plan of one block to the bit; the block
entry points of :mod:`treeik.retarget.contacts` are the whole-trajectory steps."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import treeik.retarget.stream as stream
import treeik.retarget.stream_plan as stream_plan
from treeik.retarget.bvh import read_bvh, write_bvh
from treeik.retarget.contacts import (
    ContactSettings,
    clean_runs,
    detect,
    hysteresis_blocks,
    quiet_windows,
    runs_of,
)
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip

HOP = sample_clip("cmu_131_03_hop.bvh")  # 1,102 frames: hops, both feet up at times


def _plan(clip: Path, out: Path, block: int, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """The plan of a streamed retarget of ``clip`` (stopped before its first chunk) with the
    plan's blocks of ``block`` frames, read back whole."""
    got: dict[str, Any] = {}

    def keep(*args: Any, **kwargs: Any) -> Any:
        got["plan"] = plan = stream_plan.plan_clip(*args, **kwargs)
        return plan

    monkeypatch.setattr(stream_plan, "PLAN_BLOCK_FRAMES", block)
    monkeypatch.setattr(stream, "plan_clip", keep)
    assert stream.retarget_stream(clip, "humanoid", out, chunk_s=2.0, stop_after=0) is None
    p = got["plan"]
    return {"skip": p.skip, "T": p.T, "shift": p.shift, "flags": p.flags[0 : p.T],
            "planted": p.planted[0 : p.T], "lengths": p.lengths, "ever": p.ever,
            "stance": p.stance_frames, "phases": p.contact_phases}  # fmt: skip


@pytest.mark.parametrize("which", ["walk", "hop"])
def test_the_plan_in_small_blocks_is_the_plan_in_one(which, tmp_path, monkeypatch) -> None:
    """A 20 s walk (2,401 frames) and the hop clip in blocks of 64 frames (contacts of 40-200
    frames across their ends, the hysteresis carried over) and in one: every array the same
    bits; the contacts are :func:`detect`'s on the whole clip's columns."""
    if which == "walk":
        clip = tmp_path / "walk.bvh"
        write_bvh(make_clip("walk", "cmu", fps=120, duration=20.0).motion, clip, unit="cmu")
    else:
        clip = HOP
    one = _plan(clip, tmp_path / "one", 10**9, monkeypatch)
    small = _plan(clip, tmp_path / "small", 64, monkeypatch)
    for k, v in one.items():
        if isinstance(v, np.ndarray):
            assert v.dtype == small[k].dtype and v.tobytes() == small[k].tobytes(), k
        else:
            assert v == small[k], k
    flags = one["flags"]
    runs = [r for c in range(flags.shape[1]) for r in runs_of(flags[:, c])]
    assert one["stance"] == flags.sum() > 0.3 * one["T"] and one["phases"] == len(runs) > 10
    assert any(a // 64 != (b - 1) // 64 for a, b in runs)  # contacts across blocks' ends
    # The flags are detect's on the whole clip: its scaled contact columns, shifted.
    from treeik.retarget.align import align
    from treeik.retarget.mapping import robot_with_points
    from treeik.retarget.pipeline import load_robot, resolve_map
    from treeik.retarget.targets import rest_q

    motion = read_bvh(clip)
    robot = load_robot("humanoid")
    m = resolve_map(None, robot, list(motion.joint_names), str(clip))
    robot = robot_with_points(robot, m, floating=True)
    ci = np.flatnonzero([k.contact for k in m.keypoints])
    al = align(motion, m, robot, rest_q(robot, m))
    pos = al.positions[one["skip"] :, ci]
    pos[..., 2] += one["shift"]
    heights = stream.planted_heights(
        robot, [stream.point_frames(m)[i] for i in ci], al.rest_points[ci, 2], rest_q(robot, m)
    )
    s = ContactSettings()
    assert np.array_equal(detect(pos, heights, 120.0, s, al.root_scale), flags[:, ci])


@pytest.mark.parametrize("block", [1, 7, 64, 5000])
def test_the_hysteresis_in_blocks_is_the_whole_trajectorys(block: int) -> None:
    """Random slow walks of a point dipping to the ground and out (contacts held across block
    ends, some ended by their drift): blocks of 1 to 5,000 frames, then :func:`clean_runs`
    on the whole, give :func:`detect`'s flags."""
    rng = np.random.default_rng(block)
    T, fps = 3000, 120.0
    s = ContactSettings()
    for _ in range(3):
        p = rng.normal(scale=0.001, size=(T, 3)).cumsum(axis=0)
        p[:, 2] = 0.09 + 0.06 * np.sin(np.arange(T) / rng.uniform(8, 40))
        whole = detect(p[:, None], np.array([0.05]), fps, s, 0.8)[:, 0]
        on = np.zeros(T, dtype=bool)
        for lo, f in hysteresis_blocks(lambda a, b, p=p: p[a:b], T, 0.05, fps, s, 0.8, block):
            on[lo : lo + f.size] = f
        clean_runs(on, s)
        assert np.array_equal(on, whole)
        assert 0.1 * T < whole.sum() < 0.9 * T and len(runs_of(whole)) > 10


def test_quiet_windows_tile_the_clip_cut_where_no_flag_reaches() -> None:
    rng = np.random.default_rng(0)
    T, size, reach = 5000, 100, 12
    flags = np.zeros(T, dtype=bool)
    for a in rng.integers(0, T, 40):
        flags[a : a + rng.integers(5, 300)] = True  # some contacts longer than a window
    reads: list[int] = []

    def read(a: int, b: int) -> np.ndarray:
        reads.append(b - a)
        return flags[a:b]

    windows = list(quiet_windows(read, T, size, reach))
    assert windows[0][0] == 0 and windows[-1][1] == T
    assert all(b == a2 for (_, b), (a2, _) in itertools.pairwise(windows))
    assert all(b - a >= size for a, b in windows[:-1]) and len(windows) > 5
    for _, t in windows[:-1]:
        assert not flags[max(0, t - reach) : t + reach].any()
        # the first quiet frame size frames on: none between
        lo = next(a for a, b in windows if b == t)
        assert all(flags[max(0, u - reach) : u + reach].any() for u in range(lo + size, t))
    assert max(reads) <= size + 2 * reach


def test_the_plans_memory_does_not_grow_with_the_clip(tmp_path, monkeypatch) -> None:
    """The plan's traced peak (``tracemalloc``: NumPy's buffers) on a 20 s and a 120 s walk,
    in 2 s chunks and plan blocks of 1,024 frames: the same within 0.5 MB. Measured
    2026-12-25: 3.03 and 3.02 MB; main at 18c06c5, whose plan held the contact and leg
    columns of every frame (~0.55 kB), 3.53 and 9.78 MB."""
    import tracemalloc

    peaks = []

    def traced(*args: Any, **kwargs: Any) -> Any:
        tracemalloc.start()
        try:
            return stream_plan.plan_clip(*args, **kwargs)
        finally:
            peaks.append(tracemalloc.get_traced_memory()[1] / 1e6)
            tracemalloc.stop()

    monkeypatch.setattr(stream_plan, "PLAN_BLOCK_FRAMES", 1024)
    monkeypatch.setattr(stream, "plan_clip", traced)
    for seconds in (20, 120):
        clip = tmp_path / f"walk{seconds}.bvh"
        write_bvh(make_clip("walk", "cmu", fps=120, duration=seconds).motion, clip, unit="cmu")
        stream.retarget_stream(clip, "humanoid", tmp_path / f"o{seconds}", chunk_s=2.0,
                               stop_after=0)  # fmt: skip
    assert abs(peaks[1] - peaks[0]) < 0.5 and peaks[0] > 1.0, peaks
