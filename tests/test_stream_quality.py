"""A streamed clip's metrics.json has every key of the whole clip's (issue 24 items 3-4), the
geometry figures (:mod:`treeik.retarget.quality`, the pinned and forced ones with them) from
the one implementation run on each chunk and combined by frames, the chatter counted across the
seams, the stance slides and drift with the stances open at a seam carried into the next chunk:
equal to the unchunked retarget's but for one foot-frame of skating a seam."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from treeik.retarget import load_robot, retarget
from treeik.retarget.bvh import read_bvh
from treeik.retarget.metrics import slide_figures, stance_slides
from treeik.retarget.quality import chatter_flags
from treeik.retarget.samples import sample_clip
from treeik.retarget.stream import LEFT_OUT, retarget_stream
from treeik.retarget.stream_chunk import TAIL, seam_chatter

REAL_CMU = sample_clip()  # 120 frames of CMU 12_01, with a leading calibration frame
#: Timings: not figures of the motion.
TIMES = {"solve_s", "solve_cpu_s", "startup_s", "track_s", "frames_per_s", "track_frames_per_s",
         "frames_per_cpu_s", "quality_s", "first_frame"}  # fmt: skip


SLIDES = ("stance_slide_p95_m", "stance_slide_max_m", "stance_drift_max_m")


@pytest.fixture(scope="module")
def unchunked() -> object:
    return retarget(read_bvh(REAL_CMU), load_robot("humanoid"), sole_passes=0)  # solved once


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory, unchunked) -> tuple[dict, dict]:
    out = tmp_path_factory.mktemp("streamq") / "out"
    # 4 chunks of ~30 frames
    streamed = retarget_stream(REAL_CMU, load_robot("humanoid"), out, chunk_s=0.25, sole_passes=0)
    return unchunked.metrics, streamed


def test_a_streamed_clip_has_every_key_of_the_whole_clip(both):
    whole, streamed = both
    assert streamed["streamed"]["chunks"] == 4
    assert set(whole) - set(streamed) == set()
    assert LEFT_OUT == () and streamed["streamed"]["left_out"] == []
    assert set(streamed) - set(whole) == {"streamed"}


def test_stance_slides_and_drift_across_chunk_seams_are_the_whole_clips(both, unchunked):
    """Same targets, same contacts (test_stream.py): the same slides and drift, contacts
    running across the seams included, to the rounding of ``qpos`` (~1e-12)."""
    whole, streamed = both
    N, c = streamed["streamed"]["chunk_frames"], unchunked.contacts
    across = sum(int((c[s - 1] & c[s]).sum()) for s in range(N, c.shape[0], N))
    assert across >= 3, across  # contacts in stance on both sides of a seam
    assert whole["stance_slide_max_m"] > 1e-4 and whole["stance_drift_max_m"] > 1e-3
    for key in SLIDES:
        assert streamed[key] == pytest.approx(whole[key], rel=1e-9, abs=1e-11), key


def _stances(T: int, K: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random contact points ``(T, K, 3)`` [m], stances of 1-60 frames, contact keypoints."""
    rng = np.random.default_rng(seed)
    points = np.cumsum(rng.normal(0.0, 1e-3, (T, K, 3)), axis=0)
    flags = np.zeros((T, K), dtype=bool)
    for k in range(K):
        t = int(rng.integers(0, 5))
        while t < T:
            n = int(rng.integers(1, 61))
            flags[t : t + n, k] = True
            t += n + int(rng.integers(1, 30))
    return points, flags, np.arange(K) != 1  # keypoint 1 is no contact point


def test_stance_slides_in_pieces_carried_over_are_the_whole_clips():
    """Pieces of 8-300 frames, stances spanning several pieces: the same slides (the same
    subtractions, bit for bit) and drift; the state carried is two points a keypoint whatever
    the length; without it the seams' slides are lost and the drift is read from the seams."""
    K = 5
    for seed, T in ((1, 3000), (2, 1200)):
        points, flags, is_contact = _stances(T, K, seed)
        whole, drift, _ = stance_slides(points, flags, is_contact)
        rng = np.random.default_rng(seed)
        cuts = np.unique(np.r_[0, np.cumsum(rng.integers(8, 300, T // 8)), T])
        cuts = cuts[cuts <= T]
        parts, drifts, alone, carried = [], [], [], None
        for a, b in itertools.pairwise(cuts.tolist()):
            got, d, carried = stance_slides(points[a:b], flags[a:b], is_contact, carried)
            assert carried.start.shape == carried.last.shape == (K, 2)  # O(feet), not O(frames)
            parts.append(got)
            drifts.append(d)
            alone.append(stance_slides(points[a:b], flags[a:b], is_contact)[0])
        joined = np.concatenate(parts)
        assert np.array_equal(np.sort(joined), np.sort(whole))
        assert max(drifts) == drift
        assert slide_figures(joined, max(drifts)) == slide_figures(whole, drift)
        seams = sum(int((flags[s - 1] & flags[s])[is_contact].sum()) for s in cuts[1:-1])
        assert seams > 10 and np.concatenate(alone).size == whole.size - seams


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
    for key in sorted(set(whole) - TIMES - {"nonskating_share"}):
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
