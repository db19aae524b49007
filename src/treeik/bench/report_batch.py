"""The report's retargeting and batch sections."""

from __future__ import annotations

from typing import Any

from treeik.bench.markdown import (
    fmt_hit,
    fmt_ms,
    fmt_s,
    table,
)


def render_retarget(section: dict[str, Any] | None) -> list[str]:
    """The retarget section: a row per robot and dialect, then its targets."""
    if not section or "rows" not in section:
        return [] if not section else ["", "## Retargeting", "", section.get("skipped", "")]
    lines = [
        "",
        "## Retargeting (procedural walk, 120 Hz, one QP tick per frame)",
        "",
        f"A {section['clip_s']:g} s walking clip (`treeik.retarget.synth`) onto each robot with "
        f"its bundled map, single process, median of {section['runs']} interleaved run(s). "
        "Loop: the solve loop, first frame's static solve included (wall clock; in brackets "
        "over the process's CPU time); end to end: the whole `retarget()` call (scaling, "
        "contacts, targets, metrics).",
        "",
    ]
    header = [
        "robot",
        "dialect",
        "collision",
        "keypoints",
        "loop frames/s (CPU time)",
        "end to end frames/s",
        "keypoint RMS",
        "stance slide p95 / drift max",
        "limit / speed violations",
        "first frames max speed",
        "jerk RMS",
    ]
    rows = [
        [
            r["robot"],
            r["dialect"],
            "on" if r["collision"] else "off",
            r["keypoints"],
            f"{r['loop_fps']:,.0f} ({r['loop_cpu_fps']:,.0f})",
            f"{r['end_to_end_fps']:,.0f}",
            f"{r['keypoint_rms_m'] * 1000:.1f} mm",
            f"{r['stance_slide_p95_m'] * 1000:.2f} / {r['stance_drift_max_m'] * 1000:.2f} mm",
            f"{r['limit_violations']} / {r['speed_violations']}",
            f"{r['first_frames_speed_max']:.2f} rad/s",
            f"{r['jerk_rms']:.3g} rad/s³",
        ]
        for r in section["rows"]
    ]
    targets = [
        [t["goal"], _shown(key, t["value"]), fmt_hit(t["hit"])]
        for key, t in section["targets"].items()
    ]
    why = [f"- {t['why']}" for t in section["targets"].values() if t.get("why")]
    return [
        *lines,
        *table(header, rows),
        "",
        *table(["target", "measured", "result"], targets),
        *(["", "Why the misses missed (figures of this run):", "", *why] if why else []),
    ]


def _lengths(section: dict[str, Any]) -> str:
    """The batch clips' lengths, for the prose (older results: one length)."""
    if "clip_lengths_s" not in section:
        return f"about {section['clip_s']:g} s each"
    n = section["clip_lengths_s"]
    return f"{min(n):.3g} to {max(n):.3g} s long (log-spaced, {sum(n):.0f} s in all)"


def _spread(row: dict[str, Any]) -> str:
    """The lowest to highest ceiling measured around a row's runs (older results: none)."""
    if "host_speedup_range" not in row:
        return ""
    lo, hi = row["host_speedup_range"]
    return f" ({lo:.2f}–{hi:.2f})"


