"""treeik.batch and ``treeik solve-batch``: the process pool and Ray give the serial results,
a worker killed mid-task costs one retry, an interrupted run resumes, failures are recorded."""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import pickle
import signal
import socket
from pathlib import Path

import mink
import numpy as np
import pytest

from conftest import assert_one_line_error
from treeik import errors
from treeik.batch import Job, Manifest, Task, make_executor, run_batch, solve_batch
from treeik.batch.files import atomic_path, write_bytes_atomic
from treeik.batch.manifest import read_records
from treeik.batch.npz import NpzRows
from treeik.batch.pool import PoolExecutor
from treeik.cli import main
from treeik.model import load_model, rotation_to_wxyz
from treeik.solvers import make_solver, make_target, newton_jit

FRAMES = ("E1", "E2", "E3")
K, CHUNK = 24, 5  # 5 tasks, the last one short


def _subclasses(cls: type) -> list[type]:
    return [cls, *(s for c in cls.__subclasses__() for s in _subclasses(c))]


@pytest.mark.parametrize("cls", _subclasses(errors.TreeikError), ids=lambda c: c.__name__)
def test_project_errors_pickle_as_themselves(cls: type[errors.TreeikError]) -> None:
    exc = cls("frame 'E9' is not in model 'seed_tree'")
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls and str(back) == str(exc)


@pytest.fixture(scope="module")
def targets_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """K full-pose problems (FK of random in-limit configurations) with random starts."""
    model = load_model("seed_tree")
    rng = np.random.default_rng(7)
    lo, hi = model.lower_upper()
    lo, hi = np.maximum(lo, -2.0), np.minimum(hi, 2.0)
    goals, starts = rng.uniform(lo, hi, (K, model.nq)), rng.uniform(lo, hi, (K, model.nq))
    rows: dict[str, list[np.ndarray]] = {f: [] for f in FRAMES}
    for q in goals:
        T = model.fk(q, list(FRAMES))
        for f in FRAMES:
            rows[f].append(np.r_[T[f][:3, 3], rotation_to_wxyz(T[f][:3, :3])])
    rows["E3"] = [r[:3] for r in rows["E3"]]  # one position-only frame
    path = tmp_path_factory.mktemp("targets") / "targets.npz"
    np.savez(path, q0=starts, **{f: np.array(v) for f, v in rows.items()})
    return path


@pytest.fixture(scope="module")
def serial(targets_file: Path) -> dict[str, np.ndarray]:
    """The same problems solved one by one in this process, without treeik.batch."""
    model = load_model("seed_tree")
    solver = make_solver("qp", model)
    z = np.load(targets_file)
    out: dict[str, list] = {"q": [], "converged": [], "iterations": [], "errors_position": []}
    for k in range(K):
        targets = [
            make_target(f, z[f][k, :3], z[f][k, 3:] if z[f].shape[1] == 7 else None) for f in FRAMES
        ]
        res = solver.solve(targets, z["q0"][k])
        out["q"].append(res.q)
        out["converged"].append(res.converged)
        out["iterations"].append(res.iterations)
        out["errors_position"].append([res.errors[f].position for f in FRAMES])
    return {k: np.array(v) for k, v in out.items()}


def assert_same_as_serial(result: Path, serial: dict[str, np.ndarray]) -> None:
    with np.load(result) as z:
        assert z["solved"].all()
        assert list(z["frames"]) == list(FRAMES)
        for key, want in serial.items():
            # The same solves, up to rounding: the QP's terms run uncompiled for a process's
            # first 0.25 s of work and compiled after (the same function; a new worker and
            # this test's process switch at different problems), and daqp warm-starts from
            # the previous solve. Measured: 1.3e-14 at most.
            if want.dtype.kind == "f":
                np.testing.assert_allclose(z[key], want, rtol=0, atol=1e-12, err_msg=key)
            else:
                np.testing.assert_array_equal(z[key], want, err_msg=key)
        assert np.isnan(z["errors_rotation"][:, 2]).all()  # E3 is position-only
        assert (z["time_s"] > 0).all()
    assert serial["converged"].mean() > 0.8  # the problems are real ones, mostly solved


