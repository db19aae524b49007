"""``treeik fk`` and ``treeik screws``: forward kinematics and the POE model of an MJCF."""

from __future__ import annotations

import argparse

import numpy as np

from treeik.cli._common import cell, parse_floats, parse_frames, print_json, table
from treeik.errors import UnsupportedJointError
from treeik.resources import bundled_models

MODEL_HELP = f"MJCF file path or bundled model name ({', '.join(bundled_models())})"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fk",
        help="forward kinematics of frames at a configuration",
        description=(
            "World poses of frames at configuration q, computed by MuJoCo (mj_kinematics) or by "
            "the POE model derived from the same MJCF. A frame is a site, body or geom name "
            "(looked up in that order) or site:NAME, body:NAME, geom:NAME."
        ),
    )
    p.add_argument("model", metavar="MODEL", help=MODEL_HELP)
    p.add_argument("--q", help="qpos as v1,v2,... (length nq; radians, metres); default qpos0")
    p.add_argument("--frames", help="comma-separated frame names; default: all sites")
    p.add_argument("--method", choices=["mujoco", "poe"], default="mujoco", help="FK method")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_fk)

    p = sub.add_parser(
        "screws",
        help="the POE model: space-frame screw axes, home poses and chains",
        description=(
            "Space-frame screw axes [wx,wy,wz,vx,vy,vz] of every hinge and slide joint at qpos0, "
            "and for each frame its home pose M and chain (joints from the root, root first). "
            "Free and ball joints are locked at qpos0 in the POE model."
        ),
    )
    p.add_argument("model", metavar="MODEL", help=MODEL_HELP)
    p.add_argument("--frames", help="comma-separated frame names; default: all sites")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_screws)


def run_fk(args: argparse.Namespace) -> int:
    from treeik.model import load_model, rotation_to_wxyz
    from treeik.poe import PoeTree

    model = load_model(args.model)
    q = model.qpos0 if args.q is None else model.check_q(parse_floats(args.q, "--q"), "--q")
    frames = parse_frames(args.frames) or model.default_frames()
    if args.method == "mujoco":
        poses = model.fk(q, frames)
    else:
        tree = PoeTree(model)
        try:
            theta = tree.theta(q)
        except UnsupportedJointError as exc:  # a moved free or ball joint: MuJoCo's FK has it
            reason = str(exc).split("; ")[0]
            raise UnsupportedJointError(f"--method poe: {reason}; use --method mujoco") from None
        poses = {f: tree.fk(theta, f) for f in frames}
    out = {
        f: {"matrix": T, "position": T[:3, 3], "wxyz": rotation_to_wxyz(T[:3, :3])}
        for f, T in poses.items()
    }
    if args.json:
        print_json({"model": model.name, "method": args.method, "q": q, "frames": out})
        return 0
    print(f"model {model.name}, method {args.method}, q = {np.array2string(q, precision=6)}")
    rows = [[f, *(cell(x) for x in [*v["position"], *v["wxyz"]])] for f, v in out.items()]
    print("\n".join(table(["frame", "x", "y", "z", "qw", "qx", "qy", "qz"], rows)))
    return 0


def run_screws(args: argparse.Namespace) -> int:
    from treeik.model import load_model
    from treeik.poe import PoeTree

    model = load_model(args.model)
    tree = PoeTree(model)
    frames = parse_frames(args.frames) or model.default_frames()
    joints = [
        {"name": n, "type": t, "screw": tree.S[:, i]}
        for i, (n, t) in enumerate(zip(tree.joint_names, tree.joint_types, strict=True))
    ]
    fr = {f: {"home": tree.frame(f).M, "chain": tree.chain_names(f)} for f in frames}
    locked = [j.name for j in tree.locked]
    if args.json:
        print_json({"model": model.name, "joints": joints, "frames": fr, "locked_joints": locked})
        return 0
    print(f"model {model.name}: {tree.n} POE joints, screw axes [w; v] in the space frame")
    rows = [[j["name"], j["type"], *(cell(x, ".4g") for x in j["screw"])] for j in joints]
    print("\n".join(table(["joint", "type", "wx", "wy", "wz", "vx", "vy", "vz"], rows, left=2)))
    if locked:
        print(f"locked at qpos0 (free/ball): {', '.join(locked)}")
    for f, v in fr.items():
        M = v["home"]
        print(f"\nframe {f}: chain {' -> '.join(v['chain']) or '(fixed)'}")
        for row in M:
            print("  [" + " ".join(f"{x + 0.0:9.4g}" for x in row) + " ]")
    return 0
