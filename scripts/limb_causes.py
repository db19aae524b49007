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
* **moved**: how far the sole passes moved the limb's end target (knee, ankle; hand and wrist
  are not moved), mean [mm]: the targets' share of a leg's angle comes from there;
* **knee turn**: for a leg's limbs, how far about the vertical the robot's knee bends away
  from the source's, mean [deg] (:func:`knee_turns`): a knee plane held by a planted foot's
  heading while the actor pivots on that foot (an ankle without yaw);
* **heading**: for a leg's limbs, how far about the vertical the targets' foot (ankle -> toe)
  is turned off the source's while its ankle is down, mean [deg] (:func:`foot_headings`): the
  planted foot's held heading itself;
* **held**: the share of frames in which a collision pair with a geom of the limb's subtree
  (the limb root's body and below: a hand on the hip holds the upper arm too) is within 1 mm
  of the distance the limit keeps (:func:`held_by`; the legs' 3 mm pairs read so too), and
  the pair most often nearest then;
* **worst**: the 50-frame window with the largest mean robot angle, and that mean.

With ``--floor``, also **floor**: per frame, the best limb angles the robot can reach at all
within its joint ranges (:func:`floor_angles`): every limb's segment between its robot points
pointed at the source's direction at once (:class:`~treeik.solvers.terms.directions.DirectionsTerm`
alone in treeik's QP: no position targets, no feet, no collision limit; the floating base
free), from the retarget's pose, the last frame's floor pose and ``--restarts`` random poses
within the ranges, the best kept. The figure cannot go below it on that robot. **held**: the
same with the floating base held at the retarget's pose (what the joints alone can reach);
with ``--floor-collision`` also **coll**: the floor with the retarget's collision limit (from the
retarget's pose and the last frame's only: a random start may begin inside a pair).

    .venv/bin/python scripts/limb_causes.py                        # the bundled humanoid
    .venv/bin/python scripts/limb_causes.py gymnasium_humanoid path/to/robot.xml --collision-off
    .venv/bin/python scripts/limb_causes.py generated-1 path/to/robot.xml --floor

``generated-N``: the tests' generated humanoid N (``tests/test_automap.py``'s ``generate``,
free root, with its automatic map).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from treeik.model import RobotModel, load_model
from treeik.retarget.align import point_frames
from treeik.retarget.automap import automatic_map
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import RetargetResult, load_robot, retarget
from treeik.retarget.quality import LIMBS, limb_angles
from treeik.retarget.samples import sample_clip
from treeik.retarget.self_collision import collision_settings, minimum_distance
from treeik.solvers.base import Target
from treeik.solvers.collision_reach import in_subtree
from treeik.solvers.qp import QPSolver
from treeik.solvers.terms.directions import DirectionsTerm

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


#: A knee offset from its hip-ankle line by less than this share of the thigh (~6 degrees of
#: bend) has no heading to compare.
BENT = 0.1