def test_pool_equals_serial(targets_file: Path, serial: dict, tmp_path: Path) -> None:
    out = tmp_path / "result.npz"
    s = solve_batch(targets_file, "seed_tree", out, executor=make_executor(2), chunk=CHUNK)
    assert (s.done, s.failed, s.skipped, s.retried, s.units_done) == (5, 0, 0, 0, K)
    assert s.task_cpu_s > 0 and s.commit_s > 0  # measured in the workers, and here
    assert_same_as_serial(out, serial)
    assert out.stat().st_mode & 0o044 == 0o044  # readable by others, as files normally are
    records = read_records(tmp_path / "result.parts" / "manifest.jsonl")
    assert sorted(records) == [f"chunk-{i:06d}" for i in range(5)]
    assert {r["status"] for r in records.values()} == {"done"}
    assert {r["worker"] for r in records.values()} == {"pool-0", "pool-1"}
    # A second run finds everything done and only reassembles the result.
    s2 = solve_batch(targets_file, "seed_tree", out, executor=make_executor(2), chunk=CHUNK)
    assert (s2.done, s2.skipped, s2.units_skipped) == (0, 5, K)
    assert_same_as_serial(out, serial)


def test_killed_worker_is_retried(targets_file: Path, serial: dict, tmp_path: Path) -> None:
    """SIGKILL of the worker that was just handed chunk 2: that chunk alone runs again."""
    killed: list[str] = []

    def kill_on_dispatch(event: str, task: Task, detail: str) -> None:
        if event == "dispatch" and task.key == "chunk-000002" and not killed:
            killed.append(detail)
            os.kill(int(detail.rsplit(":", 1)[1]), signal.SIGKILL)

    out = tmp_path / "result.npz"
    s = solve_batch(
        targets_file,
        "seed_tree",
        out,
        executor=make_executor(2),
        chunk=CHUNK,
        on_event=kill_on_dispatch,
    )
    assert killed and (s.done, s.failed, s.retried) == (5, 0, 1)
    records = read_records(tmp_path / "result.parts" / "manifest.jsonl")
    assert records["chunk-000002"]["attempts"] == 2
    assert all(r["attempts"] == 1 for k, r in records.items() if k != "chunk-000002")
    journal = (tmp_path / "result.parts" / "manifest.jsonl").read_text()
    assert "signal 9" in journal  # the retry line says how the worker died
    assert_same_as_serial(out, serial)


def test_interrupted_run_resumes(targets_file: Path, serial: dict, tmp_path: Path) -> None:
    def stop_after_two(event: str, task: Task, detail: str) -> None:
        if event == "done" and len(done) == 1:
            raise KeyboardInterrupt
        if event == "done":
            done.append(task.key)

    done: list[str] = []
    out = tmp_path / "result.npz"
    with pytest.raises(KeyboardInterrupt):
        solve_batch(
            targets_file,
            "seed_tree",
            out,
            executor=make_executor(2),
            chunk=CHUNK,
            on_event=stop_after_two,
        )
    assert not out.exists()  # no half result
    parts = tmp_path / "result.parts"
    records = read_records(parts / "manifest.jsonl")
    assert sum(r["status"] == "done" for r in records.values()) == 2
    assert not [p for p in parts.iterdir() if p.name.startswith(".")]  # no temporary left
    # What a parent killed mid-write would leave (SIGKILL skips the clean-up): gone at the rerun.
    killed = [parts / ".chunk-000003.npz.abcdefgh.tmp", tmp_path / ".result.npz.k2j3h4l5.tmp"]
    for f in killed:
        f.write_bytes(b"half")
    s = solve_batch(targets_file, "seed_tree", out, executor=make_executor(2), chunk=CHUNK)
    assert (s.skipped, s.done, s.failed) == (2, 3, 0)
    assert [f for f in killed if f.exists()] == []
    assert_same_as_serial(out, serial)


