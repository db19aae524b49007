"""Batches of static IK problems: a targets file in, one result file out.

A targets file is an ``.npz`` with one array per frame name, ``(K, 3)`` positions [m] or
``(K, 7)`` poses (position [m], quaternion wxyz), and optionally ``q0``, ``(K, nq)`` start
configurations (default: the model's home keyframe). Problem ``k`` asks every frame for its
row ``k`` at once. ``q0`` is reserved: a frame of that name is ``site:q0`` (or ``body:``...).

The result (``np.load``-able ``.npz``): ``q`` ``(K, nq)``, ``converged`` ``(K,)``,
``iterations`` ``(K,)``, ``time_s`` ``(K,)`` [s], ``errors_position`` ``(K, F)`` [m] and
``errors_rotation`` ``(K, F)`` [rad] (NaN for a position-only frame), ``frames`` ``(F,)``,
and ``solved`` ``(K,)``: False for the rows of a chunk that failed twice (their ``q`` is the
start configuration). Chunks of ``chunk`` problems are the tasks; their results go to
``RESULT.parts/`` beside the result (with the manifest), which a rerun resumes from.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik.batch.engine import EventHook, Executor, Summary, run_batch
from treeik.batch.files import remove_leftovers, sha256_bytes, sha256_file
from treeik.batch.jobs import Job, Task
from treeik.batch.manifest import MANIFEST_NAME, Manifest
from treeik.batch.npz import NpzRows, write_npz_streamed
from treeik.errors import BatchError, SolverError, TargetError
from treeik.npzio import save_npz
from treeik.solvers.policy import DEFAULT_TOL_POS, DEFAULT_TOL_ROT
from treeik.solvers.registry import make_solver, solver_class

# The model and the solvers' base (MuJoCo) are imported where a batch runs, so that the
# command line's parser (which reads DEFAULT_CHUNK) starts without them.

Q0_KEY = "q0"
DEFAULT_CHUNK = 128  # problems per task: ~0.5 s of QP work on the seed tree, ~1 ms overhead


@dataclass(frozen=True)
class SolveJob(Job):
    """Static solves of chunks of target rows on one model with one solver."""

    robot: str
    frames: tuple[str, ...]
    solver: str = "qp"
    solver_settings: tuple[tuple[str, Any], ...] = ()
    tol_pos: float = DEFAULT_TOL_POS
    tol_rot: float = DEFAULT_TOL_ROT
    max_iter: int | None = None
    model_sha256: str = ""
    parts: str = ""  # the parts folder (parent side only)

    kind = "solve-batch"
    unit = "problem"

    def settings(self) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "model_sha256": self.model_sha256,
            "frames": list(self.frames),
            "solver": self.solver,
            "solver_settings": dict(self.solver_settings),
            "tol_pos": self.tol_pos,
            "tol_rot": self.tol_rot,
            "max_iter": self.max_iter,
        }

    def setup(self) -> Any:
        from treeik.model import is_com, load_model
        from treeik.solvers import newton_jit, qp_jit
        from treeik.solvers.base import make_target

        # The compiled kernels loaded now, in the worker's start-up: every entry point (the QP's
        # held-bounds helpers too) loads at its first call, which would else be in a task.
        (qp_jit if solver_class(self.solver).has_backends else newton_jit).warm_up()
        model = load_model(self.robot)
        solver = make_solver(self.solver, model, **dict(self.solver_settings))
        # One iteration toward the home pose: one-off costs (mink's first QP, the POE kernel
        # loaded) land in the worker's start-up, not in its first task.
        home = model.fk(model.home_q(), [f for f in self.frames if not is_com(f)])
        if home:
            warm = [make_target(f, T[:3, 3]) for f, T in home.items()]
            solver.solve(warm, max_iter=1, restarts=0)
        return model, solver

    def run(self, state: Any, task: Task) -> dict[str, np.ndarray]:
        from treeik.solvers.base import make_target

        model, solver = state
        # A task's rows as on a new solver, whatever the worker solved before (a static solve
        # with the collision limit read the distances earlier solves kept: 1.1e-7 rad apart).
        solver.reset()
        rows: dict[str, np.ndarray] = task.payload["targets"]
        q0s: np.ndarray | None = task.payload["q0"]
        k, F = task.units, len(self.frames)
        out = {
            "q": np.empty((k, model.nq)),
            "converged": np.zeros(k, bool),
            "iterations": np.zeros(k, np.int64),
            "time_s": np.zeros(k),
            "errors_position": np.zeros((k, F)),
            "errors_rotation": np.zeros((k, F)),
        }
        for i in range(k):
            targets = [
                make_target(f, rows[f][i, :3], rows[f][i, 3:] if rows[f].shape[1] == 7 else None)
                for f in self.frames
            ]
            res = solver.solve(
                targets,
                None if q0s is None else q0s[i],
                tol_pos=self.tol_pos,
                tol_rot=self.tol_rot,
                max_iter=self.max_iter,
            )
            out["q"][i] = res.q
            out["converged"][i] = res.converged
            out["iterations"][i] = res.iterations
            out["time_s"][i] = res.time_s
            for j, (f, t) in enumerate(zip(self.frames, targets, strict=True)):
                e = res.errors[f]
                out["errors_position"][i, j] = e.position
                out["errors_rotation"][i, j] = math.nan if t.position_only else e.rotation
        return out

    def part_path(self, task: Task) -> Path:
        return Path(self.parts) / f"{task.key}.npz"

    def output_path(self, task: Task) -> Path:
        return self.part_path(task)

    def commit(self, task: Task, result: Any) -> None:
        save_npz(self.part_path(task), result)

    def output_exists(self, task: Task) -> bool:
        return self.part_path(task).is_file()

    def discard(self, task: Task) -> None:
        self.part_path(task).unlink(missing_ok=True)


@dataclass
class TargetsFile:
    """A checked targets file: its frames, problem count and start configurations."""

    path: Path
    frames: tuple[str, ...]
    problems: int
    has_q0: bool

    def chunks(self, chunk: int) -> Iterator[tuple[int, int]]:
        for a in range(0, self.problems, chunk):
            yield a, min(a + chunk, self.problems)


def check_targets_file(
    path: str | os.PathLike[str],
    nq: int,
    chunk: int,
    quats: Sequence[tuple[str, int]] = (),
) -> TargetsFile:
    """Check a targets file streaming (shapes, finite numbers, quaternion norms); raise
    :class:`~treeik.errors.TargetError` or :class:`~treeik.errors.BatchError` naming the key.

    ``quats``: (joint name, qpos address) of each ball or free joint's quaternion, checked in
    every row of ``q0`` (a zero quaternion is no rotation: every solve from it would fail)."""
    path = Path(path)
    if not path.is_file():
        raise BatchError(f"targets file not found: {path}")
    with NpzRows(path) as z:
        frames = tuple(k for k in z.names() if k != Q0_KEY)
        if not frames:
            raise TargetError(f"{path}: no target arrays (one (K, 3) or (K, 7) array per frame)")
        sizes = set()
        for key in z.names():
            shape, dtype = z.shape(key), z.dtype(key)
            want = (nq,) if key == Q0_KEY else None
            if (
                len(shape) != 2
                or dtype.kind not in "fiu"
                or (want is None and shape[1] not in (3, 7))
                or (want is not None and shape[1] != nq)
            ):
                expected = f"(K, {nq}) start configurations" if want else "(K, 3) or (K, 7)"
                raise TargetError(
                    f"{path}: array {key!r} has shape {shape} and dtype {dtype}; expected "
                    f"{expected} numbers"
                )
            sizes.add(shape[0])
        if len(sizes) != 1:
            raise TargetError(f"{path}: arrays have different row counts {sorted(sizes)}")
        K = sizes.pop()
        if K == 0:
            raise TargetError(f"{path}: no problems (0 rows)")
        info = TargetsFile(path, frames, K, Q0_KEY in z.names())
        for a, b in info.chunks(chunk):
            for key in z.names():
                rows = z.rows(key, a, b).astype(float)
                bad = ~np.isfinite(rows).all(axis=1)
                if bad.any():
                    raise TargetError(f"{path}: {key}[{a + int(np.argmax(bad))}] is not finite")
                if key != Q0_KEY and rows.shape[1] == 7:
                    small = np.linalg.norm(rows[:, 3:], axis=1) < 1e-9
                    if small.any():
                        raise TargetError(
                            f"{path}: {key}[{a + int(np.argmax(small))}] has a zero quaternion"
                        )
                for joint, adr in quats if key == Q0_KEY else ():
                    small = np.linalg.norm(rows[:, adr : adr + 4], axis=1) < 1e-9
                    if small.any():
                        raise TargetError(
                            f"{path}: q0[{a + int(np.argmax(small))}] has a zero quaternion for "
                            f"joint {joint!r} (q0 columns {adr}..{adr + 3})"
                        )
    return info


def chunk_key(i: int) -> str:
    """The task key of chunk ``i`` (its part file is ``RESULT.parts/KEY.npz``)."""
    return f"chunk-{i:06d}"


def read_tasks(info: TargetsFile, chunk: int) -> Iterator[Task]:
    """The chunks of a checked targets file as tasks, read one at a time."""
    with NpzRows(info.path) as z:
        for i, (a, b) in enumerate(info.chunks(chunk)):
            targets = {f: z.rows(f, a, b).astype(float) for f in info.frames}
            q0 = z.rows(Q0_KEY, a, b).astype(float) if info.has_q0 else None
            parts = [np.ascontiguousarray(targets[f]).tobytes() for f in info.frames]
            digest = sha256_bytes(f"{a}:{b}".encode(), *parts, b"" if q0 is None else q0.tobytes())
            yield Task(chunk_key(i), digest, b - a, {"targets": targets, "q0": q0})


def parts_dir(out: Path) -> Path:
    """Where the chunks and the manifest of result ``out`` live: ``RESULT.parts/``."""
    return out.with_name(out.stem + ".parts")


def solve_batch(
    targets: str | os.PathLike[str],
    robot: str,
    out: str | os.PathLike[str],
    *,
    executor: Executor,
    solver: str = "qp",
    solver_settings: dict[str, Any] | None = None,
    chunk: int = DEFAULT_CHUNK,
    tol_pos: float = DEFAULT_TOL_POS,
    tol_rot: float = DEFAULT_TOL_ROT,
    max_iter: int | None = None,
    progress: bool = True,
    on_event: EventHook | None = None,
) -> Summary:
    """Solve every problem of a targets file on ``executor``; write the result ``out`` (.npz).

    Bad input (file, shapes, numbers, frames, solver settings) raises a
    :class:`~treeik.errors.TreeikError` before anything is written. Failed chunks are in the
    summary and in the result's ``solved`` mask. See the module docstring for the formats.
    """
    out = Path(out)
    if out.suffix != ".npz":
        raise BatchError(f"--out {out}: the result file must end in .npz")
    if out.is_dir():
        raise BatchError(f"--out {out} is a folder; give a file name ending in .npz")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise BatchError(f"chunk must be an integer >= 1, got {chunk!r}")
    from treeik.model import is_com, load_model

    model = load_model(robot)
    settings = dict(solver_settings or {})
    make_solver(solver, model, **settings)  # unknown solver or bad setting: refused here
    if Path(targets).resolve() == out.resolve() or (
        out.exists() and Path(targets).exists() and os.path.samefile(targets, out)  # hard link
    ):
        raise BatchError(f"--out {out} is the targets file; give the result another name")
    quats = [
        (j.name, j.qpos_adr + (3 if j.type == "free" else 0))
        for j in model.joints
        if j.type in ("ball", "free")
    ]
    info = check_targets_file(targets, model.nq, chunk, quats)
    for f in info.frames:
        if is_com(f):
            if not solver_class(solver).supports_com:
                raise SolverError(f"solver {solver!r} cannot track the com target; use qp")
        else:
            model.frame(f)  # FrameNotFoundError naming the valid frames
    parts = parts_dir(out)
    job = SolveJob(
        robot=str(robot),
        frames=info.frames,
        solver=solver,
        solver_settings=tuple(sorted(settings.items())),
        tol_pos=tol_pos,
        tol_rot=tol_rot,
        max_iter=max_iter,
        model_sha256=sha256_file(model.path) if model.path else "",
        parts=str(parts),
    )
    n_tasks = math.ceil(info.problems / chunk)
    out.parent.mkdir(parents=True, exist_ok=True)
    # What a killed run left: half-written chunks and result (the workers write neither).
    remove_leftovers([out, *(parts / f"{chunk_key(i)}.npz" for i in range(n_tasks))])
    summary = run_batch(
        job,
        read_tasks(info, chunk),
        Manifest(parts / MANIFEST_NAME),
        executor,
        total=n_tasks,
        total_units=info.problems,
        progress=progress,
        on_event=on_event,
    )
    _assemble(job, info, chunk, model.home_q(), out)
    return summary


def _assemble(job: SolveJob, info: TargetsFile, chunk: int, home: np.ndarray, out: Path) -> None:
    """Concatenate the chunk results into ``out`` (streamed, atomic); failed chunks as unsolved."""
    K, F, nq = info.problems, len(info.frames), home.shape[0]
    spans = list(info.chunks(chunk))

    def part(i: int) -> Path:
        return Path(job.parts) / f"{chunk_key(i)}.npz"

    def column(name: str, fill: Callable[[int, int], np.ndarray]) -> Callable[[], Iterator]:
        def chunks() -> Iterator[np.ndarray]:
            for i, (a, b) in enumerate(spans):
                p = part(i)
                if p.is_file():
                    with np.load(p) as z:
                        yield z[name]
                else:
                    yield fill(a, b)

        return chunks

    starts = NpzRows(info.path) if info.has_q0 else None  # one reader: failed chunks in order

    def start_q(a: int, b: int) -> np.ndarray:
        if starts is not None:
            return starts.rows(Q0_KEY, a, b).astype(float)
        return np.tile(home, (b - a, 1))

    def solved(a: int, b: int) -> np.ndarray:
        return np.zeros(b - a, bool)

    def solved_chunks() -> Iterator[np.ndarray]:
        for i, (a, b) in enumerate(spans):
            yield np.full(b - a, part(i).is_file())

    nan2 = lambda a, b: np.full((b - a, F), math.nan)  # noqa: E731
    with contextlib.ExitStack() as stack:
        if starts is not None:
            stack.enter_context(starts)
        write_npz_streamed(
            out,
            [
                ("q", (K, nq), np.float64, column("q", start_q)),
                ("converged", (K,), np.bool_, column("converged", solved)),
                ("iterations", (K,), np.int64, column("iterations", lambda a, b: np.zeros(b - a))),
                (
                    "time_s",
                    (K,),
                    np.float64,
                    column("time_s", lambda a, b: np.full(b - a, math.nan)),
                ),
                ("errors_position", (K, F), np.float64, column("errors_position", nan2)),
                ("errors_rotation", (K, F), np.float64, column("errors_rotation", nan2)),
                ("solved", (K,), np.bool_, solved_chunks),
                (
                    "frames",
                    (F,),
                    np.array(info.frames).dtype,
                    lambda: iter([np.array(info.frames)]),
                ),
            ],
        )
