"""Why a retarget's feet float or skate: each failing foot-frame, put down to a cause.

A foot *floats* at a frame where the source has it down (any of its contact keypoints) and its
lowest geom point is more than 1 cm above the floor; it *skates* where that point is within
2 cm of the floor and moves faster than 10 cm/s horizontally (metrics.json
``nonfloating_share``, ``nonskating_share``; :mod:`treeik.retarget.quality`). This retargets a
clip (the shipped hop clip by default) onto each robot with the default settings and with the
collision limit off, and puts each failing (foot, frame) of the default run down to the first
of these that holds:

* **collision guard**: it is gone with the collision limit off;
* **lift-off / landing**: the source has the foot up (a sole crossing the skating band on its
  way up or down);
* **on heel or toe only**: the source has one of the foot's contact keypoints down, not all
  (a heel stand with the toe raised, a toe-off);
* **planted**: all of them down.

Each cause's line also counts the frames with one of the foot's ankle hinges within 2 % of a
stop (``at stop``), and names the longest run of frames.

    .venv/bin/python scripts/feet_causes.py path/to/robot.xml [more robots]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from treeik.retarget.floor import floor_heights
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import RetargetResult, load_robot, retarget
from treeik.retarget.quality import FLOATING_M, SKATING_HEIGHT_M, SKATING_SPEED
from treeik.retarget.samples import sample_clip

#: The causes, in the order a foot-frame is put down to them (see the module docstring).
CAUSES = ("collision guard", "lift-off / landing", "on heel or toe only", "planted")
#: Share of a hinge's range from a stop within which it counts as at the stop.
STOP_SHARE = 0.02
#: Hinges counted as a foot's ankle: the lowest limited ones above its top body.
ANKLE_HINGES = 2


def failing(
    result: RetargetResult,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], list[str]]:
    """``(T, F)`` floating and skating foot-frames of a retarget, ``(T, F)`` how many of each
    foot's contact keypoints are down, each foot's count of them, and its top body."""
    fh = floor_heights(result.model, result.qpos, result.fps, result.frame_names,
                       result.contact_keypoints)  # fmt: skip
    c = result.contacts
    down = np.stack([c[:, kp].sum(axis=1) for kp in fh.foot_keypoints], axis=1)
    h = fh.foot_lowest[..., 2]
    floating = (down > 0) & (h > FLOATING_M)
    skating = (h <= SKATING_HEIGHT_M) & (fh.foot_speed >= SKATING_SPEED)
    return floating, skating, down, [len(kp) for kp in fh.foot_keypoints], fh.feet


def at_stop(result: RetargetResult, feet: list[str]) -> np.ndarray:
    """``(T, F)`` frames where one of the two lowest limited hinges above each foot's top body
    ``feet`` (its ankle) is within :data:`STOP_SHARE` of its range from a stop."""
    robot, q = result.model, result.qpos
    mj = robot.mj
    lo, hi = robot.lower_upper()
    out = np.zeros((q.shape[0], len(feet)), dtype=bool)
    for f, name in enumerate(feet):
        body, adr = mj.body(name).id, []
        while body > 0 and len(adr) < ANKLE_HINGES:
            for j in range(mj.body_jntadr[body], mj.body_jntadr[body] + mj.body_jntnum[body]):
                a = int(mj.jnt_qposadr[j])
                if int(mj.jnt_type[j]) == 3 and np.isfinite(hi[a] - lo[a]):
                    adr.append(a)
            body = int(mj.body_parentid[body])
        for a in adr[:ANKLE_HINGES]:
            margin = STOP_SHARE * (hi[a] - lo[a])
            out[:, f] |= (q[:, a] < lo[a] + margin) | (q[:, a] > hi[a] - margin)
    return out


def _longest(flags: np.ndarray) -> str:
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    runs = list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))
    if not runs:
        return "-"
    a, b = max(runs, key=lambda r: r[1] - r[0])
    return f"{a}-{b - 1}"


def report(robot: str, clip: Path) -> list[str]:
    """The lines :func:`main` prints for one robot."""
    motion = load_motion(clip)
    model = load_robot(robot)
    base = retarget(motion, model)
    free = retarget(motion, model, collision=None)
    fl, sk, down, counts, feet = failing(base)
    fl0, sk0, *_ = failing(free)
    stop = at_stop(base, feet)
    lines = [f"{Path(robot).stem}: float {int(fl.any(axis=1).sum())} frames, skate "
             f"{int(sk.sum())} foot-frames (collision off: {int(fl0.any(axis=1).sum())}, "
             f"{int(sk0.sum())})"]  # fmt: skip
    size = np.array(counts)
    for what, bad, bad0 in (("float", fl, fl0), ("skate", sk, sk0)):
        cause = np.where(bad & ~bad0, 0, np.where(down == 0, 1, np.where(down < size[None], 2, 3)))
        for i, name in enumerate(CAUSES):
            for f in range(bad.shape[1]):
                hit = bad[:, f] & (cause[:, f] == i)
                if hit.any():
                    stops = int((hit & stop[:, f]).sum())
                    lines.append(f"  {what} {feet[f]}: {name}: {int(hit.sum())} frames "
                                 f"(at stop {stops}; longest run {_longest(hit)})")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="+", help="robot names or MJCFs")
    parser.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    args = parser.parse_args(argv)
    for robot in args.robots:
        print("\n".join(report(robot, args.clip)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
