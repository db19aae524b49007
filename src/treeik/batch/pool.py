"""The default executor: a pool of local worker processes, one task in flight per worker.

Not ``concurrent.futures``: when one of its workers dies, the whole pool breaks and every
pending future fails, so the task that killed it cannot be told from the innocent ones. Here
each worker has its own pipe; the parent waits on the pipes and on the processes' sentinels
together, so a death is charged to the one task that worker held, and the worker is replaced.
Workers are forked from a ``forkserver`` (``spawn`` where there is none): never from the parent,
which may hold threads and MuJoCo state; the server imports MuJoCo, mink and treeik once, so
starting (and replacing) a worker costs a fork, not an import. Workers ignore Ctrl-C: the
parent stops them.

A worker puts a clip's outputs in place in a background writer while it computes the next
(:class:`~treeik.batch.jobs.Writer`): its ``writing`` reply frees it for a task, the writer's
``written`` reply follows on the same pipe. A worker that dies charges both the task it was
computing and the one its writer held.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import multiprocessing as mp
import os
import signal
import sys
import threading
from collections.abc import Iterator
from multiprocessing.connection import Connection, wait

from treeik.batch.jobs import Job, Reply, Task, Worker, WorkerDiedError, portable
from treeik.errors import BatchError

#: Imported once by the fork server, before any worker is forked from it (Numba too, when the
#: workers will run compiled kernels: 0.4 s of CPU per worker otherwise).
_PRELOAD = ["numpy", "mujoco", "mink", "treeik.batch.jobs", "treeik.solvers.qp"]


#: One BLAS / OpenMP / Numba thread per worker (as Ray gives its workers): N workers each
#: running OpenBLAS with a thread per core oversubscribe the cores. A value the user set is kept.
_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_env() -> Iterator[None]:
    """Set the thread variables while workers (and the fork server they come from) start."""
    added = [k for k in _ONE_THREAD if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _context() -> mp.context.BaseContext:
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    from treeik.solvers import jit

    # used when the server starts (once per process)
    ctx.set_forkserver_preload(_PRELOAD + (["numba"] if jit.available() else []))
    return ctx


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> None:
    """End this worker the moment the batch's process dies: a killed batch leaves no worker
    that goes on running, renames its clip into place or prints tracebacks on a closed pipe.

    A thread waits on the parent's sentinel (the batch's process, also when the worker was
    forked by the fork server) and exits the worker at once, without cleanup. On Linux the
    kernel also sends SIGKILL when the worker's own parent (the fork server, which exits with
    the batch's process) ends.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(1)  # the batch died: no reply to give, nothing to rename

    threading.Thread(target=watch, name="treeik-parent-watch", daemon=True).start()


def _worker_main(conn: Connection, job: Job, name: str) -> None:
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from treeik.progress import thread_lock_only

    thread_lock_only()  # a worker killed at Ctrl-C would leave a semaphore, and a warning
    lock = threading.Lock()  # the worker and its writer thread reply on one pipe

    def send(message: object) -> None:
        try:
            with lock:
                conn.send(message)
        except (BrokenPipeError, ConnectionError, OSError):  # the parent is gone: nobody to tell
            os._exit(1)

    worker = Worker(job, name, send)
    try:
        message = ("ready", worker.ready())
    except Exception as exc:
        message = ("error", portable(exc))
    # The worker's start-up objects (its model, solver, compiled kernels: ~150,000 on the
    # bundled humanoid) left out of every later collection: a clip's young-generation passes
    # scanned them (0-17 ms a 10 s clip, 0.1 frozen). Its own process: no caller's collector.
    gc.collect()
    gc.freeze()
    try:
        send(message)
        while message[0] == "ready":
            try:
                task = conn.recv()
            except (EOFError, OSError):
                return
            if task is None:
                worker.close()  # nothing in hand: the parent stops idle workers only
                return
            send(worker.run(task))
    except (BrokenPipeError, ConnectionError):  # the parent is gone: nobody to tell
        os._exit(1)


class _Slot:
    def __init__(self, ctx: mp.context.BaseContext, job: Job, index: int):
        self.conn, child = ctx.Pipe()
        self.name = f"pool-{index}"
        self.process = ctx.Process(
            target=_worker_main,
            args=(child, job, self.name),
            name=f"treeik-{self.name}",
            daemon=True,
        )
        self.process.start()
        child.close()
        self.task: Task | None = None  # the task the worker computes
        self.writing: Task | None = None  # the task its writer puts in place

    def held(self) -> list[Task]:
        return [t for t in (self.writing, self.task) if t is not None]

    def settle(self, reply: Reply) -> None:
        """Free what ``reply`` answers for."""
        if reply.written:
            self.writing = None
        else:
            if reply.writing:
                self.writing = self.task
            self.task = None

    def ready(self) -> None:
        """Wait for the worker's state to be built; raise what stopped it."""
        wait([self.conn, self.process.sentinel])
        message = None
        if self.conn.poll():
            try:
                message = self.conn.recv()
            except (EOFError, OSError):
                message = None
        if message is None:
            self.process.join(timeout=5)
            raise BatchError(
                f"worker {self.name} exited (exit code {self.process.exitcode}) before it was "
                "ready; a script that starts a batch on the process pool needs the "
                "`if __name__ == '__main__':` guard (its workers are spawned and import it)"
            )
        if message[0] == "error":
            raise message[1]


