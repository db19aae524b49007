"""What the batch commands share: --workers / --ray, and the multi-clip ``treeik retarget``."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from treeik.cli._common import print_json
from treeik.errors import BatchError

if TYPE_CHECKING:  # the batch engine is imported when a batch runs
    from treeik.batch.engine import Executor
    from treeik.retarget.settings import RetargetSettings


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--ray [ADDRESS]``."""
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes, 1 to 1024 (default: the CPU count; on an existing Ray cluster: "
        "its CPUs); a batch starts at most one per task and 4 per core of this machine",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run on Ray (pip install 'treeik[ray]'): an existing cluster's ADDRESS, 'auto', or "
        "nothing for a local cluster on this machine, started for the run and stopped after "
        "(put a bare --ray after the inputs, or it takes the next word as its ADDRESS)",
    )


def executor_from_args(args: argparse.Namespace) -> Executor:
    from treeik.batch import make_executor

    return make_executor(args.workers, args.ray or None, use_ray=args.ray is not None)


def wants_batch(args: argparse.Namespace) -> bool:
    """``treeik retarget`` runs as a batch: several clips named, or ``--workers`` / ``--ray``."""
    from treeik.batch.retarget import is_many

    return is_many(args.motion) or args.workers is not None or args.ray is not None


def run_retarget_many(args: argparse.Namespace, settings: RetargetSettings) -> int:
    """``treeik retarget 'DIR/*.bvh' --robot MODEL --out OUTDIR [--workers N] [--ray [ADDR]]``:
    one clip per task with ``settings`` (the command's, checked); exit 0 when every clip is
    done, 1 when one failed (see the manifest)."""
    from treeik.batch.retarget import retarget_batch

    if args.out is None:
        raise BatchError("several clips need --out OUTDIR (one folder per clip goes in it)")
    for name in ("start", "end", "unit"):
        if getattr(args, name, None) is not None:
            raise BatchError(f"--{name} applies to one clip; not with a batch of clips")
    summary = retarget_batch(
        args.motion,
        args.robot,
        args.out,
        executor=executor_from_args(args),
        map=args.map,
        plots=args.plots and not args.no_plots,  # a clip's plots cost 4-8 times its solve
        formats=args.format,
        fps=args.fps,
        joint_order=args.joint_order,
        settings=settings,
    )
    if args.json:
        print_json({**summary.to_dict(), "out": str(args.out)})
    else:
        print(summary.line("clip"))
        for key, reason in summary.failures.items():
            print(f"failed {key}: {reason}")
        print(f"outputs in {args.out}/ (one folder per clip), manifest {args.out}/manifest.jsonl")
        print(f"dataset report {args.out}/report.md")
    return 1 if summary.failed else 0
