"""Streaming long clips (issue 24 item 4): a BVH read in blocks is the whole file's motion; a
clip retargeted in chunks is the unchunked retarget (qpos to 1e-9, targets and contacts to
the bit); a real ``treeik retarget --chunk-s`` killed mid-clip resumes after its last complete
chunk and ends with the uninterrupted run's outputs; bad input is one line, nothing left."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from treeik.retarget import load_robot, retarget
from treeik.retarget.bvh import open_bvh_stream, read_bvh
from treeik.retarget.metrics import slide_figures, stance_slides
from treeik.retarget.samples import sample_clip
from treeik.retarget.stream import (
    LEFT_OUT,
    STREAM_METRICS,
    read_journal,
    retarget_stream,
    work_dir,
)
from treeik.retarget.synth import make_clip

REAL_CMU = sample_clip()  # 120 frames of CMU 12_01, with a leading calibration frame
SLIDES = ("stance_slide_p95_m", "stance_slide_max_m", "stance_drift_max_m")


@pytest.fixture(scope="module")
def walk_bvh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 25 s synthetic walk at 120 Hz (3001 frames) as BVH, in CMU units."""
    from treeik.retarget.bvh import write_bvh

    path = tmp_path_factory.mktemp("stream") / "walk.bvh"
    write_bvh(make_clip("walk", "cmu", fps=120, duration=25.0).motion, path, unit="cmu")
    return path


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], capture_output=True, text=True, timeout=timeout
    )


def test_blocks_of_a_bvh_read_as_the_whole_file(walk_bvh: Path) -> None:
    whole = read_bvh(walk_bvh)
    src = open_bvh_stream(walk_bvh)
    blocks = list(src.blocks(333))
    assert [len(b) for b in blocks[:-1]] == [333] * (len(blocks) - 1)
    assert src.n_frames == whole.n_frames == sum(len(b) for b in blocks)
    assert src.fps == whole.fps
    part = src.motion(np.concatenate(blocks[3:5]), 3 * 333)
    assert np.array_equal(part.positions, whole.positions[999:1665])
    assert np.array_equal(part.rotations, whole.rotations[999:1665])
    assert np.array_equal(part.offsets, whole.offsets)


def _same_outputs(result: object, out: Path, tol: float = 1e-9) -> None:
    z = np.load(out / "motion.npz")
    assert z["qpos"].shape == result.qpos.shape  # type: ignore[attr-defined]
    assert np.abs(z["qpos"] - result.qpos).max() <= tol  # type: ignore[attr-defined]
    assert np.array_equal(z["keypoints"], result.keypoints)  # type: ignore[attr-defined]
    assert np.array_equal(z["contacts"], result.contacts)  # type: ignore[attr-defined]
    assert np.abs(z["robot_points"] - result.robot_points).max() <= tol  # type: ignore[attr-defined]
    assert list(z["joint_names"]) == result.joint_names  # type: ignore[attr-defined]
    assert float(z["fps"]) == result.fps  # type: ignore[attr-defined]


def _same_metrics(streamed: dict, unchunked: dict) -> None:
    for k in STREAM_METRICS:
        a, b = streamed[k], unchunked[k]
        if isinstance(b, dict):
            assert a.keys() == b.keys()
            for n in b:
                assert a[n] == pytest.approx(b[n], rel=1e-9, abs=1e-12), (k, n)
        else:
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9), k
    for k in ("frames", "calibration_frames", "keypoints", "failed_ticks", "orientation_targets"):
        assert streamed[k] == unchunked[k], k
    assert streamed["streamed"]["left_out"] == list(LEFT_OUT) == []
    for k in SLIDES:  # slides of ~0.1 mm: to the points' rounding (~1e-12 m), not to 1e-9 m
        assert streamed[k] == pytest.approx(unchunked[k], rel=1e-9, abs=1e-11), k


def _slides_are_their_points(streamed: dict, out: Path) -> None:
    """The streamed slides and drift are the whole clip's function of the very points written:
    exactly (a seam's stance, even one resumed from a chunk file, carried over)."""
    z = np.load(out / "motion.npz")
    contacts = z["contacts"]  # all False for the keypoints that are no contact points
    slides, drift, _ = stance_slides(z["robot_points"], contacts, np.ones(contacts.shape[1], bool))
    assert {k: streamed[k] for k in SLIDES} == slide_figures(slides, drift)


