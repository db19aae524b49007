"""``treeik solve``: static IK of several frame targets at once, by the QP or a POE solver."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

import numpy as np

from treeik.cli._common import (
    add_collision_arguments,
    cell,
    collision_setting,
    parse_floats,
    print_json,
    table,
)
from treeik.errors import SolverError, TargetError
from treeik.resources import bundled_models
from treeik.solvers.policy import DEFAULT_TOL_POS, DEFAULT_TOL_ROT, MAX_ITERATIONS
from treeik.solvers.registry import check_backend, make_solver, solver_class, solver_names

if TYPE_CHECKING:  # MuJoCo and the solvers are imported when the command runs
    from treeik.model import RobotModel
    from treeik.solvers.base import Target

MODEL_HELP = f"MJCF file path or bundled model name ({', '.join(bundled_models())})"
#: ``treeik solve``'s solver when --solver is not given and nothing needs the QP: in
#: ``treeik bench`` it solves every static row at the highest success (100% of 1,000 on the
#: seed tree and both humanoids) and fastest or near it (docs/benchmarks.md).
DEFAULT_SOLVER = "poe-lm"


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
    p.add_argument(
        "--solver",
        help=f"one of {', '.join(solver_names())}; default {DEFAULT_SOLVER} (the fastest with "
        "the highest success in `treeik bench`'s static IK), or qp when the request needs the QP "
        "(a com target, --tasks, --collision, --backend, or a model with MJCF equality "
        "constraints)",
    )
    p.add_argument("--backend", help="QP backend for --solver qp (daqp, osqp, quadprog, clarabel)")
    p.add_argument(
        "--tasks",
        metavar="FILE",
        help="TOML file of [[tasks]] and [[limits]] tables: mink task and limit classes by "
        "name and their arguments, added to the QP beside the targets (python -m pydoc "
        "treeik.solvers.task_specs)",
    )
    add_collision_arguments(p)
    p.add_argument("--q0", help="start qpos v1,v2,... (length nq; radians, metres)")
    p.add_argument("--tol-pos", type=float, default=DEFAULT_TOL_POS, metavar="M", help="[m]")
    p.add_argument("--tol-rot", type=float, default=DEFAULT_TOL_ROT, metavar="RAD", help="[rad]")
    p.add_argument(
        "--max-iter",
        type=int,
        metavar="N",
        help=f"iteration limit (solver default; at most {MAX_ITERATIONS:,})",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object on stdout (time_s: the solve; setup_s: solver construction "
        "and first call; null: a number that overflowed, or a rotation not tracked)",
    )
    p.set_defaults(func=run_solve)


def parse_target(text: str) -> Target:
    """``NAME=x,y,z`` (position-only) or ``NAME=x,y,z,qw,qx,qy,qz`` into a :class:`Target`."""
    from treeik.solvers.base import make_target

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


def check_stopping(args: argparse.Namespace) -> None:
    """``--tol-pos``, ``--tol-rot`` and ``--max-iter`` of ``solve`` and ``solve-batch``."""
    for name, val in (("--tol-pos", args.tol_pos), ("--tol-rot", args.tol_rot)):
        if not (math.isfinite(val) and val > 0):
            raise SolverError(f"{name} must be a finite number > 0, got {val}")
    if args.max_iter is not None and args.max_iter < 0:
        raise SolverError(f"--max-iter must be >= 0, got {args.max_iter}")
    if args.max_iter is not None and args.max_iter > MAX_ITERATIONS:
        raise SolverError(
            f"--max-iter {args.max_iter:,} is over the limit of {MAX_ITERATIONS:,} iterations"
        )


def default_solver(model: RobotModel, targets: list[Target], args: argparse.Namespace) -> str:
    """:data:`DEFAULT_SOLVER`, or ``qp`` when the request needs what only the QP does."""
    from treeik.model import is_com

    needs_qp = (
        args.tasks is not None
        or args.backend is not None
        or args.collision is not None
        or any(is_com(t.frame) for t in targets)
        or any(model.mj.eq_active0[i] for i in range(model.mj.neq))
    )
    return "qp" if needs_qp else DEFAULT_SOLVER


def run_solve(args: argparse.Namespace) -> int:
    from treeik.model import load_model
    from treeik.solvers.base import Stopwatch

    model = load_model(args.model)
    targets = [parse_target(t) for t in args.target]
    settings: dict[str, object] = {}
    if args.solver is None:
        args.solver = default_solver(model, targets, args)
    klass = solver_class(args.solver)
    if args.backend is not None:
        if not klass.has_backends:
            raise SolverError(f"--backend: solver {args.solver!r} has no QP backends")
        settings["backend"] = check_backend(args.backend)
    if args.tasks is not None:
        if not klass.supports_tasks:
            raise SolverError(f"--tasks: solver {args.solver!r} takes no mink tasks; use qp")
        from treeik.solvers.task_specs import load_task_file  # mink: only for a tasks file

        settings.update(load_task_file(model, args.tasks).settings())
    collision = collision_setting(args)
    if collision is not None:
        if not klass.supports_tasks:
            raise SolverError(f"--collision: solver {args.solver!r} has no collision avoidance")
        settings["collision"] = collision
    check_stopping(args)
    q0 = None if args.q0 is None else model.check_q(parse_floats(args.q0, "--q0"), "--q0")
    with Stopwatch() as setup:
        solver = make_solver(args.solver, model, **settings)
        # One iteration first: one-off costs (the POE kernel loaded from Numba's disk cache,
        # mink's first QP) land in setup_s, not in the solve's time_s.
        solver.solve(targets, q0, max_iter=1, restarts=0)
    result = solver.solve(
        targets, q0, tol_pos=args.tol_pos, tol_rot=args.tol_rot, max_iter=args.max_iter
    )
    position_only = {t.frame: t.position_only for t in targets}
    closest = _closest_pair(model, solver, result.q)
    if args.json:
        out = result.to_dict()
        out["solver"] = args.solver
        out["setup_s"] = setup.elapsed
        if closest is not None:
            out["collision"] = closest
        for name, e in out["errors"].items():
            if position_only[name]:
                e["rotation"] = None  # not measured, as in treeik run's metrics
        print_json(out)
        return 0 if result.converged else 1
    status = "converged" if result.converged else f"NOT converged ({result.message})"
    print(
        f"model {model.name}, solver {args.solver}: {status} after {result.iterations} "
        f"iterations in {result.time_s * 1e3:.3f} ms (setup {setup.elapsed * 1e3:.1f} ms)"
    )
    if result.constraint_residual is not None:
        print(f"equality constraints held to {result.constraint_residual:.3g} (largest residual)")
    if closest is not None:
        print(
            f"collision: {closest['pairs']} pairs watched; closest {closest['closest_pair']} "
            f"at {closest['min_distance_m']:.4g} m "
            f"(minimum_distance {closest['minimum_distance_m']:g} m)"
        )
    rows = [
        [name, cell(e.position), "-" if position_only[name] else cell(e.rotation)]
        for name, e in result.errors.items()
    ]
    print("\n".join(table(["frame", "position [m]", "rotation [rad]"], rows)))
    rows = []
    for j, name in zip(model.joints, model.joint_names(), strict=True):
        width = {"free": 7, "ball": 4}.get(j.type, 1)
        vals = np.atleast_1d(result.q[j.qpos_adr : j.qpos_adr + width])
        rows.append([name, *(cell(v) for v in vals)])
    print("\n".join(table(["joint", "q"], rows)))
    return 0 if result.converged else 1


def _closest_pair(model: RobotModel, solver: object, q: np.ndarray) -> dict[str, object] | None:
    """The watched pair closest at ``q`` (None without collision avoidance)."""
    pairs = getattr(solver, "collision_pairs", None)
    settings = getattr(solver, "collision", None)
    if pairs is None or settings is None:
        return None
    import mujoco

    from treeik.solvers.collision import pair_distances

    data = mujoco.MjData(model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(model.mj, data)
    d = pair_distances(model, data, pairs.pairs)
    i = int(np.argmin(d))
    return {
        "pairs": len(pairs.pairs),
        "closest_pair": "–".join(pairs.names[i]),
        "min_distance_m": float(d[i]),
        "minimum_distance_m": settings.minimum_distance,
    }
