"""The Ray executor: the same workers as the pool, as Ray actors on a cluster.

One actor per worker (``num_cpus=1`` each) holds its model and solver between tasks, exactly as
a pool process does. ``address``: ``None`` starts a local cluster for the run (dashboard off)
and stops it after; ``"auto"`` or ``"HOST:PORT"`` / ``"ray://HOST:PORT"`` joins an existing one
(whose nodes must have treeik installed and reach the model path or use a bundled model name).
An actor that dies charges its one task (retried by the engine) and is replaced. ``local``:
every node is this machine (a local cluster), so workers may read and write files in place.

A local cluster listens on 127.0.0.1 only. Ray binds its servers (GCS, raylet, object
manager, the workers' gRPC servers, the agents) to the node's IP, and ``ray.init`` turns a node
address of 127.0.0.1 into the machine's routable one (``resolve_ip_for_localhost``) unless Ray
believes clusters are off on this platform, which ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` says
on Linux too: the node's IP is then the loopback one, for every process Ray starts (they inherit
the environment); :func:`loopback` sets it while the cluster starts. tests/test_batch.py
checks every listening socket of the cluster's processes. Joining a cluster
(``address``) changes nothing: its nodes talk over the network.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Iterator
from typing import Any

from treeik.batch.jobs import Job, Reply, Task, Worker, WorkerDiedError
from treeik.errors import BatchError

#: Ray's switch that makes a node's IP the loopback one (``ray_constants.ENABLE_RAY_CLUSTER``).
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextlib.contextmanager
def loopback(ray: Any) -> Iterator[None]:
    """While a local cluster starts: Ray's node IP is 127.0.0.1 (its servers bind there).

    Ray reads the switch from the environment when it is first imported, so the imported
    constant is set as well (a caller may have imported ray already); both are restored after,
    when the node's IP is fixed: a later ``ray.init`` of the caller's own is left as Ray makes
    it. The processes Ray starts inherit the environment variable.
    """
    constants = ray._private.ray_constants
    old_env, old_flag = os.environ.get(LOOPBACK_ENV), constants.ENABLE_RAY_CLUSTER
    os.environ[LOOPBACK_ENV] = "0"
    constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        constants.ENABLE_RAY_CLUSTER = old_flag
        if old_env is None:
            os.environ.pop(LOOPBACK_ENV, None)
        else:
            os.environ[LOOPBACK_ENV] = old_env


def init_local(ray: Any, num_cpus: int, **options: Any) -> None:
    """Start a local Ray cluster of ``num_cpus`` CPUs whose servers listen on 127.0.0.1."""
    with loopback(ray):
        ray.init(num_cpus=num_cpus, _node_ip_address="127.0.0.1", **options)


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise BatchError(
            "--ray needs the optional dependency ray: pip install 'treeik[ray]'"
        ) from None
    return ray


#: [s] to reach a cluster's address before Ray is asked to join it (Ray itself retries for ever).
CONNECT_TIMEOUT_S = 5.0


#: HTTP/2's client connection preface and an empty SETTINGS frame: a gRPC server (Ray's GCS,
#: its client server) answers with a SETTINGS frame (RFC 9113, 3.4).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_H2_SETTINGS = 0x04


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Raise a one-line :class:`BatchError` unless ``HOST:PORT`` (or ``ray://HOST:PORT``)
    accepts a TCP connection and answers as a gRPC server does, within ``timeout`` seconds
    (Ray's own connection retries for ever: a wrong port would hang the batch). ``auto`` is
    left to Ray."""
    import socket

    hostport = address.removeprefix("ray://").rstrip("/")
    if address == "auto" or not hostport:
        return
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise BatchError(f"--ray {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        sock = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout)
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise BatchError(
            f"--ray {address}: no Ray cluster reachable there within {timeout:g} s ({reason})"
        ) from None
    answer = b""
    with sock, contextlib.suppress(OSError):  # no answer (timed out, reset): not Ray
        sock.sendall(_H2_PREFACE)
        while len(answer) < 9 and (chunk := sock.recv(9 - len(answer))):
            answer += chunk
    if len(answer) < 9 or answer[3] != _H2_SETTINGS:
        raise BatchError(
            f"--ray {address}: something listens there but does not answer as Ray (gRPC) does; "
            "give the head's GCS port (6379 by default) or ray://HOST:10001"
        )


def _only_this_node() -> bool:
    """Whether a cluster this process uses (none yet: a local one will start) has no node but
    this machine's: its workers then share the parent's file system."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return True
    here = ray.util.get_node_ip_address()
    return all(n["NodeManagerAddress"] == here for n in ray.nodes() if n.get("Alive"))


class RayExecutor:
    """``workers`` Ray actors (default: the cluster's CPUs, or 2 for a local cluster)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        from treeik.batch.engine import local_worker_cap

        import_ray()  # not installed: its one line now, before a batch writes its journal
        self.address = address or None
        if self.address is not None:
            check_reachable(self.address)  # before anything is written: Ray would hang
        self.local = self.address is None and _only_this_node()
        self._requested = workers
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        if self.address is None:  # a local cluster: this machine's cores
            self.workers = min(self.workers, local_worker_cap())
        self._tasks: int | None = None
        self._ray: Any = None
        self._owns_cluster = False
        self._actors: list[Any] = []
        self._busy: dict[Any, tuple[int, Task]] = {}  # ObjectRef -> (actor index, task)
        self._pids: list[int] = []
        self._job: Job | None = None
        self.restarts = 0

    def limit(self, tasks: int) -> None:
        """Start no more actors than the ``tasks`` the batch has left (before :meth:`start`)."""
        self._tasks = max(1, tasks)
        self.workers = min(self.workers, self._tasks)

    def start(self, job: Job) -> None:
        ray = self._ray = import_ray()
        self._job = job
        if not ray.is_initialized():
            options: dict[str, Any] = {
                "include_dashboard": False,
                "logging_level": logging.WARNING,
                "log_to_driver": True,  # a worker's own output still reaches the terminal
            }
            try:
                if self.address is None:
                    init_local(ray, self.workers, **options)
                else:
                    ray.init(address=self.address, **options)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise BatchError(f"--ray {self.address or ''}: {exc}".strip()) from None
            self._owns_cluster = True
        if self.address is not None:  # a cluster's CPUs: an actor beyond them would never start
            cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
            self.workers = cpus if self._requested is None else min(self._requested, cpus)
            self.workers = min(self.workers, self._tasks or self.workers)
        self._remote = ray.remote(num_cpus=1, max_restarts=0)(Worker)
        self._actors = [self._new_actor(i) for i in range(self.workers)]
        self._pids = [self._ready(a) for a in self._actors]

    def _ready(self, actor: Any) -> int:
        """Wait for an actor's state; its pid. The job's own error (a bad model) is raised."""
        ray = self._ray
        try:
            return ray.get(actor.ready.remote())
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            raise (cause if isinstance(cause, Exception) else BatchError(str(exc))) from None
        except ray.exceptions.RayActorError as exc:
            raise BatchError(
                f"a Ray worker could not start: {' '.join(str(exc).split())}"
            ) from None

    def _new_actor(self, index: int) -> Any:
        assert self._job is not None
        return self._remote.remote(self._job, f"ray-{index}")

    def free(self) -> int:
        return self.workers - len(self._busy)

    def busy(self) -> int:
        return len(self._busy)

    def worker_pids(self) -> dict[str, int]:
        return {f"ray-{i}": pid for i, pid in enumerate(self._pids)}

    def submit(self, task: Task) -> str:
        held = {i for i, _ in self._busy.values()}
        index = next(i for i in range(self.workers) if i not in held)
        ref = self._actors[index].run.remote(task)
        self._busy[ref] = (index, task)
        return f"ray-{index}:{self._pids[index]}"

    def wait(self) -> list[Reply]:
        ray = self._ray
        ready, _ = ray.wait(list(self._busy), num_returns=1)
        replies = []
        for ref in ready:
            index, task = self._busy.pop(ref)
            try:
                replies.append(ray.get(ref))
            except ray.exceptions.RayActorError as exc:
                reason = " ".join(str(exc).split())[:200]
                replies.append(
                    Reply(
                        task.key,
                        error=WorkerDiedError(
                            f"Ray actor ray-{index} died while running it: {reason}"
                        ),
                        died=True,
                        worker=f"ray-{index}",
                    )
                )
                self._actors[index] = self._new_actor(index)
                self._pids[index] = self._ready(self._actors[index])
                self.restarts += 1
        return replies

    def close(self) -> None:
        ray = self._ray
        if ray is None:
            return
        for a in self._actors:
            ray.kill(a)
        self._actors, self._busy = [], {}
        if self._owns_cluster:
            ray.shutdown()
            self._owns_cluster = False
