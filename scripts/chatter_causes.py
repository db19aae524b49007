"""Why a retarget chatters: each chatter frame of the default retarget, put down to a cause.

Chatter (metrics.json ``chatter_frames``) is a hinge reversing faster than 5 rad/s both ways
within 3 frames (:func:`treeik.retarget.quality.chatter_flags`). This retargets a clip (the
shipped hop clip by default) onto each robot with the default settings and with each foot
correction turned off in turn, and puts each (hinge, frame) of the default run down to the
first of these that holds (a reversal of the same hinge within 3 frames counts as the same one):

* **source tracking**: it is still there with the sole passes and the collision limit off (the
  tracker follows the source's motion there; ``sole_passes=0, collision=None``);
* **swing clearance lift**: gone when no swing foot is lifted to its clearance
  (:data:`treeik.retarget.feet.SWING_CLEARANCE_M` set below any floor height);
* **lowering**: gone when no foot down is lowered (``FLOAT_TOL_M`` infinite);
* **depth lift**: gone when no foot below the floor is lifted (``DEPTH_TOL_M`` infinite);
* **sole slide**: gone without :func:`treeik.retarget.feet.sole_slide`'s hold;
* **feet apart**: gone without :func:`treeik.retarget.feet.feet_apart`;
* **second sole pass**: gone with ``sole_passes=1``;
* **other sole corrections**: gone only with ``sole_passes=0``;
* **collision guard**: gone with ``collision=None``;
* **interaction**: gone only with both off.

With ``--rates``, each event of the default run is followed by the foot targets' corrections
around it, per sole pass (lift and horizontal shift, [mm] a frame): a correction whose rate
jumps there is a step in what the joints are asked to follow. The default run ends with the
chatter repair (:mod:`treeik.retarget.chatter_repair`), so its frames are the ones left;
``--no-repair`` runs every retarget without it (``chatter_repair=False``), to see them all.

    .venv/bin/python scripts/chatter_causes.py                    # the bundled humanoid
    .venv/bin/python scripts/chatter_causes.py gymnasium_humanoid path/to/robot.xml --rates

Prints, per robot, the chatter frames per cause and the hinges with the first frame of each.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

from treeik.retarget import feet
from treeik.retarget import passes as pass_loop  # (a local list is named passes)
from treeik.retarget.motion import Motion, load_motion
from treeik.retarget.pipeline import RetargetResult, load_robot, retarget
from treeik.retarget.quality import CHATTER_FRAMES, chatter_flags
from treeik.retarget.samples import sample_clip

Flags = set[tuple[str, int]]


def _no_slide(robot: Any, qpos: np.ndarray, fps: float, frames: list[str], *_: Any,
              **__: Any) -> np.ndarray:  # fmt: skip
    return np.zeros((qpos.shape[0], len(frames), 2))


def _no_apart(robot: Any, qpos: np.ndarray, fps: float, fh: Any, *_: Any) -> np.ndarray:
    return np.zeros((qpos.shape[0], len(fh.foot_keypoints), 2))


#: The ablations, in the order a frame is put down to them (see the module docstring): the
#: module attributes of :mod:`treeik.retarget.feet` patched, and the retarget's overrides.
ABLATIONS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "swing clearance lift": ({"SWING_CLEARANCE_M": -math.inf}, {}),
    "lowering": ({"FLOAT_TOL_M": math.inf}, {}),
    "depth lift": ({"DEPTH_TOL_M": math.inf}, {}),
    "sole slide": ({"sole_slide": _no_slide}, {}),
    "feet apart": ({"feet_apart": _no_apart}, {}),
    "second sole pass": ({}, {"sole_passes": 1}),
    "other sole corrections": ({}, {"sole_passes": 0}),
    "collision guard": ({}, {"collision": None}),
}
CAUSES = ("source tracking", *ABLATIONS, "interaction")


def reversals(result: RetargetResult) -> Flags:
    """``{(hinge name, frame)}`` of every chatter frame of a retarget."""
    mj = result.model.mj
    hinges = [j for j in range(mj.njnt) if int(mj.jnt_type[j]) == 3]  # mjJNT_HINGE
    flags = chatter_flags(result.qpos[:, mj.jnt_qposadr[hinges]], result.fps)
    return {(mj.joint(hinges[h]).name, int(t)) for t, h in zip(*np.nonzero(flags), strict=True)}


def _near(flags: Flags, key: tuple[str, int]) -> bool:
    name, t = key
    return any((name, t + d) in flags for d in range(-CHATTER_FRAMES, CHATTER_FRAMES + 1))


def _ablated(motion: Motion, model: Any, patches: dict[str, Any], **overrides: Any) -> Flags:
    with ExitStack() as stack:
        for name, value in patches.items():
            stack.enter_context(mock.patch.object(feet, name, value))
        return reversals(retarget(motion, model, **overrides))


def causes(robot: str, clip: Path, **settings: Any) -> tuple[Flags, dict[str, Flags]]:
    """The default run's chatter frames, and those put down to each of :data:`CAUSES`
    (``settings``: retarget overrides for every run)."""
    motion = load_motion(clip)
    model = load_robot(robot)
    base = reversals(retarget(motion, model, **settings))
    both = reversals(retarget(motion, model, **{**settings, "collision": None, "sole_passes": 0}))
    without = {
        c: _ablated(motion, model, p, **{**settings, **o}) for c, (p, o) in ABLATIONS.items()
    }
    out: dict[str, Flags] = {c: set() for c in CAUSES}
    for key in base:
        cause = "source tracking" if _near(both, key) else "interaction"
        if cause != "source tracking":
            cause = next((c for c, f in without.items() if not _near(f, key)), cause)
        out[cause].add(key)
    return base, out


def rates(robot: str, clip: Path, out: Callable[[str], None] = print, **settings: Any) -> None:
    """Each chatter event of the default run, with its hinge's speed and the foot targets'
    corrections per sole pass around it (module docstring)."""
    passes: list[tuple[np.ndarray, np.ndarray]] = []
    real = feet.sole_corrections

    def keep(*args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        lift, shift, faults = real(*args, **kwargs)
        passes.append((lift, shift))
        return lift, shift, faults

    with mock.patch.object(pass_loop, "sole_corrections", keep):
        res = retarget(load_motion(clip), load_robot(robot), **settings)
    mj, feet_kp = res.model.mj, np.flatnonzero(res.contact_keypoints)
    events = sorted(reversals(res), key=lambda k: (k[0], k[1]))
    for i, (name, t) in enumerate(events):
        if i and events[i - 1][0] == name and t - events[i - 1][1] <= CHATTER_FRAMES:
            continue  # the same reversal
        qd = np.diff(res.qpos[:, mj.jnt_qposadr[mj.joint(name).id]]) * res.fps
        out(f"{name}@{t}: [rad/s]; per foot keypoint: down, then per pass lift, shift [mm/frame]")
        for s in range(max(1, t - 6), min(res.qpos.shape[0], t + 5)):
            row = [f"  {s:5d} {qd[s - 1]:+6.1f}"]
            for k in feet_kp:
                row.append(f"{res.frame_names[k][-12:]} {int(res.contacts[s, k])}")
                for lift, shift in passes:
                    dz, dxy = lift[s, k] - lift[s - 1, k], shift[s, k] - shift[s - 1, k]
                    row.append(f"{1e3 * dz:+5.1f} {1e3 * float(np.hypot(*dxy)):4.1f}")
            out(" ".join(row))


def _frames(flags: Iterable[tuple[str, int]]) -> int:
    return len({t for _, t in flags})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=["humanoid"], help="robot names or MJCFs")
    parser.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    parser.add_argument("--rates", action="store_true", help="the targets' corrections per event")
    parser.add_argument("--no-repair", action="store_true", help="without the chatter repair")
    args = parser.parse_args(argv)
    settings = {"chatter_repair": False} if args.no_repair else {}
    for robot in args.robots:
        base, split = causes(robot, args.clip, **settings)
        print(f"{Path(robot).stem}: {_frames(base)} chatter frames")
        for cause, flags in split.items():
            if flags:
                first = {}
                for name, t in sorted(flags, key=lambda f: f[1]):
                    first.setdefault(name, t)
                where = ", ".join(f"{n}@{t}" for n, t in first.items())
                print(f"  {cause}: {_frames(flags)} frames ({where})")
        if args.rates:
            rates(robot, args.clip, **settings)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
