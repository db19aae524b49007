"""Batches against hostile input and interruptions (issue 25): clip names that would reach
OUTDIR itself or another clip's folder, absurd worker counts, an unreachable Ray address, a
killed parent, damaged clips, list files and manifests, quadratic reading of a targets file,
zero base quaternions in q0, and the one atomic writer's permissions."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error, run_cli
from treeik.atomic import make_temp_dir, stage_file, write_atomic
from treeik.batch import Job, Manifest, Task, make_executor, run_batch
from treeik.batch.files import write_bytes_atomic
from treeik.batch.pool import PoolExecutor
from treeik.batch.retarget import clip_seconds, expand_inputs
from treeik.batch.solve import check_targets_file
from treeik.cli import main
from treeik.errors import BatchError
from treeik.model import load_model
from treeik.retarget.samples import sample_clip

WALK = sample_clip()


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_line_exit_2(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in proc.stderr, proc.stderr


# ---------------------------------------------------------------- item 1: output names


@pytest.mark.parametrize(
    ("names", "words"),
    [
        (["walk.bvh", "..bvh"], ["..bvh", "'.'"]),  # would write OUTDIR itself
        (["walk.bvh", "...bvh"], ["...bvh", "'..'"]),  # OUTDIR's parent
        (["sub/..bvh"], ["'.'"]),
        (["a.bvh", "a/b.bvh"], ["a.bvh", "a/b.bvh", "holds"]),  # a/ holds a/b/
        (["manifest.jsonl.bvh"], ["journal", "manifest.jsonl"]),
        (["MANIFEST.JSONL.bvh"], ["journal"]),
        ([".walk.abcdefgh.tmp.bvh", "walk.bvh"], ["hidden"]),  # a writer's leftover name
        (["Walk.bvh", "walk.bvh"], ["would both write"]),  # one folder without case
        (["walk.bvh", "walk.npz"], ["would both write walk/"]),
    ],
)
def test_clip_names_that_reach_other_outputs_are_refused(
    tmp_path: Path, names: list[str], words: list[str]
) -> None:
    for n in names:
        (tmp_path / n).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / n).write_bytes(WALK.read_bytes())
    assert_one_line_error(BatchError, lambda: expand_inputs(str(tmp_path)), *words)


def test_clip_dotdot_does_not_replace_outdir(tmp_path: Path) -> None:
    """The issue's reproduction: ``..bvh`` beside a clip. Refused, OUTDIR untouched."""
    clips, out = tmp_path / "in", tmp_path / "out"
    clips.mkdir()
    out.mkdir()
    (clips / "walk.bvh").write_bytes(WALK.read_bytes())
    (clips / "..bvh").write_bytes(WALK.read_bytes())
    (out / "MINE").write_text("keep\n")
    proc = _cli("retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--workers", "1")
    _one_line_exit_2(proc, "..bvh", "rename the clip")
    assert sorted(p.name for p in out.iterdir()) == ["MINE"]
    assert (out / "MINE").read_text() == "keep\n"


def test_outputs_inside_the_inputs_are_not_read_as_clips(tmp_path: Path) -> None:
    """``treeik retarget data --out data/out`` twice: the second run does not take the first
    run's motion.npz files for clips; a list naming one is refused."""
    data = tmp_path / "data"
    _keypoints(data / "a.npz", 30.0)
    out = data / "out"
    argv = ["retarget", str(data), "--robot", "humanoid", "--out", str(out), "--workers", "1",
            "--no-plots", "--json"]  # fmt: skip
    assert _cli(*argv).returncode == 0
    assert (out / "a" / "motion.npz").is_file()
    again = _cli(*argv)
    assert again.returncode == 0, again.stderr
    summary = json.loads(again.stdout)
    assert (summary["tasks"], summary["skipped"], summary["failed"]) == (1, 1, 0), summary
    listing = tmp_path / "clips.txt"
    listing.write_text("data/out/a/motion.npz\n")
    assert_one_line_error(
        BatchError, lambda: expand_inputs(str(listing), out), "is inside --out", "no input"
    )


