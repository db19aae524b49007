"""Write a ``treeik solve-batch`` targets file: random reachable poses of some frames of a model.

Each problem asks every frame for its full pose (position and wxyz quaternion) at one random
in-limit configuration, from another random start (``q0``); docs/scale.md uses it.

    .venv/bin/python scripts/make_targets.py seed_tree --frames E1,E2,E3 --n 1000 --out t.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from treeik.bench.problems import write_targets_file
from treeik.model import load_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", help="MJCF path or bundled model name")
    p.add_argument("--frames", default="E1,E2,E3", help="comma-separated frame names")
    p.add_argument("--n", type=int, default=1000, help="problems")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .npz to write")
    args = p.parse_args()
    model = load_model(args.model)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames = [f.strip() for f in args.frames.split(",") if f.strip()]
    write_targets_file(model, frames, args.n, np.random.default_rng(args.seed), out)
    print(f"{args.n} problems for {', '.join(frames)} of {model.name} in {out}")


if __name__ == "__main__":
    main()