class PoolExecutor:
    """``workers`` local processes (default: the CPU count; at most
    :func:`~treeik.batch.engine.local_worker_cap`, and one per task: :meth:`limit`)."""

    name = "pool"
    local = True  # the workers share this machine's file system

    def __init__(self, workers: int | None = None):
        from treeik.batch.engine import local_worker_cap

        self.workers = min(max(1, int(workers or os.cpu_count() or 1)), local_worker_cap())
        self._ctx = _context()
        self._slots: list[_Slot] = []
        self._job: Job | None = None
        self.restarts = 0

    def limit(self, tasks: int) -> None:
        """Start no more workers than the ``tasks`` the batch has left (before :meth:`start`)."""
        self.workers = max(1, min(self.workers, tasks))

    def start(self, job: Job) -> None:
        self._job = job
        with _one_thread_env():
            self._slots = [_Slot(self._ctx, job, i) for i in range(self.workers)]
        try:
            for slot in self._slots:  # started together, waited for in turn
                slot.ready()
        except BaseException:
            self.close()
            raise

    def free(self) -> int:
        return sum(s.task is None for s in self._slots)

    def busy(self) -> int:
        """Workers computing a task or writing one's outputs (both are waited for)."""
        return sum(bool(s.held()) for s in self._slots)

    def submit(self, task: Task) -> str:
        """Hand ``task`` to an idle worker; returns the worker's name (``pool-I:PID``)."""
        slot = next(s for s in self._slots if s.task is None)
        if not slot.process.is_alive() and not slot.held():  # died idle: nothing to charge
            slot = self._respawn(slot)
        slot.task = task  # dead while writing: wait() sees its sentinel and charges both
        with contextlib.suppress(BrokenPipeError, OSError):
            slot.conn.send(task)
        return f"{slot.name}:{slot.process.pid}"

    def worker_pids(self) -> dict[str, int]:
        return {s.name: s.process.pid for s in self._slots if s.process.pid is not None}

    def wait(self) -> list[Reply]:
        """Block until at least one busy worker replies or dies; their replies (one message
        per worker: a ``written`` and a ``writing`` reply may come one after the other)."""
        busy = [s for s in self._slots if s.held()]
        ready = set(wait([s.conn for s in busy] + [s.process.sentinel for s in busy]))
        replies: list[Reply] = []
        for s in busy:
            reply = None
            if s.conn in ready:
                try:
                    reply = s.conn.recv()
                except (EOFError, OSError):
                    reply = None  # died before replying
            elif s.process.sentinel not in ready:
                continue
            if reply is None:
                replies.extend(self._replace(s))
                continue
            s.settle(reply)
            replies.append(reply)
            if s.process.sentinel in ready and not s.conn.poll():  # exited after its last word
                if s.held():
                    replies.extend(self._replace(s))
                else:
                    self._respawn(s)
        return replies

    def _replace(self, slot: _Slot) -> list[Reply]:
        """The died replies of what ``slot``'s worker held; the worker replaced."""
        assert slot.held() and self._job is not None
        slot.process.join(timeout=5)
        code = slot.process.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        replies = [
            Reply(
                t.key,
                error=WorkerDiedError(
                    f"worker {slot.name} (pid {slot.process.pid}) died ({how}) while running it"
                ),
                died=True,
                worker=slot.name,
            )
            for t in slot.held()
        ]
        self._respawn(slot)
        return replies

    def _respawn(self, slot: _Slot) -> _Slot:
        assert self._job is not None
        slot.process.join(timeout=5)
        slot.conn.close()
        index = self._slots.index(slot)
        with _one_thread_env():
            self._slots[index] = new = _Slot(self._ctx, self._job, index)
        new.ready()
        self.restarts += 1
        return new

    def close(self) -> None:
        """Stop the workers: idle ones when they read the stop message; busy ones (after
        Ctrl-C or an error) at once, writing ones too. Their tasks were not committed and are
        redone next run."""
        for s in self._slots:
            if not s.held():
                with contextlib.suppress(BrokenPipeError, OSError):
                    s.conn.send(None)
            else:
                s.process.kill()
        for s in self._slots:
            s.process.join(timeout=5)
            if s.process.is_alive():
                s.process.kill()
                s.process.join()
            s.conn.close()
        self._slots = []
