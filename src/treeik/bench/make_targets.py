"""Write a ``treeik solve-batch`` targets file: random reachable poses of some frames of a model.

Each problem asks every frame for its full pose (position and wxyz quaternion) at one random
in-limit configuration, from another random start (``q0``); docs/scale.md uses it:

    python -m treeik.bench.make_targets seed_tree --frames E1,E2,E3 --n 1000 --out t.npz
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from treeik.bench.problems import write_targets_file
from treeik.errors import TreeikError
from treeik.model import load_model

PROG = "python -m treeik.bench.make_targets"


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return n


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, write the file, print one line; bad input: one line on stderr, exit 2."""
    p = argparse.ArgumentParser(prog=PROG, description=(__doc__ or "").splitlines()[0])
    p.add_argument("model", help="MJCF path or bundled model name")
    p.add_argument("--frames", default="E1,E2,E3", help="comma-separated frame names")
    p.add_argument("--n", type=_count, default=1000, help="problems (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="the .npz to write")
    args = p.parse_args(argv)
    if not args.frames.strip(", "):
        p.error("--frames: no frame named")
    try:
        model = load_model(args.model)
        frames = [f.strip() for f in args.frames.split(",") if f.strip()]
        for f in frames:
            model.frame(f)  # an unknown frame fails here, before anything is written
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_targets_file(model, frames, args.n, np.random.default_rng(args.seed), out)
    except (TreeikError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.n} problems for {', '.join(frames)} of {model.name} in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
