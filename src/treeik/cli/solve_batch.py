"""``treeik solve-batch``: many static IK problems from a targets file, across cores or on Ray."""

from __future__ import annotations

import argparse

import numpy as np

from treeik.batch.solve import DEFAULT_CHUNK
from treeik.cli._batch import add_executor_options, executor_from_args
from treeik.cli._common import path_arg, print_json
from treeik.cli.solve import MODEL_HELP, check_stopping
from treeik.errors import SolverError
from treeik.solvers.policy import DEFAULT_TOL_POS, DEFAULT_TOL_ROT
from treeik.solvers.registry import check_backend, solver_class, solver_names


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "solve-batch",
        help="static IK of many problems from a targets file, on all cores or on Ray",
        description=(
            "Solve every problem of TARGETS.npz: one array per frame name, (K, 3) positions [m] "
            "or (K, 7) poses (x, y, z, qw, qx, qy, qz), and optionally q0, (K, nq) start "
            "configurations (default: the home keyframe). Problem k asks every frame for row "
            "k at once. RESULT.npz holds q (K, nq), converged, iterations, time_s [s], "
            "errors_position [m] and errors_rotation [rad] (K, frames; NaN: position-only), "
            "frames, and solved (False for a chunk that failed twice). Chunks of --chunk "
            "problems are the tasks; they and the manifest go to RESULT.parts/, so a rerun "
            "resumes. Exit code 0 when every chunk ran (converged or not), 1 when one failed."
        ),
    )
    p.add_argument("targets", metavar="TARGETS.npz", help="the targets file")
    p.add_argument("--robot", required=True, metavar="MODEL", help=MODEL_HELP)
    p.add_argument(
        "--out", required=True, type=path_arg, metavar="RESULT.npz", help="the result file"
    )
    p.add_argument(
        "--solver", default="qp", help=f"one of {', '.join(solver_names())} (default qp)"
    )
    p.add_argument("--backend", help="QP backend for --solver qp (daqp, osqp, quadprog, clarabel)")
    add_executor_options(p)
    p.add_argument(
        "--chunk",
        type=int,
        default=DEFAULT_CHUNK,
        metavar="K",
        help=f"problems per task (default {DEFAULT_CHUNK})",
    )
    p.add_argument("--tol-pos", type=float, default=DEFAULT_TOL_POS, metavar="M", help="[m]")
    p.add_argument("--tol-rot", type=float, default=DEFAULT_TOL_ROT, metavar="RAD", help="[rad]")
    p.add_argument("--max-iter", type=int, metavar="N", help="iteration limit per problem")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=run_solve_batch)


def run_solve_batch(args: argparse.Namespace) -> int:
    from treeik.batch import solve_batch

    settings: dict[str, object] = {}
    if args.backend is not None:
        if not solver_class(args.solver).has_backends:
            raise SolverError(f"--backend: solver {args.solver!r} has no QP backends")
        settings["backend"] = check_backend(args.backend)
    check_stopping(args)
    summary = solve_batch(
        args.targets,
        args.robot,
        args.out,
        executor=executor_from_args(args),
        solver=args.solver,
        solver_settings=settings,
        chunk=args.chunk,
        tol_pos=args.tol_pos,
        tol_rot=args.tol_rot,
        max_iter=args.max_iter,
    )
    with np.load(args.out) as z:
        converged, solved = int(z["converged"].sum()), int(z["solved"].sum())
        problems = int(z["solved"].shape[0])
    if args.json:
        print_json(
            {
                **summary.to_dict(),
                "problems": problems,
                "converged": converged,
                "solved": solved,
                "out": str(args.out),
            }
        )
    else:
        print(summary.line("problem"))
        print(f"{converged} of {problems} problems converged; result in {args.out}")
        for key, reason in summary.failures.items():
            print(f"failed {key}: {reason}")
    return 1 if summary.failed else 0