class FlakyJob(Job):
    """Doubles a number; fails on two keys: with treeik's own error and with mink's."""

    kind = "flaky"

    def __init__(self, out: str):
        self.out = out

    def settings(self) -> dict:
        return {}

    def setup(self) -> object:
        return load_model("seed_tree").mj

    def run(self, state: object, task: Task) -> int:
        if task.key == "bad":
            raise errors.TargetError("target 'E1': position must be 3 finite numbers")
        if task.key == "mink":
            raise mink.NotWithinConfigurationLimits(0, 1.5, -1.0, 1.0, state)
        return 2 * task.payload

    def commit(self, task: Task, result: int) -> None:
        write_bytes_atomic(Path(self.out) / f"{task.key}.json", json.dumps(result).encode())

    def output_exists(self, task: Task) -> bool:
        return (Path(self.out) / f"{task.key}.json").is_file()


def test_failures_are_retried_once_then_recorded(tmp_path: Path) -> None:
    """An unexpected error (mink's) is retried once; a bad input (TargetError) fails at once."""
    tasks = [Task(k, k, 1, i) for i, k in enumerate(["a", "bad", "b", "mink", "c"])]
    s = run_batch(
        FlakyJob(str(tmp_path)),
        tasks,
        Manifest(tmp_path / "m.jsonl"),
        make_executor(2),
        progress=False,
    )
    assert (s.done, s.failed, s.retried) == (3, 2, 1)
    assert s.failures["bad"] == "TargetError: target 'E1': position must be 3 finite numbers"
    # mink's exception does not survive pickling: it arrives as a BatchError naming it.
    assert s.failures["mink"].startswith("BatchError: NotWithinConfigurationLimits:")
    assert [json.loads((tmp_path / f"{k}.json").read_text()) for k in "abc"] == [0, 4, 8]
    records = read_records(tmp_path / "m.jsonl")
    assert records["bad"]["status"] == "failed" and records["bad"]["attempts"] == 1
    assert records["mink"]["status"] == "failed" and records["mink"]["attempts"] == 2


def test_a_worker_gets_its_next_task_before_the_parent_commits(tmp_path: Path) -> None:
    events: list[tuple[str, str]] = []
    tasks = [Task(k, k, 1, i) for i, k in enumerate("abc")]
    s = run_batch(FlakyJob(str(tmp_path)), tasks, Manifest(tmp_path / "m.jsonl"),
                  make_executor(1), progress=False,
                  on_event=lambda e, t, d: events.append((e, t.key)))  # fmt: skip
    assert s.done == 3
    # One worker: each reply's commit ("done") comes after the next task went out.
    assert events == [("dispatch", "a"), ("dispatch", "b"), ("done", "a"), ("dispatch", "c"),
                      ("done", "b"), ("done", "c")]  # fmt: skip
    assert [json.loads((tmp_path / f"{k}.json").read_text()) for k in "abc"] == [0, 2, 4]


class DyingJob(Job):
    """Writes its output atomically; the first attempt at key "b" is SIGKILLed mid-write."""

    kind = "dying"

    def __init__(self, out: str):
        self.out = out

    def settings(self) -> dict:
        return {}

    def setup(self) -> None:
        return None

    def output_path(self, task: Task) -> Path:
        return Path(self.out) / f"{task.key}.json"

    def run(self, state: None, task: Task) -> int:
        with atomic_path(self.output_path(task)) as tmp:
            tmp.write_text(json.dumps(2 * task.payload))
            marker = Path(self.out) / "killed-once"
            if task.key == "b" and not marker.exists():
                marker.touch()
                os.kill(os.getpid(), signal.SIGKILL)
        return 2 * task.payload

    def commit(self, task: Task, result: int) -> None:
        pass  # the worker renamed its output into place

    def output_exists(self, task: Task) -> bool:
        return self.output_path(task).is_file()


def test_a_dead_workers_half_written_output_is_removed(tmp_path: Path) -> None:
    tasks = [Task(k, k, 1, i) for i, k in enumerate("abc")]
    s = run_batch(DyingJob(str(tmp_path)), tasks, Manifest(tmp_path / "m.jsonl"),
                  make_executor(2), progress=False)  # fmt: skip
    assert (s.done, s.failed, s.retried) == (3, 0, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.json", "b.json", "c.json", "killed-once", "m.jsonl"
    ]  # fmt: skip
    assert [json.loads((tmp_path / f"{k}.json").read_text()) for k in "abc"] == [0, 2, 4]


