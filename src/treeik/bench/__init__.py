"""``treeik bench``: speed and success of treeik's solvers, side by side with peers, in one run.

Sections, one module each, every one a flat function returning a plain dict that
:func:`run_bench` collects:

* :mod:`~treeik.bench.step` — one QP control tick on the seed tree (3 frame tasks, posture
  task, configuration and velocity limits): treeik's QP step per backend next to stock
  ``mink.solve_ik`` on the identical problem, and the stock tick split into FK update, QP
  assembly (``mink.build_ik``) and QP solve; then the robot rows (the bundled humanoid,
  gymnasium's, and any MJCF given as ``models``): treeik next to stock mink and pink.
* :mod:`~treeik.bench.static` — static 3-frame IK to consistent random targets (FK of random
  in-limit configurations), from home and from random starts, for every treeik solver.
* :mod:`~treeik.bench.peers` — the E3 chain of the seed tree: treeik ``poe`` vs
  ``modern_robotics.IKinSpace`` on the same targets and starts.
* :mod:`~treeik.bench.scaling` — step and static-solve cost vs joints and frame tasks on
  generated trees.
* :mod:`~treeik.bench.coldstart` — ``treeik solve`` in a new process, wall time per solver.
* :mod:`~treeik.bench.batch` — ``treeik.batch`` throughput against workers (1, 2) for IK
  problems and clips, on the process pool and on Ray; speed-up and per-task overhead.
* :mod:`~treeik.bench.retarget` — a procedural walking clip retargeted onto each humanoid:
  frames/s, keypoint RMS, foot slide, limits and speeds (issue 15's targets).
* :mod:`~treeik.bench.humanoids` — a real CMU hop clip onto several humanoids (and ``robots``,
  automatic map): the geometry figures against issue 23's targets, next to a GMR-style loop.

Around them: :mod:`~treeik.bench.config` (goals and work sizes), :mod:`~treeik.bench.problems`
(random configurations, consistent targets, generated trees, stock mink's problem),
:mod:`~treeik.bench.timing` (progress bar, interleaving, paired ratios, cProfile),
:mod:`~treeik.bench.machine`, :mod:`~treeik.bench.targets` (hit or miss, profiles of misses)
and :mod:`~treeik.bench.report` (Markdown and JSON).

Timing rules: every comparison runs its contestants interleaved (A B C, B C A, ... round by
round, or problem by problem), so machine load drifts hit all of them alike; ratios are taken
pair by pair (same round or same problem) and then summarised by their median. Times are wall
clock (``time.perf_counter``) in seconds in the JSON and in µs/ms in the report.
"""

from __future__ import annotations

import os
import shlex
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from treeik.bench.batch import batch_units, bench_batch
from treeik.bench.coldstart import bench_cold_start
from treeik.bench.collision import bench_collision, collision_total_units
from treeik.bench.config import (
    SECTIONS,
    W_COLD,
    W_STATIC,
    W_STEP,
    BenchConfig,
    check_sections,
    w_scaling,
)
from treeik.bench.humanoids import bench_humanoids, humanoids_units
from treeik.bench.machine import machine_info
from treeik.bench.peers import bench_peers
from treeik.bench.problems import random_q, scaling_tree, scaling_tree_xml
from treeik.bench.report import render_markdown, write_json
from treeik.bench.retarget import bench_retarget, retarget_units
from treeik.bench.scaling import bench_scaling, plot_scaling, scaling_sizes
from treeik.bench.static import bench_static, bench_static_rows
from treeik.bench.step import bench_step, bench_step_rows, humanoid_rows, step_total_units
from treeik.bench.targets import judge_targets, profile_misses
from treeik.bench.timing import interleaved_times, paired_ratio, progress_bar, summary

__all__ = [
    "BenchConfig",
    "bench_batch",
    "bench_cold_start",
    "bench_collision",
    "bench_command",
    "bench_humanoids",
    "bench_peers",
    "bench_retarget",
    "bench_scaling",
    "bench_static",
    "bench_step",
    "bench_step_rows",
    "humanoid_rows",
    "interleaved_times",
    "paired_ratio",
    "random_q",
    "render_markdown",
    "run_bench",
    "scaling_tree",
    "scaling_tree_xml",
    "summary",
]


