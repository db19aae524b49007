"""Run a job's tasks on an executor: resume, one retry, outputs committed, progress and summary.

The loop keeps every worker busy with one task, reading the task stream only as fast as workers
free up (bounded memory). Workers that replied get their next task before the parent commits
the replies (writes outputs, appends the manifest): a worker never waits for the parent's
writes. A worker that puts its outputs in place in the background replies twice (``writing``,
then ``written``: :class:`~treeik.batch.jobs.Writer`); the task is settled by the second, so
its ``done`` record follows its outputs. A task recorded done with the same inputs and
settings, whose outputs are on disk, is skipped. A task whose worker dies, or that fails with
an unexpected error, is retried once; failing again, it is recorded failed with its reason
and the batch goes on. A bad input (a :class:`~treeik.errors.TreeikError` raised by the task)
fails at once: it would fail the same way again.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from treeik.batch.files import remove_leftovers
from treeik.batch.jobs import Job, Reply, Task
from treeik.batch.manifest import Manifest
from treeik.errors import BatchError
from treeik.progress import progress_bar

#: Attempts per task: the first and one retry (after a worker death or an unexpected error;
#: a bad input fails the same way twice, so a TreeikError is not retried).
MAX_ATTEMPTS = 2

#: ``--workers`` above this is refused as a typo (each worker is a process of ~40 MB).
MAX_WORKERS = 1024
#: Local workers per CPU at most: the tasks are CPU-bound, more only share the cores.
WORKERS_PER_CPU = 4


def local_worker_cap() -> int:
    """The most workers a batch starts on this machine: :data:`WORKERS_PER_CPU` per CPU."""
    return WORKERS_PER_CPU * (os.cpu_count() or 1)


#: ``on_event(event, task, detail)``: ``dispatch`` (detail: the worker), ``done``, ``retry``,
#: ``failed`` (detail: the reason). Tests use it to kill a worker mid-task or interrupt a run.
EventHook = Callable[[str, Task, str], None]


class Executor(Protocol):
    name: str
    workers: int

    def limit(self, tasks: int) -> None: ...
    def start(self, job: Job) -> None: ...
    def free(self) -> int: ...
    def busy(self) -> int: ...
    def submit(self, task: Task) -> str: ...
    def wait(self) -> list[Reply]: ...
    def close(self) -> None: ...


@dataclass
class Summary:
    """What a batch run did. Throughput counts the units (problems, clips) run now, not skipped."""

    executor: str
    workers: int
    tasks: int = 0
    done: int = 0
    failed: int = 0
    skipped: int = 0
    retried: int = 0
    units_done: int = 0
    units_skipped: int = 0
    wall_s: float = 0.0  # [s] from the first dispatch to the last reply
    task_seconds: float = 0.0  # [s] summed over the workers' task times (successful attempts)
    task_cpu_s: float = 0.0  # [s] the same in CPU time: below task_seconds when cores are shared
    commit_s: float = 0.0  # [s] the parent's time writing outputs and manifest lines
    failures: dict[str, str] = field(default_factory=dict)

    @property
    def throughput(self) -> float:
        """Units per second of wall time [1/s]."""
        return self.units_done / self.wall_s if self.wall_s > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "executor": self.executor,
            "workers": self.workers,
            "tasks": self.tasks,
            "done": self.done,
            "failed": self.failed,
            "skipped": self.skipped,
            "retried": self.retried,
            "units_done": self.units_done,
            "units_skipped": self.units_skipped,
            "wall_s": self.wall_s,
            "task_seconds": self.task_seconds,
            "task_cpu_s": self.task_cpu_s,
            "commit_s": self.commit_s,
            "throughput_per_s": self.throughput,
            "failures": dict(self.failures),
        }

    def line(self, unit: str) -> str:
        """One line for humans."""
        text = (
            f"{self.done} done, {self.failed} failed, {self.skipped} skipped "
            f"({self.retried} retried) on {self.executor} x{self.workers}: "
            f"{self.units_done} {unit}s in {self.wall_s:.2f} s, {self.throughput:.1f} {unit}s/s"
        )
        return text


def run_batch(
    job: Job,
    tasks: Iterable[Task],
    manifest: Manifest,
    executor: Executor,
    *,
    total: int | None = None,
    total_units: int | None = None,
    progress: bool = True,
    on_event: EventHook | None = None,
) -> Summary:
    """Run ``tasks`` of ``job`` on ``executor``, recording each in ``manifest`` (opened here).

    Returns the :class:`Summary`; a failed task is in ``summary.failures``, not raised. Ctrl-C
    stops the workers; what was committed stays done for the next run.
    """
    summary = Summary(executor.name, executor.workers)
    emit = on_event or (lambda *_: None)
    bar = progress_bar(
        total_units,
        unit=job.unit,
        desc=f"{job.kind} [{executor.name} x{executor.workers}]",
        enabled=progress,
    )
    retries: deque[Task] = deque()
    pending: deque[Reply] = deque()  # replies not yet settled
    running: dict[str, Task] = {}  # dispatched, not settled (written ones too)
    writing: dict[str, Reply] = {}  # computed; their outputs still being put in place
    attempts: dict[str, int] = {}
    stream = iter(tasks)
    exhausted = False
    t_first: float | None = None
    t_last = 0.0
    started = False
    with manifest.open(job), bar:
        try:
            while True:
                while (not started or executor.free()) and (retries or not exhausted):
                    if retries:
                        task = retries.popleft()
                    else:
                        task = next(stream, None)
                        if task is None:
                            exhausted = True
                            break
                        summary.tasks += 1
                        if manifest.is_done(task) and job.output_exists(task):
                            summary.skipped += 1
                            summary.units_skipped += task.units
                            bar.update(task.units)
                            continue
                    if not started:  # workers start only when a task needs one
                        if total is not None:  # no more workers than tasks left to run
                            executor.limit(max(1, total - summary.skipped))
                        executor.start(job)
                        started = True
                        summary.workers = executor.workers  # a Ray cluster's CPUs, once known
                        t_first = time.perf_counter()
                    attempts[task.key] = attempts.get(task.key, 0) + 1
                    running[task.key] = task
                    emit("dispatch", task, executor.submit(task))
                if not started or not (executor.busy() or pending):
                    break
                if not pending:
                    pending.extend(executor.wait())
                    t_last = time.perf_counter()
                    continue  # the freed workers get their next task before the parent writes
                reply = _settled(pending.popleft(), writing)
                if reply is None:
                    continue
                task = running.pop(reply.key)
                n = attempts[task.key]
                if reply.died and (where := job.output_path(task)) is not None:
                    remove_leftovers([where])  # what the dead worker was writing
                if reply.ok:
                    t_commit = time.perf_counter()
                    job.commit(task, reply.result)  # outputs in place before the record
                    manifest.record(
                        task,
                        "done",
                        n,
                        reply.seconds,
                        worker=reply.worker,
                        extra=job.record(reply.result),
                    )
                    summary.commit_s += time.perf_counter() - t_commit
                    summary.done += 1
                    summary.units_done += task.units
                    summary.task_seconds += reply.seconds
                    summary.task_cpu_s += reply.cpu_s
                    bar.update(task.units)
                    emit("done", task, reply.worker)
                elif n < MAX_ATTEMPTS and (reply.died or not reply.bad_input):
                    manifest.record(task, "retry", n, reply.seconds, reply.reason, reply.worker)
                    summary.retried += 1
                    retries.append(task)
                    emit("retry", task, reply.reason)
                else:
                    manifest.record(task, "failed", n, reply.seconds, reply.reason, reply.worker)
                    summary.failed += 1
                    summary.failures[task.key] = reply.reason
                    job.discard(task)  # no stale output from an earlier run stands in for it
                    bar.update(task.units)
                    emit("failed", task, reply.reason)
        finally:
            if started:
                executor.close()  # kills busy workers (Ctrl-C, an error) mid-write
                # ... so what they were writing goes now, not at the next run: nothing
                # half-written stays on disk.
                remove_leftovers(
                    p for t in running.values() if (p := job.output_path(t)) is not None
                )
    summary.wall_s = (t_last - t_first) if t_first is not None else 0.0
    return summary


def _settled(reply: Reply, writing: dict[str, Reply]) -> Reply | None:
    """The reply that settles its task, or None while the task's outputs are being written
    (kept in ``writing``). A ``written`` reply gets the first one's time: the task's seconds
    are the worker's on it (the writes overlap its next task), its CPU time both threads'."""
    if reply.writing:
        writing[reply.key] = reply
        return None
    first = writing.pop(reply.key, None)
    if first is None or reply.died:
        return reply
    return dataclasses.replace(
        reply, written=False, seconds=first.seconds, cpu_s=first.cpu_s + reply.cpu_s
    )


def make_executor(workers: int | None = None, ray: str | None = None, use_ray: bool = False):
    """The pool (default) or, with ``use_ray``, Ray at ``ray`` (None: a local cluster).

    ``workers`` from 1 to :data:`MAX_WORKERS`; a batch starts at most one per task and, on this
    machine, :func:`local_worker_cap` (the summary says how many ran)."""
    if workers is not None and (
        not isinstance(workers, int) or isinstance(workers, bool) or not 1 <= workers <= MAX_WORKERS
    ):
        shown = repr(workers) if len(repr(workers)) <= 24 else repr(workers)[:21] + "..."
        raise BatchError(f"--workers must be an integer from 1 to {MAX_WORKERS}, got {shown}")
    if use_ray:
        from treeik.batch.ray_cluster import RayExecutor

        return RayExecutor(workers, ray)
    from treeik.batch.pool import PoolExecutor

    return PoolExecutor(workers)
