"""Issue 24 item 4: a streamed clip runs the whole clip's sole passes and chatter repair
(:func:`treeik.retarget.passes.refine`) on each chunk's window, and is judged as well as
the same clip retargeted whole; a stopped run resumes to the uninterrupted one's bits."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from test_automap import generate
from treeik.model import load_model
from treeik.retarget import load_robot, pipeline, retarget, sole_windows, stream
from treeik.retarget.align import point_frames
from treeik.retarget.automap import automatic_map
from treeik.retarget.feet import settle_counts, settled_by, soles_settled
from treeik.retarget.floor import floor_heights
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
    # settled after three passes, as the whole clip is (scripts/pass_costs.py humanoid, since
    # the planted turn per stretch of a contact; two before it): the two passes that always run
    # in one sweep of the chunks, the third in a second
    assert streamed["streamed"]["sole_passes"] == 3 and streamed["streamed"]["chunks"] == 5
    assert streamed["streamed"]["sweeps"] == 2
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
    assert m["streamed"]["resumed_at_chunk"] == 2 and m["streamed"]["sole_passes"] == 3
    again = np.load(out / "motion.npz")["qpos"]
    assert np.abs(again - qpos).max() <= 1e-9
    for k in STREAM_METRICS:
        assert m[k] == pytest.approx(streamed[k], rel=1e-9, abs=1e-9), k


#: The settings `unsettled`'s trait holds with: the limb-direction costs off (on by default
#: since limbs6: with them generated humanoid 0 settles after two passes).
NO_DIRECTIONS = {"limb_direction_costs": (0.0, 0.0)}


@pytest.fixture(scope="module")
def unsettled(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """Generated humanoid 0 (automatic map) on the hop clip: its soles are not settled after
    two passes, so the whole clip runs a third (counted: each pass re-solves once; without the
    limb-direction costs: with them it settles after two)."""
    folder = tmp_path_factory.mktemp("unsettled")
    path = folder / "gen0.xml"
    path.write_text(generate(0, free=True).xml)
    robot = load_model(path)
    m = automatic_map(robot, "cmu")
    passes: list[int] = []
    resolve = sole_windows.resolve
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sole_windows, "resolve", lambda *a, **k: passes.append(1) or resolve(*a, **k))
        whole = retarget(load_motion(HOP), robot, m, **NO_DIRECTIONS)
    out = folder / "out"
    work = Counted()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(stream, "new_solver", work.solver)
        mp.setattr(sole_windows, "resolve", work.resolve)
        streamed = retarget_stream(HOP, robot, out, m, chunk_s=2.0, **NO_DIRECTIONS)
    work.streamed = streamed
    return robot, m, whole, len(passes), streamed, np.load(out / "motion.npz")["qpos"], work


class Counted:
    """A stream's work: the frames its solver tracked, those of them inside the sole passes'
    re-solves, and the re-solves (each chunk's pass is one)."""

    def __init__(self) -> None:
        self.followed = self.in_passes = self.resolves = 0
        self.streamed: dict = {}

    def solver(self, *args, **kwargs):
        solver = pipeline.new_solver(*args, **kwargs)
        follow = solver.follow

        def counted(track, *a, **k):
            q = follow(track, *a, **k)
            self.followed += q.shape[0]
            return q

        solver.follow = counted
        return solver

    def resolve(self, robot, old, windows, follow, *args):
        def counted(a: int, b: int, q: np.ndarray) -> np.ndarray:
            self.in_passes += b - a
            return follow(a, b, q)

        self.resolves += 1
        return RESOLVE(robot, old, windows, counted, *args)


RESOLVE = sole_windows.resolve


def test_a_stream_runs_the_passes_the_whole_clip_runs_where_its_soles_are_not_settled(
    unsettled,
) -> None:
    """The verdict on a third pass is the whole clip's (every chunk's counts summed), not each
    chunk's: the stream runs 3 passes, as the whole clip does, and its every frame and figure
    is the whole clip's (measured 2.1e-13 rad, 24 Dec; capped at two passes, as before: off by
    0.19 rad, non-skating 94.97 against 98.62 %)."""
    _, _, whole, n_whole, streamed, qpos, _ = unsettled
    assert n_whole == 3  # the trait: not settled after two
    assert streamed["streamed"]["sole_passes"] == 3 and streamed["streamed"]["sweeps"] == 2
    d = velocities(whole.model, qpos, whole.qpos, 1.0)
    assert np.abs(d).max() <= 1e-9, np.abs(d).max()
    for key, tol in TOLERANCE.items():
        assert abs(streamed[key] - whole.metrics[key]) <= min(tol, 1e-9), key


def test_a_later_sweep_runs_only_its_new_pass_on_each_chunk(unsettled) -> None:
    """The second sweep starts each chunk from its window's two passes in the first (saved in
    the work folder): it re-solves only the third pass's windows, and each frame is solved
    first once, not once a sweep (before: every chunk solved afresh, 2 x 1,102 first solves
    and 2 + 3 passes a chunk)."""
    *_, streamed, _, work = unsettled
    chunks, T = streamed["streamed"]["chunks"], streamed["frames"]
    assert streamed["streamed"]["sweeps"] == 2
    # the first solve of each frame once (the first by its static solve)
    assert work.followed - work.in_passes == T - 1, (work.followed, work.in_passes)
    assert 0 < work.resolves <= chunks * 3, work.resolves  # two passes a chunk, then one


def test_a_stream_stopped_in_its_second_sweep_resumes_to_the_same_bits(unsettled, tmp_path):
    robot, m, _, _, streamed, qpos, _ = unsettled
    out = tmp_path / "out"
    chunks = streamed["streamed"]["chunks"]
    assert (
        retarget_stream(HOP, robot, out, m, chunk_s=2.0, stop_after=chunks + 2, **NO_DIRECTIONS)
        is None
    )
    # One chunk file of passes each on disk: the first sweep's of the chunks the second has
    # not reached, the second's of those it has (the first sweep's read, then removed).
    kept = sorted(p.name for p in stream.work_dir(out).glob("passes*.npz"))
    assert kept == [f"passes2_{j:05d}.npz" for j in range(2, chunks)] + [
        f"passes3_{j:05d}.npz" for j in range(2)
    ], kept
    got = retarget_stream(HOP, robot, out, m, chunk_s=2.0, **NO_DIRECTIONS)
    assert got["streamed"]["resumed_at_chunk"] == chunks + 2 and got["streamed"]["sweeps"] == 2
    assert np.abs(np.load(out / "motion.npz")["qpos"] - qpos).max() <= 1e-9
    for k in STREAM_METRICS:
        assert got[k] == pytest.approx(streamed[k], rel=1e-9, abs=1e-9), k


def test_the_settled_verdict_adds_up_over_pieces_of_a_clip(unsettled) -> None:
    """:func:`feet.settle_counts` of pieces (each with the frame before it, for the feet's
    speeds) add up to the whole clip's, and :func:`feet.settled_by` of the sums is
    :func:`feet.soles_settled`: the verdict a stream reads from its chunks is the whole clip's."""
    _, m, whole, _, _, _, _ = unsettled
    frames, is_contact = point_frames(m), np.array([k.contact for k in m.keypoints])
    fh = floor_heights(whole.model, whole.qpos, whole.fps, frames, is_contact)
    full = settle_counts(fh, whole.contacts)
    assert full[2] > 100 and full[4] > 100  # foot-frames near the floor, frames with a foot down
    for cuts in ([0, 300, 301, 700, 1102], [0, 1102]):
        parts = []
        for a, b in itertools.pairwise(cuts):
            f0 = max(a - 1, 0)
            p = floor_heights(whole.model, whole.qpos[f0:b], whole.fps, frames, is_contact)
            n = a - f0
            p = dataclasses.replace(p, foot_lowest=p.foot_lowest[n:], foot_speed=p.foot_speed[n:])
            parts.append(settle_counts(p, whole.contacts[a:b]))
        summed = np.sum(parts, axis=0)
        summed[1] = min(c[1] for c in parts)
        assert summed.tolist() == list(full), cuts
        assert settled_by(summed.tolist()) == soles_settled(fh, whole.contacts)
    # and the verdict turns on the counts: past the skating share it allows, not settled
    blind, low, near, _, down, floating = full
    assert not settled_by([blind, low, near, near, down, floating])
