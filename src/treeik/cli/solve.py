"""``treeik solve``: static IK of several frame targets at once, by the QP or a POE solver."""

from __future__ import annotations

import argparse
import math

import numpy as np

from treeik.cli._common import fmt, parse_floats, print_json
from treeik.errors import SolverError, TargetError
from treeik.model import load_model
from treeik.solvers import make_solver, solver_names
from treeik.solvers.base import DEFAULT_TOL_POS, DEFAULT_TOL_ROT, Target, make_target
from treeik.solvers.registry import check_backend

MODEL_HELP = "MJCF file path or bundled model name (seed_tree, planar_2r)"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "solve",
        help="inverse kinematics of one or more frame targets",
        description=(
            "Solve IK for every --target at once from --q0 (default: the home keyframe). "
            "A target with 3 numbers is position-only [m]; with 7 it is a pose: position [m] "
            "and quaternion qw,qx,qy,qz (normalised). Exit code 0 when every target is within "
            "tolerance, 1 when not (the result is still printed), 2 on bad input. --backend "
            "applies to the qp solver only."
        ),
    )
    p.add_argument("model", metavar="MODEL", help=MODEL_HELP)
    p.add_argument(
        "--target",
        action="append",
        required=True,
        metavar="NAME=x,y,z[,qw,qx,qy,qz]",
        help="frame target (repeat for several frames)",
    )
    p.add_argument("--solver", default="qp", help=f"one of {', '.join(solver_names())}")
    p.add_argument("--backend", help="QP backend for --solver qp (daqp, osqp, quadprog, clarabel)")
    p.add_argument("--q0", help="start qpos v1,v2,... (length nq; radians, metres)")
    p.add_argument("--tol-pos", type=float, default=DEFAULT_TOL_POS, metavar="M", help="[m]")
    p.add_argument("--tol-rot", type=float, default=DEFAULT_TOL_ROT, metavar="RAD", help="[rad]")
    p.add_argument("--max-iter", type=int, metavar="N", help="iteration limit (solver default)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run_solve)


def parse_target(text: str) -> Target:
    """``NAME=x,y,z`` (position-only) or ``NAME=x,y,z,qw,qx,qy,qz`` into a :class:`Target`."""
    name, sep, nums = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise TargetError(f"--target {text!r}: expected NAME=x,y,z[,qw,qx,qy,qz]")
    values = parse_floats(nums, f"--target {name}")
    if values.shape[0] == 3:
        return make_target(name, values)
    if values.shape[0] == 7:
        return make_target(name, values[:3], values[3:])
    raise TargetError(
        f"--target {name}: expected 3 numbers (x,y,z) or 7 (x,y,z,qw,qx,qy,qz), "
        f"got {values.shape[0]}"
    )


def run_solve(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    targets = [parse_target(t) for t in args.target]
    settings = {}
    if args.backend is not None:
        if args.solver != "qp":
            raise SolverError(f"--backend applies to --solver qp only, not {args.solver!r}")
        settings["backend"] = check_backend(args.backend)
    for name, val in (("--tol-pos", args.tol_pos), ("--tol-rot", args.tol_rot)):
        if not (math.isfinite(val) and val > 0):
            raise SolverError(f"{name} must be a finite number > 0, got {val}")
    if args.max_iter is not None and args.max_iter < 0:
        raise SolverError(f"--max-iter must be >= 0, got {args.max_iter}")
    q0 = None if args.q0 is None else model.check_q(parse_floats(args.q0, "--q0"), "--q0")
    solver = make_solver(args.solver, model, **settings)
    result = solver.solve(
        targets, q0, tol_pos=args.tol_pos, tol_rot=args.tol_rot, max_iter=args.max_iter
    )
    if args.json:
        out = result.to_dict()
        out["solver"] = args.solver
        print_json(out)
    else:
        status = "converged" if result.converged else "NOT converged"
        print(
            f"model {model.name}, solver {args.solver}: {status} after {result.iterations} "
            f"iterations, {result.time_s * 1e3:.3f} ms ({result.message})"
        )
        print(f"{'frame':<16}{'position [m]':>14}{'rotation [rad]':>16}")
        for name, e in result.errors.items():
            print(f"{name:<16}{fmt(e.position, 14)}{fmt(e.rotation, 16)}")
        print(f"{'joint':<16}{'q':>14}")
        names = model.joint_names()
        for j, name in zip(model.joints, names, strict=True):
            width = {"free": 7, "ball": 4}.get(j.type, 1)
            vals = np.atleast_1d(result.q[j.qpos_adr : j.qpos_adr + width])
            print(f"{name:<16}" + "".join(fmt(v, 14) for v in vals))
    return 0 if result.converged else 1
