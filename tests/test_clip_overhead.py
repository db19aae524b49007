"""A batch clip's work beyond the solve made cheaper (issue 24 item 2) without changing a result:
what depends on the robot and the map alone is made once per robot (a batch worker's clips
share one), a model changed in place is served afresh, and the blends are built a blend at a
time with the frame-by-frame loops' numbers. Speed is the bench's business
(``treeik.bench.batch``, the *clips10* row); these check what is computed and its values."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from treeik.retarget import contacts, load_robot
from treeik.retarget.align import align, point_frames
from treeik.retarget.contacts import plant, planted_heights, ramp
from treeik.retarget.metrics import OpenStance, stance_slides
from treeik.retarget.pair_bounds import ROUNDING_M, PairBounds, segments_gap
from treeik.retarget.pipeline import _with_points, resolve_map
from treeik.retarget.synth import make_clip
from treeik.retarget.targets import rest_q
from treeik.trajectories import smoothstep


@pytest.fixture(scope="module")
def walk():  # type: ignore[no-untyped-def]
    """A 1 s procedural CMU walk, the bundled humanoid with its map's points, its rest pose."""
    motion = make_clip("walk", "cmu", fps=120, duration=1.0).motion
    model = load_robot("humanoid")
    m = resolve_map(None, model, motion.joint_names, motion.source)
    robot = _with_points(model, m, floating=True)
    return motion, m, robot, rest_q(robot, m)


