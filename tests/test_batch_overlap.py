"""A pool worker puts a task's outputs in place in a background writer while it computes the
next task (issue 24 item 2): the writes overlap the next solve, the writer holds one task at a
time, a task's ``done`` record follows its outputs, a writer's error is that task's failure, and
a worker killed (or a run interrupted) while it writes leaves no half-written output."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from treeik.batch import Job, Manifest, Task, make_executor, run_batch
from treeik.batch.files import atomic_path
from treeik.batch.jobs import overlaps
from treeik.batch.manifest import read_records
from treeik.batch.retarget import RetargetJob, clip_tasks
from treeik.errors import BatchError
from treeik.retarget import save_motion
from treeik.retarget.output import output_files
from treeik.retarget.samples import sample_clip
from treeik.retarget.synth import make_clip


def _log(folder: Path, word: str) -> None:
    with open(folder / "log", "a", encoding="utf-8") as f:
        f.write(word + "\n")


def _logged(folder: Path) -> list[str]:
    path = folder / "log"
    return path.read_text(encoding="utf-8").split() if path.exists() else []


def _wait_for(folder: Path, word: str, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while word not in _logged(folder):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


class OverlapJob(Job):
    """Each task's output file is written by its ``finish()``, which waits (up to ``wait_s``)
    until the worker has started the next task: so it can only be whole when the two overlap.

    ``fail``: keys whose writes raise (OSError, or a BatchError for keys in ``bad``);
    ``kill``: a key whose first write SIGKILLs the worker mid-write (once the next task
    runs); ``hold``: keys whose write never ends on its own."""

    kind = "overlap"
    unit = "task"

    def __init__(self, out: str, keys: str, wait_s: float = 10.0, **how: str):
        self.out, self.keys, self.wait_s = out, keys, wait_s
        self.fail, self.bad = how.get("fail", ""), how.get("bad", "")
        self.kill, self.hold = how.get("kill", ""), how.get("hold", "")

    def settings(self) -> dict:
        return {}

    def setup(self) -> None:
        return None

    def output_path(self, task: Task) -> Path:
        return Path(self.out) / f"{task.key}.json"

    def run(self, state: None, task: Task) -> int:
        result, finish = self.run_overlapped(state, task)
        finish()
        return result

    def run_overlapped(self, state: None, task: Task):
        folder = Path(self.out)
        _log(folder, f"run-{task.key}")
        later = self.keys[self.keys.index(task.key) + 1 :]

        def finish() -> None:
            _log(folder, f"write-{task.key}")
            with atomic_path(self.output_path(task)) as tmp:
                tmp.write_text(json.dumps(2 * task.payload))
                if later:  # the worker's next task starts while this one is written
                    _wait_for(folder, f"run-{later[0]}", self.wait_s)
                marker = folder / f"killed-{task.key}"
                if task.key in self.kill and not marker.exists():
                    marker.touch()
                    os.kill(os.getpid(), signal.SIGKILL)
                if task.key in self.hold:
                    _wait_for(folder, "never", self.wait_s)
                if task.key in self.bad:
                    raise BatchError(f"bad output for {task.key}")
                if task.key in self.fail:
                    raise OSError(f"disk full writing {task.key}")
            _log(folder, f"written-{task.key}")

        return 2 * task.payload, finish

    def commit(self, task: Task, result: int) -> None:
        pass  # the worker renamed its output into place

    def output_exists(self, task: Task) -> bool:
        return self.output_path(task).is_file()


def _tasks(keys: str) -> list[Task]:
    return [Task(k, k, 1, i) for i, k in enumerate(keys)]


def test_a_task_s_writes_overlap_the_next_task_one_at_a_time(tmp_path: Path) -> None:
    """Before: the worker wrote each output before its reply, so the next task never started
    during a write (each write waited its 10 s out, the log in strict sequence)."""
    missing: list[str] = []  # outputs not in place when their task was recorded done

    def look(event: str, task: Task, detail: str) -> None:
        if event == "done" and not (tmp_path / f"{task.key}.json").is_file():
            missing.append(task.key)

    s = run_batch(OverlapJob(str(tmp_path), "abc"), _tasks("abc"), Manifest(tmp_path / "m.jsonl"),
                  make_executor(1), progress=False, on_event=look)  # fmt: skip
    assert (s.done, s.failed, s.retried) == (3, 0, 0) and missing == []
    log = _logged(tmp_path)
    assert log.index("run-b") < log.index("written-a")  # a's write overlapped b's solve
    assert log.index("run-c") < log.index("written-b")
    # One task in the writer: b was handed over (and c sent) only once a was in place.
    assert log.index("written-a") < log.index("write-b")
    assert log.index("written-a") < log.index("run-c")
    assert [json.loads((tmp_path / f"{k}.json").read_text()) for k in "abc"] == [0, 2, 4]
    records = read_records(tmp_path / "m.jsonl")
    assert [records[k]["status"] for k in "abc"] == ["done"] * 3


def test_a_writer_s_error_is_its_task_s_failure(tmp_path: Path) -> None:
    """A write's error is recorded as its task's, in the same one line as a run's: retried once
    (an OSError), or failed at once (a TreeikError: the input's fault); no output left."""
    job = OverlapJob(str(tmp_path), "abcd", wait_s=0.5, fail="b", bad="c")
    s = run_batch(job, _tasks("abcd"), Manifest(tmp_path / "m.jsonl"), make_executor(1),
                  progress=False)  # fmt: skip
    assert (s.done, s.failed, s.retried) == (2, 2, 1)
    assert s.failures == {"b": "OSError: disk full writing b", "c": "BatchError: bad output for c"}
    records = read_records(tmp_path / "m.jsonl")
    assert [(records[k]["status"], records[k]["attempts"]) for k in "abcd"] == [
        ("done", 1), ("failed", 2), ("failed", 1), ("done", 1)
    ]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "d.json", "log", "m.jsonl"]