def bench_command(
    cfg: BenchConfig,
    out: str | os.PathLike[str] | None,
    json_path: str | os.PathLike[str] | None,
    progress: bool,
    note: str | None,
    models: Sequence[tuple[str, Sequence[str]]] = (),
    only: Sequence[str] | None = None,
    robots: Sequence[str] = (),
) -> str:
    """The ``treeik bench`` command line that runs :func:`run_bench` with these arguments."""
    argv = ["treeik", "bench"] + (["--quick"] if cfg.quick else []) + ["--seed", str(cfg.seed)]
    if only is not None:
        argv += ["--only", ",".join(only)]
    if out is not None:
        argv += ["--out", os.fspath(out)]
    if json_path is not None:
        argv += ["--json", os.fspath(json_path)]
    if not progress:
        argv.append("--no-progress")
    if note:
        argv += ["--note", note]
    for spec, frames in models:
        argv += ["--model", os.fspath(spec), "--frames", ",".join(frames)]
    for robot in robots:
        argv += ["--robot", os.fspath(robot)]
    return shlex.join(argv)


def run_bench(
    quick: bool = False,
    out: str | os.PathLike[str] | None = None,
    json_path: str | os.PathLike[str] | None = None,
    progress: bool = True,
    seed: int = 0,
    note: str | None = None,
    models: Sequence[tuple[str, Sequence[str]]] = (),
    only: Sequence[str] | None = None,
    robots: Sequence[str] = (),
) -> dict[str, Any]:
    """Run every section (or those in ``only``, names from :data:`SECTIONS`); write the
    Markdown report to ``out`` and the raw figures to ``json_path`` (either may be ``None``;
    missing folders are created). Returns the results dict, whose ``command`` is the ``treeik
    bench`` command line of these arguments. A target whose sections did not run is "not
    measured".

    ``models`` adds robot rows to the step section: (MJCF path or bundled name, frames);
    ``robots`` adds humanoid MJCFs to the humanoids section (automatic map)."""
    from treeik.solvers.registry import solver_names

    picked = list(SECTIONS) if only is None else check_sections(only)
    cfg = BenchConfig.make(quick, seed)
    cold_solvers = solver_names()
    rows = humanoid_rows(models)
    # Each section: its progress units and how it runs (the keys are SECTIONS).
    sections = {
        "step": (step_total_units(cfg), lambda bar: bench_step(cfg, bar)),
        "step_rows": (
            W_STEP * cfg.step_rounds * len(rows),
            lambda bar: bench_step_rows(cfg, rows, bar),
        ),
        "collision": (collision_total_units(cfg), lambda bar: bench_collision(cfg, bar)),
        "static": (2 * W_STATIC * cfg.n_static, lambda bar: bench_static(cfg, bar)),
        "static_rows": (
            W_STATIC * cfg.n_static_rows * len(rows),
            lambda bar: bench_static_rows(cfg, rows, bar),
        ),
        "peers": (2 * cfg.n_peer, lambda bar: bench_peers(cfg, bar)),
        "scaling": (len(scaling_sizes(cfg)) * w_scaling(cfg), lambda bar: bench_scaling(cfg, bar)),
        "cold_start": (
            W_COLD * len(cold_solvers) * (cfg.cold_start_runs + 1),
            lambda bar: bench_cold_start(cfg, cold_solvers, bar),
        ),
        "retarget": (retarget_units(cfg), lambda bar: bench_retarget(cfg, bar)),
        "humanoids": (
            humanoids_units(cfg, robots),
            lambda bar: bench_humanoids(cfg, robots, bar),
        ),
        "batch": (batch_units(cfg), lambda bar: bench_batch(cfg, bar)),
    }
    assert tuple(sections) == SECTIONS  # one list of the sections, in run order
    total = sum(sections[name][0] for name in picked)
    t0 = time.perf_counter()
    results: dict[str, Any] = {
        "command": bench_command(
            cfg, out, json_path, progress, note, models, None if only is None else picked, robots
        ),
        "machine": machine_info(),
        "config": asdict(cfg),
        "note": note,
        "sections": picked,
    }
    with warnings.catch_warnings():
        # qpsolvers warns on every dense→sparse conversion (osqp, clarabel): that conversion is
        # part of what stock mink costs with those backends; thousands of warnings bury the bar.
        warnings.filterwarnings("ignore", message="Converted matrix")
        with progress_bar(total, enabled=progress) as bar:
            for name in picked:
                results[name] = sections[name][1](bar)
        results["targets"] = judge_targets(results)
        results["profiles"] = profile_misses(results, cfg)
    results["elapsed_s"] = time.perf_counter() - t0
    if out is not None:
        out_path = Path(out)
        img_path = out_path.parent / "img" / "bench_scaling.png"
        image = None
        if "scaling" in results:
            plot_scaling(results["scaling"], img_path, cfg)
            image = os.path.relpath(img_path, out_path.parent)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(render_markdown(results, image), encoding="utf-8")
    if json_path is not None:
        write_json(results, json_path)
    return results
