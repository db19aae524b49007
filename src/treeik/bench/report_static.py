"""The report's static-IK sections: the humanoid rows, the seed tree, the peers on identical
problems and the cold start."""

from __future__ import annotations

import math
from typing import Any

from treeik.bench.markdown import (
    fmt_hit,
    fmt_ms,
    fmt_pct,
    fmt_s,
    fmt_us,
    table,
)


def static_rows_target_row(sr: dict[str, Any] | None) -> list[list[str]]:
    """The targets-table row of issue 17 item 3 (static IK on humanoids and trees)."""
    if sr is None:
        return []
    if sr["value"] is None:
        return [[sr["goal"], "— (not measured)", fmt_hit(None), "—"]]
    val = (
        f"{fmt_pct(sr['value'])} worst success, {fmt_ms(sr['worst_median_s'])} ms worst median "
        f"({sr['solver']}, {len(sr['cases'])} rows)"
    )
    gap = "—" if sr["hit"] else "missed on " + "; ".join(sr["misses"])
    return [[sr["goal"], val, fmt_hit(sr["hit"]), gap]]


def render_static_rows(rows: list[dict[str, Any]] | None) -> list[str]:
    """Static full-pose IK on the humanoid rows, from home."""
    if not rows:
        return []
    lines = [
        "",
        "## Static IK on humanoids (full poses, from home)",
        "",
        "Each robot row's frames (pelvis, feet, hands or forearms) at FK of random in-limit "
        "joint angles (the base at qpos0), solved from the home keyframe; success judged by "
        "MuJoCo FK at 1e-6 m / 1e-6 rad. `qp` runs on the first problems only (its count is "
        "in the n column).",
        "",
    ]
    cells: list[list[object]] = []
    for r in rows:
        if "missing" in r:
            cells.append([r["label"], "—", "—", "—", f"not measured: {r['missing']}", "", "", ""])
            continue
        for name, s in r["static"].items():
            cells.append(
                [
                    r["label"],
                    r["nv"],
                    f"`{name}`",
                    s["n"],
                    fmt_pct(s["success_rate"]),
                    fmt_ms(s["time_s"]["median"]),
                    fmt_ms(s["time_s"]["p95"]),
                    f"{s['iterations_median']:.0f}",
                ]
            )
    header = "robot, nv, solver, n, success, median [ms], p95 [ms], median iterations"
    return lines + table(header.split(", "), cells)


def render_static(static: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "## Static IK (seed tree, 3 frames)",
        "",
        f"{static['n']} consistent targets (E1, E2, E3 full poses = FK of random in-limit "
        "configurations), solved from the home configuration and from an independent random "
        f"in-limit start. Success: every frame within {static['tol_pos_m']:g} m and "
        f"{static['tol_rot_rad']:g} rad by MuJoCo FK of the returned q (checked by the harness, "
        f"not the solver's flag). `poe-damped` runs at the report's λ = "
        f"{static['poe_damped_lambda']:g}. Problems interleave the solvers (rotating order). "
        "Every POE method runs the one Newton loop compiled by Numba (a few µs per update; "
        "a process runs it uncompiled for its first 0.25 s of POE work, before the bench "
        "measures).",
        "",
    ]
    if static.get("solvers"):
        lines += [
            "Solvers as configured: " + "; ".join(f"`{d}`" for d in static["solvers"].values()),
            "",
        ]
    if static["missing"]:
        lines += [
            "Not measured: " + "; ".join(f"`{k}` ({why})" for k, why in static["missing"].items()),
            "",
        ]
    for starts, rows in static["starts"].items():
        header = [
            "solver",
            "success",
            "median [ms]",
            "p95 [ms]",
            "median of successful [ms]",
            "median iterations",
            "crashes",
        ]
        cells = [
            [
                f"`{name}`",
                fmt_pct(r["success_rate"]),
                fmt_ms(r["time_s"]["median"]),
                fmt_ms(r["time_s"]["p95"]),
                fmt_ms(r["time_s_successful"]["median"]),
                f"{r['iterations_median']:.0f}",
                r["crashes"],
            ]
            for name, r in rows.items()
        ]
        lines += [f"**From {starts} starts**", "", *table(header, cells), ""]
    return lines


