"""Section *batch*: throughput of ``treeik.batch`` against workers, on the pool and on Ray.

Two batch kinds: *solve* (static 3-frame IK on the seed tree, consistent random targets from
random starts, ``batch_problems`` problems in chunks of ``batch_chunk``) and *retarget*
(``batch_clips`` procedural walking clips at 120 Hz, their lengths log-spaced over
``batch_clip_s``, 2.5 to 20 s, as a motion dataset's spread (AMASS and LAFAN1 clips run from
seconds to a minute), written as BVH files, onto the bundled humanoid; they run longest first).
Each runs on the process pool and on a local Ray cluster (``num_cpus=2``, started once for the
section; ``--quick``: the pool only), with 1 and 2 workers, ``batch_runs`` runs each, the worker
counts alternating run by run. Throughput is units per second of wall time from the first
dispatch to the last reply (worker start-up is reported apart, as ``startup_s``);
speed-up is the 2-worker throughput over the 1-worker one (median of runs, target >= 1.8).

On a shared host the workers get less than a core each: ``task_cpu_s`` (CPU time per task)
and ``cores_used`` (the workers' CPU time over wall time) say how much they got, so the
speed-up can be told apart from the host's load.

The host's own ceiling is measured beside: ``host_speedup`` is how much more work two
processes of plain CPU-bound Python (no memory traffic, no I/O) get done side by side than one
alone, measured before each pair of 1- and 2-worker runs (the load of a shared host changes by
the minute). It is ~2 on a quiet 2-core host and falls with the other processes' load; a batch's
speed-up cannot exceed it, and ``over_ceiling`` (the row's speed-up over the median ceiling
measured beside its runs) tells what treeik.batch itself loses.

Per-task overhead: ``overhead_s`` = (wall x workers - the workers' own task time) / tasks: what
a task costs beyond its computation (sending it, its reply, committing its output, idle
workers at the end). ``roundtrip_s``: wall time per task of ``batch_trivial`` empty tasks on
one worker, the executor's own floor.
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from treeik.batch import Job, Manifest, Task, make_executor, run_batch, solve_batch
from treeik.bench.config import SEED_FRAMES, BenchConfig
from treeik.bench.problems import write_targets_file
from treeik.bench.timing import advance
from treeik.model import load_model
from treeik.progress import tqdm

TARGET_SPEEDUP = 1.8  # 2 workers over 1, at least (issue 16)
WORKERS = (1, 2)
W_BATCH_RUN = 20  # progress units of one batch run


class EmptyJob(Job):
    """Tasks that do nothing: what an executor costs per task."""

    kind = "empty"

    def settings(self) -> dict[str, Any]:
        return {}

    def setup(self) -> None:
        return None

    def run(self, state: Any, task: Task) -> None:
        return None

    def commit(self, task: Task, result: Any) -> None:
        return None

    def output_exists(self, task: Task) -> bool:
        return False


def batch_units(cfg: BenchConfig) -> int:
    runs = len(cfg.batch_executors) * 2 * len(WORKERS) * cfg.batch_runs
    return runs * W_BATCH_RUN if cfg.batch else 0


def clip_lengths(cfg: BenchConfig) -> list[float]:
    """The clips' lengths [s]: ``batch_clips`` log-spaced from the shortest to the longest."""
    shortest, longest = cfg.batch_clip_s
    return [float(x) for x in np.geomspace(shortest, longest, cfg.batch_clips)]


def _clips(cfg: BenchConfig, folder: Path) -> str:
    """Write the procedural walking clips (``treeik.retarget.synth``) as BVH files, named
    shortest first (the batch runs them longest first, from their headers)."""
    from treeik.retarget import save_motion
    from treeik.retarget.synth import make_clip

    folder.mkdir(parents=True)
    for i, seconds in enumerate(clip_lengths(cfg)):
        clip = make_clip("walk", "cmu", fps=120, duration=seconds)
        save_motion(clip.motion, folder / f"walk_{i:03d}.bvh")
    return str(folder)


def _run(kind: str, executor: Any, work: Path, inputs: str, chunk: int) -> tuple[Any, float]:
    """One batch run into a fresh folder; (summary, start-up seconds)."""
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    timed = _TimedStart(executor)
    if kind == "solve":
        s = solve_batch(inputs, "seed_tree", out / "r.npz", executor=timed, chunk=chunk,
                        progress=False)  # fmt: skip
    else:
        from treeik.batch.retarget import retarget_batch

        s = retarget_batch(inputs, "humanoid", out, executor=timed, plots=False, progress=False)
    return s, timed.startup_s


class _TimedStart:
    """An executor whose ``start`` is timed (start-up is not the batch's throughput)."""

    def __init__(self, inner: Any):
        self._inner = inner
        self.name, self.workers = inner.name, inner.workers
        self.startup_s = 0.0

    def start(self, job: Job) -> None:
        t0 = time.perf_counter()
        self._inner.start(job)
        self.startup_s = time.perf_counter() - t0
        self.workers = self._inner.workers

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