class KernelsJob(Job):
    """Reports, from the worker, how its POE and QP solvers ran their first solves."""

    kind = "kernels"

    def settings(self) -> dict:
        return {}

    def setup(self) -> object:
        return load_model("seed_tree")

    def run(self, state: object, task: Task) -> dict:
        from treeik.solvers import newton_jit, qp_jit

        for name in ("poe", "qp"):
            make_solver(name, state).solve([make_target("E1", [-0.395, 3.376, 6.883])])
        kernels = {"poe": newton_jit.KERNEL, "qp": qp_jit.KERNEL}
        return {k: (v.loaded(), v.python_seconds) for k, v in kernels.items()}

    def commit(self, task: Task, result: dict) -> None:
        self.seen = result  # the parent's copy: run_batch commits in this process

    def output_exists(self, task: Task) -> bool:
        return False


@pytest.mark.skipif(not newton_jit.available(), reason="compiled kernels unavailable")
def test_a_worker_runs_compiled_kernels_from_its_first_task(tmp_path: Path) -> None:
    """No quarter second of Python per worker before Numba loads mid-task: a long-lived worker
    loads the compiled kernels at their first call (one-off: in its start-up or first task)."""
    job = KernelsJob()
    s = run_batch(job, [Task("t", "t", 1, None)], Manifest(tmp_path / "m.jsonl"),
                  make_executor(1), progress=False)  # fmt: skip
    assert s.done == 1
    assert job.seen == {"poe": (True, 0.0), "qp": (True, 0.0)}


def test_npz_rows_read_slices_without_loading(tmp_path: Path) -> None:
    a = np.arange(7000.0).reshape(1000, 7)
    np.savez(tmp_path / "s.npz", a=a, f=np.asfortranarray(a))
    np.savez_compressed(tmp_path / "c.npz", a=a)
    for name in ("s.npz", "c.npz"):
        with NpzRows(tmp_path / name) as z:
            np.testing.assert_array_equal(z.rows("a", 990, 1005), a[990:])
            np.testing.assert_array_equal(z.rows("a", 3, 5), a[3:5])
    with NpzRows(tmp_path / "s.npz") as z:
        np.testing.assert_array_equal(z.rows("f", 10, 12), a[10:12])


@pytest.mark.parametrize(
    ("arrays", "words"),
    [
        ({"E1": np.zeros((4, 4))}, ["'E1'", "shape (4, 4)", "(K, 3) or (K, 7)"]),
        ({"E1": np.zeros((4, 3)), "E2": np.zeros((5, 3))}, ["different row counts"]),
        ({"E1": np.array([[0, 0, 0], [0, np.nan, 0]])}, ["E1[1] is not finite"]),
        ({"E1": np.zeros((2, 7))}, ["E1[0] has a zero quaternion"]),
        ({"E1": np.zeros((2, 3)), "q0": np.zeros((2, 4))}, ["'q0'", "(K, 9) start"]),
        ({"E9": np.zeros((2, 3))}, ["unknown frame 'E9'"]),
        ({"com": np.zeros((2, 3))}, ["cannot track the com"]),  # with --solver poe below
    ],
)
def test_bad_targets_one_line_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], arrays: dict, words: list[str]
) -> None:
    np.savez(tmp_path / "t.npz", **arrays)
    out = tmp_path / "out" / "r.npz"
    solver = "poe" if "com" in arrays else "qp"
    argv = [
        "solve-batch",
        str(tmp_path / "t.npz"),
        "--robot",
        "seed_tree",
        "--out",
        str(out),
        "--solver",
        solver,
    ]
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.count("\n") == 1, err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "out").exists()


