"""Issue 24 item 4: a streamed clip runs the whole clip's sole passes and chatter repair
(:func:`treeik.retarget.passes.refine`) on each chunk's window, and is judged as well as
the same clip retargeted whole; a stopped run resumes to the uninterrupted one's bits."""

from __future__ import annotations

import numpy as np
import pytest

from treeik.retarget import load_robot, retarget
from treeik.retarget.motion import load_motion
from treeik.retarget.samples import sample_clip
from treeik.retarget.sole_windows import JOIN_TOL, velocities
from treeik.retarget.stream import STREAM_METRICS, retarget_stream

HOP = sample_clip("cmu_131_03_hop.bvh")  # 1,102 frames at 120 Hz: hops, landings, stops

#: figure → the most a streamed clip's may differ from the whole clip's (module docstring of
#: treeik.retarget.stream, step 5: a chunk's passes see MARGIN_S either side, not the whole
#: clip; measured on the hop clip in 2 s chunks, 2026-12-24: the bundled humanoid's and
#: gymnasium's qpos within 1.1e-13, every figure equal to 1e-9; a Unitree G1's qpos within
#: 7.1e-4 rad, non-skating 96.75 -> 96.67 %: a chunk's first frame judged against the next).
TOLERANCE = {
    "nonpenetration_share": 0.002,
    "nonfloating_share": 0.002,
    "nonskating_share": 0.002,
    "feasibility_share": 0.002,
    "pinned_share": 0.002,
    "self_penetration_frames": 0,
    "chatter_frames": 2,
    "limit_violations": 0,
    "limb_angle_mean_deg": 0.05,
    "keypoint_rms_m": 2e-4,
}


@pytest.fixture(scope="module")
def hop_both(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    robot = load_robot("humanoid")
    whole = retarget(load_motion(HOP), robot)
    out = tmp_path_factory.mktemp("passes") / "out"
    streamed = retarget_stream(HOP, robot, out, chunk_s=2.0)  # 5 chunks, 4 seams
    return whole, streamed, np.load(out / "motion.npz")["qpos"]


def test_a_streamed_clip_with_sole_passes_is_judged_as_the_whole_clip(hop_both) -> None:
    whole, streamed, qpos = hop_both
    assert streamed["streamed"]["sole_passes"] == 2 and streamed["streamed"]["chunks"] == 5
    N, c = streamed["streamed"]["chunk_frames"], whole.contacts
    across = sum(int((c[s - 1] & c[s]).sum()) for s in range(N, c.shape[0], N))
    assert across >= 3, across  # feet down on both sides of a seam
    for key, tol in TOLERANCE.items():
        assert abs(streamed[key] - whole.metrics[key]) <= tol, (key, streamed[key],
                                                                  whole.metrics[key])  # fmt: skip
    # Solved once, the streamed clip dipped into the floor (98.6 %) where the passes lift it.
    assert streamed["nonpenetration_share"] >= 0.995
    # Every frame within a tenth of the passes' own join tolerance of the whole clip's.
    d = velocities(whole.model, qpos, whole.qpos, 1.0)
    assert np.abs(d).max() <= 0.1 * JOIN_TOL, np.abs(d).max()


def test_a_stopped_stream_with_sole_passes_resumes_to_the_same_bits(hop_both, tmp_path) -> None:
    _, streamed, qpos = hop_both
    out = tmp_path / "out"
    robot = load_robot("humanoid")
    assert retarget_stream(HOP, robot, out, chunk_s=2.0, stop_after=2) is None
    m = retarget_stream(HOP, robot, out, chunk_s=2.0)
    assert m["streamed"]["resumed_at_chunk"] == 2 and m["streamed"]["sole_passes"] == 2
    again = np.load(out / "motion.npz")["qpos"]
    assert np.abs(again - qpos).max() <= 1e-9
    for k in STREAM_METRICS:
        assert m[k] == pytest.approx(streamed[k], rel=1e-9, abs=1e-9), k
