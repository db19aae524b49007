"""The per-clip path made cheaper (issue 24 item 2) gives what it gave before: the BVH frames
through NumPy's C reader, the geometry figures from one copy of every geom's pose per frame,
``motion.npz`` stored without compression and ``motion.csv`` from one ``%`` per block of rows.
Speed is the bench's business (``treeik.bench.batch``, the *clips* rows); these check values.
"""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from treeik.errors import MotionError
from treeik.retarget import (
    bvh,
    bvh_fk,
    bvh_frames,
    bvh_hierarchy,
    bvh_parse,
    bvh_units,
    load_motion,
    load_robot,
    retarget,
)
from treeik.retarget.floor import floor_heights
from treeik.retarget.formats import _text
from treeik.retarget.output import write_outputs
from treeik.retarget.quality import compute_quality
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip
from treeik.rotations import quat_to_matrix
from treeik.solvers import jit

HOP = Path(bvh.__file__).parent / "clips" / "cmu_131_03_hop.bvh"


def _frame_lines(path: Path) -> list[str]:
    """The MOTION rows of a BVH file, as written (blank lines dropped)."""
    lines = [s.strip() for s in path.read_text(encoding="utf-8-sig").splitlines()]
    start = next(i for i, s in enumerate(lines) if s.upper() == "MOTION") + 3
    return [s for s in lines[start:] if s]


def _walk(tmp_path: Path) -> Path:
    from treeik.retarget import save_motion

    path = tmp_path / "walk.bvh"
    save_motion(make_clip("walk", "cmu", fps=120, duration=2.0).motion, path)
    return path


@pytest.fixture
def clips(tmp_path: Path) -> list[Path]:
    """The shipped sample, the shipped CMU hop (9.2 s) and a synthetic walk written by
    treeik's own BVH writer (``%.10g``)."""
    return [Path(sample_clip()), HOP, _walk(tmp_path)]


def test_the_c_reader_reads_the_frames_float_reads(clips):
    """Each clip's frames come from the fast reader (not the token-by-token fallback) and are
    the numbers Python's ``float`` makes of each token, to the bit (1e-12 asked)."""
    for path in clips:
        rows = _frame_lines(path)
        reference = np.array([[float(t) for t in r.split()] for r in rows])
        fast = bvh_frames.fast_rows(rows, reference.shape[1])
        assert fast is not None, path
        assert fast.shape == reference.shape
        assert np.array_equal(fast, reference), path
        # and the motion read from the file is that of the reference frames
        motion = load_motion(path)
        lines = bvh_hierarchy.Lines(path, path.read_text(encoding="utf-8-sig"))
        joints = bvh_hierarchy.parse_hierarchy(lines)
        s = bvh_units.file_scale(None, None, bvh_units.skeleton_span(joints), str(path))
        ref = bvh_fk.to_motion(path, joints, reference, 1.0 / motion.fps, s, bvh.C_ZUP_YUP,
                               list(range(len(rows))))  # fmt: skip
        assert np.max(np.abs(motion.positions - ref.positions)) <= 1e-12
        assert np.max(np.abs(motion.rotations - ref.rotations)) <= 1e-12


#: Tokens put in place of a frame's second value: faults, and numbers only float() reads.
HOSTILE = [
    "1_0", "0x10", "١٢", "nan", "-inf", "Infinity", "1e400", "1,5", "--1", "1e", ".", "+.5",
    "1.5j", "1d5", "0b1", "1.0.0", "+", "1\u00a02", "1\x0b2", "1\x1c2", "1\x852", "٣.5",
    "1e-400", "00012.500", "-0", "NaN", "1 2", "",
    # numbers the compiled parse hands to loadtxt, or refuses (tests/test_bvh_parse.py)
    "1e23", "9007199254740993", "4.9e-324", "0.000000000000000000000001", "1e-00005", "1\r2",
    "e5", "1e+",
]  # fmt: skip


