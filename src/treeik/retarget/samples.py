"""Sample motion clips shipped with treeik: a first retarget needs no clip of your own.

The clips are package data in ``treeik/retarget/clips/`` (their source and licence in the
README.md beside them). From the command line, copy one into the current folder:

    python -m treeik.retarget.samples                 # writes ./cmu_12_01_walk_1s.bvh
    treeik retarget cmu_12_01_walk_1s.bvh --robot humanoid --out runs/cmu
"""

from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from treeik.errors import MotionError

#: The default sample: the first second (121 frames at 120 Hz) of CMU subject 12, trial 1, a walk.
SAMPLE_CLIP = "cmu_12_01_walk_1s.bvh"


def _clips_dir() -> Path:
    return Path(str(resources.files("treeik.retarget") / "clips"))


def sample_clips() -> list[str]:
    """File names of the shipped clips, e.g. ``['cmu_12_01_walk_1s.bvh']``."""
    return sorted(p.name for p in _clips_dir().glob("*.bvh"))


def sample_clip(name: str = SAMPLE_CLIP) -> Path:
    """The path of the shipped clip ``name`` (read it in place; do not write there).

    >>> sample_clip().name
    'cmu_12_01_walk_1s.bvh'

    Raises:
        MotionError: no shipped clip of that name; the message lists them.
    """
    path = _clips_dir() / name
    if name not in sample_clips() or not path.is_file():
        raise MotionError(f"{name}: no such sample clip; samples: {', '.join(sample_clips())}")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m treeik.retarget.samples [NAME] [--to DIR] [--list]``: copy a sample clip."""
    p = argparse.ArgumentParser(
        prog="python -m treeik.retarget.samples",
        description="Copy a sample motion clip shipped with treeik into a folder.",
    )
    p.add_argument("name", nargs="?", default=SAMPLE_CLIP, help=f"the clip (default {SAMPLE_CLIP})")
    p.add_argument("--to", type=Path, default=Path("."), help="the folder to copy it into (.)")
    p.add_argument("--list", action="store_true", help="list the clips and their paths; copy none")
    args = p.parse_args(argv)
    try:
        if args.list:
            for name in sample_clips():
                print(f"{name}  {sample_clip(name)}")
            return 0
        src = sample_clip(args.name)
        dest = args.to / src.name
        if dest.exists() and dest.read_bytes() != src.read_bytes():
            raise MotionError(f"{dest}: exists and differs from the sample; not overwritten")
        args.to.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dest)
    except (MotionError, OSError) as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {dest} (licence and source: {src.parent / 'README.md'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
