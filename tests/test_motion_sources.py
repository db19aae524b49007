"""The registry of motion formats (treeik.retarget.sources): one entry per format gives its
suffixes, reader, clip length from the header, writer and streaming reader, and every reader of
motion files (load_motion, save_motion, the batch's folder search and clip ordering, the CLI's
help and --chunk-s) goes through it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error
from treeik.batch.retarget import clip_seconds, expand_inputs, longest_first
from treeik.errors import MotionError
from treeik.retarget import Motion, load_motion, save_motion, sources
from treeik.retarget.bvh import read_bvh
from treeik.retarget.samples import sample_clip

HOP = sample_clip("cmu_131_03_hop.bvh")  # 9.2 s at 120 Hz


def _read_pts(path: Path) -> Motion:
    """A test format: 'fps F' then one line per frame, x y z of points a and b [m]."""
    lines = Path(path).read_text().splitlines()
    P = np.array([[float(x) for x in line.split()] for line in lines[1:]]).reshape(-1, 2, 3)
    offsets = np.array([P[0, 0], P[0, 1] - P[0, 0]])  # b's parent is a
    return Motion(("a", "b"), (-1, 0), offsets, P, None, float(lines[0].split()[1]), str(path))


def _pts_seconds(path: Path) -> float:
    with open(path) as f:
        fps = float(f.readline().split()[1])
        return (sum(1 for _ in f) - 1) / fps  # the lines are counted, no number is read


def _write_pts(motion: Motion, path: Path) -> Path:
    rows = [" ".join(f"{x:.17g}" for x in frame.ravel()) for frame in motion.positions]
    Path(path).write_text(f"fps {motion.fps:g}\n" + "\n".join(rows) + "\n")
    return Path(path)


def _pts_file(path: Path, frames: int, fps: float = 30.0) -> Path:
    t = np.arange(frames) / fps
    P = np.stack([np.c_[t, 0 * t, 0 * t + 1.0], np.c_[t, 0 * t, 0 * t + 1.5]], axis=1)
    rows = "\n".join(" ".join(f"{x:.17g}" for x in f.ravel()) for f in P)
    path.write_text(f"fps {fps:g}\n{rows}\n")
    return path


@pytest.fixture
def pts_format():
    """The test format registered for one test, forgotten afterwards."""
    src = sources.register_source(
        sources.Source("pts", "test points", _read_pts, _pts_seconds, write=_write_pts)
    )
    yield src
    del sources._REGISTERED["pts"]


def test_the_package_modules_are_the_formats() -> None:
    """Each module of treeik/retarget/sources is a format: bvh and npz today, with their
    suffixes, and only bvh streams (the one format with a block reader)."""
    folder = Path(sources.__file__).parent
    modules = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    assert sources.names() == modules == ["bvh", "npz"]
    assert sources.suffixes() == (".bvh", ".npz")
    assert [n for n in sources.names() if sources.get(n).stream] == ["bvh"]
    assert sources.for_path("X/WALK.BVH").name == "bvh"  # the suffix without case
    assert_one_line_error(MotionError, lambda: sources.for_path("a.c3d"),
                          "a.c3d", "unknown motion file type '.c3d'", ".bvh or .npz")  # fmt: skip
    assert_one_line_error(MotionError, lambda: sources.get("c3d"), "formats: bvh, npz")


def test_a_registered_format_is_read_written_found_and_ordered(tmp_path, pts_format) -> None:
    """One Source: load_motion and save_motion read and write it, a batch finds its files in
    a folder and orders them by the length its header gives."""
    (tmp_path / "d" / "sub").mkdir(parents=True)
    short = _pts_file(tmp_path / "d" / "short.pts", 31)
    long = _pts_file(tmp_path / "d" / "sub" / "long.pts", 91)
    (tmp_path / "d" / "notes.txt").write_text("not a clip")
    m = load_motion(short)
    assert m.n_frames == 31 and m.fps == 30.0 and m.duration == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(m.positions[-1], [[1.0, 0, 1.0], [1.0, 0, 1.5]], atol=1e-12)
    copy = save_motion(m, tmp_path / "copy.pts")
    assert np.array_equal(load_motion(copy).positions, m.positions)
    root, files = expand_inputs(str(tmp_path / "d"))
    assert root == tmp_path / "d" and files == [short, long]  # sorted
    assert clip_seconds(short) == pytest.approx(1.0) and clip_seconds(long) == pytest.approx(3.0)
    assert longest_first([short, long]) == [long, short]
    assert ".pts" in sources.suffixes()
    assert_one_line_error(MotionError, lambda: load_motion(short, unit="cm"),
                          "short.pts", "pts files take no option 'unit'", "takes none")  # fmt: skip
    assert_one_line_error(MotionError, lambda: save_motion(m, tmp_path / "o.pts", digits=3),
                          "o.pts", "writing pts", "digits")  # fmt: skip
    assert not (tmp_path / "o.pts").exists()
    assert_one_line_error(MotionError, lambda: sources.open_stream(short),
                          "pts files are read whole, not streamed (streamed: bvh)")  # fmt: skip


def test_register_source_refuses_what_is_taken() -> None:
    def again(name: str, suffixes: tuple[str, ...] = ()) -> sources.Source:
        return sources.register_source(
            sources.Source(name, "x", _read_pts, _pts_seconds, suffixes=suffixes)
        )

    assert_one_line_error(MotionError, lambda: again("bvh"), "'bvh' exists already")
    assert_one_line_error(MotionError, lambda: again("mocap", (".BVH",)),
                          "suffix '.bvh' is read by 'bvh' already")  # fmt: skip
    assert_one_line_error(MotionError, lambda: again("x", ("bvh",)), "must be like '.ext'")
    assert_one_line_error(MotionError, lambda: sources.register_source("bvh"),  # type: ignore[arg-type]
                          "expected a Source, got str")  # fmt: skip
    assert sources.names() == ["bvh", "npz"]  # nothing half-registered


def test_options_a_format_does_not_take_are_refused(tmp_path) -> None:
    """Before, up= went to a keypoint file unread; now every option the format does not
    declare is one line, and None means not given (as the CLI passes --unit)."""
    npz = tmp_path / "k.npz"
    save_motion(load_motion(HOP).slice(0.0, 0.1), npz)
    assert load_motion(npz, unit=None, up=None).n_frames == 13
    for key in ("unit", "scale", "up"):
        assert_one_line_error(MotionError, lambda k=key: load_motion(npz, **{k: "z"}),
                              f"npz files take no option {key!r}", "it takes none")  # fmt: skip
    assert_one_line_error(MotionError, lambda: load_motion(HOP, fps=30),
                          "bvh files take no option 'fps'", "it takes scale, unit, up")  # fmt: skip
    assert load_motion(HOP, unit="cmu").n_frames == read_bvh(HOP, unit="cmu").n_frames


def _bvh_with_header(src: Path, dest: Path, frames_line: str, time_line: str) -> Path:
    text = src.read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.strip().upper() == "MOTION")
    text[i + 1], text[i + 2] = frames_line, time_line
    dest.write_text("\n".join(text) + "\n")
    return dest


def test_clip_length_comes_from_the_readers_own_header_check(tmp_path) -> None:
    """One BVH header parser: the batch's clip length agrees with read_bvh on every header
    read_bvh accepts (before, a second parser gave 0 s for 'frames: N' in lower case) and is 0
    for every header it refuses (before, 'Frames: 1_102' was read as 1,102 frames)."""
    m = read_bvh(HOP)
    assert clip_seconds(HOP) == pytest.approx(m.n_frames / m.fps, rel=1e-12)  # 9.2 s
    assert clip_seconds(HOP) == pytest.approx(1102 * 0.0083333, rel=1e-12)  # its header
    lower = _bvh_with_header(HOP, tmp_path / "lower.bvh", "frames: 1102", "frame time: 0.01")
    assert read_bvh(lower).n_frames == 1102
    assert clip_seconds(lower) == pytest.approx(11.02, rel=1e-12)
    underscore = _bvh_with_header(
        HOP, tmp_path / "u.bvh", "Frames: 1_102", "Frame Time: 0.008333333"
    )
    assert_one_line_error(MotionError, lambda: read_bvh(underscore), "not a whole number")
    assert clip_seconds(underscore) == 0.0


def test_cli_help_lists_the_formats_and_chunk_s_asks_the_registry(tmp_path) -> None:
    """The help names the package's formats by suffix (the folder's modules, listed before
    anything heavy is imported); --chunk-s refuses a format without a block reader by the
    registry's word."""
    out = subprocess.run(
        [sys.executable, "-m", "treeik", "retarget", "--help"],
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout  # fmt: skip
    assert "its format by suffix: .bvh, .npz" in " ".join(out.split()), out
    npz = tmp_path / "k.npz"
    save_motion(load_motion(HOP).slice(0.0, 0.1), npz)
    res = subprocess.run(
        [sys.executable, "-m", "treeik", "retarget", str(npz), "--robot", "humanoid",
         "--chunk-s", "1", "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "--chunk-s streams BVH files, not k.npz" in res.stderr
    assert not (tmp_path / "o").exists()