def test_solve_batch_refuses_to_write_over_its_targets(tmp_path: Path, capsys) -> None:
    t = tmp_path / "t.npz"
    np.savez(t, E1=np.zeros((3, 3)))
    before = t.read_bytes()
    with pytest.raises(SystemExit) as info:
        main(["solve-batch", str(t), "--robot", "seed_tree", "--out", str(t), "--workers", "1"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1 and "is the targets file" in err, err
    assert t.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npz"]


# ---------------------------------------------------------------- item 3: workers, Ray


class DoubleJob(Job):
    """Doubles each task's payload into OUT/KEY.json (no model: starts in milliseconds)."""

    kind = "double"

    def __init__(self, out: str):
        self.out = out

    def settings(self) -> dict:
        return {}

    def setup(self) -> object:
        return None

    def run(self, state: object, task: Task) -> int:
        return 2 * task.payload

    def commit(self, task: Task, result: int) -> None:
        write_bytes_atomic(Path(self.out) / f"{task.key}.json", json.dumps(result).encode())

    def output_exists(self, task: Task) -> bool:
        return (Path(self.out) / f"{task.key}.json").is_file()


def test_absurd_worker_counts_are_refused(tmp_path: Path, capsys) -> None:
    from treeik.batch.engine import MAX_WORKERS

    for n in ("99999999999999999999", str(MAX_WORKERS + 1), "0", "-3"):
        with pytest.raises(SystemExit) as info:
            main(["retarget", str(WALK), "--robot", "humanoid", "--out", str(tmp_path / "o"),
                  "--workers", n])  # fmt: skip
        err = capsys.readouterr().err
        assert info.value.code == 2 and err.count("\n") == 1, err
        assert f"from 1 to {MAX_WORKERS}" in err and len(err) < 200, err
    assert not (tmp_path / "o").exists()


class HangingJob(DoubleJob):
    """Task "b" opens its output's temporary folder (as a clip's worker does) and hangs."""

    kind = "hanging"

    def output_path(self, task: Task) -> Path:
        return Path(self.out) / task.key

    def run(self, state: object, task: Task) -> int:
        if task.key == "b":
            make_temp_dir(self.output_path(task))
            time.sleep(120)
        return 2 * task.payload


def test_ctrl_c_leaves_no_temporary_folder_of_the_tasks_in_flight(tmp_path: Path) -> None:
    """Before: the busy worker was killed with its ``.b.XXXXXXXX.tmp`` folder left on disk
    (the next run removed it; nothing half-written should stay until then)."""
    tasks = [Task(k, k, 1, i) for i, k in enumerate("ab")]

    def interrupt_once_b_writes(event: str, task: Task, detail: str) -> None:
        if event == "done" and task.key == "a":
            deadline = time.monotonic() + 60
            while not list(tmp_path.glob(".b.*.tmp")):
                assert time.monotonic() < deadline, "task b never opened its folder"
                time.sleep(0.02)
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(HangingJob(str(tmp_path)), tasks, Manifest(tmp_path / "m.jsonl"),
                  make_executor(2), progress=False, on_event=interrupt_once_b_writes)  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "m.jsonl"]


def test_workers_are_capped_at_the_tasks_and_the_cores(tmp_path: Path) -> None:
    assert PoolExecutor(1000).workers == 4 * (os.cpu_count() or 1)  # 4 per core at most
    tasks = [Task(k, k, 1, i) for i, k in enumerate("ab")]
    s = run_batch(DoubleJob(str(tmp_path)), tasks, Manifest(tmp_path / "m.jsonl"),
                  make_executor(64), total=2, progress=False)  # fmt: skip
    assert (s.done, s.workers) == (2, 2)  # two tasks: two workers, not 64


def test_unreachable_ray_address_fails_fast(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    t = tmp_path / "t.npz"
    np.savez(t, E1=np.zeros((3, 3)))
    t0 = time.perf_counter()
    proc = _cli("solve-batch", str(t), "--robot", "seed_tree", "--out", str(tmp_path / "r.npz"),
                "--ray", "127.0.0.1:1", timeout=60)  # fmt: skip
    wall = time.perf_counter() - t0
    _one_line_exit_2(proc, "--ray 127.0.0.1:1", "no Ray cluster reachable")
    assert wall < 30, wall  # Ray alone retries for ever
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npz"]  # no r.parts/


def test_a_ray_address_that_is_not_ray_fails_fast(tmp_path: Path) -> None:
    """A port that accepts connections but is no Ray cluster (a silent listener here): Ray
    would wait for its GCS for ever; treeik says so in seconds."""
    pytest.importorskip("ray")
    t = tmp_path / "t.npz"
    np.savez(t, E1=np.zeros((3, 3)))
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        t0 = time.perf_counter()
        proc = _cli("solve-batch", str(t), "--robot", "seed_tree", "--out",
                    str(tmp_path / "r.npz"), "--ray", f"127.0.0.1:{port}", timeout=90)  # fmt: skip
        wall = time.perf_counter() - t0
    _one_line_exit_2(proc, f"--ray 127.0.0.1:{port}", "does not answer as Ray")
    assert wall < 30, wall
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npz"]


# ---------------------------------------------------------------- item 3d: linear streaming


def _rchar() -> int:
    """Bytes this process read through read(2) so far (Linux's /proc/self/io)."""
    for line in Path("/proc/self/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    raise AssertionError("no rchar in /proc/self/io")


@pytest.mark.skipif(not Path("/proc/self/io").is_file(), reason="reads Linux's /proc")
@pytest.mark.parametrize("compressed", [False, True])
def test_checking_a_targets_file_reads_it_once(tmp_path: Path, compressed: bool) -> None:
    """Bytes read by the streaming check grow with K, not K^2 (a zip member "seeks" by
    reading from its start: reopening it per chunk read 16x the bytes for 4x the rows)."""
    nq = load_model("seed_tree").nq
    read = {}
    for K in (10_000, 40_000):
        path = tmp_path / f"t{K}.npz"
        rows = np.random.default_rng(K).uniform(-1, 1, (K, 3))
        (np.savez_compressed if compressed else np.savez)(path, E1=rows, q0=np.zeros((K, nq)))
        raw = K * (3 + nq) * 8  # [bytes] of the arrays
        before = _rchar()
        info = check_targets_file(path, nq, chunk=64)
        read[K] = _rchar() - before
        assert info.problems == K
        assert read[K] < 3 * raw, (K, read[K], raw)
    assert read[40_000] / read[10_000] < 6, read


def _lying_npz(path: Path, rows: int, fortran: bool = False) -> None:
    """An .npz whose one array's header claims ``rows`` x 3 float64 over 240 bytes of data."""
    import io

    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        head, {"descr": "<f8", "fortran_order": fortran, "shape": (rows, 3)}
    )
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("E1.npy", head.getvalue() + b"\0" * 240)


@pytest.mark.parametrize("kind", ["bad_crc", "rows_1e6", "rows_1e12", "fortran_1e12"])
def test_corrupt_or_lying_targets_headers_are_one_line(tmp_path: Path, capsys, kind: str) -> None:
    t = tmp_path / "t.npz"
    if kind == "bad_crc":
        np.savez(t, E1=np.zeros((10, 3)))
        data = bytearray(t.read_bytes())
        data[data.find(b"\x93NUMPY") + 200] ^= 0xFF  # a stored member's data byte
        t.write_bytes(bytes(data))
        words = ["is damaged", "CRC"]
    else:
        _lying_npz(t, 10**6 if kind == "rows_1e6" else 10**12, fortran=kind.startswith("f"))
        words = ["shorter than its header's shape"]
    out = tmp_path / "out" / "r.npz"
    with pytest.raises(SystemExit) as info:
        main(["solve-batch", str(t), "--robot", "seed_tree", "--out", str(out), "--workers", "1"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1, err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- item 4: a killed parent


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _descendants(pid: int) -> set[int]:
    found, todo = set(), [pid]
    while todo:
        for c in _children(todo.pop()):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads Linux's /proc")
def test_workers_die_with_a_killed_parent(tmp_path: Path) -> None:
    clips, out = tmp_path / "in", tmp_path / "out"
    clips.mkdir()
    for i in range(8):
        (clips / f"walk{i}.bvh").write_bytes(WALK.read_bytes())
    proc = subprocess.Popen(
        [sys.executable, "-m", "treeik", "retarget", str(clips), "--robot", "humanoid",
         "--out", str(out), "--workers", "2", "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:  # until a worker is inside a clip
            if out.is_dir() and any(p.name.endswith(".tmp") for p in out.iterdir()):
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        else:
            raise AssertionError("no clip started within 240 s")
        workers = _descendants(proc.pid)
        assert len(workers) >= 2, workers  # the fork server and its workers
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        done = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
        t0 = time.monotonic()
        while any(_alive(p) for p in workers) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert not [p for p in workers if _alive(p)], "workers outlived their parent"
        _, err = proc.communicate(timeout=10)  # EOF: no process holds the pipe any more
        time.sleep(1.0)  # no clip renamed into place after the kill
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == done
        assert "Traceback" not in err and "BrokenPipeError" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------- item 5: damaged inputs


def _keypoints(path: Path, fps: float, frames: int = 30) -> None:
    from test_batch import write_clip

    write_clip(path, 0.0, frames=frames, fps=fps)


def test_damaged_keypoint_clips_fail_alone(tmp_path: Path) -> None:
    clips, out = tmp_path / "in", tmp_path / "out"
    _keypoints(clips / "good.npz", 30.0)
    _keypoints(clips / "zero_fps.npz", 30.0)
    z = dict(np.load(clips / "zero_fps.npz"))
    np.savez(clips / "zero_fps.npz", **{**z, "fps": np.float64(0.0)})
    _keypoints(tmp_path / "c.npz", 30.0)
    z = dict(np.load(tmp_path / "c.npz"))
    np.savez_compressed(clips / "corrupt.npz", **z)
    data = bytearray((clips / "corrupt.npz").read_bytes())
    with zipfile.ZipFile(clips / "corrupt.npz") as zf:
        info = zf.getinfo("Hips.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + 40 : start + 80] = b"\xff" * 40  # the deflate stream, past the header
    (clips / "corrupt.npz").write_bytes(bytes(data))
    assert clip_seconds(clips / "zero_fps.npz") == 0.0
    assert clip_seconds(clips / "corrupt.npz") >= 0.0  # no exception: ordering only
    proc = _cli("retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--workers",
                "1", "--no-plots", "--json")  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    summary = json.loads(proc.stdout)
    assert (summary["done"], summary["failed"]) == (1, 2), summary
    assert "fps" in summary["failures"]["zero_fps"], summary
    records = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if "key" in rec:
            records.setdefault(rec["key"], []).append(rec["status"])
    assert records["good"] == ["done"]
    assert records["zero_fps"] == ["failed"]  # a bad input fails once, without a retry
    assert (out / "good" / "motion.npz").is_file()


def test_list_file_not_utf8_is_one_line(tmp_path: Path) -> None:
    listing = tmp_path / "clips.txt"
    listing.write_bytes(b"# clips\nwalk.bvh\n\xff\xfe.bvh\n")
    assert_one_line_error(BatchError, lambda: expand_inputs(str(listing)), "clips.txt:3", "UTF-8")


def test_a_damaged_manifest_line_is_redone(tmp_path: Path) -> None:
    tasks = [Task(k, k, 1, i) for i, k in enumerate("abc")]
    m = tmp_path / "m.jsonl"
    s = run_batch(DoubleJob(str(tmp_path)), tasks, Manifest(m), make_executor(1),
                  progress=False)  # fmt: skip
    assert s.done == 3
    lines = m.read_bytes().splitlines(keepends=True)
    damaged = [ln.replace(b'"b"', b'"\xff"') if b'"key": "b"' in ln else ln for ln in lines]
    assert damaged != lines
    m.write_bytes(b"".join(damaged))
    (tmp_path / "b.json").unlink()
    s = run_batch(DoubleJob(str(tmp_path)), tasks, Manifest(m), make_executor(1),
                  progress=False)  # fmt: skip
    assert (s.done, s.skipped) == (1, 2)
    assert json.loads((tmp_path / "b.json").read_text()) == 2


# ---------------------------------------------------------------- item 6: q0 quaternions


@pytest.mark.parametrize("scale", [0.0, 1e-200])
def test_zero_base_quaternion_in_q0_is_refused(tmp_path: Path, capsys, scale: float) -> None:
    model = load_model("humanoid")
    q0 = np.tile(model.home_q(), (4, 1))
    q0[2, 3:7] *= scale  # the free joint's quaternion
    np.savez(tmp_path / "t.npz", pelvis=np.tile([0.0, 0.0, 0.9], (4, 1)), q0=q0)
    out = tmp_path / "out" / "r.npz"
    with pytest.raises(SystemExit) as info:
        main(["solve-batch", str(tmp_path / "t.npz"), "--robot", "humanoid", "--out", str(out),
              "--workers", "1"])  # fmt: skip
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1, err
    assert "q0[2] has a zero quaternion for joint 'root'" in err, err
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- item 13: one atomic writer


def test_written_files_have_ordinary_permissions(tmp_path: Path) -> None:
    from treeik.retarget import save_motion
    from treeik.retarget.synth import make_clip

    old = os.umask(0o022)
    try:
        clip = make_clip("walk", "cmu", fps=30, duration=0.5).motion
        paths = [save_motion(clip, tmp_path / "w.bvh"), save_motion(clip, tmp_path / "w.npz")]
        paths.append(write_atomic(tmp_path / "x.txt", "x"))
        staged = stage_file(tmp_path / "y.bin", lambda fh: fh.write(b"y"))
        paths.append(staged)
        folder = make_temp_dir(tmp_path / "d")
        modes = {p.name: p.stat().st_mode & 0o777 for p in paths}
        assert set(modes.values()) == {0o644}, modes
        assert folder.stat().st_mode & 0o777 == 0o755
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == sorted(
            [staged.name, folder.name]
        )  # nothing else left beside the outputs
    finally:
        os.umask(old)


# ---------------------------------------------------------------- item 14: resume, leftovers


def test_a_clip_missing_an_output_is_redone(tmp_path: Path, capsys) -> None:
    """Both runs in this process (the batch's worker is a process of its own either way)."""
    clips, out = tmp_path / "in", tmp_path / "out"
    _keypoints(clips / "a.npz", 30.0)
    argv = ["retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--workers", "1",
            "--no-plots", "--json"]  # fmt: skip
    code, _, err = run_cli(capsys, argv)
    assert code == 0, err
    before = (out / "a" / "motion.npz").read_bytes()
    (out / "a" / "motion.npz").unlink()  # metrics.json stays
    code, stdout, err = run_cli(capsys, argv)
    assert code == 0, err
    summary = json.loads(stdout)
    assert (summary["done"], summary["skipped"]) == (1, 0), summary
    assert (out / "a" / "motion.npz").read_bytes() == before  # bit-identical


def test_single_clip_run_removes_a_killed_runs_leftover(tmp_path: Path) -> None:
    out = tmp_path / "out"
    leftover = make_temp_dir(out)  # the writer's temporary folder, as a kill leaves it
    (leftover / "motion.npz").write_bytes(b"half")
    other = tmp_path / ".unrelated.abcdefgh.tmp"
    other.mkdir()
    proc = _cli("retarget", str(WALK), "--robot", "humanoid", "--out", str(out), "--no-plots",
                "--json")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert not leftover.exists() and other.is_dir()
    assert (out / "motion.npz").is_file()