# Many clips: keypoint files (issue 15's format) of a CMU-named skeleton walking forward.
REST = {  # [m], Z up: a CMU clip's first frame
    "Hips": [0.0, 0.0, 0.915],
    "Spine1": [-0.009, -0.005, 1.125],
    "Head": [-0.04, -0.003, 1.329],
    "LeftUpLeg": [0.063, 0.119, 0.825],
    "LeftLeg": [0.063, 0.113, 0.489],
    "LeftFoot": [0.063, 0.105, 0.037],
    "LeftToeBase": [0.175, 0.105, 0.021],
    "RightUpLeg": [0.063, -0.105, 0.825],
    "RightLeg": [0.063, -0.099, 0.48],
    "RightFoot": [0.063, -0.092, 0.042],
    "RightToeBase": [0.173, -0.091, 0.027],
    "LeftArm": [-0.033, 0.201, 1.17],
    "LeftForeArm": [-0.033, 0.476, 1.131],
    "LeftHand": [-0.033, 0.625, 1.11],
    "RightArm": [-0.035, -0.222, 1.153],
    "RightForeArm": [-0.035, -0.481, 1.117],
    "RightHand": [-0.035, -0.641, 1.094],
}


def write_clip(path: Path, phase: float, frames: int = 45, fps: float = 30.0) -> None:
    t = np.arange(frames)[:, None] / fps
    arrays: dict[str, np.ndarray] = {"fps": np.float64(fps)}
    for name, p in REST.items():
        xyz = np.array(p) + t * [0.3, 0.0, 0.0]  # forward at 0.3 m/s
        if name.endswith(("Hand", "ForeArm")):  # arms swing, each clip at its own phase
            xyz[:, 0] += 0.05 * np.sin(2 * np.pi * t[:, 0] + phase)
        arrays[name] = xyz
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("treeik.retarget.keypoints", reason="needs retarget-io's reader")
    root = tmp_path_factory.mktemp("clips")
    for name, phase in (("a.npz", 0.0), ("b.npz", 1.0), ("sub/c.npz", 2.0)):
        write_clip(root / name, phase)
    write_clip(root / "broken.npz", 0.0)
    z = dict(np.load(root / "broken.npz"))
    z["LeftHand"][5, 1] = np.nan
    np.savez(root / "broken.npz", **z)
    return root


def test_retarget_many_clips_equal_serial(clips: Path, tmp_path: Path, capsys) -> None:
    from treeik.retarget import retarget_file

    out = tmp_path / "out"
    argv = [
        "retarget",
        str(clips),
        "--robot",
        "humanoid",
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-plots",
        "--json",
    ]
    assert main(argv) == 1  # one clip fails, the others are done
    summary = json.loads(capsys.readouterr().out)
    # The broken clip is a bad input (MotionError): it fails once, without a retry.
    assert (summary["done"], summary["failed"], summary["retried"]) == (3, 1, 0)
    reason = summary["failures"]["broken"]
    assert reason.startswith("MotionError: ") and str(clips / "broken.npz") in reason, reason
    records = read_records(out / "manifest.jsonl")
    assert records["sub/c"]["frames"] == 45 and records["sub/c"]["limit_violations"] == 0
    for key in ("a", "b", "sub/c"):
        serial = tmp_path / "serial" / key
        retarget_file(clips / f"{key}.npz", "humanoid", None, serial, plots=False)
        with np.load(out / key / "motion.npz") as got, np.load(serial / "motion.npz") as want:
            np.testing.assert_allclose(got["qpos"], want["qpos"], rtol=0, atol=1e-12)
        assert sorted(p.name for p in (out / key).iterdir()) == [
            "metrics.json",
            "motion.csv",
            "motion.npz",
        ]
    assert not (out / "broken").exists()
    # What a run killed mid-write leaves (a worker's temporary folder, a folder moved aside)
    # goes at the next run; entries that are not a clip's are left alone.
    leftovers = [out / ".a.k2j3h4l5.tmp", out / "sub" / ".c.old-4242", out / ".broken.abcdefgh.tmp"]
    for d in leftovers:
        d.mkdir()
        (d / "motion.npz").write_bytes(b"half")
    strangers = [out / ".notes.abcdefgh.tmp", out / "notes.txt", out / ".a.tmp"]
    for f in strangers:
        f.write_text("mine")
    # The rerun skips the three done clips and tries the failed one again.
    assert main(argv) == 1
    again = json.loads(capsys.readouterr().out)
    assert (again["skipped"], again["done"], again["failed"]) == (3, 0, 1)
    assert [d for d in leftovers if d.exists()] == []
    assert [f.read_text() for f in strangers] == ["mine"] * 3


