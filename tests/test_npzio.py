"""The package's one ``.npz`` writer (:mod:`treeik.npzio`) and its three callers.

Bytes are compared with ``np.savez``'s own file: a zip entry's time has a 2 s resolution, so both
files are written within one such window (retried, 3 tries at most, if the clock crossed one) and
must then be equal to the byte. A member needing a 2.0 header (a dtype of 5,000 fields: a 120 kB
header) is written as ``np.save`` writes it, without its warning; one needing 3.0 (a
non-Latin-1 field name: numpy has no public 3.0 writer) is refused in one error, nothing
written. solve-batch's result and ``motion_edited.npz`` go through the same writer:
stored members, read back as written.
"""

from __future__ import annotations

import io
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

from treeik.atomic import umask
from treeik.batch.npz import NpzRows, write_npz_streamed
from treeik.errors import BatchError, TreeikError
from treeik.npzio import BlockArray, save_npz, write_npz

RNG = np.random.default_rng(7)
MEMBERS = {
    "q": RNG.normal(size=(5, 3)),
    "fps": np.float64(120.0),
    "names": np.array(["pelvis", "left_hand", "é"]),
    "flags": RNG.random((5, 3)) > 0.5,
    "ints": np.arange(12, dtype=np.int32).reshape(3, 2, 2),
    "empty": np.zeros((0, 4)),
    "fortran": np.asfortranarray(RNG.normal(size=(3, 4))),  # kept in Fortran order, as savez
    "structured": np.zeros(2, dtype=[("a", "<f8"), ("b", "<i2", (3,))]),
}
#: A dtype whose description is longer than the 1.0 header's 65,535 bytes.
WIDE = np.dtype([(f"field_{i:05d}", "<f4") for i in range(5000)])


def _zip_times(raw: bytes) -> list[tuple[int, ...]]:
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        return [i.date_time for i in zf.infolist()]


def _same_window(*writers) -> list[bytes]:
    """Each writer's bytes, all written within one zip-time window (at most 3 tries)."""
    for _ in range(3):
        out = []
        for write in writers:
            buf = io.BytesIO()
            write(buf)
            out.append(buf.getvalue())
        if all(_zip_times(o) == _zip_times(out[0]) for o in out):
            return out
        time.sleep(0.1)
    raise AssertionError("the clock kept crossing zip-time windows")


def _savez(members):
    def write(fh):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # savez warns on 2.0 / 3.0 headers
            np.savez(fh, **members)

    return write


def test_arrays_are_written_as_np_savez_writes_them() -> None:
    ours, theirs = _same_window(lambda fh: write_npz(fh, MEMBERS), _savez(MEMBERS))
    assert len(ours) > 1000 and ours == theirs
    with zipfile.ZipFile(io.BytesIO(ours)) as zf:
        assert [i.filename for i in zf.infolist()] == [f"{k}.npy" for k in MEMBERS]
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
    with np.load(io.BytesIO(ours)) as z:
        for k, v in MEMBERS.items():
            assert z[k].dtype == v.dtype and np.array_equal(z[k], v), k


def test_a_member_written_block_by_block_is_the_whole_array() -> None:
    q = RNG.normal(size=(1000, 7))
    blocks = [(0, 1), (1, 300), (300, 300), (300, 999), (999, 1000)]  # an empty block too
    streamed = {
        "q": BlockArray(q.shape, "<f8", lambda: (q[a:b] for a, b in blocks)),
        "n": np.int64(3),
    }
    ours, whole, theirs = _same_window(
        lambda fh: write_npz(fh, streamed),
        lambda fh: write_npz(fh, {"q": q, "n": np.int64(3)}),
        _savez({"q": q, "n": np.int64(3)}),
    )
    assert ours == whole == theirs


def test_a_block_array_saved_reads_back_with_np_load(tmp_path: Path) -> None:
    """A :class:`BlockArray` (int32 rows in uneven blocks) and a whole array saved with
    :func:`save_npz` read back by ``np.load`` as the same values, dtype and shape."""
    q = RNG.integers(-(2**31), 2**31 - 1, size=(257, 5), dtype=np.int32)
    cuts = [(0, 3), (3, 3), (3, 100), (100, 257)]  # an empty block too
    rows = BlockArray(q.shape, np.int32, lambda: (q[a:b] for a, b in cuts))
    path = save_npz(tmp_path / "b.npz", {"q": rows, "t": np.linspace(0.0, 1.0, 257)})
    with np.load(path) as z:
        assert z.files == ["q", "t"]
        assert z["q"].dtype == np.int32 and z["q"].shape == (257, 5)
        assert np.array_equal(z["q"], q)
        assert np.array_equal(z["t"], np.linspace(0.0, 1.0, 257))


