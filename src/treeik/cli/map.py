"""``treeik map``: the automatic retargeting map of a humanoid MJCF, as a map file."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "map",
        help="the automatic retargeting map of a humanoid model, as an editable map file",
        description=(
            "Find a humanoid's pelvis, legs (hip, knee, ankle, toe), chest, head and arms "
            "(shoulder, elbow, wrist) from its kinematic tree and rest pose, not from names, and "
            "write them as a retargeting map file (the bundled maps' format), each point "
            "commented with why it was chosen. `treeik retarget --robot MODEL` uses this map "
            "when no bundled one fits. Exit 0 when done, 2 on bad input or a model that is not "
            "a humanoid."
        ),
    )
    p.add_argument("model", metavar="MODEL", help="MJCF path or bundled model name")
    p.add_argument(
        "--dialect",
        choices=("cmu", "lafan1"),
        default="cmu",
        help="source joint names of the skeletons it maps (default cmu)",
    )
    p.add_argument("--out", metavar="FILE.toml", help="write here (default: print it)")
    p.set_defaults(func=run_map)


def run_map(args: argparse.Namespace) -> int:
    from treeik.retarget.automap import map_text
    from treeik.retarget.pipeline import load_robot

    text = map_text(load_robot(args.model), args.dialect)  # all found before anything is written
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        print(text, end="")
    return 0
