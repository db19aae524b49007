"""A streamed clip is written by the unchunked clip's writers (issue 24): ``retarget --chunk-s``
and the one-piece retarget give ``motion.npz`` files with the same members in the same order,
uncompressed, their bytes equal (qpos and robot points to the streaming tolerance, 1e-9), and
the same ``motion.csv`` lines; the same motion through both writers is the same bytes."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from treeik.retarget import load_robot, retarget
from treeik.retarget.bvh import read_bvh
from treeik.retarget.output import write_outputs
from treeik.retarget.samples import sample_clip
from treeik.retarget.stream import retarget_stream

REAL_CMU = sample_clip()  # 120 frames of CMU 12_01, with a leading calibration frame
SOLVED = ("qpos", "robot_points")  # rounded by the QP's reductions: 1e-9 (tests/test_stream.py)


def _members(path: Path) -> dict[str, tuple[int, bytes]]:
    with zipfile.ZipFile(path) as zf:
        return {i.filename: (i.compress_type, zf.read(i)) for i in zf.infolist()}


def _npy_header_len(raw: bytes) -> int:
    return 10 + int.from_bytes(raw[8:10], "little")  # version 1.0: magic, version, length


def test_a_streamed_clip_is_written_as_the_unchunked_one(tmp_path: Path) -> None:
    robot = load_robot("humanoid")
    whole = retarget(read_bvh(REAL_CMU), robot, sole_passes=0)  # a stream solves once
    write_outputs(whole, tmp_path / "whole", plots=False)
    retarget_stream(REAL_CMU, robot, tmp_path / "streamed", chunk_s=0.25, sole_passes=0)
    a, b = (
        _members(tmp_path / "whole" / "motion.npz"),
        _members(tmp_path / "streamed" / "motion.npz"),
    )
    assert list(a) == list(b)  # the same members, in the same order
    assert {c for c, _ in a.values()} == {c for c, _ in b.values()} == {zipfile.ZIP_STORED}
    for name, (_, raw) in a.items():
        other = b[name][1]
        assert len(raw) == len(other), name
        if name[:-4] not in SOLVED:
            assert raw == other, name  # names, rate, keypoints, contacts: to the byte
            continue
        n = _npy_header_len(raw)
        assert raw[:n] == other[:n], name  # the same .npy header (version 1.0)
        x, y = np.frombuffer(raw[n:], "<f8"), np.frombuffer(other[n:], "<f8")
        assert np.abs(x - y).max() <= 1e-9, name
    ca = (tmp_path / "whole" / "motion.csv").read_text().splitlines()
    cb = (tmp_path / "streamed" / "motion.csv").read_text().splitlines()
    assert ca[0] == cb[0] and len(ca) == len(cb) == whole.qpos.shape[0] + 1
    ta, tb = np.loadtxt(ca[1:], delimiter=","), np.loadtxt(cb[1:], delimiter=",")
    assert np.array_equal(ta[:, 0], tb[:, 0])  # the times: the same text
    assert np.allclose(ta, tb, rtol=1e-8, atol=1e-12)  # 9 significant digits


def test_the_same_motion_through_both_writers_is_the_same_bytes(tmp_path: Path) -> None:
    from treeik.retarget.stream_output import write_motion

    whole = retarget(read_bvh(REAL_CMU), load_robot("humanoid"))
    write_outputs(whole, tmp_path / "whole", plots=False)
    T = whole.qpos.shape[0]
    chunks = []
    for j, (lo, hi) in enumerate([(0, 37), (37, 45), (45, T)]):  # uneven chunks
        chunks.append(tmp_path / f"chunk_{j:05d}.npz")
        rows = {k: getattr(whole, k)[lo:hi] for k in ("qpos", "keypoints", "robot_points")}
        np.savez(chunks[-1], **rows, contacts=whole.contacts[lo:hi])
    (tmp_path / "streamed").mkdir()
    write_motion(tmp_path / "streamed", chunks, whole.model, whole.map, whole.fps, T)
    for file in ("motion.csv",):
        assert (tmp_path / "streamed" / file).read_bytes() == (
            tmp_path / "whole" / file
        ).read_bytes()
    a, b = (
        _members(tmp_path / "whole" / "motion.npz"),
        _members(tmp_path / "streamed" / "motion.npz"),
    )
    assert a == b
    # ... and both are np.savez's file of the same arrays (member for member)
    ref = tmp_path / "savez.npz"
    with np.load(tmp_path / "whole" / "motion.npz") as z:
        np.savez(ref, **{k: z[k] for k in z.files})
    assert _members(ref) == a