#: Plain CPU-bound Python of ~0.4 s on an idle core of this machine.
_BUSY = "x = 0\nfor i in range(8_000_000):\n    x += i * i % 7\n"


def host_speedup() -> float:
    """Work per second of 2 busy processes side by side over 1 alone (see the module doc)."""
    import subprocess
    import sys

    def wall(k: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", _BUSY]) for _ in range(k)]
        for proc in procs:
            proc.wait()
        return time.perf_counter() - t0

    one = wall(1)
    two = wall(2)
    return 2.0 * one / two


def _roundtrip(executor: Any, n: int, work: Path) -> float:
    tasks = [Task(f"t{i}", str(i), 1, None) for i in range(n)]
    s = run_batch(EmptyJob(), tasks, Manifest(work / f"empty-{time.time_ns()}.jsonl"), executor,
                  progress=False)  # fmt: skip
    return s.wall_s / n


def bench_batch(
    cfg: BenchConfig, bar: tqdm | None = None, clips: str | None = None
) -> dict[str, Any]:
    """Run the section (module docstring); ``{"skipped": ...}`` when switched off.

    ``clips``: a folder of motion files to retarget instead of the procedural ones."""
    if not cfg.batch:
        return {"skipped": "batch section switched off (BenchConfig.batch)"}
    work = Path(tempfile.mkdtemp(prefix="treeik-bench-batch-"))
    try:
        inputs = {"solve": str(work / "targets.npz")}
        rng = np.random.default_rng(cfg.seed + 16)
        seed_tree = load_model("seed_tree")
        write_targets_file(seed_tree, SEED_FRAMES, cfg.batch_problems, rng, work / "targets.npz")
        inputs["retarget"] = clips or _clips(cfg, work / "clips")
        skipped: dict[str, str] = {}
        host: list[float] = []
        rows: list[dict[str, Any]] = []
        roundtrip: dict[str, float] = {}
        for name in cfg.batch_executors:
            ray = None
            if name == "ray":
                try:
                    import ray
                except ImportError:
                    skipped["ray"] = "ray is not installed (pip install 'treeik[ray]')"
                    continue
                from treeik.batch.ray_cluster import init_local

                init_local(
                    ray, 2, include_dashboard=False, logging_level="ERROR", log_to_driver=False
                )
            try:
                ex1 = make_executor(1, use_ray=name == "ray")
                roundtrip[name] = _roundtrip(ex1, cfg.batch_trivial, work)
                for kind, source in inputs.items():
                    runs: dict[int, list[dict[str, float]]] = {w: [] for w in WORKERS}
                    ceilings = []
                    for r in range(cfg.batch_runs):
                        ceilings.append(host_speedup())
                        for w in WORKERS if r % 2 == 0 else WORKERS[::-1]:
                            s, startup = _run(kind, make_executor(w, use_ray=name == "ray"),
                                              work, source, cfg.batch_chunk)  # fmt: skip
                            if s.failed or s.done != s.tasks:
                                raise RuntimeError(f"bench batch {kind}: {s.failures}")
                            runs[w].append(
                                {
                                    "throughput": s.throughput,
                                    "wall_s": s.wall_s,
                                    "startup_s": startup,
                                    "overhead_s": (s.wall_s * w - s.task_seconds) / s.tasks,
                                    "task_s": s.task_seconds / s.tasks,
                                    "task_cpu_s": s.task_cpu_s / s.tasks,
                                    # cores the batch got: CPU time over wall time
                                    "cores_used": s.task_cpu_s / s.wall_s,
                                    "commit_s": s.commit_s / s.tasks,  # the parent's, per task
                                    "tasks": s.tasks,
                                    "units": s.units_done,
                                }
                            )
                            advance(bar, f"batch {kind} {name} x{w}", W_BATCH_RUN)
                    for w in WORKERS:
                        med = {k: statistics.median(x[k] for x in runs[w]) for k in runs[w][0]}
                        rows.append({"kind": kind, "executor": name, "workers": w, **med,
                                     "host_speedup": statistics.median(ceilings)})  # fmt: skip
                    host += ceilings
            finally:
                if ray is not None:
                    ray.shutdown()
        for row in rows:
            one = next(
                r for r in rows
                if (r["kind"], r["executor"], r["workers"]) == (row["kind"], row["executor"], 1)
            )  # fmt: skip
            row["speedup"] = row["throughput"] / one["throughput"]
            row["over_ceiling"] = row["speedup"] / row["host_speedup"]
        return {
            "problems": cfg.batch_problems,
            "chunk": cfg.batch_chunk,
            "clips": cfg.batch_clips,
            "clip_lengths_s": clip_lengths(cfg),
            "runs": cfg.batch_runs,
            "rows": rows,
            "roundtrip_s": roundtrip,
            "skipped": skipped,
            "target_speedup": TARGET_SPEEDUP,
            "host_speedup": statistics.median(host) if host else None,
            "host_speedups": host,
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
