"""The humanoids section judges self-penetration on the collision-on rows only.

Keeping the geoms apart is the collision limit's job: a collision-off row's self-penetration
(629 frames on the bundled humanoid) is the figure the limit is measured against, shown in its
column but not judged (before, every collision-off row was listed as a miss of "self-penetration
0 frames", so the target could never be met).
"""

from __future__ import annotations

from typing import Any

from treeik.bench import humanoids, report_humanoids


def _row(robot: str, collision: bool, self_penetration: int) -> dict[str, Any]:
    """A row whose figures meet every target but self-penetration (``self_penetration``)."""
    row: dict[str, Any] = {
        "robot": robot,
        "map": "automatic",
        "collision": collision,
        "keypoint_rms_m": 0.02,
        "nonpenetration_share": 0.999,
        "nonfloating_share": 0.995,
        "nonskating_share": 0.97,
        "feasibility_share": 1.0,
        "self_penetration_frames": self_penetration,
        "chatter_share": 0.001,
        "limb_angle_mean_deg": 5.0,
        "limb_angle_p95_deg": 9.0,
        "limit_violations": 0,
        "loop_fps": 500.0,
        "track_fps": 600.0,
        "end_to_end_fps": 300.0,
        "gmr_fps": 60.0,
        "solves_per_frame": 3.0,
        "ratio_over_gmr": 10.0,
        "ratio_over_gmr_cpu": 10.0,
        "treeik_target_rms_m": 0.01,
        "target_rms_m": 0.012,
    }
    row["hits"] = humanoids.judge_row(row)
    return row


def test_self_penetration_is_judged_on_collision_rows_only() -> None:
    rows = [_row("humanoid", False, 629), _row("humanoid", True, 0), _row("g1.xml", False, 461)]
    rows.append(_row("g1.xml", True, 0))
    assert [r["hits"]["self_penetration"] for r in rows] == [None, True, None, True]
    assert all(r["hits"]["limits"] is True for r in rows)  # the others judged on every row
    t = humanoids.judge_humanoids(rows)
    sp = t["self_penetration"]
    assert sp["hit"] is True and sp["value"] == 0 and sp["misses"] == []
    rows[3] = _row("g1.xml", True, 3)  # a collision-on row that misses: named, alone
    t = humanoids.judge_humanoids(rows)
    sp = t["self_penetration"]
    assert sp["hit"] is False and sp["value"] == 3
    assert sp["misses"] == ["g1.xml (automatic map, collision on): 3"]
    # The report shows the collision-off figures plain, the collision-on miss in bold.
    section = {"clip": humanoids.HUMANOIDS_CLIP, "clip_s": 9.2, "fps": 120, "runs": 1}
    md = "\n".join(report_humanoids.render_humanoids({**section, "rows": rows, "targets": t}))
    lines = [line for line in md.splitlines() if line.startswith(("| humanoid |", "| g1.xml |"))]
    assert len(lines) == 4
    cells = [[c.strip() for c in line.split("|")] for line in lines]
    column = 9  # "| robot | map | collision | keypoint RMS | 4 shares | self-penetration |"
    assert [c[column] for c in cells] == ["629", "0", "461", "**3 miss**"]


def test_without_collision_rows_self_penetration_is_not_judged() -> None:
    """The quick bench (collision off only): nothing to judge, not a miss."""
    t = humanoids.judge_humanoids([_row("humanoid", False, 629)])
    assert t["self_penetration"]["hit"] is None and t["self_penetration"]["misses"] == []