def test_a_worker_killed_while_writing_charges_both_its_tasks(tmp_path: Path) -> None:
    """Killed while its writer held a and it computed b: both are retried, a's half-written
    file is removed. Before: the worker held one task at a time (a's write waited 10 s for b,
    which never came) and one retry was charged."""
    s = run_batch(OverlapJob(str(tmp_path), "abc", kill="a"), _tasks("abc"),
                  Manifest(tmp_path / "m.jsonl"), make_executor(1), progress=False)  # fmt: skip
    assert (s.done, s.failed, s.retried) == (3, 0, 2)
    records = read_records(tmp_path / "m.jsonl")
    assert [records[k]["attempts"] for k in "abc"] == [2, 2, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.json", "b.json", "c.json", "killed-a", "log", "m.jsonl"
    ]  # fmt: skip
    assert [json.loads((tmp_path / f"{k}.json").read_text()) for k in "abc"] == [0, 2, 4]


def test_ctrl_c_while_a_task_is_written_leaves_nothing_half_written(tmp_path: Path) -> None:
    """Interrupted while a's writer holds its temporary file (and b runs): the worker is killed,
    a's temporary file removed, a not recorded done. Before: b was dispatched only after a's
    write ended (no write was in flight to interrupt)."""

    def interrupt_while_a_writes(event: str, task: Task, detail: str) -> None:
        if event == "dispatch" and task.key == "b":
            assert _wait_for(tmp_path, "write-a", 10), "a's write never started"
            deadline = time.monotonic() + 10
            while not list(tmp_path.glob(".a.json.*.tmp")):
                assert time.monotonic() < deadline, "a never opened its file"
                time.sleep(0.01)
            raise KeyboardInterrupt

    job = OverlapJob(str(tmp_path), "ab", wait_s=30, hold="a")
    with pytest.raises(KeyboardInterrupt):
        run_batch(job, _tasks("ab"), Manifest(tmp_path / "m.jsonl"), make_executor(1),
                  progress=False, on_event=interrupt_while_a_writes)  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log", "m.jsonl"]
    assert read_records(tmp_path / "m.jsonl") == {}


def test_a_clip_s_folder_goes_in_place_when_it_is_finished(tmp_path: Path) -> None:
    """The retarget job's two steps: the solve leaves the clip's temporary folder empty and its
    output folder absent; ``finish()`` writes the files, renames the folder, times the write."""
    out = tmp_path / "out"
    job = RetargetJob(robot="humanoid", out_dir=str(out))
    result, finish = job.run_overlapped(job.setup(), Task("walk", "x", 1, (sample_clip(), None)))
    assert finish is not None and not (out / "walk").exists()
    (tmp,) = out.glob(".walk.*.tmp")
    assert list(tmp.iterdir()) == [] and result["timing"]["write_s"] == 0.0
    finish()
    assert sorted(p.name for p in out.iterdir()) == ["walk"]
    assert sorted(p.name for p in (out / "walk").iterdir()) == sorted(output_files(None, False))
    assert result["timing"]["write_s"] > 0.0
    assert json.loads((out / "walk" / "metrics.json").read_text())["frames"] > 0