def knee_turns(names: list[str], points: np.ndarray, source: np.ndarray) -> dict[str, np.ndarray]:
    """Per leg (``left``, ``right``), ``(T,)`` [deg]: how far about the vertical the knee of
    ``points`` bends away from the source's (the heading of each knee's offset from its
    hip-ankle line). A robot whose ankle has no yaw bends its knee toward its foot's heading:
    where a planted foot's heading is held while the actor pivots on it, the knee turns off.
    NaN where either knee is all but straight (its offset under :data:`BENT` of the thigh)."""

    def heading(P: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
        A, B, C = (P[:, names.index(side + n)] for n in ("UpLeg", "Leg", "Foot"))
        u = (C - A) / np.maximum(np.linalg.norm(C - A, axis=-1), 1e-12)[:, None]
        w = (B - A) - np.einsum("ti,ti->t", B - A, u)[:, None] * u
        bent = np.linalg.norm(w, axis=-1) > BENT * np.linalg.norm(B - A, axis=-1)
        return np.arctan2(w[:, 1], w[:, 0]), bent

    out = {}
    for side, Side in (("left", "Left"), ("right", "Right")):
        if all(Side + n in names for n in ("UpLeg", "Leg", "Foot")):
            (h, b), (h0, b0) = heading(points, Side), heading(source, Side)
            turn = np.degrees(np.abs(np.angle(np.exp(1j * (h - h0)))))
            out[side] = np.where(b & b0, turn, np.nan)
    return out


#: [m]: a foot whose ankle -> toe line is shorter than this horizontally (pointing down or up)
#: has no heading to compare.
FLAT = 1e-3


def foot_headings(
    names: list[str], points: np.ndarray, source: np.ndarray, down: np.ndarray
) -> dict[str, np.ndarray]:
    """Per leg (``left``, ``right``), ``(T,)`` [deg]: how far about the vertical the foot of
    ``points`` (the horizontal line ankle -> toe) is turned off the source's, where the foot's
    ankle is down (``down`` ``(T, K)``, the result's contacts); NaN elsewhere. A planted foot
    keeps the heading it touched down with: where the actor pivots on it, this grows."""
    out = {}
    for side, Side in (("left", "Left"), ("right", "Right")):
        if not all(Side + n in names for n in ("Foot", "ToeBase")):
            continue
        a, b = names.index(Side + "Foot"), names.index(Side + "ToeBase")
        u, v = points[:, b, :2] - points[:, a, :2], source[:, b, :2] - source[:, a, :2]
        flat = (np.linalg.norm(u, axis=-1) > FLAT) & (np.linalg.norm(v, axis=-1) > FLAT)
        turn = np.angle((u[:, 0] + 1j * u[:, 1]) * np.conj(v[:, 0] + 1j * v[:, 1]))
        out[side] = np.where(flat & down[:, a], np.degrees(np.abs(turn)), np.nan)
    return out


#: [m]: a pair this much farther apart than the limit keeps it is holding (:func:`held_by`).
HELD_M = 1e-3


def _geom_id(mj: mujoco.MjModel, name: str) -> int:
    """The id of a pair's geom: by name, or ``geom{id}`` for an unnamed one (as the collision
    pairs name it: a ROBOTIS OP3's geoms have no names)."""
    g = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name)
    return int(name[4:]) if g < 0 and name.startswith("geom") and name[4:].isdigit() else g


def held_by(result: RetargetResult, root: int) -> tuple[np.ndarray, list[str]]:
    """Per frame, whether a watched collision pair with a geom in the subtree of keypoint
    ``root``'s body is within :data:`HELD_M` of the limit's :func:`minimum_distance` (``(T,)``
    bool), and the nearest such pair's names (``"-"`` where none is watched)."""
    T = len(result.robot_points)
    if not getattr(result, "collision_pairs", None):  # collision off
        return np.zeros(T, dtype=bool), ["-"] * T
    mj = result.model.mj
    body = result.model.frame_body(point_frames(result.map)[root])
    ids = {a: _geom_id(mj, a) for pair in result.collision_pairs for a in pair}
    below = {g for g in range(mj.ngeom) if in_subtree(mj, int(mj.geom_bodyid[g]), body)}
    pairs = [(a, b) for a, b in result.collision_pairs if ids[a] in below or ids[b] in below]
    held, nearest = np.zeros(T, dtype=bool), ["-"] * T
    if not pairs:
        return held, nearest
    keep = minimum_distance(result.model, result.map)
    data = mujoco.MjData(mj)
    for t, q in enumerate(result.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj, data)
        d = [mujoco.mj_geomDistance(mj, data, ids[a], ids[b], keep + 2 * HELD_M, None)
             for a, b in pairs]  # fmt: skip
        k = int(np.argmin(d))
        held[t] = d[k] <= keep + HELD_M
        nearest[t] = f"{pairs[k][0]}|{pairs[k][1]}"
    return held, nearest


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
    turns = knee_turns(names, base.robot_points, source)
    headings = foot_headings(names, base.keypoints, source, base.contacts)
    rows = []
    for limb, angle in robot.items():
        i, j = (names.index(n) for n in LIMBS[limb])
        off = np.linalg.norm(base.robot_points[:, i] - base.keypoints[:, i], axis=-1)
        moved = np.linalg.norm(base.keypoints[:, j] - runs["passes-0"].keypoints[:, j], axis=-1)
        length = np.linalg.norm(base.keypoints[:, j] - base.keypoints[:, i], axis=-1)
        at, worst = worst_window(angle)
        held, nearest = held_by(base, i)
        by = Counter(n for n, h in zip(nearest, held, strict=True) if h).most_common(1)
        rows.append(
            {
                "limb": limb,
                "robot": float(angle.mean()),
                "targets": float(aimed[limb].mean()),
                "targets-0": float(aimed0[limb].mean()),
                "robot-0": float(robot0[limb].mean()),
                "collision-off": float(loose[limb].mean()) if limb in loose else None,
                "root_mm": 1000 * float(off.mean()),
                "moved_mm": 1000 * float(moved.mean()),
                "knee_turn": float(np.nanmean(turns[side]))
                if (side := limb.split("_")[0]) in turns and limb.endswith(("thigh", "shin"))
                else None,
                "heading": _mean(headings[side])
                if side in headings and limb.endswith(("thigh", "shin"))
                else None,
                "length_mm": 1000 * float(np.median(length)),
                "worst": (at, at + min(WINDOW, angle.size), worst),
                "held": float(held.mean()),
                "held_by": by[0][0] if by else "-",
            }
        )
    return rows