def test_retarget_inputs_glob_and_list(clips: Path, tmp_path: Path) -> None:
    from treeik.batch.retarget import expand_inputs

    root, files = expand_inputs(str(clips / "*.npz"))
    assert root == clips and [f.name for f in files] == ["a.npz", "b.npz", "broken.npz"]
    listing = tmp_path / "clips.txt"
    listing.write_text(f"# two clips\n{clips / 'a.npz'}\n\n{clips / 'sub' / 'c.npz'}  # c\n")
    assert expand_inputs(str(listing))[1] == [clips / "a.npz", clips / "sub" / "c.npz"]
    listing.write_text("missing.bvh\n")
    assert_one_line_error(errors.BatchError, lambda: expand_inputs(str(listing)), "clips.txt:1")
    assert_one_line_error(
        errors.BatchError, lambda: expand_inputs(str(tmp_path / "*.bvh")), "matches no motion files"
    )


def test_clips_run_longest_first_lengths_from_headers(clips: Path, tmp_path: Path) -> None:
    from treeik.batch.retarget import clip_seconds, longest_first
    from treeik.retarget import save_motion
    from treeik.retarget.synth import make_clip

    long_npz = tmp_path / "long.npz"
    write_clip(long_npz, 0.0, frames=90)  # 3 s at 30 Hz
    bvh = tmp_path / "walk.bvh"
    save_motion(make_clip("walk", "cmu", fps=120, duration=2.0).motion, bvh)
    frames = int(bvh.read_text().split("Frames:")[1].split()[0])
    assert clip_seconds(bvh) == pytest.approx(frames / 120, rel=1e-6)
    assert clip_seconds(clips / "a.npz") == pytest.approx(45 / 30)
    junk = tmp_path / "junk.bvh"
    junk.write_text("HIERARCHY\nROOT Hips\n")  # no MOTION header: its worker says why
    assert clip_seconds(junk) == 0.0
    order = longest_first([junk, clips / "a.npz", bvh, long_npz, clips / "b.npz"])
    assert order == [long_npz, bvh, clips / "a.npz", clips / "b.npz", junk]


class _RemotePool(PoolExecutor):
    """The process pool as if its workers were on other machines (no shared file system)."""

    local = False


def test_remote_workers_get_clip_bytes_and_send_outputs(clips: Path, tmp_path: Path) -> None:
    from treeik.batch.retarget import retarget_batch

    listing = tmp_path / "two.txt"
    listing.write_text(f"{clips / 'a.npz'}\n{clips / 'sub' / 'c.npz'}\n")
    sent: list[object] = []

    def look(event: str, task: Task, detail: str) -> None:
        if event == "dispatch":
            sent.append(task.payload[1])

    local, remote = tmp_path / "local", tmp_path / "remote"
    s = retarget_batch(str(listing), "humanoid", remote, executor=_RemotePool(2), plots=False,
                       progress=False, on_event=look)  # fmt: skip
    assert (s.done, s.failed) == (2, 0) and all(isinstance(b, bytes) for b in sent)
    sent.clear()
    retarget_batch(str(listing), "humanoid", local, executor=make_executor(1), plots=False,
                   progress=False, on_event=look)  # fmt: skip
    assert sent == [None, None]  # a local worker reads the clip itself
    for key in ("a", "c"):
        got = sorted(p.name for p in (remote / key).iterdir())
        assert got == sorted(p.name for p in (local / key).iterdir()) == [
            "metrics.json", "motion.csv", "motion.npz"
        ]  # fmt: skip
        with np.load(remote / key / "motion.npz") as a, np.load(local / key / "motion.npz") as b:
            np.testing.assert_array_equal(a["qpos"], b["qpos"])
    assert not [p for p in local.iterdir() if p.name.startswith(".")]  # no temporary left


# Ray: a local cluster on this machine. The first test lets the command start and stop its own;
# the fixture then starts one for the rest of the module, as a user's script would.


