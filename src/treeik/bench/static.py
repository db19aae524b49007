"""Section *static*: static 3-frame IK on the seed tree to consistent random targets (FK of
random in-limit configurations), from home and from random starts, for every treeik solver.
Success is judged by MuJoCo FK of the returned q, not by the solver's own flag."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from treeik.bench.config import (
    REPORT_DAMPING,
    SEED_FRAMES,
    STATIC_SOLVERS,
    TOL_POS,
    TOL_ROT,
    W_STATIC,
    BenchConfig,
)
from treeik.bench.problems import make_bench_solver, solver_available, static_problems
from treeik.bench.timing import advance, summary
from treeik.model import RobotModel, load_model
from treeik.progress import tqdm
from treeik.solvers.base import Target, pose_errors, within_tolerance


def run_static(
    model: RobotModel,
    solvers: dict[str, Any],
    problems: Sequence[tuple[list[Target], np.ndarray]],
    starts: str,
    progress: tqdm | None = None,
    label: str = "",
    limit: dict[str, int] | None = None,
) -> dict[str, dict[str, list[float]]]:
    """Solve every problem with every solver, interleaved problem by problem.

    ``starts`` is ``"home"`` (the model's home configuration) or ``"random"`` (each problem's
    own random start). Success is judged here, by MuJoCo FK of the returned q, at
    :data:`TOL_POS` and :data:`TOL_ROT`, not by the solver's own flag. ``limit`` caps the
    number of problems of slow solvers (they run on the first problems only).
    """
    limit = limit or {}
    data = mujoco.MjData(model.mj)
    home = model.home_q()
    raw: dict[str, dict[str, list[float]]] = {
        name: {
            "time_s": [],
            "success": [],
            "iterations": [],
            "restarts": [],
            "flag_agrees": [],
            "crashed": [],
        }
        for name in solvers
    }
    names = list(solvers)
    for i, (targets, q_rand) in enumerate(problems):
        q0 = home if starts == "home" else q_rand
        k = i % len(names)
        for name in names[k:] + names[:k]:
            if i >= limit.get(name, len(problems)):
                continue
            rec = raw[name]
            t0 = time.perf_counter()
            try:
                res = solvers[name].solve(targets, q0.copy(), tol_pos=TOL_POS, tol_rot=TOL_ROT)
            except Exception:  # a crash is a failed solve, counted and reported
                rec["time_s"].append(time.perf_counter() - t0)
                rec["success"].append(0.0)
                rec["iterations"].append(math.nan)
                rec["restarts"].append(math.nan)
                rec["flag_agrees"].append(math.nan)
                rec["crashed"].append(1.0)
                continue
            elapsed = time.perf_counter() - t0
            ok = within_tolerance(pose_errors(model, res.q, targets, data), TOL_POS, TOL_ROT)
            rec["time_s"].append(elapsed)
            rec["success"].append(1.0 if ok else 0.0)
            rec["iterations"].append(float(res.iterations))
            rec["restarts"].append(float(res.restarts))
            rec["flag_agrees"].append(1.0 if bool(res.converged) == ok else 0.0)
            rec["crashed"].append(0.0)
        advance(progress, label, W_STATIC)
    return raw


def _mean_uncrashed(x: np.ndarray, rec: dict[str, list[float]]) -> float:
    """Mean of ``x`` (one value per solve) over the solves that did not crash (nan if all did)."""
    ran = np.asarray(rec["crashed"]) == 0.0
    return float(np.mean(x[ran])) if ran.any() else math.nan


def summarize_static(raw: dict[str, dict[str, list[float]]]) -> dict[str, Any]:
    """Success rate, time and iteration statistics per solver."""
    out = {}
    for name, rec in raw.items():
        succ = np.asarray(rec["success"])
        t = np.asarray(rec["time_s"])
        it = np.asarray(rec["iterations"])
        out[name] = {
            "n": int(succ.size),
            "success_rate": float(succ.mean()) if succ.size else math.nan,
            "time_s": summary(t.tolist()),
            "time_s_successful": summary(t[succ > 0].tolist()),
            "iterations_median": float(np.nanmedian(it)) if np.any(np.isfinite(it)) else math.nan,
            # Cost of one update [s]: separates the kernel's cost from how many updates it takes.
            "per_iteration_s": summary((t[it > 0] / it[it > 0]).tolist())["median"],
            # Share of solves that their first descent ended (no restart), and restarts' mean.
            "first_descent_rate": _mean_uncrashed(np.asarray(rec["restarts"]) == 0.0, rec),
            "restarts_mean": _mean_uncrashed(np.asarray(rec["restarts"]), rec),
            "flag_agreement": float(np.nanmean(rec["flag_agrees"]))
            if np.any(np.isfinite(rec["flag_agrees"]))
            else math.nan,
            "crashes": int(np.sum(rec["crashed"])),
        }
    return out


def bench_static(cfg: BenchConfig, progress: tqdm | None = None) -> dict[str, Any]:
    """Static 3-frame IK on the seed tree for every available treeik solver."""
    model = load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 2])
    problems = static_problems(model, cfg.n_static, rng, SEED_FRAMES)
    solvers, missing = {}, {}
    for name in STATIC_SOLVERS:
        why = solver_available(name)
        if why is None:
            try:
                solvers[name] = make_bench_solver(name, model)
            except Exception as exc:
                why = f"{type(exc).__name__}: {exc}"
        if why is not None:
            missing[name] = why
    out: dict[str, Any] = {
        "model": model.name,
        "frames": list(SEED_FRAMES),
        "n": cfg.n_static,
        "tol_pos_m": TOL_POS,
        "tol_rot_rad": TOL_ROT,
        "poe_damped_lambda": REPORT_DAMPING,
        "missing": missing,
        "solvers": {name: _describe(sv) for name, sv in solvers.items()},
        "starts": {},
    }
    for starts in ("home", "random"):
        if not solvers:
            advance(progress, "static: no solvers", W_STATIC * cfg.n_static)
            continue
        raw = run_static(
            model,
            solvers,
            problems,
            starts,
            progress,
            f"static: {starts}",
            limit={"poe-damped": cfg.n_static_damped},
        )
        out["starts"][starts] = summarize_static(raw)
    out["best"] = best_static(out)
    return out


def _describe(solver: Any) -> str:
    """``repr`` of a solver plus its iteration budget (and restarts, if it makes any)."""
    extra = [
        f"{attr}={getattr(solver, attr)}"
        for attr in ("max_iter", "restarts")
        if isinstance(getattr(solver, attr, None), int)
    ]
    return f"{solver!r}" + (f" [{', '.join(extra)}]" if extra else "")


def best_static(static: dict[str, Any]) -> dict[str, Any] | None:
    """The solver with the highest success (ties: lowest median time) over both start kinds."""
    rows = []
    names = {n for s in static["starts"].values() for n in s}
    for name in names:
        per = [static["starts"][k][name] for k in static["starts"] if name in static["starts"][k]]
        succ = min(p["success_rate"] for p in per)
        med = max(p["time_s"]["median"] for p in per)
        rows.append((-succ, med, name))
    if not rows:
        return None
    rows.sort()
    _, med, name = rows[0]
    return {"solver": name, "min_success_rate": -rows[0][0], "max_median_time_s": med}


#: The solvers of the humanoid and scaling static rows (the ones a user would pick there).
ROW_SOLVERS = ("poe", "poe-lm", "qp")


def bench_static_rows(
    cfg: BenchConfig, rows: Sequence[dict[str, Any]], progress: tqdm | None = None
) -> list[dict[str, Any]]:
    """Static full-pose IK on the humanoid rows (issue 17 item 3): ``cfg.n_static_rows`` targets
    (every row frame's pose at FK of a random in-limit configuration, the base at qpos0) from
    home, for :data:`ROW_SOLVERS`; ``qp`` on the first ``cfg.n_static_rows_qp`` only (tens of
    ms a solve). ``rows`` are :func:`treeik.bench.step.humanoid_rows`'s."""
    from treeik.solvers import newton_jit

    newton_jit.warm_up()  # the POE loop compiled before the clock runs (no-op when loaded)
    out = []
    for row in rows:
        entry: dict[str, Any] = {"label": row["label"]}
        if "missing" in row:
            entry["missing"] = row["missing"]
            out.append(entry)
            advance(progress, f"static rows: {row['label']}", W_STATIC * cfg.n_static_rows)
            continue
        model = load_model(row["spec"])
        names = [n for n in ROW_SOLVERS if solver_available(n) is None]
        solvers = {n: make_bench_solver(n, model) for n in names}
        rng = np.random.default_rng([cfg.seed, 8])
        problems = static_problems(model, cfg.n_static_rows, rng, row["frames"])
        raw = run_static(
            model,
            solvers,
            problems,
            "home",
            progress,
            f"static rows: {row['label']}",
            limit={"qp": cfg.n_static_rows_qp},
        )
        entry.update(
            model=model.name,
            nv=model.nv,
            joints=sum(j.type in ("hinge", "slide") for j in model.joints),
            free_base=any(j.type == "free" for j in model.joints),
            frames=list(row["frames"]),
            n=cfg.n_static_rows,
            static=summarize_static(raw),
        )
        out.append(entry)
    return out
