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
alone, measured before and after each pair of 1- and 2-worker runs (the load of a shared host
changes by the minute). It is ~2 on a quiet 2-core host and falls with the other processes'
load; a batch's speed-up cannot exceed it, and ``over_ceiling`` (the row's speed-up over the
median ceiling measured around its runs) tells what treeik.batch itself loses.
``host_speedup_range`` (the lowest and highest of those measurements) says how far the ceiling
moved while the row ran: a wide range, or a highest ceiling under the target, leaves the
speed-up target unjudged by that run (the report says so beside the ❌).

Clip throughput (issue 24 item 2), for the clip kinds: *retarget* above and, on the pool,
*clips*, ``THROUGHPUT_CLIPS`` clips of ``THROUGHPUT_CLIP_S`` s each (16 of 5 s; ``--quick``: 4
of 1 s), where the 2-worker speed-up target is set, and *clips10*, ``OVERHEAD_CLIPS`` clips of
``OVERHEAD_CLIP_S`` s (8 of 10 s; ``--quick``: 2 of 1 s), where the beyond-the-solve target is
set (a clip's fixed costs weigh less on a longer clip). From the batch's manifest (each clip's
``read_s``, ``retarget_s``, ``solve_s``, ``write_s``): ``beyond_solve`` = (the workers' task
time - the clips' solve time) / the solve time (target <= 0.10; a pool worker's task time is
its read, its retargeting, the encoding of its files (``encode_s``) and any wait for its writer
thread, which writes, fsyncs and renames the clip before while it solves: writes that overlap
the solve are not in it, the wall-time ratio below counts whatever they still cost), and
``e2e_over_solve`` = the
clips per hour per core end to end (tasks / (wall x workers), start-up apart) over what the solve
rate alone allows (tasks / summed ``solve_s``; target >= 0.85).

Per-task overhead: ``overhead_s`` = (wall x workers - the workers' own task time) / tasks: what
a task costs beyond its computation (sending it, its reply, committing its output, idle
workers at the end). ``roundtrip_s``: wall time per task of ``batch_trivial`` empty tasks on
one worker, the executor's own floor.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from treeik.batch import Job, Manifest, Task, make_executor, run_batch, solve_batch
from treeik.bench.config import SEED_FRAMES, BenchConfig
from treeik.bench.markdown import table
from treeik.bench.problems import write_targets_file
from treeik.bench.timing import advance
from treeik.model import load_model
from treeik.progress import tqdm

TARGET_SPEEDUP = 1.8  # 2 workers over 1, at least (issue 16)
TARGET_BEYOND_SOLVE = 0.10  # a clip's time beyond its solve over the solve, at most (issue 24)
TARGET_E2E_OVER_SOLVE = 0.85  # clips/hour per core end to end over the solve rate's, at least
THROUGHPUT_CLIPS, THROUGHPUT_CLIP_S = 16, 5.0  # the clips kind (quick: 4 of 1 s)
OVERHEAD_CLIPS, OVERHEAD_CLIP_S = 8, 10.0  # the clips10 kind (quick: 2 of 1 s)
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
    kinds = 2 * len(cfg.batch_executors) + 2 * ("pool" in cfg.batch_executors)
    runs = kinds * len(WORKERS) * cfg.batch_runs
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


def throughput_clips(cfg: BenchConfig) -> tuple[int, float]:
    """(count, length [s]) of the *clips* kind's clips."""
    return (4, 1.0) if cfg.quick else (THROUGHPUT_CLIPS, THROUGHPUT_CLIP_S)


def overhead_clips(cfg: BenchConfig) -> tuple[int, float]:
    """(count, length [s]) of the *clips10* kind's clips."""
    return (2, 1.0) if cfg.quick else (OVERHEAD_CLIPS, OVERHEAD_CLIP_S)


def _uniform_clips(n: int, seconds: float, folder: Path) -> str:
    """``n`` copies of one procedural walk of ``seconds`` at 120 Hz, as BVH files."""
    from treeik.retarget import save_motion
    from treeik.retarget.synth import make_clip

    folder.mkdir(parents=True)
    clip = make_clip("walk", "cmu", fps=120, duration=seconds)
    for i in range(n):
        save_motion(clip.motion, folder / f"walk_{i:03d}.bvh")
    return str(folder)


def clip_times(out: Path, s: Any, workers: int) -> dict[str, float]:
    """A clip batch's time per clip from its manifest, and the module doc's two ratios."""
    from treeik.batch.manifest import read_records

    recs = [r for r in read_records(out / "manifest.jsonl").values() if r["status"] == "done"]
    total = {k: sum(r[k] for r in recs) for k in ("read_s", "retarget_s", "solve_s", "write_s")}
    n = len(recs)
    return {
        "clip_read_s": total["read_s"] / n,
        "clip_prepare_s": (total["retarget_s"] - total["solve_s"]) / n,  # scaling... metrics
        "clip_solve_s": total["solve_s"] / n,
        "clip_write_s": total["write_s"] / n,
        "clip_encode_s": sum(r.get("encode_s", 0.0) for r in recs) / n,  # in the task time
        "beyond_solve": (s.task_seconds - total["solve_s"]) / total["solve_s"],
        "clips_per_hour_core": 3600.0 * n / (s.wall_s * workers),
        "solve_clips_per_hour": 3600.0 * n / total["solve_s"],
        "e2e_over_solve": total["solve_s"] / (s.wall_s * workers),
    }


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

        s = retarget_batch(inputs, "humanoid", out, executor=timed, plots=False, report=False,
                           progress=False)  # fmt: skip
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
    load_start = list(os.getloadavg())  # the host is shared: how busy it was, 1/5/15 min
    work = Path(tempfile.mkdtemp(prefix="treeik-bench-batch-"))
    try:
        inputs = {"solve": str(work / "targets.npz")}
        rng = np.random.default_rng(cfg.seed + 16)
        seed_tree = load_model("seed_tree")
        write_targets_file(seed_tree, SEED_FRAMES, cfg.batch_problems, rng, work / "targets.npz")
        inputs["retarget"] = clips or _clips(cfg, work / "clips")
        inputs["clips"] = _uniform_clips(*throughput_clips(cfg), work / "uniform")
        inputs["clips10"] = _uniform_clips(*overhead_clips(cfg), work / "uniform10")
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
                    if kind.startswith("clips") and name != "pool":
                        continue  # the throughput targets are the pool's, on this machine
                    runs: dict[int, list[dict[str, float]]] = {w: [] for w in WORKERS}
                    ceilings = []
                    for r in range(cfg.batch_runs):
                        ceilings.append(host_speedup())  # before the pair, and after it below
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
                                    **(clip_times(work / "out", s, w) if kind != "solve" else {}),
                                }
                            )
                            advance(bar, f"batch {kind} {name} x{w}", W_BATCH_RUN)
                        ceilings.append(host_speedup())
                    for w in WORKERS:
                        med = {k: statistics.median(x[k] for x in runs[w]) for k in runs[w][0]}
                        span = [min(ceilings), max(ceilings)]
                        rows.append({"kind": kind, "executor": name, "workers": w, **med,
                                     "host_speedup": statistics.median(ceilings),
                                     "host_speedup_range": span})  # fmt: skip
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
            "throughput_clips": list(throughput_clips(cfg)),
            "overhead_clips": list(overhead_clips(cfg)),
            "target_beyond_solve": TARGET_BEYOND_SOLVE,
            "target_e2e_over_solve": TARGET_E2E_OVER_SOLVE,
            "loadavg_start": load_start,
            "loadavg_end": list(os.getloadavg()),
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