def _mean(x: np.ndarray) -> float:
    """The mean of ``x``'s finite values (NaN: none)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


#: The floor's QP: [rad]/[s] on every hinge and its tick [s] (a step of up to 1 rad, a trust
#: region), its damping [cost]², the most ticks per start and the angle change [rad] (summed
#: over the limbs) under which a start has settled.
FLOOR_SPEED, FLOOR_DT, FLOOR_DAMPING, FLOOR_TICKS, FLOOR_SETTLED = 20.0, 0.05, 1e-4, 60, 1e-5


def robot_and_map(name: str, tmp: Path) -> tuple[RobotModel, RetargetMap | None]:
    """The robot of a name or path and its map (None: the bundled or automatic one); the
    tests' ``generated-N`` humanoids are written to ``tmp``."""
    if not name.startswith("generated-"):
        return load_robot(name), None
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_automap import generate

    path = tmp / f"{name}.xml"
    path.write_text(generate(int(name.split("-")[1]), free=True).xml)
    model = load_model(path)
    model.name = name
    return model, automatic_map(model, "cmu")


def floor_angles(
    result: RetargetResult,
    source: np.ndarray,
    restarts: int = 2,
    seed: int = 0,
    hold_base: bool = False,
    collision: bool = False,
) -> dict[str, np.ndarray]:
    """Limb → ``(T,)`` the smallest angles [deg] against ``source``'s the robot can reach at
    each frame with every limb at once, within its joint ranges (module docstring); with
    ``hold_base``, the floating base held at the retarget's pose (the joints alone); with
    ``collision``, the retarget's collision limit too (its ``"self"`` pairs)."""
    robot = result.model
    frames = point_frames(result.map)
    names = result.source_names
    limbs = [(limb, names.index(a), names.index(b)) for limb, (a, b) in LIMBS.items()
             if a in names and b in names]  # fmt: skip
    term = DirectionsTerm(robot, [(frames[i], frames[j]) for _, i, j in limbs], cost=1.0)
    base_speed = 1e-12 if hold_base else FLOOR_SPEED  # [rad]/[s], [m]/[s]
    solver = QPSolver(
        robot, posture_cost=0.0, damping=FLOOR_DAMPING, velocity_limits=FLOOR_SPEED,
        free_angular_velocity=base_speed, free_linear_velocity=base_speed, restarts=0,
        terms=[term],
        collision=collision_settings("self", robot, result.map, FLOOR_DT) if collision else None,
    )  # fmt: skip
    lo, hi = robot.lower_upper()
    hinge = np.isfinite(lo) & np.isfinite(hi)
    for j in robot.joints:  # the floating base keeps its pose: only its turn matters
        if j.type == "free":
            hinge[j.qpos_adr : j.qpos_adr + 7] = False
    rng = np.random.default_rng(seed)
    pairs = np.array([[i, j] for _, i, j in limbs])
    want = source[:, pairs[:, 1]] - source[:, pairs[:, 0]]
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    anchor = result.model.frame(frames[pairs[0, 0]])  # any frame: a target with no cost
    data = mujoco.MjData(robot.mj)
    out = np.zeros((len(result.qpos), len(limbs)))
    previous = result.qpos[0]
    for t, q_solved in enumerate(result.qpos):
        term.set_directions(want[t])
        held = previous.copy()
        for j in robot.joints:  # the last frame's joints on this frame's base
            if j.type == "free":
                held[j.qpos_adr : j.qpos_adr + 7] = q_solved[j.qpos_adr : j.qpos_adr + 7]
        starts = [q_solved, held if hold_base else previous]
        for _ in range(restarts):
            q = q_solved.copy()
            q[hinge] = rng.uniform(lo[hinge], hi[hinge])
            starts.append(q)
        settled = [_settle(solver, term, q, want[t], anchor.name, data) for q in starts]
        best_q, out[t] = min(settled, key=lambda qa: float(qa[1].sum()))
        previous = best_q
    return {limb: np.degrees(out[:, k]) for k, (limb, _, _) in enumerate(limbs)}