def render_batch(section: dict[str, Any] | None) -> list[str]:
    """The batch section: throughput, speed-up and overhead per kind, executor and workers."""
    if not section or "rows" not in section:
        return [] if not section else ["", "## Batches", "", section.get("skipped", "")]
    lines = [
        "",
        "## Batches (treeik.batch: process pool and Ray, 1 and 2 workers)",
        "",
        f"solve: {section['problems']} static IK problems on the seed tree (3 full poses, random "
        f"starts, `qp`) in tasks of {section['chunk']}; retarget: {section['clips']} walking "
        f"clips at 120 Hz onto the humanoid, one task each, {_lengths(section)}. "
        "Clips run longest first (their lengths come from the BVH headers): with the longest "
        "last, 2 workers would wait on one; workers on this machine read their clip and write "
        "its folder in place (only its metrics cross back), and get their next task before "
        "the parent records the last one. "
        f"Median of {section['runs']} run(s). Throughput: units per second of wall time from "
        "the first dispatch to the last reply; start-up (workers, their model and solver) "
        "apart. Cores used: the workers' CPU time over wall time (the host is shared: "
        "below the worker count when other processes take the cores). Overhead per task: "
        "(wall x workers - the workers' task time) / tasks.",
        "",
    ]
    header = [
        "kind",
        "executor",
        "workers",
        "throughput",
        "speed-up",
        "cores used",
        "task wall / CPU [ms]",
        "overhead per task [ms]",
        "start-up [s]",
    ]
    unit = {"solve": "problems/s", "retarget": "clips/s", "clips": "clips/s", "clips10": "clips/s"}
    rows: list[list[object]] = []
    for r in section["rows"]:
        hit = ""
        if r["workers"] == 2:
            hit = " ✅" if r["speedup"] >= section["target_speedup"] else " ❌"
            top = r.get("host_speedup_range", (None, None))[1]
            if hit == " ❌" and top is not None and top < section["target_speedup"]:
                hit += f" (host ceiling ≤ {top:.2f}×)"  # unreachable on this host, this run
        rows.append(
            [
                r["kind"],
                r["executor"],
                r["workers"],
                f"{r['throughput']:.3g} {unit[r['kind']]}",
                f"{r['speedup']:.2f}×{hit}",
                f"{r['cores_used']:.2f}",
                f"{fmt_ms(r['task_s'])} / {fmt_ms(r['task_cpu_s'])}",
                fmt_ms(r["overhead_s"]),
                fmt_s(r["startup_s"]),
            ]
        )
    lines += table(header, rows)
    rt = section.get("roundtrip_s", {})
    if rt:
        lines += [
            "",
            "Round trip of an empty task, one worker: "
            + ", ".join(f"{k} {fmt_ms(v)} ms" for k, v in rt.items())
            + f". Target: speed-up >= {section['target_speedup']:g}× on 2 workers.",
        ]
    if section.get("host_speedup"):
        two = [r for r in section["rows"] if r["workers"] == 2]
        if all("over_ceiling" in r for r in two):
            when = "before and after" if "host_speedup_range" in two[0] else "before"
            beside = f"{when} each pair of runs: " + ", ".join(
                f"{r['kind']} {r['executor']} {r['host_speedup']:.2f}×{_spread(r)} (speed-up "
                f"over it {r['over_ceiling']:.2f})"
                for r in two
            )
        else:  # older results: before and after the section
            beside = "before and after: " + " and ".join(
                f"{x:.2f}×" for x in section["host_speedups"]
            )
        lines.append(
            "\nThe host's own ceiling: how much more work two plain CPU-bound Python processes "
            "side by side do than one (~2 on a quiet 2-core host; less when other processes "
            f"take the cores), median of the measurements {beside}. No batch can beat it while "
            "the host's load holds still; a speed-up over it above 1 (or a wide range) says the "
            "load moved during the runs."
        )
    growth = _task_cpu_growth(section["rows"])
    if growth:
        lines.append(
            "\nA task's CPU time with two workers side by side, against one: "
            + ", ".join(f"{k} {round(v):+d}%" for k, v in growth.items())
            + ". Where a task costs more CPU beside a second busy worker, 2 workers cannot "
            "reach 2× whatever the batch layer does: speed-up <= 2 / (1 + growth), before "
            "overhead."
        )
    from treeik.bench.batch import render_clip_throughput

    lines += render_clip_throughput(section)
    for what, why in section.get("skipped", {}).items():
        lines.append(f"\nNot measured: {what} ({why}).")
    return lines


def _task_cpu_growth(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Per kind and executor: the 2-worker task CPU time over the 1-worker one, minus 1 [%]."""
    by = {(r["kind"], r["executor"], r["workers"]): r.get("task_cpu_s") for r in rows}
    out = {}
    for (kind, ex, w), cpu in by.items():
        one = by.get((kind, ex, 1))
        if w == 2 and cpu and one:
            out[f"{kind} {ex}"] = 100.0 * (cpu / one - 1.0)
    return out


#: The retargeting targets' figures in their goals' units (``judge_retarget`` keeps SI).
_UNITS = {
    "fps": ("frames/s", 1.0, ",.0f"),
    "fps_collision": ("frames/s", 1.0, ",.0f"),
    "stance_drift": ("mm", 1000.0, ".2f"),
    "keypoint_rms": ("mm", 1000.0, ".1f"),
}


def _shown(key: str, value: float | None) -> str:
    if value is None:
        return "—"
    unit, scale, spec = _UNITS.get(key, ("", 1.0, ".4g"))
    return f"{format(value * scale, spec)} {unit}".rstrip()
