"""A streamed clip's metrics.json has every key of the whole clip's (issue 24 items 3-4), the
geometry figures (:mod:`treeik.retarget.quality`, the pinned and forced ones with them) from
the one implementation run on each chunk and combined by frames, the chatter counted across the
seams: equal to the unchunked retarget's but for one foot-frame of skating a seam."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from treeik.retarget import load_robot, retarget
from treeik.retarget.bvh import read_bvh
from treeik.retarget.quality import chatter_flags
from treeik.retarget.samples import sample_clip
from treeik.retarget.stream import LEFT_OUT, retarget_stream
from treeik.retarget.stream_chunk import TAIL, seam_chatter

REAL_CMU = sample_clip()  # 120 frames of CMU 12_01, with a leading calibration frame
#: Timings: not figures of the motion.
TIMES = {"solve_s", "solve_cpu_s", "startup_s", "track_s", "frames_per_s", "track_frames_per_s",
         "frames_per_cpu_s", "quality_s", "first_frame"}  # fmt: skip


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    robot = load_robot("humanoid")
    whole = retarget(read_bvh(REAL_CMU), robot, sole_passes=0).metrics  # a stream solves once
    out = tmp_path_factory.mktemp("streamq") / "out"
    streamed = retarget_stream(REAL_CMU, robot, out, chunk_s=0.25)  # 4 chunks of ~30 frames
    return whole, streamed


def test_a_streamed_clip_has_every_key_of_the_whole_clip_but_the_stance_slides(both):
    whole, streamed = both
    assert streamed["streamed"]["chunks"] == 4
    assert set(whole) - set(streamed) == set(LEFT_OUT)
    assert set(LEFT_OUT) == {"stance_slide_p95_m", "stance_slide_max_m", "stance_drift_max_m"}
    assert set(streamed) - set(whole) == {"streamed"}
    assert "quality figures" not in streamed["streamed"]["left_out"]


def _close(a: object, b: object, key: str) -> None:
    if isinstance(b, dict):
        assert a.keys() == b.keys(), key  # type: ignore[union-attr]
        for n in b:
            _close(a[n], b[n], f"{key}.{n}")  # type: ignore[index]
    elif isinstance(b, float) and math.isnan(b):
        assert isinstance(a, float) and math.isnan(a), key
    elif isinstance(b, int | float) and not isinstance(b, bool):
        # qpos agrees to ~1e-12 (test_stream.py): the figures to the rounding of their sums
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), key
    else:
        assert a == b, key


def test_the_geometry_figures_of_a_streamed_clip_are_the_whole_clips(both):
    whole, streamed = both
    for key in sorted(set(whole) - set(LEFT_OUT) - TIMES - {"nonskating_share"}):
        _close(streamed[key], whole[key], key)
    for key in ("pinned_share", "forced_share", "chatter_frames", "limb_angle_p95_deg"):
        assert key in streamed, key
    # Skating reads a foot's motion from the frame before; a chunk's first frame has none in
    # the chunk and is read against the frame after, as the clip's first frame is: at most one
    # foot-frame per foot (2) and seam (3) of the near-floor foot-frames judged differently.
    seams, feet = streamed["streamed"]["chunks"] - 1, 2
    bound = feet * seams / whole["foot_near_floor_frames"]
    assert abs(streamed["nonskating_share"] - whole["nonskating_share"]) <= bound + 1e-12


def test_chatter_counted_across_chunk_seams_is_the_whole_clips():
    """Reversals straddling the seams: the chunks' counts sum to the whole clip's, per hinge."""
    robot = load_robot("humanoid")
    rng = np.random.default_rng(7)
    T, fps = 200, 120.0
    q = np.tile(robot.home_q(), (T, 1))
    hs = [j for j in robot.joints if j.type == "hinge"][:4]
    for i, j in enumerate(hs):  # +-0.1 rad steps flipping sign: 12 rad/s both ways
        flips = rng.random(T) < 0.15 * (i + 1) / len(hs)
        q[:, j.qpos_adr] += np.cumsum(np.where(flips, 0.1, 0.0) * (-1.0) ** np.arange(T))
    cols = [j.qpos_adr for j in robot.joints if j.type == "hinge"]
    flags = chatter_flags(q[:, cols], fps)
    assert flags.any(axis=1).sum() > 20  # reversals to count
    for cuts in ([0, 50, 58, 120, 200], [0, 8, 16, 24, 200], [0, 200]):
        total, each = 0, np.zeros(len(cols), dtype=int)
        for a, b in itertools.pairwise(cuts):
            tail = q[max(0, a - TAIL) : a] if a else None
            got = seam_chatter(robot, q[a:b], tail, fps, last=b == T)
            total += got["frames"]
            each += np.array(list(got["each"].values()))
        assert total == int(flags.any(axis=1).sum()), cuts
        assert each.tolist() == flags.sum(axis=0).tolist(), cuts
