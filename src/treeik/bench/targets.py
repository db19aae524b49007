"""The targets: hit or miss of each goal with the figure it was judged on, and a cProfile of
the hot path of every missed one."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from treeik.bench.config import (
    DT,
    SEED_FRAMES,
    TARGET_COLD_START_S,
    TARGET_HUMANOID_RATIO,
    TARGET_MEDIAN_S,
    TARGET_PEER_SPEEDUP,
    TARGET_ROWS_MAX_FRAMES,
    TARGET_ROWS_MAX_JOINTS,
    TARGET_ROWS_MEDIAN_MAX_JOINTS,
    TARGET_ROWS_MEDIAN_S,
    TARGET_ROWS_SUCCESS,
    TARGET_STEP_RATIO,
    TARGET_SUCCESS,
    TOL_POS,
    TOL_ROT,
    BenchConfig,
)
from treeik.bench.problems import (
    make_bench_solver,
    scaling_tree_split,
    solver_available,
    static_problems,
    step_problem,
)
from treeik.bench.timing import profile_top
from treeik.model import load_model
from treeik.solvers.policy import DEFAULT_RESTARTS

#: The targets judged on timings: a miss among them may be the host's load, said beside it.
TIMED_TARGETS = ("step_ratio", "static_median", "peer_speedup", "humanoid_tick", "cold_start")


def note_load(
    t: dict[str, Any],
    results: Mapping[str, Any],
    now: float | None = None,
    keys: Sequence[str] = TIMED_TARGETS,
) -> None:
    """Beside every missed timing target: the host's 1-minute load average at the run's start
    and end (``now``, default read here) against its usable cores, and the spread of the
    repeats the figure is the median of, where the section kept them (``load`` and
    ``load_note``). A load at or above the cores means the timings shared the CPU."""
    machine = results.get("machine") or {}
    start = (machine.get("load_average_1_5_15") or [None])[0]
    if now is None:
        try:
            now = round(os.getloadavg()[0], 2)
        except OSError:  # no load average on this OS
            now = None
    cores = machine.get("cores_usable") or os.cpu_count() or 1
    seen = [x for x in (start, now) if x is not None]
    for key in keys:
        target = t.get(key)
        if not target or target.get("hit") is not False:
            continue
        busy = bool(seen) and max(seen) >= cores
        load: dict[str, Any] = {
            "load_average_1m_start": start,
            "load_average_1m_end": now,
            "cores_usable": cores,
            "busy": busy,
        }
        spread = _repeats(key, results)
        if spread is not None:
            load["repeats"] = spread
        target["load"] = load
        target["load_note"] = _load_note(load)


def _repeats(key: str, results: Mapping[str, Any]) -> dict[str, Any] | None:
    """The summary (min, median, p95, n) of the repeats behind a timing target's figure."""
    if key == "step_ratio":
        step = results.get("step") or {}
        entry = (step.get("backends") or {}).get(step.get("judged_backend"), {})
        summary = entry.get("ratio_treeik_over_stock")
        unit = "x"
    elif key == "cold_start":
        cold = results.get("cold_start") or {}
        summary = ((cold.get("solvers") or {}).get(cold.get("worst_solver")) or {}).get("wall_s")
        unit = " s"
    else:
        return None
    if not summary or not summary.get("n"):
        return None
    return {k: summary[k] for k in ("min", "median", "p95", "n")} | {"unit": unit}


def _load_note(load: Mapping[str, Any]) -> str:
    """One phrase: how busy the host was, and the repeats' spread."""
    figures = [
        f"{load[k]:.2f} at the {when}"
        for k, when in (("load_average_1m_start", "start"), ("load_average_1m_end", "end"))
        if load[k] is not None
    ]
    if figures:
        head = "host busy" if load["busy"] else "host not busy"
        text = f"{head}: load average {' and '.join(figures)} on {load['cores_usable']} cores"
    else:
        text = "host load unknown"
    r = load.get("repeats")
    if r is not None:
        u = r["unit"]
        text += (
            f"; repeats {r['min']:.3g}{u} min, {r['median']:.3g}{u} median, "
            f"{r['p95']:.3g}{u} p95 over {r['n']}"
        )
    return text


def target_lines(t: Mapping[str, Any]) -> list[str]:
    """The targets as the command prints them: key, hit / MISS, figure, goal (and the load
    note beside a miss)."""
    lines = []
    for key, target in t.items():
        hit = target["hit"]
        state = "not measured" if hit is None else ("hit" if hit else "MISS")
        value = target["value"]
        shown = "—" if value is None else f"{value:.4g}"
        line = f"{key:15s} {state:12s} {shown:>10s}  {target['goal']}"
        if target.get("load_note"):
            line += f"  ({target['load_note']})"
        lines.append(line)
    return lines