class _OwnRun(RetargetJob):
    """A user's retarget job that overrides only ``run``: it notes each clip in its folder and
    its record (the worker's process id)."""

    def run(self, state: Any, task: Task) -> dict[str, Any]:
        result = super().run(state, task)  # the folder is in place when it returns
        (self.clip_dir(task) / "note.txt").write_text(str(os.getpid()), encoding="utf-8")
        return {**result, "own_run": os.getpid()}

    def record(self, result: Any) -> dict[str, Any]:
        return {**super().record(result), "own_run": result.get("own_run", 0)}


def test_a_subclass_s_own_run_is_called_by_pool_workers(tmp_path: Path) -> None:
    """A pool of 2 workers calls a RetargetJob subclass's own ``run`` for every clip (its note
    in each folder and record). Before: the workers called RetargetJob's ``run_overlapped``,
    which bypassed it (no note, no ``own_run``)."""
    clips = tmp_path / "clips"
    clips.mkdir()
    for i in range(3):
        save_motion(make_clip("walk", "cmu", fps=120, duration=0.4 + 0.1 * i).motion,
                    clips / f"walk_{i}.bvh")  # fmt: skip
    out = tmp_path / "out"
    tasks = clip_tasks(clips, sorted(clips.glob("*.bvh")), carry=False)
    s = run_batch(_OwnRun(robot="humanoid", out_dir=str(out)), tasks, Manifest(out / "m.jsonl"),
                  make_executor(2), progress=False)  # fmt: skip
    assert (s.workers, s.done, s.failed) == (2, 3, 0)
    records = read_records(out / "m.jsonl")
    assert sorted(records) == ["walk_0", "walk_1", "walk_2"]
    for key, r in records.items():
        assert r["own_run"] > 0 and r["own_run"] != os.getpid()  # a worker's, not the parent's
        assert (out / key / "note.txt").read_text(encoding="utf-8") == str(r["own_run"])
        assert (out / key / "motion.npz").is_file()


def test_which_jobs_overlap() -> None:
    """Overlapped: a job whose ``run_overlapped`` is defined with or below its ``run``; not: one
    whose ``run`` is overridden below it (its ``run`` would be bypassed)."""

    class Probe(OverlapJob):
        def run_overlapped(self, state: None, task: Task):
            return super().run_overlapped(state, task)

    assert overlaps(RetargetJob(robot="humanoid", out_dir="x"))
    assert overlaps(OverlapJob("x", "ab")) and overlaps(Probe("x", "ab"))
    assert not overlaps(_OwnRun(robot="humanoid", out_dir="x"))


class GcJob(Job):
    """Each task reports its worker's collector: the objects frozen at start-up, whether it is
    on, and whether a reference cycle the task drops is still collected."""

    kind = "gc"
    unit = "task"

    def settings(self) -> dict:
        return {}

    def setup(self) -> list[int]:
        return list(range(1000))  # start-up state, as a worker's model and solver

    def run(self, state: list[int], task: Task) -> dict[str, Any]:
        import gc
        import weakref

        class Node:
            pass

        a, b = Node(), Node()
        a.other, b.other = b, a  # a cycle: only the collector frees it
        alive = weakref.ref(a)
        del a, b
        gc.collect()
        return {"frozen": gc.get_freeze_count(), "on": gc.isenabled(), "freed": alive() is None}

    def commit(self, task: Task, result: Any) -> None:
        self.results.append(result)

    def output_exists(self, task: Task) -> bool:
        return False


def test_a_pool_worker_freezes_its_start_up_objects_and_still_collects(tmp_path: Path) -> None:
    """A pool worker's objects from before its first task are left out of later collections
    (gc.freeze: a clip's young-generation passes scanned them), and the collector still runs
    and frees a task's cycles."""
    job = GcJob()
    job.results = []
    s = run_batch(job, [Task(f"t{i}", str(i), 1, i) for i in range(3)],
                  Manifest(tmp_path / "m.jsonl"), make_executor(1), progress=False)  # fmt: skip
    assert s.done == 3 and len(job.results) == 3
    for r in job.results:
        assert r["frozen"] > 1000 and r["on"] and r["freed"]
