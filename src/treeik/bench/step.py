"""Section *step*: one QP control tick on the seed tree, treeik's ``QPSolver.step`` per backend
next to stock ``mink.solve_ik`` on the identical problem, and the stock tick split into FK
update, QP assembly (``mink.build_ik``) and QP solve; then one tick per robot row (humanoids,
and any MJCF given to ``treeik bench --model``) next to stock mink and pink."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from treeik.bench.config import (
    DT,
    GYM_FRAMES,
    HUMANOID_FRAMES,
    JUDGED_BACKEND,
    SEED_FRAMES,
    W_STEP,
    BenchConfig,
)
from treeik.bench.problems import (
    default_qp_settings,
    make_bench_solver,
    qp_settings,
    solver_available,
    step_problem,
    stock_mink_problem,
)
from treeik.bench.timing import advance, interleaved_times, paired_ratio, summary
from treeik.model import RobotModel, load_model
from treeik.progress import tqdm
from treeik.solvers.base import validate_target


def bench_step(
    cfg: BenchConfig,
    progress: tqdm | None = None,
    model: RobotModel | None = None,
    frames: Sequence[str] = SEED_FRAMES,
    backends: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Step latency: treeik QP step per backend vs stock mink on the identical problem.

    A stock tick is ``configuration.update(q)`` → ``mink.solve_ik`` → ``integrate``; treeik's
    tick is ``QPSolver.step(q, targets, dt)``, which does the same work. Δq of the two are
    compared on the benchmark's own problem (the equality test proper lives in the QP tests).
    """
    import mink
    import qpsolvers

    from treeik.solvers.registry import installed_backends

    model = model or load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 1])
    q, targets = step_problem(model, rng, frames)
    backends = list(backends or installed_backends())
    qp_missing = solver_available("qp")
    out: dict[str, Any] = {
        "model": model.name,
        "nv": model.nv,
        "frames": list(frames),
        "dt_s": DT,
        "rounds": cfg.step_rounds,
        "calls_per_round": cfg.step_inner,
        "backends": {},
        "treeik_available": qp_missing is None,
        "treeik_missing_reason": qp_missing,
    }
    for backend in backends:
        entry: dict[str, Any] = {}
        solver = None
        settings = default_qp_settings(model)
        if qp_missing is None:
            try:
                solver = make_bench_solver("qp", model, backend=backend)
                settings = qp_settings(solver, model)
            except Exception as exc:
                entry["treeik_error"] = f"{type(exc).__name__}: {exc}"
        prob = stock_mink_problem(model, q, targets, settings)
        c = prob.configuration
        damping = settings.get("damping", 1e-12)

        opts = dict(settings.get("backend_options") or {})
        entry["backend_options"] = opts

        def stock_tick(c=c, prob=prob, backend=backend, damping=damping, opts=opts) -> np.ndarray:
            c.update(q)
            v = mink.solve_ik(
                c, prob.tasks, DT, solver=backend, damping=damping, limits=prob.limits, **opts
            )
            return c.integrate(v, DT)

        def fk_only(c=c) -> None:
            c.update(q)

        def assemble(c=c, prob=prob, damping=damping):
            return mink.build_ik(c, prob.tasks, DT, damping=damping, limits=prob.limits)

        problem = assemble()

        def qp_only(problem=problem, backend=backend, opts=opts):
            return qpsolvers.solve_problem(problem, solver=backend, **opts)

        try:
            q_stock = stock_tick()
        except Exception as exc:  # e.g. a backend that cannot solve this QP
            entry["stock_error"] = f"{type(exc).__name__}: {exc}"
            out["backends"][backend] = entry
            continue
        fns: dict[str, Callable[[], object]] = {
            "stock": stock_tick,
            "fk": fk_only,
            "assembly": assemble,
            "solve": qp_only,
        }
        if solver is not None:
            try:
                q_tree = solver.step(q, targets, DT)
                entry["max_abs_dq_diff"] = float(np.max(np.abs((q_tree - q) - (q_stock - q))))
                fns["treeik"] = lambda solver=solver: solver.step(q, targets, DT)
                # A control loop makes new targets every tick: then nothing converted for the
                # last tick can be reused. Checked copies of the same poses, a new set per call.
                pool = [
                    [validate_target(replace(t)) for t in targets]
                    for _ in range(max(2, cfg.step_inner))
                ]
                turn = itertools.cycle(pool)
                fns["treeik_new_targets"] = lambda solver=solver, turn=turn: solver.step(
                    q, next(turn), DT
                )
            except Exception as exc:
                entry["treeik_error"] = f"{type(exc).__name__}: {exc}"
        times = interleaved_times(
            fns, cfg.step_rounds, cfg.step_inner, progress, f"step: {backend}", W_STEP
        )
        entry["times"] = {k: summary(v) for k, v in times.items()}
        entry["split_share_of_stock"] = {
            k: paired_ratio(times[k], times["stock"])["median"] for k in ("fk", "assembly", "solve")
        }
        if "treeik" in times:
            entry["ratio_treeik_over_stock"] = paired_ratio(times["treeik"], times["stock"])
            entry["ratio_new_targets_over_stock"] = paired_ratio(
                times["treeik_new_targets"], times["stock"]
            )
        out["backends"][backend] = entry
    ratios = {
        b: e["ratio_treeik_over_stock"]["median"]
        for b, e in out["backends"].items()
        if "ratio_treeik_over_stock" in e
    }
    # The target is judged on treeik's default backend (daqp): picking whichever backend
    # happens to give the lowest ratio would reward a slow stock baseline, not a fast step.
    judged = JUDGED_BACKEND if JUDGED_BACKEND in ratios else next(iter(ratios), None)
    out["judged_backend"] = judged
    out["judged_ratio"] = ratios.get(judged) if judged else None
    return out