@pytest.mark.parametrize(("dtype", "version"), [(WIDE, (2, 0))], ids=["header 2.0"])
def test_headers_past_1_0_get_np_saves_version_without_a_warning(dtype, version) -> None:
    a = np.zeros(3, dtype=dtype)
    a[1] = tuple(range(len(dtype.names)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # np.save would warn here
        ours, theirs = _same_window(lambda fh: write_npz(fh, {"a": a}), _savez({"a": a}))
    assert ours == theirs
    with zipfile.ZipFile(io.BytesIO(ours)) as zf, zf.open("a.npy") as f:
        assert np.lib.format.read_magic(f) == version
    with np.load(io.BytesIO(ours), max_header_size=10**6) as z:
        assert z["a"].dtype == dtype and np.array_equal(z["a"], a)


def test_a_header_needing_3_0_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    a = np.zeros(3, dtype=np.dtype([("α", "<f8"), ("b", "<i4")]))
    with pytest.raises(TreeikError, match="field names must be Latin-1"):
        save_npz(tmp_path / "x.npz", {"a": a})
    assert list(tmp_path.iterdir()) == []


def test_blocks_that_do_not_fill_the_shape_are_refused(tmp_path: Path) -> None:
    short = {"q": BlockArray((4, 3), "<f8", lambda: [np.zeros((3, 3))])}
    wide = {"q": BlockArray((4, 3), "<f8", lambda: [np.zeros((4, 4))])}  # right rows, wrong width
    for members in (short, wide):
        with pytest.raises(TreeikError, match=r"q\.npy: \d+ bytes written for shape \(4, 3\)"):
            save_npz(tmp_path / "x.npz", members)
    with pytest.raises(TreeikError, match="object arrays"):
        save_npz(tmp_path / "x.npz", {"o": np.array([None, 1], dtype=object)})
    assert list(tmp_path.iterdir()) == []  # nothing half-written, no temporary left


def test_save_npz_is_atomic_with_ordinary_permissions(tmp_path: Path) -> None:
    path = save_npz(tmp_path / "a.npz", MEMBERS)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask()
    with np.load(path) as z:
        assert np.array_equal(z["q"], MEMBERS["q"])
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


def test_solve_batch_results_are_np_savez_files_read_back_by_rows(tmp_path: Path) -> None:
    """solve-batch's writer (:func:`write_npz_streamed`) is the same writer: np.savez's bytes
    (header 1.0, where it used 2.0 before), rows read back by :class:`NpzRows`."""
    q = RNG.normal(size=(10, 4))
    ok = RNG.random(10) > 0.5
    spans = [(0, 4), (4, 8), (8, 10)]
    path = tmp_path / "result.npz"
    write_npz_streamed(
        path,
        [
            ("q", (10, 4), np.float64, lambda: (q[a:b] for a, b in spans)),
            ("converged", (10,), np.bool_, lambda: (ok[a:b] for a, b in spans)),
        ],
    )
    with zipfile.ZipFile(path) as zf:
        for name, want in (("q.npy", q), ("converged.npy", ok)):
            buf = io.BytesIO()
            np.save(buf, want)
            assert zf.read(name) == buf.getvalue(), name  # np.save's bytes, header 1.0
            assert zf.getinfo(name).compress_type == zipfile.ZIP_STORED
    with NpzRows(path) as z:
        assert np.array_equal(z.rows("q", 3, 9), q[3:9])
        assert np.array_equal(z.rows("converged", 0, 10), ok)
    with pytest.raises(BatchError, match=r"result2\.npz: q\.npy: 96 bytes written"):
        write_npz_streamed(tmp_path / "result2.npz", [("q", (10, 4), np.float64, lambda: [q[:3]])])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]


def test_motion_edited_is_stored_like_motion_npz_member_for_member(tmp_path: Path) -> None:
    """An unedited save is ``motion.npz`` again: the same members in the same order, stored,
    each member's bytes equal (the edits' writer was ``np.savez_compressed``)."""
    from treeik.retarget import load_robot, retarget
    from treeik.retarget.edits import load_clip, save_edited
    from treeik.retarget.output import write_outputs
    from treeik.retarget.synth import make_clip

    res = retarget(make_clip("walk", "cmu", fps=30.0, duration=0.5).motion, load_robot("humanoid"))
    out = write_outputs(res, tmp_path / "walk", plots=False)
    clip = load_clip(out / "motion.npz")
    edited, _ = save_edited(clip, clip.qpos, [], out)
    with zipfile.ZipFile(out / "motion.npz") as a, zipfile.ZipFile(edited) as b:
        assert [i.filename for i in b.infolist()] == [i.filename for i in a.infolist()]
        assert {i.compress_type for i in b.infolist()} == {zipfile.ZIP_STORED}
        for info in a.infolist():
            assert b.read(info.filename) == a.read(info.filename), info.filename
    back = load_clip(edited)
    assert np.array_equal(back.qpos, clip.qpos) and back.fps == clip.fps