def render_peers(peers: dict[str, Any]) -> list[str]:
    lines = ["", "## Peers on identical problems (E3 chain)", ""]
    if "missing" in peers:
        return [*lines, f"Not measured: {peers['missing']}"]
    lines += [
        f"The seed tree's E3 chain ({', '.join(peers['chain_joints'])}; 8 joints, full 6-D pose): "
        f"{peers['n']} targets = FK of random in-limit configurations, the same starts (home, "
        "random in-limit) for both. treeik `poe` solves the E3 target on the seed tree; pip "
        "`modern_robotics.IKinSpace` gets the chain's space screws and home pose taken from "
        "the same MJCF (`PoeTree`), eomg = ev = 1e-6.",
        "",
        "How the tolerances compare: IKinSpace stops when ‖ω_s‖ ≤ eomg and ‖v_s‖ ≤ ev with "
        "V_s = [Ad_Tsb] log(Tsb⁻¹T), the error twist in the space frame. ‖ω_s‖ is exactly the "
        "rotation error angle, but v_s = (position error) + p × ω_s (to first order) is not a "
        "distance. So both solvers' final q are judged by the same check as the static section "
        "(MuJoCo FK: ≤ 1e-6 m, ≤ 1e-6 rad); IKinSpace's own flag is shown beside it. "
        "IKinSpace has no joint limits and stops after its hard-coded 20 iterations; treeik "
        "keeps joints in their limits.",
        "",
        "Success columns: *pose* = the FK check alone; *in limits* = the FK check and every "
        "joint inside its MJCF range (a pose reached outside the limits is no solution for the "
        "robot); *own flag* = the solver's own converged flag. Speed-up = IKinSpace time / "
        "this solver's time on the same problem, median over problems. treeik `ik_space` is "
        "treeik's flat chain function running MR's algorithm (undamped Newton, 20 iterations, "
        "no limits) in treeik's compiled loop, shown to separate algorithm from "
        "implementation (limits, restarts, step control); treeik `poe` is the full solver.",
        "",
    ]
    header = [
        "starts",
        "solver",
        "pose success",
        "in limits",
        "own flag",
        "median [ms]",
        "p95 [ms]",
        "median iterations",
        "IKinSpace time / this, median (both solved)",
    ]
    cells: list[list[str]] = []
    labels = {
        "poe": "treeik `poe`",
        "IKinSpace": "`modern_robotics.IKinSpace`",
        "ik_space": "treeik `ik_space` (MR's algorithm)",
    }
    for starts, e in peers["starts"].items():
        for who in peers.get("contestants", ["poe", "IKinSpace"]):
            r = e[who]
            if who == "poe":
                speed = (
                    f"{e['speedup_all']['median']:.1f}x "
                    f"({e['speedup_both_solved']['median']:.1f}x, n = {e['n_both_solved']})"
                )
            elif who == "ik_space" and "speedup_ik_space" in e:
                speed = f"{e['speedup_ik_space']['median']:.1f}x"
            else:
                speed = "1"
            it = r["iterations_median"]
            cells.append(
                [
                    starts,
                    labels.get(who, who),
                    fmt_pct(r["success_rate"]),
                    fmt_pct(r["success_in_limits_rate"]),
                    fmt_pct(r["own_flag_success_rate"]),
                    fmt_ms(r["time_s"]["median"]),
                    fmt_ms(r["time_s"]["p95"]),
                    "—" if not math.isfinite(it) else f"{it:.0f}",
                    speed,
                ]
            )
    return lines + table(header, cells)