def test_a_walk_chunked_at_500_frames_is_the_unchunked_retarget(walk_bvh: Path, tmp_path):
    robot = load_robot("humanoid")
    whole = retarget(read_bvh(walk_bvh), robot, sole_passes=0)  # a stream solves once
    m = retarget_stream(walk_bvh, robot, tmp_path / "out", chunk_s=500 / 120, sole_passes=0)
    # 3001 frames: 5 chunks of 500, the last of 501 (a 1-frame tail joins it)
    assert m["streamed"]["chunks"] == 6 and m["streamed"]["chunk_frames"] == 500
    _same_outputs(whole, tmp_path / "out")
    _same_metrics(m, whole.metrics)
    _slides_are_their_points(m, tmp_path / "out")
    assert m["contact_phases"] >= 40  # the chunk boundaries cut through contacts
    assert not work_dir(tmp_path / "out").exists()
    csv = np.loadtxt(tmp_path / "out" / "motion.csv", delimiter=",", skiprows=1)
    assert csv.shape == (whole.qpos.shape[0], whole.qpos.shape[1] + 1)
    assert np.allclose(csv[:, 1:], whole.qpos, rtol=1e-8, atol=1e-12)  # 9 significant digits
    assert np.allclose(csv[:, 0], np.arange(csv.shape[0]) / whole.fps, rtol=1e-8, atol=0)


def test_a_real_take_with_a_calibration_frame_chunked_at_30_frames(tmp_path):
    robot = load_robot("humanoid")
    whole = retarget(read_bvh(REAL_CMU), robot, sole_passes=0)  # a stream solves once
    assert whole.metrics["calibration_frames"] == 1
    m = retarget_stream(REAL_CMU, robot, tmp_path / "out", chunk_s=0.25, sole_passes=0)
    assert m["streamed"]["chunks"] == 4
    _same_outputs(whole, tmp_path / "out")
    _same_metrics(m, whole.metrics)


