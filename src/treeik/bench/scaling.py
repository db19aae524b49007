"""Section *scaling*: step and static-solve cost vs joints and vs frame tasks on generated
trees (:func:`treeik.bench.problems.scaling_tree`), and its plot."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from treeik.bench.config import DT, BenchConfig, w_scaling
from treeik.bench.problems import (
    default_qp_settings,
    make_bench_solver,
    qp_settings,
    scaling_tree,
    solver_available,
    static_problems,
    step_problem,
    stock_mink_problem,
)
from treeik.bench.static import run_static, summarize_static
from treeik.bench.timing import advance, interleaved_times, paired_ratio, summary
from treeik.progress import tqdm


def scaling_sizes(cfg: BenchConfig) -> list[tuple[int, int]]:
    """(joints, frames) of the generated trees: the joint sweep, then the frame sweep."""
    sizes = [(n, cfg.scaling_joints_frames) for n in cfg.scaling_joints]
    sizes += [
        (cfg.scaling_frames_joints, k)
        for k in cfg.scaling_frames
        if (cfg.scaling_frames_joints, k) not in sizes
    ]
    return sizes


def bench_scaling(cfg: BenchConfig, progress: tqdm | None = None) -> dict[str, Any]:
    """Step and static-solve cost vs joints (3 frames) and vs frames (60 joints)."""
    import mink

    from treeik.solvers.registry import installed_backends

    backend = installed_backends()[0]
    sizes = scaling_sizes(cfg)
    qp_ok = solver_available("qp") is None
    static_names = [n for n in ("poe", "poe-lm", "qp") if solver_available(n) is None]
    rows = []
    for n_joints, n_frames in sizes:
        model = scaling_tree(n_joints, n_frames, cfg.seed)
        frames = [f"tip{b}" for b in range(n_frames)]
        rng = np.random.default_rng([cfg.seed, 4, n_joints, n_frames])
        q, targets = step_problem(model, rng, frames)
        row: dict[str, Any] = {"joints": n_joints, "frames": n_frames, "backend": backend}
        solver = None
        settings = default_qp_settings(model)
        if qp_ok:
            solver = make_bench_solver("qp", model, backend=backend)
            settings = qp_settings(solver, model)
        prob = stock_mink_problem(model, q, targets, settings)
        c = prob.configuration
        damping = settings.get("damping", 1e-12)

        opts = dict(settings.get("backend_options") or {})

        def stock_tick(c=c, prob=prob, damping=damping, q=q, opts=opts) -> np.ndarray:
            c.update(q)
            v = mink.solve_ik(
                c, prob.tasks, DT, solver=backend, damping=damping, limits=prob.limits, **opts
            )
            return c.integrate(v, DT)

        fns: dict[str, Callable[[], object]] = {"stock": stock_tick}
        if solver is not None:
            fns["treeik"] = lambda solver=solver, q=q, targets=targets: solver.step(q, targets, DT)
        times = interleaved_times(fns, cfg.scaling_rounds, cfg.scaling_inner)
        row["step_s"] = {k: summary(v) for k, v in times.items()}
        if "treeik" in times:
            row["step_ratio"] = paired_ratio(times["treeik"], times["stock"])["median"]
        solvers = {n: make_bench_solver(n, model) for n in static_names}
        if solvers:
            problems = static_problems(model, cfg.n_scaling_static, rng, frames)
            raw = run_static(
                model,
                solvers,
                problems,
                "home",
                limit={"qp": cfg.n_scaling_static_qp, "poe": cfg.n_scaling_static_poe},
            )
            row["static"] = summarize_static(raw)
        rows.append(row)
        advance(progress, f"scaling: {n_joints} joints, {n_frames} frames", w_scaling(cfg))
    return {
        "backend": backend,
        "rows": rows,
        "static_solvers": static_names,
        "n_static": cfg.n_scaling_static,
        "n_static_poe": cfg.n_scaling_static_poe,
        "n_static_qp": cfg.n_scaling_static_qp,
    }


def plot_scaling(scaling: dict[str, Any], path: Path, cfg: BenchConfig) -> None:
    """2×2 panels: step time (top) and static solve time (bottom) vs joints and vs frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    sweeps = [
        ("joints", lambda r: r["frames"] == cfg.scaling_joints_frames, "joints", 0),
        ("frames", lambda r: r["joints"] == cfg.scaling_frames_joints, "frame tasks", 1),
    ]
    for key, keep, xlabel, col in sweeps:
        rows = sorted((r for r in scaling["rows"] if keep(r)), key=lambda r: r[key])
        x = [r[key] for r in rows]
        fixed = (
            f"{cfg.scaling_joints_frames} frames"
            if key == "joints"
            else f"{cfg.scaling_frames_joints} joints"
        )
        ax = axes[0, col]
        for name, style, label in (
            ("stock", "o--", "stock mink.solve_ik"),
            ("treeik", "o-", "treeik qp step"),
        ):
            y = [r["step_s"].get(name, {}).get("median", math.nan) * 1e6 for r in rows]
            if any(math.isfinite(v) for v in y):
                ax.plot(x, y, style, label=label)
        ax.set_ylabel("one control tick, median [µs]")
        ax.set_title(f"step vs {xlabel} ({fixed})")
        ax = axes[1, col]
        for name in scaling["static_solvers"]:
            st = [r.get("static", {}).get(name, {}) for r in rows]
            y = [s.get("time_s", {}).get("median", math.nan) * 1e3 for s in st]
            ax.plot(x, y, "s-", label=f"{name} (labels: success)")
            for xi, yi, s in zip(x, y, st, strict=True):
                if s and math.isfinite(yi):
                    ax.annotate(
                        f"{100 * s['success_rate']:.0f}%",
                        (xi, yi),
                        fontsize=7,
                        textcoords="offset points",
                        xytext=(3, 3),
                    )
        ax.set_ylabel("static solve from home, median [ms]")
        ax.set_title(f"static solve vs {xlabel} ({fixed})")
        for ax in axes[:, col]:
            ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle("treeik bench: generated trees (one run)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