def judge_targets(results: dict[str, Any]) -> dict[str, Any]:
    """Hit / miss of issue 6's targets and issue 17's cold start, with the figures they were
    judged on."""
    # A section that did not run (``treeik bench --only``) leaves its targets not measured.
    step = results.get("step") or {"backends": {}}
    ratio = step.get("judged_ratio")
    diffs = [e["max_abs_dq_diff"] for e in step["backends"].values() if "max_abs_dq_diff" in e]
    t: dict[str, Any] = {
        "step_ratio": {
            "goal": f"treeik QP step <= {TARGET_STEP_RATIO}x stock mink.solve_ik",
            "value": ratio,
            "backend": step.get("judged_backend"),
            "hit": None if ratio is None else bool(ratio <= TARGET_STEP_RATIO),
            "max_abs_dq_diff": max(diffs) if diffs else None,
        }
    }
    best = (results.get("static") or {}).get("best")
    t["static_success"] = {
        "goal": f"best solver >= {100 * TARGET_SUCCESS:.1f}% success (home and random starts)",
        "value": None if best is None else best["min_success_rate"],
        "solver": None if best is None else best["solver"],
        "hit": None if best is None else bool(best["min_success_rate"] >= TARGET_SUCCESS),
    }
    t["static_median"] = {
        "goal": f"best solver median <= {TARGET_MEDIAN_S * 1e3:g} ms",
        "value": None if best is None else best["max_median_time_s"],
        "solver": None if best is None else best["solver"],
        "hit": None if best is None else bool(best["max_median_time_s"] <= TARGET_MEDIAN_S),
    }
    peers = results.get("peers") or {}
    if peers.get("starts"):
        speed = min(
            min(e["speedup_all"]["median"], e["speedup_both_solved"]["median"])
            for e in peers["starts"].values()
        )
        # A pose reached outside the joint limits is no solution for the robot, so success is
        # compared on in-limit solutions; the raw pose-only comparison is reported beside it.
        succ_ok = all(
            e["poe"]["success_in_limits_rate"] >= e["IKinSpace"]["success_in_limits_rate"]
            for e in peers["starts"].values()
        )
        raw_ok = all(
            e["poe"]["success_rate"] >= e["IKinSpace"]["success_rate"]
            for e in peers["starts"].values()
        )
        t["peer_speedup"] = {
            "goal": f"poe >= {TARGET_PEER_SPEEDUP:g}x faster than IKinSpace, success >= its",
            "value": speed,
            "success_equal_or_better": succ_ok,
            "raw_success_equal_or_better": raw_ok,
            "hit": bool(speed >= TARGET_PEER_SPEEDUP and succ_ok),
        }
    else:
        t["peer_speedup"] = {
            "goal": f"poe >= {TARGET_PEER_SPEEDUP:g}x faster than IKinSpace",
            "value": None,
            "hit": None,
        }
    t["humanoid_tick"] = judge_humanoid_tick(results.get("step_rows") or [])
    t["static_rows"] = judge_static_rows(
        results.get("static_rows") or [], (results.get("scaling") or {}).get("rows") or []
    )
    if "static_rows" not in results or "scaling" not in results:  # judged on part of its rows
        t["static_rows"].update(value=None, hit=None, misses=[], reasons=[])
    cold = results.get("cold_start") or {}
    worst = cold.get("worst_median_s")
    failed = bool(cold.get("errors"))
    t["cold_start"] = {
        "goal": f"`treeik solve` in a new process <= {TARGET_COLD_START_S:g} s wall, every solver",
        "value": worst,
        "solver": cold.get("worst_solver"),
        "split": _cold_split(cold),
        "errors": cold.get("errors", {}),
        "hit": None
        if worst is None and not failed
        else bool(worst is not None and worst <= TARGET_COLD_START_S and not failed),
    }
    note_load(t, results)
    return t