def render_cold_start(cold: dict[str, Any]) -> list[str]:
    lines = [
        "",
        "## Cold start (`treeik solve` in a new process)",
        "",
        f"`{cold['command']}` for every solver S, each in a new process started as "
        f"`{cold['launcher']}`: wall time from start to exit, median of {cold['runs']} runs "
        "per solver, the solvers interleaved in rotating order after one unmeasured warm-up run "
        "each (it fills the Numba and OS file caches; its time is the *first run* column). "
        "*Solve* is the `time_s` the command reports for the solve itself; the rest is the "
        "process: interpreter, imports, model, the solver's one-off setup. The bare interpreter "
        "and `treeik --version` (imports and argument parser, no model, no "
        "solver) are measured in the same rounds. *CPU* is the process's median CPU time "
        "(user + system): on a loaded host the wall time grows with the load, the CPU time "
        "much less." + _cold_start_disk(cold) + " Times in s.",
        "",
    ]
    header = "command, median [s], p95 [s], min [s], CPU [s], solve [s], first run [s], converged"
    rows: list[list[str]] = []
    for name, e in cold["baselines"].items():
        w = e["wall_s"]
        c = fmt_s(e["cpu_s"]["median"]) if "cpu_s" in e else "—"
        row = [f"`{name}`", fmt_s(w["median"]), fmt_s(w["p95"]), fmt_s(w["min"]), c, "", ""]
        rows.append([*row, e.get("error") or ""])
    for name, e in cold["solvers"].items():
        w = e["wall_s"]
        if e.get("error"):
            rows.append([f"`--solver {name}`", *["—"] * 6, e["error"]])
            continue
        c = fmt_s(e["cpu_s"]["median"]) if "cpu_s" in e else "—"
        rows.append(
            [
                f"`--solver {name}`",
                fmt_s(w["median"]),
                fmt_s(w["p95"]),
                fmt_s(w["min"]),
                c,
                fmt_s(e["reported_time_s"]["median"]),
                fmt_s(e.get("first_run_s")),
                "yes" if e["all_converged"] else "no",
            ]
        )
    return lines + table(header.split(", "), rows)


def _cold_start_disk(cold: dict[str, Any]) -> str:
    """What the processes found on disk: treeik's bytecode, the POE loop's ahead-of-time build."""
    out = ""
    bc = cold.get("bytecode")
    if bc is not None:
        env = (
            "PYTHONDONTWRITEBYTECODE is set, so a module without one is compiled from source "
            "in every process"
            if cold.get("pythondontwritebytecode")
            else "a module without one is compiled once, then written"
        )
        out += (
            f" {bc['current_pyc']} of treeik's {bc['modules']} modules had a current .pyc "
            f"({env}; `make` writes them for an editable install, pip for a wheel)."
        )
    ahead = cold.get("ahead_of_time")
    if ahead is not None:
        if ahead.get("disabled"):
            out += " The POE loop's ahead-of-time build was disabled (TREEIK_NO_AOT)."
        elif ahead.get("poe_loop"):
            out += (
                " The POE loop had its ahead-of-time build for these sources "
                "(`treeik.solvers.aot`; `make` builds it), which `treeik solve` runs without "
                "importing Numba."
            )
        else:
            out += (
                " The POE loop had no ahead-of-time build for these sources: a damped descent "
                "loaded Numba's cached loop first."
            )
    return out


def render_scaling(scaling: dict[str, Any], image: str | None) -> list[str]:
    lines = [
        "",
        "## Scaling (generated trees)",
        "",
        "Trees from `treeik.bench.scaling_tree(joints, frames)`: a trunk, then one branch per "
        "frame, one random-axis hinge per 0.3 m link, a full-pose frame task at each tip. Step: "
        f"same task set as above, backend {scaling['backend']}, medians in µs. Static: "
        "consistent targets (FK of random in-limit configurations) from the home configuration: "
        "median solve time in ms, success at 1e-6 m / 1e-6 rad, and the median time per "
        "update (solve time / iterations), which separates an update's cost from the number "
        "of updates. Failed solves run to their iteration cap, so total times mix both. "
        f"`poe-lm` solves all {scaling.get('n_static', 'the')} problems of a tree; `poe` and "
        "`qp` (slower there) the first "
        f"{scaling.get('n_static_poe', '—')} and {scaling.get('n_static_qp', '—')} only.",
        "",
    ]
    names = scaling["static_solvers"]
    header = ["joints", "frames", "stock step", "treeik step", "ratio"]
    header += [f"`{n}` static [ms] (success; per iteration)" for n in names]
    rows: list[list[str]] = []
    for r in scaling["rows"]:
        st = r["step_s"]
        ratio = r.get("step_ratio")
        cells = [
            str(r["joints"]),
            str(r["frames"]),
            fmt_us(st["stock"]["median"]),
            fmt_us(st.get("treeik", {}).get("median")),
            "—" if ratio is None else f"{ratio:.2f}",
        ]
        for n in names:
            s = r.get("static", {}).get(n)
            cells.append(
                "—"
                if s is None
                else f"{fmt_ms(s['time_s']['median'])} ({fmt_pct(s['success_rate'])}; "
                f"{fmt_us(s['per_iteration_s'])} µs/it)"
            )
        rows.append(cells)
    lines += table(header, rows)
    if image:
        lines += ["", f"![cost vs joints and frames]({image})"]
    return lines