def test_a_stopped_stream_resumes_from_its_last_chunk(walk_bvh: Path, tmp_path):
    robot = load_robot("humanoid")
    out = tmp_path / "out"
    assert retarget_stream(walk_bvh, robot, out, chunk_s=2.0, stop_after=5, sole_passes=0) is None
    assert not out.exists()
    journal = read_journal(work_dir(out) / "journal.txt")
    assert [(r["chunk"], r["passes"]) for r in journal] == [(j, 0) for j in range(5)]
    m = retarget_stream(walk_bvh, robot, out, chunk_s=2.0, sole_passes=0)
    assert m["streamed"]["resumed_at_chunk"] == 5
    whole = retarget(read_bvh(walk_bvh), robot, sole_passes=0)  # a stream solves once
    # Stances open at the resumed seam (frame 1200): their touchdown read from chunk 4's file.
    assert (whole.contacts[1199] & whole.contacts[1200]).any()
    _same_outputs(whole, out)
    _same_metrics(m, whole.metrics)
    _slides_are_their_points(m, out)
    # Another chunk length is another job: it starts afresh.
    m = retarget_stream(walk_bvh, robot, out, chunk_s=3.0, stop_after=1, sole_passes=0)
    m = retarget_stream(walk_bvh, robot, out, chunk_s=2.5, sole_passes=0)
    assert m["streamed"]["resumed_at_chunk"] == 0


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_killed_retarget_command_resumes_and_ends_as_an_uninterrupted_run(tmp_path):
    # 20 s in 0.5 s chunks: 40 chunks, killed after 10 or more (resumed mid-clip either way).
    clip = tmp_path / "walk20.bvh"
    from treeik.retarget.bvh import write_bvh

    write_bvh(make_clip("walk", "cmu", fps=120, duration=20.0).motion, clip, unit="cmu")
    out, ref = tmp_path / "out", tmp_path / "ref"
    # Solved once: 0.5 s chunks with the passes' 2 s margins would re-solve each frame 9 times
    # (a resume with the passes: test_stream_passes.py).
    argv = ["retarget", str(clip), "--robot", "humanoid", "--chunk-s", "0.5", "--json",
            "--sole-passes", "0"]  # fmt: skip
    journal = work_dir(out) / "journal.txt"
    proc = subprocess.Popen(
        [sys.executable, "-m", "treeik", *argv, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:  # until some chunks are done
            if journal.is_file() and len(journal.read_text().split()) >= 10:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.01)
        else:
            raise AssertionError("no chunk done within 240 s")
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    done = len(journal.read_text().split())
    assert 10 <= done < 40 and not out.exists()  # killed mid-clip (40 chunks)
    again = _cli(*argv, "--out", str(out))
    assert again.returncode == 0, again.stderr
    m = json.loads(again.stdout)
    assert m["streamed"]["resumed_at_chunk"] >= done
    plain = _cli(*argv, "--out", str(ref))
    assert plain.returncode == 0, plain.stderr
    r = json.loads(plain.stdout)
    assert r["streamed"]["resumed_at_chunk"] == 0
    a, b = np.load(out / "motion.npz"), np.load(ref / "motion.npz")
    assert a["qpos"].shape == (2401, b["qpos"].shape[1])
    assert np.abs(a["qpos"] - b["qpos"]).max() <= 1e-9
    for key in ("keypoints", "contacts"):
        assert np.array_equal(a[key], b[key]), key
    # 9 significant digits: a 1e-12 difference may turn the last one
    csv_a = np.loadtxt(out / "motion.csv", delimiter=",", skiprows=1)
    csv_b = np.loadtxt(ref / "motion.csv", delimiter=",", skiprows=1)
    assert np.allclose(csv_a, csv_b, rtol=1e-8, atol=1e-12)
    for k in STREAM_METRICS:
        assert m[k] == pytest.approx(r[k], rel=1e-9, abs=1e-9), k
    assert not work_dir(out).exists()


def test_bad_input_to_a_streamed_retarget_is_one_line(tmp_path, walk_bvh: Path, capsys):
    """The command's own refusals, run in this process (``treeik``'s main, as a new process runs
    it: no new process needed to read one stderr line and an exit code)."""
    lines = walk_bvh.read_text().splitlines()
    cut = tmp_path / "cut.bvh"
    cut.write_text("\n".join(lines[:-10]) + "\n")  # 10 frames fewer than declared
    out = tmp_path / "out"
    for argv, words in (
        ([str(cut)], ["cut.bvh", "fewer than the 3001 declared"]),
        ([str(walk_bvh), "--start", "1"], ["--chunk-s", "--start"]),
        ([str(walk_bvh), "--viz"], ["--chunk-s", "--viz"]),
        ([str(walk_bvh), "--format", "csv"], ["--chunk-s", "--format other than treeik"]),
        ([str(tmp_path / "x.npz")], ["--chunk-s streams BVH files"]),
    ):
        argv = ["retarget", *argv, "--robot", "humanoid", "--out", str(out), "--chunk-s", "1"]
        code, _, err = run_cli(capsys, argv)
        assert code == 2, err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith("treeik retarget: error: ")
        for w in words:
            assert w in err, err
        assert not out.exists() and not work_dir(out).exists()
    code, _, err = run_cli(
        capsys, ["retarget", str(walk_bvh), "--robot", "humanoid", "--chunk-s", "0"]
    )
    assert code == 2 and "--chunk-s (retarget setting chunk_s) must be a number > 0" in err, err


#: Runs the CLI's main and prints its peak resident memory (VmHWM [kB]) last on stderr. Not
#: ru_maxrss: across fork and exec that keeps the forking parent's size (here the test's).
_MEASURED = (
    "import sys; from treeik.cli import main; rc = main(sys.argv[1:]); "
    "hwm = open('/proc/self/status').read().split('VmHWM:')[1].split()[0]; "
    "print(hwm, file=sys.stderr); sys.exit(rc)"
)


def _peak_rss_mb(argv: list[str]) -> float:
    """The peak resident memory of a real ``treeik`` process [MB]."""
    res = subprocess.run(
        [sys.executable, "-c", _MEASURED, *argv], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    return int(res.stderr.split()[-1]) / 1024


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="reads Linux's /proc")
def test_streamed_memory_does_not_grow_with_the_clip(tmp_path):
    from treeik.retarget.bvh import write_bvh

    # A first run compiles the QP kernels when their cache is cold (after a source change):
    # hundreds of MB that would be measured in whichever run came first.
    _peak_rss_mb(["retarget", str(REAL_CMU), "--robot", "humanoid", "--json",
                  "--out", str(tmp_path / "warm"), "--chunk-s", "1"])  # fmt: skip
    rss = {}
    for seconds in (20, 140):
        clip = tmp_path / f"walk{seconds}.bvh"
        write_bvh(make_clip("walk", "cmu", fps=120, duration=seconds).motion, clip, unit="cmu")
        common = ["retarget", str(clip), "--robot", "humanoid", "--json", "--no-plots"]
        rss["stream", seconds] = _peak_rss_mb([*common, "--out", str(tmp_path / f"s{seconds}"),
                                               "--chunk-s", "5"])  # fmt: skip
        rss["whole", seconds] = _peak_rss_mb([*common, "--out", str(tmp_path / f"w{seconds}")])
    # Measured 2026-12-23, twice (20 s -> 140 s): unchunked 312-325 -> 550-554 MB (~14 kB a
    # frame); streamed in 5 s chunks 277-290 -> 290-293 MB (the plan's bytes a frame, and
    # the allocator's run-to-run ~10 MB).
    assert rss["whole", 140] - rss["whole", 20] > 150, rss
    assert rss["stream", 140] - rss["stream", 20] < 40, rss