def _hostile_clip(tmp_path: Path, token: str) -> Path:
    """The sample clip with ``token`` for the second value of its eighth frame."""
    lines = Path(sample_clip()).read_text().splitlines()
    start = next(i for i, s in enumerate(lines) if s.strip() == "MOTION") + 3
    row = lines[start + 7].split()
    row[1] = token
    lines[start + 7] = " ".join(row)
    path = tmp_path / "hostile.bvh"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _same_outcome(fast: object, checked: object, path: Path) -> None:
    """The same frames bit for bit, or the same one-line error naming the file."""
    if isinstance(checked, str):
        assert fast == checked
        assert "\n" not in checked and f"{path}:" in checked
    else:
        assert not isinstance(fast, str), fast
        assert np.array_equal(fast, checked)


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled"])
@pytest.mark.parametrize("token", HOSTILE, ids=[repr(t) for t in HOSTILE])
def test_a_hostile_token_reads_as_the_checked_reader_reads_it(
    token, compiled, tmp_path, monkeypatch
):
    """With the fast reader (the compiled parse, or NumPy's alone) and with the token-by-token
    reader alone (the fast one switched off), a damaged frame gives the same one-line error,
    or the same frames."""
    if compiled:
        if not jit.available():
            pytest.skip(jit.unavailable_reason())
        bvh_parse.warm_up()  # Numba loaded: fast_rows takes the compiled parse
    else:
        monkeypatch.setattr(bvh_frames, "compiled_rows", lambda rows, n_channels: None)
    path = _hostile_clip(tmp_path, token)

    def outcome():
        try:
            return bvh.read_bvh(path).positions
        except MotionError as exc:
            return str(exc)

    fast = outcome()
    monkeypatch.setattr(bvh_frames, "fast_rows", lambda rows, n_channels: None)
    checked = outcome()
    _same_outcome(fast, checked, path)


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled"])
@pytest.mark.parametrize("token", HOSTILE, ids=[repr(t) for t in HOSTILE])
def test_a_hostile_token_streams_as_the_whole_file_reader_reads_it(
    token, compiled, tmp_path, monkeypatch
):
    """The block reader (blocks of 5 frames: the damaged one in the second block) gives what
    its checked reader alone gives and, but for a token that Python's ``splitlines`` breaks (the
    whole-file reader's lines; the block reader's end at ``\\n`` only), what the whole-file
    reader gives: the same frames bit for bit, or the same one-line error, with the compiled
    parse (Numba loaded) and with NumPy's alone."""
    parsed = []
    if compiled:
        if not jit.available():
            pytest.skip(jit.unavailable_reason())
        bvh_parse.warm_up()
        kernel = bvh_frames.compiled_rows

        def recorded(rows: list[str], n: int) -> np.ndarray | None:
            parsed.append(kernel(rows, n))
            return parsed[-1]

        monkeypatch.setattr(bvh_frames, "compiled_rows", recorded)
    else:
        monkeypatch.setattr(bvh_frames, "compiled_rows", lambda rows, n_channels: None)
    path = _hostile_clip(tmp_path, token)

    def outcome(read):
        try:
            return read()
        except MotionError as exc:
            return str(exc)

    def stream() -> np.ndarray:
        return np.concatenate(list(bvh.open_bvh_stream(path).blocks(5)))

    whole = outcome(lambda: bvh_frames.parse_frames(*_lines_and_channels(path))[0])
    streamed = outcome(stream)
    assert any(p is not None for p in parsed) == compiled  # the first block's: compiled
    if len(f"1{token}1".splitlines()) == 1:
        _same_outcome(streamed, whole, path)
    monkeypatch.setattr(bvh_frames, "fast_rows", lambda rows, n_channels: None)
    _same_outcome(streamed, outcome(stream), path)


def _lines_and_channels(path: Path) -> tuple[bvh_hierarchy.Lines, int]:
    """``path``'s lines after its hierarchy, and its channel count (``read_bvh``'s first steps)."""
    lines = bvh_hierarchy.Lines(path, path.read_text(encoding="utf-8-sig", errors="replace"))
    joints = bvh_hierarchy.parse_hierarchy(lines)
    return lines, sum(len(j.channels) for j in joints)