def _cold_split(cold: dict[str, Any]) -> dict[str, float] | None:
    """Where the slowest solver's median cold start goes: the bare interpreter, treeik's imports
    (``--version`` minus it), the reported solve, and the rest (model, solver set-up)."""
    worst = cold.get("worst_solver")
    base = cold.get("baselines") or {}
    try:
        wall = cold["solvers"][worst]["wall_s"]["median"]
        solve = cold["solvers"][worst]["reported_time_s"]["median"]
        interp = base["python -c pass"]["wall_s"]["median"]
        version = base["treeik --version"]["wall_s"]["median"]
    except (KeyError, TypeError):
        return None
    if not all(isinstance(x, float) and np.isfinite(x) for x in (wall, solve, interp, version)):
        return None
    return {
        "wall_s": wall,
        "interpreter_s": interp,
        "imports_s": version - interp,
        "solve_s": solve,
        "rest_s": wall - version - solve,
    }


def is_humanoid_row(row: dict[str, Any]) -> bool:
    """A row the humanoid tick target applies to: a free base and at least 29 more DoFs."""
    return bool(row.get("free_base")) and row.get("nv", 0) >= 35


def judge_humanoid_tick(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 17's tick target: on every humanoid row (free base + >= 29 joints), treeik's tick
    <= 0.25x stock mink's and <= 0.25x pink's (the worst of the medians of paired ratios)."""
    judged = [r for r in rows if "times" in r and is_humanoid_row(r)]
    ratios: list[tuple[float, str]] = []
    for r in judged:
        ratios.append((r["ratio_treeik_over_stock"]["median"], f"{r['label']} vs stock mink"))
        if "ratio_treeik_over_pink" in r:
            ratios.append((r["ratio_treeik_over_pink"]["median"], f"{r['label']} vs pink"))
    worst = max(ratios, default=None)
    no_pink = [r["label"] for r in judged if "ratio_treeik_over_pink" not in r]
    return {
        "goal": f"humanoid tick <= {TARGET_HUMANOID_RATIO:g}x stock mink and pink",
        "value": None if worst is None else worst[0],
        "where": None if worst is None else worst[1],
        "rows": [r["label"] for r in judged],
        "without_pink": no_pink,
        "hit": None if worst is None else bool(worst[0] <= TARGET_HUMANOID_RATIO),
    }


def static_cases(
    static_rows: list[dict[str, Any]], scaling_rows: list[dict[str, Any]]
) -> list[tuple[str, int, dict[str, Any]]]:
    """(label, joints, per-solver summary) of every static row issue 17 item 3 judges: the
    humanoid rows and the scaling trees up to 60 joints × 8 frames."""
    cases = [(r["label"], r["joints"], r["static"]) for r in static_rows if "static" in r]
    cases += [
        (f"tree {r['joints']}×{r['frames']}", r["joints"], r["static"])
        for r in scaling_rows
        if "static" in r
        and r["joints"] <= TARGET_ROWS_MAX_JOINTS
        and r["frames"] <= TARGET_ROWS_MAX_FRAMES
    ]
    return cases


def judge_static_rows(
    static_rows: list[dict[str, Any]], scaling_rows: list[dict[str, Any]]
) -> dict[str, Any]:
    """Issue 17 item 3: the best solver (highest worst success; ties: lowest worst median)
    >= 99.9 % success on every humanoid row and scaling tree up to 60×8, and median <= 1 ms
    on those up to 36 joints. Only solvers that ran every problem of every case compete (qp
    runs on the first problems only)."""
    cases = static_cases(static_rows, scaling_rows)
    goal = (
        f"static IK >= {100 * TARGET_ROWS_SUCCESS:.1f}% on humanoids and trees <= "
        f"{TARGET_ROWS_MAX_JOINTS}×{TARGET_ROWS_MAX_FRAMES}, median <= "
        f"{TARGET_ROWS_MEDIAN_S * 1e3:g} ms up to {TARGET_ROWS_MEDIAN_MAX_JOINTS} joints"
    )
    full = {label: max(s["n"] for s in st.values()) for label, _, st in cases if st}
    names = sorted({n for _, _, st in cases for n in st})
    rank = []
    for name in names:
        per = [(label, j, st.get(name)) for label, j, st in cases]
        if any(s is None or s["n"] < full[label] for label, _, s in per):
            continue
        worst_succ = min(per, key=lambda p: p[2]["success_rate"])
        timed = [p for p in per if p[1] <= TARGET_ROWS_MEDIAN_MAX_JOINTS]
        worst_med = max(timed, key=lambda p: p[2]["time_s"]["median"], default=None)
        rank.append((-worst_succ[2]["success_rate"], _median(worst_med), name, per))
    if not rank:
        return {"goal": goal, "value": None, "hit": None, "solver": None, "misses": []}
    rank.sort(key=lambda r: (r[0], r[1]))
    neg_succ, med, name, per = rank[0]
    misses, reasons = [], []
    branches = _branch_joints(scaling_rows)
    for label, joints, s in per:
        why = []
        if s["success_rate"] < TARGET_ROWS_SUCCESS:
            why.append(f"{100 * s['success_rate']:.1f}%")
            unsolved = round(s["n"] * (1.0 - s["success_rate"]))
            reason = (
                f"{label}: {unsolved} of {s['n']} unsolved after up to {DEFAULT_RESTARTS} restarts"
            )
            if label in branches:
                reason += (
                    f" ({branches[label]:.3g} joints per branch for its 6-D pose: a branch has "
                    "few solutions, and its restarts must land in one of their basins)"
                )
            reasons.append(reason)
        if joints <= TARGET_ROWS_MEDIAN_MAX_JOINTS and s["time_s"]["median"] > TARGET_ROWS_MEDIAN_S:
            why.append(f"median {s['time_s']['median'] * 1e3:.2f} ms")
            reason = (
                f"{label}: median {s['time_s']['median'] * 1e3:.2f} ms = "
                f"{s['iterations_median']:g} iterations (restarts included) at "
                f"{s['per_iteration_s'] * 1e6:.1f} µs each, Python's share of a restart included"
            )
            first = s.get("first_descent_rate", float("nan"))
            if np.isfinite(first):
                reason += (
                    f"; the first descent from home solved {100 * first:.1f}% of the problems, "
                    f"the rest restarted ({s['restarts_mean']:.2f} restarts a solve on average)"
                )
            reasons.append(reason)
        if why:
            misses.append(f"{label}: {', '.join(why)}")
    return {
        "goal": goal,
        "solver": name,
        "value": -neg_succ,
        "worst_median_s": med,
        "cases": [label for label, _, _ in per],
        "misses": misses,
        "reasons": reasons,
        "hit": not misses,
    }


def _branch_joints(scaling_rows: list[dict[str, Any]]) -> dict[str, float]:
    """Mean joints per branch of each scaling tree, by its static-case label."""
    return {
        f"tree {r['joints']}×{r['frames']}": float(
            np.mean(scaling_tree_split(r["joints"], r["frames"])[1])
        )
        for r in scaling_rows
    }


def _median(p: tuple[str, int, dict[str, Any]] | None) -> float:
    return float("nan") if p is None else float(p[2]["time_s"]["median"])


def profile_misses(results: dict[str, Any], cfg: BenchConfig) -> dict[str, Any]:
    """cProfile the hot path of every missed target; returns the top entries per miss."""
    out: dict[str, Any] = {}
    targets = results["targets"]
    model = load_model("seed_tree")
    rng = np.random.default_rng([cfg.seed, 5])
    if targets["step_ratio"]["hit"] is False:
        backend = results["step"]["judged_backend"]  # measured: the step section ran
        solver = make_bench_solver("qp", model, backend=backend)
        q, tg = step_problem(model, rng, SEED_FRAMES)
        out["step"] = {
            "what": f"treeik QPSolver.step ({backend}), seed tree",
            **profile_top(lambda: solver.step(q, tg, DT), cfg.profile_calls),
        }
    best = (results.get("static") or {}).get("best")
    for key in ("static_success", "static_median"):
        if targets[key]["hit"] is False and best is not None and "static" not in out:
            solver = make_bench_solver(best["solver"], model)
            probs = static_problems(model, max(10, cfg.profile_calls // 10), rng, SEED_FRAMES)
            it = iter(range(10**9))

            def solve_next(solver=solver, probs=probs, it=it) -> None:
                tg, q0 = probs[next(it) % len(probs)]
                solver.solve(tg, q0, tol_pos=TOL_POS, tol_rot=TOL_ROT)

            out["static"] = {
                "what": f"treeik {best['solver']}.solve, seed tree, random starts",
                **profile_top(solve_next, len(probs)),
            }
    if targets["peer_speedup"]["hit"] is False and solver_available("poe") is None:
        solver = make_bench_solver("poe", model)
        probs = static_problems(model, max(10, cfg.profile_calls // 10), rng, ["E3"])
        it2 = iter(range(10**9))

        def poe_next(solver=solver, probs=probs, it=it2) -> None:
            tg, q0 = probs[next(it) % len(probs)]
            solver.solve(tg, q0, tol_pos=TOL_POS, tol_rot=TOL_ROT)

        out["peers"] = {
            "what": "treeik poe.solve, E3 chain, random starts",
            **profile_top(poe_next, len(probs)),
        }
    return out