def test_ray_local_cluster_from_the_command(
    targets_file: Path, serial: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import ray

    out = tmp_path / "result.npz"
    argv = [
        "solve-batch",
        str(targets_file),
        "--robot",
        "seed_tree",
        "--out",
        str(out),
        "--chunk",
        str(CHUNK),
        "--workers",
        "2",
        "--ray",
        "--json",
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert (summary["executor"], summary["done"], summary["converged"]) == (
        "ray",
        5,
        int(serial["converged"].sum()),
    )
    assert captured.err == ""
    assert not ray.is_initialized()  # the run's own cluster is stopped after it
    assert_same_as_serial(out, serial)


def _descendants(root: int) -> set[int]:
    """``root`` and every process below it (Ray's servers and workers are the driver's)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue  # exited meanwhile
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo += children.get(pid, [])
    return out


def _listening(pids: set[int]) -> list[tuple[str, int, str]]:
    """(address, port, process name) of every TCP socket in LISTEN state that ``pids`` hold."""
    owner: dict[str, int] = {}
    for pid in pids:
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            with contextlib.suppress(OSError):
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    owner[link[8:-1]] = pid
    out = []
    for table, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A" or fields[9] not in owner:  # 0A: LISTEN
                continue
            host, port = fields[1].split(":")
            raw = b"".join(bytes.fromhex(host[i : i + 8])[::-1] for i in range(0, len(host), 8))
            name = Path(f"/proc/{owner[fields[9]]}/comm").read_text().strip()
            out.append((socket.inet_ntop(family, raw), int(port, 16), name))
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").is_file(), reason="reads Linux's /proc")
def test_ray_local_cluster_listens_on_loopback_only(targets_file: Path, tmp_path: Path) -> None:
    """Every server of the cluster ``--ray`` starts (GCS, raylet, object manager, agents, the
    workers' and the driver's gRPC servers) binds 127.0.0.1, not every interface."""
    seen: list[tuple[str, int, str]] = []

    def look(event: str, task: Task, detail: str) -> None:
        if event == "done" and not seen:  # the cluster and its actors are up
            seen.extend(_listening(_descendants(os.getpid())))

    s = solve_batch(
        targets_file,
        "seed_tree",
        tmp_path / "r.npz",
        executor=make_executor(2, use_ray=True),
        chunk=CHUNK,
        on_event=look,
    )
    assert s.done == 5
    names = {n for _, _, n in seen}
    assert {"gcs_server", "raylet"} <= names, seen  # the servers were seen at all
    print(sorted(seen))  # pytest -s shows them
    wide = [x for x in seen if not _loopback(x[0])]
    assert wide == [], wide


def _loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1, a v6 socket on v4 loopback
    return (mapped or ip).is_loopback


@pytest.fixture(scope="module")
def ray_cluster():
    import ray

    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def test_ray_killed_actor_is_retried(
    ray_cluster, targets_file: Path, serial: dict, tmp_path: Path
) -> None:
    killed: list[str] = []

    def kill_on_dispatch(event: str, task: Task, detail: str) -> None:
        if event == "dispatch" and task.key == "chunk-000001" and not killed:
            killed.append(detail)
            os.kill(int(detail.rsplit(":", 1)[1]), signal.SIGKILL)

    out = tmp_path / "result.npz"
    s = solve_batch(
        targets_file,
        "seed_tree",
        out,
        executor=make_executor(2, use_ray=True),
        chunk=CHUNK,
        on_event=kill_on_dispatch,
    )
    assert killed and (s.executor, s.done, s.failed, s.retried) == ("ray", 5, 0, 1)
    records = read_records(tmp_path / "result.parts" / "manifest.jsonl")
    assert records["chunk-000001"]["attempts"] == 2
    assert ray_cluster.is_initialized()  # a cluster the run did not start is left running
    assert_same_as_serial(out, serial)


def test_a_real_clusters_address_passes_the_reachability_check(ray_cluster) -> None:
    """The probe that refuses a port that is not Ray (tests/test_batch_safety.py) lets a real
    cluster's GCS through: it answers HTTP/2's preface with a SETTINGS frame."""
    from treeik.batch.ray_cluster import check_reachable

    check_reachable(ray_cluster.get_runtime_context().gcs_address, timeout=10)