def test_the_streamed_reader_gives_the_whole_file_s_frames():
    """The block reader (its own parse) still agrees with the whole-file reader on a real clip."""
    whole = bvh.read_bvh(HOP)
    stream = bvh.open_bvh_stream(HOP)
    blocks = np.concatenate(list(stream.blocks(250)))
    streamed = stream.motion(blocks)
    assert np.array_equal(streamed.positions, whole.positions)


@pytest.fixture(scope="module")
def hop_result():
    """The shipped CMU hop (9.2 s at 120 Hz) retargeted onto the bundled humanoid."""
    return retarget(load_motion(HOP), load_robot("humanoid"))


def test_the_geometry_figures_are_mujocos_frame_by_frame(hop_result):
    """compute_quality's floor and self-penetration figures against a plain loop over the frames
    here: floor_heights' own kinematics pass, and mj_collision on a model where every judged geom
    may touch every other, frame by frame, within 1e-9."""
    r = hop_result
    q = compute_quality(r.model, r.qpos, r.fps, frames=r.frame_names, names=r.source_names,
                        is_contact=r.contact_keypoints, contacts=r.contacts,
                        points=r.robot_points, source=r.keypoints)  # fmt: skip
    fh = floor_heights(r.model, r.qpos, r.fps, r.frame_names, r.contact_keypoints)
    assert q["lowest_geom_min_m"] == pytest.approx(float(fh.lowest.min()), abs=1e-9)
    assert q["nonpenetration_share"] == pytest.approx(float(np.mean(fh.lowest >= -0.01)), abs=1e-9)
    near = fh.foot_lowest[..., 2] <= 0.02
    assert q["foot_near_floor_frames"] == int(near.sum())
    assert q["nonskating_share"] == pytest.approx(
        float(np.mean(fh.foot_speed[near] < 0.1)), abs=1e-9
    )
    # self-penetration: every judged pair but the excluded ones, deeper than 5 mm
    from treeik.retarget.floor import judged_geoms
    from treeik.retarget.self_penetration import colliding_copy as _colliding_copy

    mj = r.model.mj
    geoms, _ = judged_geoms(mj)
    col = _colliding_copy(mj, geoms)
    data = mujoco.MjData(col)
    excluded = {frozenset(e[:2]) for e in q["self_penetration_excluded"]}
    frames = 0
    for qt in r.qpos:
        data.qpos[:] = qt
        mujoco.mj_kinematics(col, data)
        mujoco.mj_collision(col, data)
        hit = False
        for c in data.contact[: data.ncon]:
            names = frozenset((mj.geom(int(c.geom[0])).name, mj.geom(int(c.geom[1])).name))
            hit |= c.dist < -0.005 and names not in excluded
        frames += hit
    assert q["self_penetration_frames"] == frames
    assert math.isfinite(q["lowest_all_geoms_min_m"])


