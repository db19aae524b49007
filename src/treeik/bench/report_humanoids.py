"""The report's humanoids section: the hop clip on each robot, judged on its geometry, next to
the GMR-style loop."""

from __future__ import annotations

from typing import Any

from treeik.bench.humanoids import fmt_figure
from treeik.bench.markdown import fmt_pct, fmt_result, table


def _mm(x: float | None) -> str:
    return "—" if x is None else f"{x * 1000:.1f} mm"


def _deg(x: float | None) -> str:
    return "—" if x is None else f"{x:.1f}°"


def _x(x: float | None) -> str:
    return "—" if x is None else f"{x:.1f}x"


def _mark(row: dict[str, Any], key: str, text: str) -> str:
    """A figure, in bold with "miss" when its row misses that target."""
    return f"**{text} miss**" if row["hits"].get(key) is False else text


def render_humanoids(section: dict[str, Any] | None) -> list[str]:
    """The humanoids section: a row per robot, map and collision setting, then its targets."""
    if not section or "rows" not in section:
        return [] if not section else ["", "## Humanoids", "", section.get("skipped", "")]
    lines = [
        "",
        f"## Humanoids (CMU hop clip, {section['clip_s']:.1f} s at {section['fps']:g} Hz, "
        "no map file)",
        "",
        f"`{section['clip']}` (CMU 131_03: start, hop, stop) onto each robot, one QP tick per "
        f"frame, single process, rates the median of {section['runs']} interleaved run(s), "
        "ratios the median of the runs' pairs (each run's row over the same run's peer); "
        "figures of `treeik.retarget.quality` on the robot's own geoms, judged against issue "
        "23's targets (a miss in bold). Loop: the solve loop (first frame included); after "
        "frame 1: the loop after its first frame; end to end: the whole `retarget()` call, "
        "after the robot's one-time set-up (its model compiled with the keypoint sites, its "
        "collision pairs chosen: once a robot a process, paid by a 0.25 s slice retargeted "
        "first on each row, untimed). "
        "GMR-style: GMR's per-frame loop (two stages of up to 1 + 10 stock `mink.solve_ik` "
        "solves, its stop rule, damping and task damping) on the same frame targets as treeik's "
        "collision-off run, from treeik's first frame, over the same later frames; the ratio is "
        "treeik after frame 1 over it (in brackets: over each one's CPU time, treeik's whole "
        "loop). Target RMS: both over the same position targets.",
        "",
    ]
    header = [
        "robot",
        "map",
        "collision",
        "keypoint RMS",
        "non-penetration",
        "non-floating",
        "non-skating",
        "feasibility",
        "self-penetration frames",
        "chatter",
        "limb angle mean / p95",
        "limit violations",
        "loop / after frame 1 / end to end frames/s",
        "GMR-style frames/s (solves a frame)",
        "treeik / GMR-style (CPU time)",
        "target RMS treeik / GMR-style",
    ]
    rows = []
    for r in section["rows"]:
        rows.append(
            [
                r["robot"],
                r["map"],
                "on" if r["collision"] else "off",
                _mm(r["keypoint_rms_m"]),
                _mark(r, "nonpenetration", fmt_pct(r["nonpenetration_share"])),
                _mark(r, "nonfloating", fmt_pct(r["nonfloating_share"])),
                _mark(r, "nonskating", fmt_pct(r["nonskating_share"])),
                _mark(r, "feasibility", fmt_pct(r["feasibility_share"])),
                _mark(r, "self_penetration", f"{r['self_penetration_frames']}"),
                _mark(r, "chatter", fmt_pct(r["chatter_share"])),
                _mark(
                    r,
                    "limb_angle",
                    f"{_deg(r['limb_angle_mean_deg'])} / {_deg(r['limb_angle_p95_deg'])}",
                ),
                _mark(r, "limits", f"{r['limit_violations']}"),
                f"{r['loop_fps']:,.0f} / {r['track_fps']:,.0f} / {r['end_to_end_fps']:,.0f}",
                f"{r['gmr_fps']:,.0f} ({r['solves_per_frame']:.1f})",
                f"{_x(r['ratio_over_gmr'])} ({_x(r.get('ratio_over_gmr_cpu'))})",
                f"{_mm(r['treeik_target_rms_m'])} / {_mm(r['target_rms_m'])}",
            ]
        )
    targets = [
        [
            t["goal"],
            fmt_figure(t.get("metric", ""), t["value"]),
            fmt_result(t),
            "; ".join(t.get("misses") or []) or "—",
        ]
        for t in section["targets"].values()
    ]
    firsts = [
        f"{r['robot']} {'on' if r['collision'] else 'off'} {r['first_call_s']:.2f} s"
        for r in section["rows"]
        if r.get("first_call_s") is not None
    ]
    first = (
        [
            "",
            "The untimed first call of each row (0.25 s of the clip: the robot's one-time "
            "set-up; the first row's also the compiled kernels' first load): "
            + ", ".join(firsts)
            + ".",
        ]
        if firsts
        else []
    )
    return [
        *lines,
        *table(header, rows),
        *first,
        "",
        *table(["target", "worst row", "result", "rows that miss"], targets),
    ]