def _settle(
    solver: QPSolver,
    term: DirectionsTerm,
    q: np.ndarray,
    want: np.ndarray,
    anchor: str,
    data: mujoco.MjData,
) -> tuple[np.ndarray, np.ndarray]:
    """Ticks of the direction term alone from ``q`` until the angles settle: (q, angles [rad])."""
    idle = [Target(anchor, np.eye(4), position_only=True, position_cost=0.0)]
    last = np.inf
    angles = term.angles(data, q, want)
    for _ in range(FLOOR_TICKS):
        q = solver.step(q, idle, dt=FLOOR_DT)
        angles = term.angles(data, q, want)
        if abs(last - angles.sum()) < FLOOR_SETTLED:
            break
        last = float(angles.sum())
    return q, angles


def report(
    robot: str,
    clip: Path,
    collision_off: bool,
    floor: bool = False,
    restarts: int = 2,
    floor_collision: bool = False,
) -> str:
    """The table of one robot (module docstring)."""
    motion = load_motion(clip)
    with tempfile.TemporaryDirectory() as tmp:
        model, m = robot_and_map(robot, Path(tmp))
        runs = {
            "default": retarget(motion, model, m),
            "passes-0": retarget(motion, model, m, sole_passes=0),
        }
        if collision_off:
            runs["collision-off"] = retarget(motion, model, m, collision=None)
    source = source_points(runs["default"], clip)
    rows = limb_rows(runs, source)
    head = ", ".join(f"{k} {r.metrics['limb_angle_mean_deg']:.2f}" for k, r in runs.items())
    lowest = floor_angles(runs["default"], source, restarts) if floor else {}
    held = floor_angles(runs["default"], source, restarts, hold_base=True) if floor else {}
    kept = {}
    if floor and floor_collision:
        kept = floor_angles(runs["default"], source, 0, collision=True)  # starts kept clear
    if lowest:
        head += f", floor {np.concatenate(list(lowest.values())).mean():.2f}"
        head += f", floor with the base held {np.concatenate(list(held.values())).mean():.2f}"
    if kept:
        head += f", floor with the collision limit {np.concatenate(list(kept.values())).mean():.2f}"
    lines = [f"{Path(robot).stem}: limb angle mean [deg] {head}"]
    cols = "limb             robot targets targets-0 robot-0"
    cols += " coll-off" if collision_off else ""
    cols += "  floor p95  held p95" if floor else ""
    cols += "  coll p95" if kept else ""
    lines.append(cols + "  root/length [mm]  moved [mm]  knee turn  heading  worst 50 frames"
                 "  held  by")  # fmt: skip
    for r in rows:
        a, b, w = r["worst"]
        line = f"{r['limb']:16s} {r['robot']:5.1f} {r['targets']:7.1f} {r['targets-0']:9.1f}"
        line += f" {r['robot-0']:7.1f}"
        line += f" {r['collision-off']:8.1f}" if collision_off else ""
        if floor:
            for f in (lowest[r["limb"]], held[r["limb"]], *([kept[r["limb"]]] if kept else [])):
                line += f" {f.mean():5.1f} {np.percentile(f, 95):4.1f}"
        line += f"  {r['root_mm']:5.1f} / {r['length_mm']:5.0f}  {r['moved_mm']:10.1f}"
        turn = r["knee_turn"]
        line += f"  {turn:9.1f}" if turn is not None else "          -"
        heading = r["heading"]  # (not `held`: the floor's figures with the base held)
        line += f"  {heading:7.1f}" if heading is not None else "        -"
        line += f"  {a}-{b} ({w:.1f})  {100 * r['held']:3.0f} %  {r['held_by']}"
        lines.append(line)
    named = (("floor", lowest), ("floor, base held", held), ("floor, collision limit", kept))
    for name, fl in named:
        if fl:
            at, worst = worst_window(np.stack(list(fl.values()), axis=1).mean(axis=1))
            lines.append(f"{name}: worst 50 frames {at}-{at + WINDOW} ({worst:.1f})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("robots", nargs="*", default=["humanoid"], help="robots (default: humanoid)")
    p.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    p.add_argument("--collision-off", action="store_true", help="also without collision limit")
    p.add_argument("--floor", action="store_true", help="also the reachable floor (slow)")
    p.add_argument("--restarts", type=int, default=2, help="the floor's random starts a frame")
    p.add_argument("--floor-collision", action="store_true", help="the floor with collision too")
    a = p.parse_args(argv)
    for robot in a.robots:
        print(report(robot, a.clip, a.collision_off, a.floor, a.restarts, a.floor_collision),
              flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
