"""``treeik map``: the automatic retargeting map of a humanoid MJCF, as a map file."""

from __future__ import annotations

import argparse
from pathlib import Path

from treeik.cli._common import path_arg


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
    p.add_argument(
        "--out",
        type=path_arg,
        metavar="FILE.toml",
        help="write here, folders created (default: print it)",
    )
    p.set_defaults(func=run_map)


def run_map(args: argparse.Namespace) -> int:
    from treeik.atomic import write_atomic
    from treeik.retarget.automap import map_text
    from treeik.retarget.pipeline import RetargetError, load_robot

    text = map_text(load_robot(args.model), args.dialect)  # all found before anything is written
    if args.out:
        if Path(args.out).is_dir():
            raise RetargetError(f"--out {args.out} is a folder; give the map file's path")
        write_atomic(args.out, text)  # whole or not at all; its folders created
        use = f"treeik retarget CLIP --robot {args.model} --map FILE"
        print(f"wrote {args.out} (edit it; then: {use})")
    else:
        print(text, end="")
    return 0
