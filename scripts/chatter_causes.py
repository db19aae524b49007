"""Why a retarget chatters: each chatter frame of the default retarget, put down to a cause.

Chatter (metrics.json ``chatter_frames``) is a hinge reversing faster than 5 rad/s both ways
within 3 frames (:func:`treeik.retarget.quality.chatter_flags`). This retargets a clip (the
shipped hop clip by default) onto each robot with the default settings and four ablations, and
puts each (hinge, frame) of the default run down to the first of these that holds (a reversal
of the same hinge within 3 frames counts as the same one):

* **source tracking**: it is still there with the sole passes and the collision limit off (the
  tracker follows the source's motion there; ``sole_passes=0, collision=None``);
* **swing clearance lift**: gone when the sole passes lift no swing foot to its clearance
  (:data:`treeik.retarget.feet.SWING_CLEARANCE_M` set below any floor height);
* **other sole corrections**: gone with ``sole_passes=0`` (lifts out of the floor, lowering,
  slides under a held sole, feet kept apart);
* **collision guard**: gone with ``collision=None``;
* **interaction**: gone only with both off.

    .venv/bin/python scripts/chatter_causes.py                    # the bundled humanoid
    .venv/bin/python scripts/chatter_causes.py gymnasium_humanoid path/to/robot.xml

Prints, per robot, the chatter frames per cause and the hinges with the first frame of each.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable
from pathlib import Path
from unittest import mock

import numpy as np

from treeik.retarget import feet
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import RetargetResult, load_robot, retarget
from treeik.retarget.quality import CHATTER_FRAMES, chatter_flags
from treeik.retarget.samples import sample_clip

#: The ablations, in the order a frame is put down to them (see the module docstring).
CAUSES = (
    "source tracking",
    "swing clearance lift",
    "other sole corrections",
    "collision guard",
    "interaction",
)

Flags = set[tuple[str, int]]


def reversals(result: RetargetResult) -> Flags:
    """``{(hinge name, frame)}`` of every chatter frame of a retarget."""
    mj = result.model.mj
    hinges = [j for j in range(mj.njnt) if int(mj.jnt_type[j]) == 3]  # mjJNT_HINGE
    flags = chatter_flags(result.qpos[:, mj.jnt_qposadr[hinges]], result.fps)
    return {(mj.joint(hinges[h]).name, int(t)) for t, h in zip(*np.nonzero(flags), strict=True)}


def _near(flags: Flags, key: tuple[str, int]) -> bool:
    name, t = key
    return any((name, t + d) in flags for d in range(-CHATTER_FRAMES, CHATTER_FRAMES + 1))


def causes(robot: str, clip: Path) -> tuple[Flags, dict[str, Flags]]:
    """The default run's chatter frames, and those put down to each of :data:`CAUSES`."""
    motion = load_motion(clip)
    model = load_robot(robot)
    base = reversals(retarget(motion, model))
    both = reversals(retarget(motion, model, collision=None, sole_passes=0))
    with mock.patch.object(feet, "SWING_CLEARANCE_M", -math.inf):
        no_clearance = reversals(retarget(motion, model))
    no_sole = reversals(retarget(motion, model, sole_passes=0))
    no_collision = reversals(retarget(motion, model, collision=None))
    out: dict[str, Flags] = {c: set() for c in CAUSES}
    for key in base:
        if _near(both, key):
            cause = "source tracking"
        elif not _near(no_clearance, key):
            cause = "swing clearance lift"
        elif not _near(no_sole, key):
            cause = "other sole corrections"
        elif not _near(no_collision, key):
            cause = "collision guard"
        else:
            cause = "interaction"
        out[cause].add(key)
    return base, out


def _frames(flags: Iterable[tuple[str, int]]) -> int:
    return len({t for _, t in flags})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=["humanoid"], help="robot names or MJCFs")
    parser.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    args = parser.parse_args(argv)
    for robot in args.robots:
        base, split = causes(robot, args.clip)
        print(f"{Path(robot).stem}: {_frames(base)} chatter frames")
        for cause, flags in split.items():
            if flags:
                first = {}
                for name, t in sorted(flags, key=lambda f: f[1]):
                    first.setdefault(name, t)
                where = ", ".join(f"{n}@{t}" for n, t in first.items())
                print(f"  {cause}: {_frames(flags)} frames ({where})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