def _counting(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Count MuJoCo's kinematics passes from here on."""
    calls = [0]
    inner = mujoco.mj_kinematics

    def counted(*args: object) -> None:
        calls[0] += 1
        inner(*args)

    monkeypatch.setattr(mujoco, "mj_kinematics", counted)
    return calls


def test_a_second_clip_aligns_without_the_robots_kinematics(walk, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The rest points, the rigid pairs and the ankle chains come from the first clip's work
    (main: 6 kinematics passes a clip, 1.7 ms on the bundled humanoid); the second clip's
    alignment is the same, array for array."""
    motion, m, robot, q_rest = walk
    first = align(motion, m, robot, q_rest)
    calls = _counting(monkeypatch)
    again = align(motion, m, robot, q_rest)
    assert calls[0] == 0
    for name in ("positions", "rotations", "rest_points", "rest_rotations", "bone_scale"):
        assert np.array_equal(getattr(first, name), getattr(again, name)), name
    assert [a.ankle for a in first.ankles] == [a.ankle for a in again.ankles]
    assert first.ankles and all(
        np.array_equal(a.axes, b.axes) and np.array_equal(a.toe, b.toe)
        for a, b in zip(first.ankles, again.ankles, strict=True)
    )
    again.rest_points[0] += 1.0  # the caller's own copy: the next clip's are untouched
    assert np.array_equal(align(motion, m, robot, q_rest).rest_points, first.rest_points)


def test_a_second_clip_of_one_skeleton_reuses_its_rest_alignment(walk, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The rest alignment (Q per keypoint) is computed once per skeleton, robot and map: a
    second clip's is not computed again, the same bit for bit, and its arrays are the caller's
    own; another skeleton's offsets are computed afresh."""
    from treeik.retarget import align as align_module

    motion, m, robot, q_rest = walk
    first = align(motion, m, robot, q_rest)
    computed = []
    inner = align_module._aligned
    monkeypatch.setattr(align_module, "_aligned", lambda *a: computed.append(1) or inner(*a))
    again = align(motion, m, robot, q_rest)
    assert computed == []
    assert np.array_equal(first.rotations, again.rotations)
    assert np.array_equal(first.determined, again.determined)
    again.determined[:] = ~again.determined  # the caller's copy: the next clip's untouched
    assert np.array_equal(align(motion, m, robot, q_rest).determined, first.determined)
    other = make_clip("walk", "cmu", fps=120, duration=1.0, rest="bones-x").motion
    assert not np.array_equal(other.offsets, motion.offsets)
    align(other, m, robot, q_rest)
    assert computed == [1]


def test_a_site_moved_in_place_is_aligned_afresh(walk) -> None:  # type: ignore[no-untyped-def]
    """A keypoint site moved on the loaded model (no new model object) moves its rest point."""
    motion, m, robot, q_rest = walk
    before = align(motion, m, robot, q_rest).rest_points
    site = next(f for f in point_frames(m) if f.startswith("retarget_"))
    sid = mujoco.mj_name2id(robot.mj, mujoco.mjtObj.mjOBJ_SITE, site)
    saved = robot.mj.site_pos[sid].copy()
    try:
        robot.mj.site_pos[sid] += [0.0, 0.0, 0.05]
        after = align(motion, m, robot, q_rest).rest_points
    finally:
        robot.mj.site_pos[sid] = saved
    i = point_frames(m).index(site)
    assert np.linalg.norm(after[i] - before[i]) == pytest.approx(0.05, abs=1e-12)
    assert np.array_equal(align(motion, m, robot, q_rest).rest_points, before)


def test_planted_heights_read_the_soles_once_per_robot(walk, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The soles' rest heights are the robot's: a second clip reads no floor heights (main:
    one pass over the judged geoms a clip), and gets the same heights; a foot geom moved in
    place is read afresh."""
    motion, m, robot, q_rest = walk
    ci = [i for i, k in enumerate(m.keypoints) if k.contact]
    frames = [point_frames(m)[i] for i in ci]
    z = align(motion, m, robot, q_rest).rest_points[ci, 2]
    first = planted_heights(robot, frames, z, q_rest)
    reads = [0]
    inner = contacts.floor_heights

    def counted(*args: object, **kw: object) -> object:
        reads[0] += 1
        return inner(*args, **kw)

    monkeypatch.setattr(contacts, "floor_heights", counted)
    assert np.array_equal(planted_heights(robot, frames, z, q_rest), first)
    assert reads[0] == 0
    saved = robot.mj.geom_size.copy()
    try:
        robot.mj.geom_size[:] *= 1.5  # fatter geoms: lower soles
        moved = planted_heights(robot, frames, z, q_rest)
    finally:
        robot.mj.geom_size[:] = saved
    assert reads[0] == 1
    assert np.all(moved > first)


def _ramp_frame_by_frame(flags: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~treeik.retarget.contacts.ramp` as it was written before: frame by frame."""
    T = flags.shape[0]
    weight, source = np.zeros(T), np.full(T, -1, dtype=int)
    w = smoothstep(np.arange(1, max(1, n) + 1) / (max(1, n) + 1))
    for a, b in contacts.runs_of(flags):
        weight[a:b] = 1.0
        source[a:b] = np.arange(a, b)
        for k, t in enumerate(range(a - 1, max(-1, a - 1 - len(w)), -1)):
            if w[::-1][k] > weight[t]:
                weight[t], source[t] = w[::-1][k], a
        for k, t in enumerate(range(b, min(T, b + len(w)))):
            if w[::-1][k] > weight[t]:
                weight[t], source[t] = w[::-1][k], b - 1
    return weight, source


def _plant_frame_by_frame(
    positions: np.ndarray, flags: np.ndarray, heights: np.ndarray, n: int
) -> np.ndarray:
    """:func:`~treeik.retarget.contacts.plant` as it was written before: blends frame by frame."""
    T = positions.shape[0]
    out = positions.copy()
    w = smoothstep(np.arange(1, n + 1) / (n + 1))
    for c in range(positions.shape[1]):
        offset, weight = np.zeros((T, 3)), np.zeros(T)
        runs = contacts.runs_of(flags[:, c])
        for a, b in runs:
            held = np.array([positions[a, c, 0], positions[a, c, 1], heights[c]])
            offset[a:b] = held - positions[a:b, c]
            weight[a:b] = 1.0
            lo = max(0, a - n)
            for t, wt in zip(range(lo, a), w[n - (a - lo) :], strict=False):
                if wt > weight[t]:
                    offset[t], weight[t] = held - positions[a, c], wt
            hi = min(T, b + n)
            for t, wt in zip(range(b, hi), w[::-1][: hi - b], strict=False):
                if wt > weight[t]:
                    offset[t], weight[t] = held - positions[b - 1, c], wt
        for (_, b), (a, _) in itertools.pairwise(runs):
            if a - b >= 2 * n:
                continue
            x = smoothstep(np.arange(1, a - b + 1) / (a - b + 1))[:, None]
            offset[b:a] = (1.0 - x) * offset[b - 1] + x * offset[a]
            weight[b:a] = 1.0
        out[:, c] += weight[:, None] * offset * (weight[:, None] > 0)
        out[:, c, 2] = np.maximum(out[:, c, 2], heights[c])
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_blends_are_the_frame_by_frame_ones_to_the_bit(seed: int) -> None:
    """Random contact flags (runs and gaps of 1-40 frames, touching both ends, blends that
    overlap) and blend lengths of 1-15 frames: weights, sources and planted targets equal."""
    rng = np.random.default_rng(seed)
    T, C = 400, 3
    flags = np.zeros((T, C), dtype=bool)
    for c in range(C):
        t, on = 0, bool(rng.integers(2))
        while t < T:
            step = int(rng.integers(1, 41))
            flags[t : t + step, c] = on
            t, on = t + step, not on
    positions = rng.normal(size=(T, C, 3)).cumsum(axis=0) * 0.01
    heights = rng.uniform(0.0, 0.1, C)
    for n in (1, 4, 15):
        for c in range(C):
            got, want = ramp(flags[:, c], n), _ramp_frame_by_frame(flags[:, c], n)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        got = plant(positions, flags, heights, float(n), 1.0)  # blend_s x fps = n frames
        assert np.array_equal(got, _plant_frame_by_frame(positions, flags, heights, n))


def _hysteresis_window_by_window(
    xy: np.ndarray, enter: np.ndarray, leave: np.ndarray, drift_off: float
) -> np.ndarray:
    """The contact hysteresis as it was written before: each search in doubling windows."""
    T, t, on = enter.shape[0], 0, np.zeros(enter.shape[0], dtype=bool)
    while t < T:
        a = contacts._first(lambda lo, hi: enter[lo:hi], t, T)
        if a == T:
            break
        b = contacts._first(
            lambda lo, hi, a=a: (
                leave[lo:hi] | (np.linalg.norm(xy[lo:hi] - xy[a], axis=-1) > drift_off)
            ),
            a + 1,
            T,
        )
        on[a:b] = True
        t = b + 1
    return on


@pytest.mark.parametrize("seed", range(6))
def test_the_hysteresis_is_the_window_by_window_one(seed: int) -> None:
    """Random enter and leave flags (sparse to dense) and a slow random walk of the point, whose
    drift ends some contacts before a leave frame: the same contact frames."""
    rng = np.random.default_rng(seed)
    T = 700
    for p_enter, p_leave in ((0.05, 0.01), (0.5, 0.05), (0.9, 0.5), (0.2, 0.0)):
        enter, leave = rng.random(T) < p_enter, rng.random(T) < p_leave
        xy = rng.normal(scale=0.004, size=(T, 2)).cumsum(axis=0)
        on = np.zeros(T, dtype=bool)
        contacts._hysteresis(on, xy, enter, leave, 0.02)
        assert np.array_equal(on, _hysteresis_window_by_window(xy, enter, leave, 0.02))
        assert 0 < on.sum() < T or p_enter < 0.1


def _bound_by_three_indices(
    pb: PairBounds, xpos: np.ndarray, xmat: np.ndarray, t: np.ndarray, p: np.ndarray, spheres: bool
) -> np.ndarray:
    """:meth:`PairBounds.bound` as it was written before: (frame, geom, entry) fancy indexing."""
    ends = []
    rows = 3 * np.arange(3)
    for g in (pb.a[p], pb.b[p]):
        column = xmat[t[:, None], g[:, None], rows[None] + pb.axis[g][:, None]]
        ends += [xpos[t, g], column * pb.half[g][:, None]]
    out = segments_gap(*ends) - pb.radius[pb.a[p]] - pb.radius[pb.b[p]]
    if spheres:
        gap = np.linalg.norm(xpos[t, pb.a[p]] - xpos[t, pb.b[p]], axis=-1)
        out = np.maximum(out, gap - pb.rbound[p])
    return out - ROUNDING_M + pb.always[p]


def test_the_pair_bounds_gather_the_same_entries(walk) -> None:  # type: ignore[no-untyped-def]
    """Every geom pair of the bundled humanoid at 60 random in-range poses: the bounds by flat
    gathers are the three-index ones, to the bit, with and without the spheres."""
    _, _, robot, _ = walk
    mj, rng = robot.mj, np.random.default_rng(3)
    lo, hi = robot.lower_upper()
    data = mujoco.MjData(mj)
    xpos, xmat = np.empty((60, mj.ngeom, 3)), np.empty((60, mj.ngeom, 9))
    for t in range(60):
        data.qpos[:] = np.clip(robot.home_q() + rng.normal(scale=0.5, size=mj.nq), lo, hi)
        data.qpos[3:7] /= np.linalg.norm(data.qpos[3:7])
        mujoco.mj_kinematics(mj, data)
        xpos[t], xmat[t] = data.geom_xpos, data.geom_xmat
    pairs = list(itertools.combinations(range(1, mj.ngeom), 2))
    pb = PairBounds(mj, pairs)
    t, p = np.divmod(rng.permutation(60 * len(pairs))[:20_000], len(pairs))
    for spheres in (False, True):
        got = pb.bound(xpos, xmat, t, p, spheres=spheres)
        assert np.array_equal(got, _bound_by_three_indices(pb, xpos, xmat, t, p, spheres))


def _slides_run_by_run(
    points: np.ndarray, contacts_: np.ndarray, is_contact: np.ndarray, carried: OpenStance | None
) -> tuple[np.ndarray, float, OpenStance]:
    """:func:`~treeik.retarget.metrics.stance_slides` as it was written before: stance by stance."""
    K, T = points.shape[1], points.shape[0]
    start, last = np.full((K, 2), np.nan), np.full((K, 2), np.nan)
    slides, drift = [], 0.0
    for c in np.flatnonzero(is_contact):
        for a, b in contacts.runs_of(contacts_[:, c]):
            xy, down = points[a:b, c, :2], points[a, c, :2]
            if a == 0 and carried is not None and not np.isnan(carried.start[c, 0]):
                xy, down = np.concatenate([carried.last[c][None], xy]), carried.start[c]
            slides.append(np.linalg.norm(np.diff(xy, axis=0), axis=-1))
            drift = max(drift, float(np.linalg.norm(xy - down, axis=-1).max()))
            if b == T:
                start[c], last[c] = down, xy[-1]
    return (np.concatenate(slides) if slides else np.zeros(0)), drift, OpenStance(start, last)


@pytest.mark.parametrize("seed", range(8))
def test_the_stance_slides_are_the_stance_by_stance_ones(seed: int) -> None:
    """Random stances (one covering the whole piece, none, short ones, some open at either end)
    with and without stances carried in from a previous piece: the same slides in the same
    order, the same drift and the same open stances, to the bit."""
    rng = np.random.default_rng(seed)
    T, K = int(rng.integers(1, 300)), 5
    flags = rng.random((T, K)) < rng.uniform(0.2, 0.95)
    flags[:, 0] = True  # a stance over every frame
    flags[:, 1] = False  # none
    is_contact = np.array([True, True, True, True, False])
    points = rng.normal(scale=0.01, size=(T, K, 3)).cumsum(axis=0)
    starts = rng.normal(size=(K, 2))
    starts[2] = np.nan  # keypoint 2: nothing carried
    for carried in (None, OpenStance(starts, rng.normal(size=(K, 2)))):
        got = stance_slides(points, flags, is_contact, carried)
        want = _slides_run_by_run(points, flags, is_contact, carried)
        assert np.array_equal(got[0], want[0]) and got[1] == want[1]
        assert np.array_equal(got[2].start, want[2].start, equal_nan=True)
        assert np.array_equal(got[2].last, want[2].last, equal_nan=True)
