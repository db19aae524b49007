"""The job model: a batch is one :class:`Job` (what to do, its settings) and many :class:`Task`\\ s
(one clip, or one chunk of IK problems, each).

A job is sent to every worker once; the worker builds its state (model, solver) with
:meth:`Job.setup` on its first task and reuses it for every later one. Tasks carry their inputs
(the chunk's arrays, the clip's bytes), so a worker needs no shared file system. The parent
writes what a reply carries (:meth:`Job.commit`), atomically; a job may instead let workers on
the parent's machine (``executor.local``) rename their outputs into place themselves, before
they reply (clips: :mod:`treeik.batch.retarget`). A pool worker does that in a background
writer (:class:`Writer`) while it runs its next task: its reply frees it (``writing``), a
second one (``written``) says the outputs are in place, or why not.
"""

from __future__ import annotations

import abc
import multiprocessing
import multiprocessing.connection
import os
import pickle
import queue
import threading
import time
from collections.abc import Callable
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
    writing: bool = False  # computed, no result yet: the worker's writer puts its outputs in place
    written: bool = False  # the writer's word on a ``writing`` task: its result, or what failed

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

    def run_overlapped(self, state: Any, task: Task) -> tuple[Any, Callable[[], None] | None]:
        """:meth:`run` in two steps: the result, and ``finish()`` that puts the task's outputs in
        place (completing the result; what it raises fails the task), which a pool worker's
        writer runs while the worker computes its next task. None: nothing left to write.

        A subclass that overrides :meth:`run` below the class that defines this method (a
        user's :class:`~treeik.batch.retarget.RetargetJob` with its own ``run``) gets its
        ``run`` called instead (:func:`overlaps`)."""
        return self.run(state, task), None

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


def _defined_in(cls: type, name: str) -> int:
    """Where in ``cls``'s MRO the method ``name`` is defined (0: ``cls`` itself)."""
    return next(i for i, c in enumerate(cls.__mro__) if name in vars(c))


def overlaps(job: Job) -> bool:
    """Whether a worker runs ``job``'s tasks with :meth:`Job.run_overlapped`: not when its class
    overrides :meth:`Job.run` below the class that defines ``run_overlapped``, whose
    ``run_overlapped`` would then bypass that ``run`` (a subclass's ``run`` is always called)."""
    cls = type(job)
    return _defined_in(cls, "run_overlapped") <= _defined_in(cls, "run")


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


class Writer:
    """One background thread that runs a task's ``finish()`` (its outputs' formatting, writes,
    fsyncs, rename) while the worker computes the next task, and sends its ``written``
    reply. It holds one task at a time: handing it the next waits until the last one's reply
    was sent, so at most one finished task waits in memory and the replies keep their order."""

    def __init__(self, send: Callable[[Reply], None]):
        self._send = send
        self._free = threading.Semaphore(1)
        self._tasks: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._loop, name="treeik-writer", daemon=True)
        self._thread.start()

    def cpu_s(self) -> float:
        """The writer thread's CPU time so far [s] (0 where the platform cannot tell)."""
        try:
            return time.clock_gettime(time.pthread_getcpuclockid(self._thread.ident))
        except (AttributeError, OSError, TypeError):
            return 0.0

    def put(self, key: str, result: Any, finish: Callable[[], None], worker: str) -> None:
        self._free.acquire()  # the previous task's outputs are in place and said so
        self._tasks.put((key, result, finish, worker))

    def _loop(self) -> None:
        while (item := self._tasks.get()) is not None:
            key, result, finish, worker = item
            del item
            t0, c0 = time.perf_counter(), time.thread_time()
            error: BaseException | None = None
            try:
                finish()
            except BaseException as exc:  # the task's failure; a dead writer would hang the worker
                error = exc
            reply = Reply(
                key,
                result=result if error is None else None,
                error=None if error is None else portable(error),
                bad_input=isinstance(error, TreeikError),
                seconds=time.perf_counter() - t0,
                cpu_s=time.thread_time() - c0,
                worker=worker,
                written=True,
            )
            del result, finish, error  # the task's memory goes before the next is handed over
            self._send(reply)
            self._free.release()

    def close(self) -> None:
        """Wait for the task in hand, then end the thread."""
        self._free.acquire()
        self._tasks.put(None)
        self._thread.join()


class Worker:
    """A worker's side of the protocol, the same in a pool process and in a Ray actor.

    ``send``: how the worker replies (a pool process's pipe); given, a :class:`Writer` puts
    each task's outputs in place while the next runs (:meth:`Job.run_overlapped`)."""

    def __init__(self, job: Job, name: str = "", send: Callable[[Reply], None] | None = None):
        self.job = job
        self.name = name
        self._state: Any = None
        # a job whose own run would be bypassed runs it, its outputs written before its reply
        self._writer = Writer(send) if send is not None and overlaps(job) else None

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
        """Run ``task``; with a writer, a task with outputs left to write replies ``writing``
        (its seconds: the computation and any wait for the writer to be free; its CPU time: the
        process's less the writer's, which the writer's ``written`` reply that follows adds)."""
        writer = self._writer
        t0, c0 = time.perf_counter(), time.process_time()
        w0 = writer.cpu_s() if writer is not None else 0.0
        bad_input, finish = False, None
        try:
            if writer is not None:
                result, finish = self.job.run_overlapped(self._state, task)
            else:
                result = self.job.run(self._state, task)
            error = None
        except Exception as exc:  # every failure is recorded; the batch goes on
            result, error = None, portable(exc)
            bad_input = isinstance(exc, TreeikError)  # before portable() makes it a BatchError
        if finish is not None and writer is not None:
            writer.put(task.key, result, finish, self.name)
            result = None
        cpu_s = time.process_time() - c0 - (writer.cpu_s() - w0 if writer is not None else 0.0)
        return Reply(
            task.key,
            result=result,
            error=error,
            bad_input=bad_input,
            seconds=time.perf_counter() - t0,
            cpu_s=cpu_s,
            worker=self.name,
            writing=finish is not None,
        )

    def close(self) -> None:
        """Wait for the writer's last task (its reply sent)."""
        if self._writer is not None:
            self._writer.close()