def render_clip_throughput(section: dict[str, Any]) -> list[str]:
    """The section's clip-throughput lines for the bench report (module docstring)."""
    rows = [r for r in section.get("rows", []) if "beyond_solve" in r]
    if not rows:
        return []
    n, length = section.get("throughput_clips", (THROUGHPUT_CLIPS, THROUGHPUT_CLIP_S))
    n10, length10 = section.get("overhead_clips", (OVERHEAD_CLIPS, OVERHEAD_CLIP_S))
    beyond, e2e = section["target_beyond_solve"], section["target_e2e_over_solve"]
    lines = [
        "",
        f"Clip throughput (clips: {n} walks of {length:g} s at 120 Hz; clips10: {n10} of "
        f"{length10:g} s, the beyond-the-solve target's set; retarget: the clip set above). "
        "Per clip, from the manifest: the BVH read, the retargeting's own work around "
        "the solve (scaling, contacts, targets, metrics with the geometry figures), the solve "
        "(the QP loop and the first frame's static solve) and the writes (motion.npz, "
        "motion.csv, metrics.json; no plots; on the pool a worker's writer thread does them "
        "while the next clip is solved). Beyond the solve: (task time - solve) / solve, "
        "task time being a worker's time on the clip (on the pool: the read, the retargeting "
        "and any wait for the writer to finish the clip before; the writes themselves only "
        f"where they hold the worker up), target <= {beyond:.0%}; end to end: clips per hour "
        "per core (wall from the first dispatch to the last reply, start-up apart) over the "
        "solve rate alone, target "
        f">= {e2e:.0%}.",
        "",
    ]
    header = ["kind", "executor", "workers", "read / prepare / solve / write [ms]",
              "beyond the solve", "clips/h per core", "solve alone",
              "end to end / solve"]  # fmt: skip
    cells = []
    for r in rows:
        ok_b = "✅" if r["beyond_solve"] <= beyond else "❌"
        ok_e = "✅" if r["e2e_over_solve"] >= e2e else "❌"
        parts = " / ".join(
            f"{r[k] * 1000:.0f}"
            for k in ("clip_read_s", "clip_prepare_s", "clip_solve_s", "clip_write_s")
        )
        cells.append([r["kind"], r["executor"], r["workers"], parts,
                      f"{r['beyond_solve']:.0%} {ok_b}", f"{r['clips_per_hour_core']:,.0f}",
                      f"{r['solve_clips_per_hour']:,.0f}",
                      f"{r['e2e_over_solve']:.0%} {ok_e}"])  # fmt: skip
    lines += table(header, cells)
    if "loadavg_start" in section:
        a, b = section["loadavg_start"], section["loadavg_end"]
        lines.append(
            f"\nHost load (1/5/15-min load averages, {os.cpu_count()} CPUs): "
            f"{a[0]:.1f}/{a[1]:.1f}/{a[2]:.1f} at the section's start, "
            f"{b[0]:.1f}/{b[1]:.1f}/{b[2]:.1f} at its end."
        )
    return lines
