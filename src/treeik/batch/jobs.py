"""The job model: a batch is one :class:`Job` (what to do, its settings) and many :class:`Task`\\ s
(one clip, or one chunk of IK problems, each).

A job is sent to every worker once; the worker builds its state (model, solver) with
:meth:`Job.setup` on its first task and reuses it for every later one. Tasks carry their inputs
(the chunk's arrays, the clip's bytes), so a worker needs no shared file system. The parent
writes what a reply carries (:meth:`Job.commit`), atomically; a job may instead let workers on
the parent's machine (``executor.local``) rename their outputs into place themselves, before
they reply (clips: :mod:`treeik.batch.retarget`).
"""

from __future__ import annotations

import abc
import multiprocessing
import multiprocessing.connection
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from treeik.batch.files import sha256_bytes
from treeik.errors import BatchError, TreeikError
from treeik.jsonio import dumps


@dataclass(frozen=True)
class Task:
    """One unit of work.

    Attributes:
        key: Stable, unique name within the job (``chunk-000003``, a clip's relative path).
        input_hash: SHA-256 of the task's inputs: a rerun redoes the task when they changed.
        units: Problems (or clips) it holds, for progress and throughput.
        payload: What the worker needs (arrays, bytes); picklable.
    """

    key: str
    input_hash: str
    units: int
    payload: Any


@dataclass(frozen=True)
class Reply:
    """A task's outcome from a worker: ``result`` when ``error`` is None."""

    key: str
    result: Any = None
    error: BaseException | None = None
    died: bool = False  # the worker died (killed, crashed) while holding the task
    bad_input: bool = False  # the error is a TreeikError: the input's fault, not retried
    seconds: float = 0.0  # the worker's wall time on the task [s]
    cpu_s: float = 0.0  # the worker's CPU time on the task [s] (less than seconds on a busy host)
    worker: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def reason(self) -> str:
        if self.error is None:
            return ""
        return f"{type(self.error).__name__}: {self.error}"


class Job(abc.ABC):
    """What a batch does; an instance holds its settings and is pickled to every worker."""

    kind: ClassVar[str] = "job"
    unit: ClassVar[str] = "task"  # what Task.units counts, for the progress bar

    @abc.abstractmethod
    def settings(self) -> dict[str, Any]:
        """The settings that determine the outputs (JSON values), recorded in the manifest."""

    def settings_hash(self) -> str:
        return sha256_bytes(dumps({"kind": self.kind, **self.settings()}).encode())

    @abc.abstractmethod
    def setup(self) -> Any:
        """Build a worker's state (model, solver), once per worker."""

    @abc.abstractmethod
    def run(self, state: Any, task: Task) -> Any:
        """Compute one task in a worker; returns a picklable result."""

    @abc.abstractmethod
    def commit(self, task: Task, result: Any) -> None:
        """Write the task's outputs in the parent, atomically."""

    @abc.abstractmethod
    def output_exists(self, task: Task) -> bool:
        """Whether the task's outputs are on disk (a done task whose outputs vanished is redone)."""

    def record(self, result: Any) -> dict[str, Any]:
        """Extra fields of a done task's manifest record (headline metrics; none by default)."""
        return {}

    def output_path(self, task: Task) -> Path | None:
        """Where the task's output lands (a file or folder; None: the job does not say). What a
        worker killed while writing it left beside it is removed before the retry, and when
        the run stops (Ctrl-C, an error) with the task in flight."""
        return None

    def discard(self, task: Task) -> None:  # noqa: B027 - an optional hook
        """Remove outputs an earlier run left for a task that failed now (none by default)."""


def parent_gone() -> bool:
    """Whether the batch process that started this worker (a pool process) has died: a worker
    checks before it renames outputs into place, so a killed batch gets no late outputs."""
    parent = multiprocessing.parent_process()
    if parent is None or parent.sentinel is None:
        return False
    return bool(multiprocessing.connection.wait([parent.sentinel], timeout=0))


class WorkerDiedError(BatchError):
    """A worker process or Ray actor died while it held the task."""


def portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a :class:`BatchError` naming its type and message.

    treeik's own errors pickle as themselves (``tests/test_batch.py`` checks every subclass);
    others (mink's exceptions take several constructor arguments) arrive as a BatchError.
    """
    try:
        back = pickle.loads(pickle.dumps(exc))
        if type(back) is type(exc) and str(back) == str(exc):
            return exc
    except Exception:
        pass
    return BatchError(f"{type(exc).__name__}: {exc}")


class Worker:
    """A worker's side of the protocol, the same in a pool process and in a Ray actor."""

    def __init__(self, job: Job, name: str = ""):
        self.job = job
        self.name = name
        self._state: Any = None

    def ready(self) -> int:
        """Build the state (model, solver) now; returns the worker's process id.

        A worker runs many tasks: its solvers run their compiled kernels from the start, loaded
        here by the job's warm-up or in its first task (once per worker: with N workers the
        one-off load would otherwise land N times inside the batch's tasks, mid-task, after a
        quarter second of slow Python each)."""
        from treeik.solvers import jit

        jit.prefer_compiled()
        self._state = self.job.setup()
        return os.getpid()

    def run(self, task: Task) -> Reply:
        t0, c0 = time.perf_counter(), time.process_time()
        bad_input = False
        try:
            result, error = self.job.run(self._state, task), None
        except Exception as exc:  # every failure is recorded; the batch goes on
            result, error = None, portable(exc)
            bad_input = isinstance(exc, TreeikError)  # before portable() makes it a BatchError
        return Reply(
            task.key,
            result=result,
            error=error,
            bad_input=bad_input,
            seconds=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
            worker=self.name,
        )
