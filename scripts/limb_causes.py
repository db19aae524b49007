"""Why a retarget's limbs point off the source's: each limb's angle, the targets' share of it
and the frames that carry it.

The limb angle (metrics.json ``limb_angle_mean_deg``, :func:`treeik.retarget.quality.limb_angles`)
is the angle between the robot's thigh, shin, upper arm and forearm (between its robot points)
and the source's. This retargets a clip (the shipped hop clip by default) onto each robot with
the default settings and with ``sole_passes=0`` (and, with ``--collision-off``, without the
collision limit), and prints per limb:

* **robot**: the figure itself (the limb's mean angle) [deg];
* **targets**: the same angle of the targets the QP aimed at (the last sole pass's): what the
  scaling, the planted feet and the sole corrections ask; where it is near **robot**, the
  targets carry the angle, where it is far below, the tracking does (a joint limit, the
  collision limit, the trunk's pose, the QP's damping);
* **targets-0** / **robot-0**: both without the sole passes (the plant alone);
* **root**: how far the robot's limb root (hip, knee, shoulder, elbow point) is from its target
  [mm], and the limb's length [mm]: a root 2 cm off on a 13 cm thigh turns it by ~9°;
* **worst**: the 50-frame window with the largest mean robot angle, and that mean.

    .venv/bin/python scripts/limb_causes.py                        # the bundled humanoid
    .venv/bin/python scripts/limb_causes.py gymnasium_humanoid path/to/robot.xml --collision-off
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import RetargetResult, retarget
from treeik.retarget.quality import LIMBS, limb_angles
from treeik.retarget.samples import sample_clip

#: Frames of the window :func:`worst_window` looks for (0.4 s at 120 Hz).
WINDOW = 50


def worst_window(angles: np.ndarray, n: int = WINDOW) -> tuple[int, float]:
    """The first frame of the ``n``-frame window with the largest mean of ``angles`` ``(T,)``,
    and that mean (the whole clip's when it is shorter than ``n``)."""
    if angles.size <= n:
        return 0, float(angles.mean()) if angles.size else float("nan")
    means = np.convolve(angles, np.ones(n) / n, mode="valid")
    i = int(np.argmax(means))
    return i, float(means[i])


def source_points(result: RetargetResult, clip: Path) -> np.ndarray:
    """``(T, K, 3)``: the source joints of the result's keypoints at its frames (a leading
    calibration pose left out as the retarget left it out)."""
    motion = load_motion(clip)
    skipped = int(result.metrics["calibration_frames"])
    if skipped:
        motion = motion.slice(float(motion.times[skipped]), None)
    return motion.positions[:, [motion.index(n) for n in result.source_names]]


def limb_rows(runs: dict[str, RetargetResult], source: np.ndarray) -> list[dict[str, Any]]:
    """Per limb, the figures of the module docstring from the ``default`` and ``passes-0``
    runs (and ``collision-off`` when given)."""
    base = runs["default"]
    names = base.source_names
    robot = limb_angles(names, base.robot_points, source)
    aimed = limb_angles(names, base.keypoints, source)
    robot0 = limb_angles(names, runs["passes-0"].robot_points, source)
    aimed0 = limb_angles(names, runs["passes-0"].keypoints, source)
    free = runs.get("collision-off")
    loose = limb_angles(names, free.robot_points, source) if free is not None else {}
    rows = []
    for limb, angle in robot.items():
        i, j = (names.index(n) for n in LIMBS[limb])
        off = np.linalg.norm(base.robot_points[:, i] - base.keypoints[:, i], axis=-1)
        length = np.linalg.norm(base.keypoints[:, j] - base.keypoints[:, i], axis=-1)
        at, worst = worst_window(angle)
        rows.append(
            {
                "limb": limb,
                "robot": float(angle.mean()),
                "targets": float(aimed[limb].mean()),
                "targets-0": float(aimed0[limb].mean()),
                "robot-0": float(robot0[limb].mean()),
                "collision-off": float(loose[limb].mean()) if limb in loose else None,
                "root_mm": 1000 * float(off.mean()),
                "length_mm": 1000 * float(np.median(length)),
                "worst": (at, at + min(WINDOW, angle.size), worst),
            }
        )
    return rows


def report(robot: str, clip: Path, collision_off: bool) -> str:
    """The table of one robot (module docstring)."""
    motion = load_motion(clip)
    runs = {"default": retarget(motion, robot), "passes-0": retarget(motion, robot, sole_passes=0)}
    if collision_off:
        runs["collision-off"] = retarget(motion, robot, collision=None)
    rows = limb_rows(runs, source_points(runs["default"], clip))
    head = ", ".join(f"{k} {r.metrics['limb_angle_mean_deg']:.2f}" for k, r in runs.items())
    lines = [f"{Path(robot).stem}: limb angle mean [deg] {head}"]
    cols = "limb             robot targets targets-0 robot-0"
    cols += " coll-off" if collision_off else ""
    lines.append(cols + "  root/length [mm]  worst 50 frames")
    for r in rows:
        a, b, w = r["worst"]
        line = f"{r['limb']:16s} {r['robot']:5.1f} {r['targets']:7.1f} {r['targets-0']:9.1f}"
        line += f" {r['robot-0']:7.1f}"
        line += f" {r['collision-off']:8.1f}" if collision_off else ""
        line += f"  {r['root_mm']:5.1f} / {r['length_mm']:5.0f}      {a}-{b} ({w:.1f})"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("robots", nargs="*", default=["humanoid"], help="robots (default: humanoid)")
    p.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    p.add_argument("--collision-off", action="store_true", help="also without collision limit")
    a = p.parse_args(argv)
    for robot in a.robots:
        print(report(robot, a.clip, a.collision_off), flush=True)


if __name__ == "__main__":
    main()