def step_total_units(cfg: BenchConfig) -> int:
    from treeik.solvers.registry import installed_backends

    return W_STEP * cfg.step_rounds * len(installed_backends())


# ---------------------------------------------------------------------- robot rows
def humanoid_rows(extra: Sequence[tuple[str, Sequence[str]]] = ()) -> list[dict[str, Any]]:
    """The robots of the tick rows: the bundled humanoid, gymnasium's (when installed), then
    ``extra`` (MJCF path or bundled name, frames), e.g. from ``treeik bench --model --frames``.

    Each row is ``{"label", "spec", "frames"}`` or, for a robot that cannot be had,
    ``{"label", "missing"}``.
    """
    rows: list[dict[str, Any]] = [
        {"label": "treeik humanoid", "spec": "humanoid", "frames": list(HUMANOID_FRAMES)}
    ]
    try:
        import gymnasium
    except ImportError as exc:
        rows.append({"label": "gymnasium humanoid", "missing": f"gymnasium not installed ({exc})"})
    else:
        path = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "humanoid.xml"
        if path.is_file():
            rows.append(
                {"label": "gymnasium humanoid", "spec": str(path), "frames": list(GYM_FRAMES)}
            )
        else:
            rows.append({"label": "gymnasium humanoid", "missing": f"no {path}"})
    for spec, frames in extra:
        rows.append({"label": Path(spec).stem, "spec": spec, "frames": list(frames)})
    return rows


def bench_step_rows(
    cfg: BenchConfig,
    rows: Sequence[dict[str, Any]],
    progress: tqdm | None = None,
) -> list[dict[str, Any]]:
    """One control tick per robot row: treeik's ``QPSolver.step`` (daqp), stock
    ``mink.solve_ik`` on the identical QP (with ``FreeJointVelocityLimit`` on a floating base)
    and pink on the same targets (:func:`treeik.bench.peers.pink_tick`), interleaved.

    Every tick starts from the same random in-limit q toward targets 0.3 rad away
    (:func:`~treeik.bench.problems.step_problem`), so limits are active, as in a fast motion.
    """
    import mink

    from treeik.bench.peers import pink_tick

    out = []
    for row in rows:
        entry: dict[str, Any] = {"label": row["label"]}
        if "missing" in row:
            entry["missing"] = row["missing"]
            out.append(entry)
            advance(progress, f"step rows: {row['label']}", W_STEP * cfg.step_rounds)
            continue
        model = load_model(row["spec"])
        frames = row["frames"]
        entry.update(
            model=model.name,
            spec=row["spec"],
            nv=model.nv,
            free_base=any(j.type == "free" for j in model.joints),
            frames=list(frames),
        )
        rng = np.random.default_rng([cfg.seed, 6])
        q, targets = step_problem(model, rng, frames)
        solver = make_bench_solver("qp", model, backend=JUDGED_BACKEND)
        settings = qp_settings(solver, model)
        prob = stock_mink_problem(model, q, targets, settings)
        for j in model.joints:
            if j.type == "free":
                prob.limits.append(
                    mink.FreeJointVelocityLimit(
                        model.mj,
                        max_linear_velocity=solver.free_linear_velocity,
                        max_angular_velocity=solver.free_angular_velocity,
                        joint_name=j.name,
                    )
                )
        c = prob.configuration

        def stock_tick(c=c, prob=prob, q=q, damping=settings["damping"]) -> np.ndarray:
            c.update(q)
            v = mink.solve_ik(
                c, prob.tasks, DT, solver=JUDGED_BACKEND, damping=damping, limits=prob.limits
            )
            return c.integrate(v, DT)

        q_stock = stock_tick()
        q_tree = solver.step(q, targets, DT)
        entry["max_abs_dq_diff"] = float(np.max(np.abs(q_tree - q_stock)))
        fns: dict[str, Callable[[], object]] = {
            "stock": stock_tick,
            "treeik": lambda solver=solver, q=q, targets=targets: solver.step(q, targets, DT),
        }
        pink = pink_tick(model, q, targets, settings, DT, JUDGED_BACKEND)
        entry["pink_missing"] = pink.missing
        entry["pink_version"] = pink.version
        if pink.tick is not None:
            fns["pink"] = pink.tick
        for _ in range(cfg.step_inner):  # the compiled assembly loads on the first ticks
            solver.step(q, targets, DT)
        times = interleaved_times(
            fns, cfg.step_rounds, cfg.step_inner, progress, f"step rows: {row['label']}", W_STEP
        )
        entry["times"] = {k: summary(v) for k, v in times.items()}
        entry["ratio_treeik_over_stock"] = paired_ratio(times["treeik"], times["stock"])
        if "pink" in times:
            entry["ratio_treeik_over_pink"] = paired_ratio(times["treeik"], times["pink"])
            entry["ratio_pink_over_stock"] = paired_ratio(times["pink"], times["stock"])
        out.append(entry)
    return out