def test_motion_npz_is_stored_uncompressed_and_reads_back_identically(hop_result, tmp_path):
    """The arrays of motion.npz are the result's, bit for bit, in members stored without
    compression (deflating cost a 10 s clip about as much as its solve)."""
    r = hop_result
    out = write_outputs(r, tmp_path / "clip", plots=False)
    with zipfile.ZipFile(out / "motion.npz") as zf:
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
    with np.load(out / "motion.npz") as z:
        assert np.array_equal(z["qpos"], r.qpos)
        assert np.array_equal(z["keypoints"], r.keypoints)
        assert np.array_equal(z["robot_points"], r.robot_points)
        assert np.array_equal(z["contacts"], r.contacts)
        assert float(z["fps"]) == r.fps
        assert list(z["joint_names"]) == r.joint_names
    table = np.loadtxt(out / "motion.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(table[:, 1:] - r.qpos)) <= 5e-9 * max(1.0, np.abs(r.qpos).max())
    expected = io.BytesIO()
    header = (out / "motion.csv").read_text().splitlines()[0]
    np.savetxt(expected, np.column_stack([np.arange(r.qpos.shape[0]) / r.fps, r.qpos]),
               delimiter=",", header=header, comments="", fmt="%.9g")  # fmt: skip
    assert (out / "motion.csv").read_bytes() == expected.getvalue()


@pytest.mark.parametrize("shape", [(0, 3), (1, 1), (7,), (2 * _text.BLOCK_ROWS + 5, 4)])
def test_the_csv_rows_are_savetxt_s_bytes(shape):
    """write_rows writes what ``np.savetxt(fh, table, delimiter=",", fmt="%.9g")`` does, across
    block boundaries, for signed zeros, NaN, infinities, tiny and huge numbers."""
    rng = np.random.default_rng(24)
    table = rng.normal(size=shape) * 10.0 ** rng.integers(-300, 300, size=shape)
    special = [-0.0, np.nan, np.inf, -np.inf, 5e-324, 1.7976931348623157e308]
    table.flat[: min(table.size, len(special))] = special[: table.size]
    for header in (None, "time,x"):
        a, b = io.BytesIO(), io.BytesIO()
        if header is None:
            np.savetxt(a, table, delimiter=",", fmt="%.9g")
        else:
            np.savetxt(a, table, delimiter=",", fmt="%.9g", header=header, comments="")
        _text.write_rows(b, table, header)
        assert a.getvalue() == b.getvalue()


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZX", "Y"])
def test_channel_rotations_compose_as_their_matrix_product(order):
    """A joint's rotation channels composed as half-angle quaternions (one order's joints
    together, then down the tree) are the product of the axis rotations' matrices, the child
    after its parent, within 1e-15, at angles over every quadrant."""
    rng = np.random.default_rng(7)
    channels = [f"{a}rotation" for a in order]
    joints = [bvh_hierarchy.Joint("a", -1, np.zeros(3), list(channels)),
              bvh_hierarchy.Joint("b", 0, np.ones(3), list(channels)),
              bvh_hierarchy.Joint("c", 0, np.ones(3), [])]  # fmt: skip
    data = rng.uniform(-720.0, 720.0, size=(50, 2 * len(order)))

    def axis_matrix(axis: str, deg: np.ndarray) -> np.ndarray:
        r = np.radians(deg)
        i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
        M = np.tile(np.eye(3), (len(deg), 1, 1))
        M[:, i, i], M[:, i, j], M[:, j, i], M[:, j, j] = np.cos(r), -np.sin(r), np.sin(r), np.cos(r)
        return M

    local = []
    for j in range(2):
        M = np.broadcast_to(np.eye(3), (50, 3, 3))
        for k, axis in enumerate(order):
            M = M @ axis_matrix(axis, data[:, j * len(order) + k])
        local.append(M)
    expected = [local[0], local[0] @ local[1], local[0]]
    q = bvh_fk.world_quaternions(joints, data)  # (4, T, J)
    got = quat_to_matrix(np.moveaxis(q, 0, -1))
    for j in range(3):
        assert np.max(np.abs(got[:, j] - expected[j])) <= 1e-14
    assert np.max(np.abs(np.linalg.norm(q, axis=0) - 1.0)) <= 1e-14
    pos, _ = bvh_fk.forward_kinematics(joints, data)
    assert np.max(np.abs(pos[:, 1] - expected[0] @ np.ones(3))) <= 1e-14


def _frame_by_frame(joints: list[bvh_hierarchy.Joint], row: np.ndarray):
    """One frame's world positions and matrices, joint by joint with 3 x 3 products (the
    reader's definition: rotation channels in listed order, position channels replacing their
    offset components, ``p_child = p_joint + R_joint @ t_child``)."""
    pos, rot, col = [], [], 0
    for joint in joints:
        t, R = np.array(joint.offset, dtype=float), np.eye(3)
        for c in joint.channels:
            if c in bvh_hierarchy.POSITION_CHANNELS:
                t[bvh_hierarchy.POSITION_CHANNELS[c]] = row[col]
            else:
                r = np.radians(row[col])
                i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[c[0]]
                M = np.eye(3)
                M[i, i], M[i, j], M[j, i], M[j, j] = np.cos(r), -np.sin(r), np.sin(r), np.cos(r)
                R = R @ M
            col += 1
        if joint.parent < 0:
            pos.append(t)
            rot.append(R)
        else:
            pos.append(pos[joint.parent] + rot[joint.parent] @ t)
            rot.append(rot[joint.parent] @ R)
    return np.array(pos), np.array(rot)


def test_every_channel_order_in_one_tree_reads_as_frame_by_frame_products():
    """A generated tree mixing all six rotation orders, two- and one-axis joints, position
    channels below the root and End Sites, four levels deep, angles over every quadrant: the
    forward kinematics over all frames at once (orders grouped, a depth at a time) gives each
    frame's joint-by-joint matrix products within 1e-12 (positions [file units], matrices)."""
    rng = np.random.default_rng(11)
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZX", "Y"]
    joints = [bvh_hierarchy.Joint("root", -1, np.array([0.1, 0.9, -0.2]),
                                  ["Xposition", "Yposition", "Zposition",
                                   *(f"{a}rotation" for a in "ZYX")])]  # fmt: skip
    for n in range(24):  # parents drawn among the joints before: a branched tree
        parent = int(rng.integers(0, len(joints)))
        channels = [f"{a}rotation" for a in orders[n % len(orders)]]
        if n % 5 == 2:  # a joint whose position channels replace part of its offset
            channels = ["Yposition", *channels, "Xposition"]
        joints.append(bvh_hierarchy.Joint(f"j{n}", parent, rng.uniform(-0.4, 0.4, 3), channels))
    for parent in (3, 9, 17):
        joints.append(bvh_hierarchy.Joint(f"j{parent}_end", parent, rng.uniform(-0.2, 0.2, 3),
                                          end_site=True))  # fmt: skip
    depth = [0]
    for joint in joints[1:]:
        depth.append(depth[joint.parent] + 1)
    assert max(depth) >= 4
    n_channels = sum(len(j.channels) for j in joints)
    data = rng.uniform(-400.0, 400.0, size=(60, n_channels))
    col = 0
    for joint in joints:  # positions within 2 file units, angles to +-400 degrees
        for c in joint.channels:
            if c in bvh_hierarchy.POSITION_CHANNELS:
                data[:, col] = rng.uniform(-2.0, 2.0, size=60)
            col += 1
    pos, q = bvh_fk.forward_kinematics(joints, data)  # (T, J, 3), (4, T, J)
    got = quat_to_matrix(np.moveaxis(q, 0, -1))
    for t in range(data.shape[0]):
        p_ref, R_ref = _frame_by_frame(joints, data[t])
        assert np.max(np.abs(pos[t] - p_ref)) <= 1e-12
        assert np.max(np.abs(got[t] - R_ref)) <= 1e-12


def test_a_worker_s_clips_share_one_robot_with_its_keypoint_sites():
    """Clips retargeted onto one robot with one map reuse its robot with the keypoint sites
    (compiled once, not per clip) and give the fresh robot's result (qpos within 1e-12)."""
    robot = load_robot("humanoid")
    motion = load_motion(sample_clip())
    a, b = retarget(motion, robot), retarget(motion, robot)
    assert a.model is b.model and a.model is not robot
    fresh = retarget(motion, load_robot("humanoid"))
    assert fresh.model is not a.model
    assert np.max(np.abs(a.qpos - b.qpos)) <= 1e-12
    assert np.max(np.abs(fresh.qpos - a.qpos)) <= 1e-12
    assert fresh.metrics["keypoint_rms_m"] == pytest.approx(a.metrics["keypoint_rms_m"], abs=1e-12)
