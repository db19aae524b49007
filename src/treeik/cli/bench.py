"""``treeik bench``: speed and success of the solvers, side by side with peers, in one run."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from treeik.bench.config import SECTIONS, check_sections
from treeik.cli._common import path_arg
from treeik.errors import ConfigurationError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmark step latency, static IK, peers, scaling and cold start",
        description=(
            "Measure treeik's QP step against stock mink.solve_ik, with self-collision (the "
            "same CollisionAvoidanceLimit on both sides), and on robot rows (the bundled "
            "humanoid, gymnasium's, and --model) against stock mink and pink; static "
            "multi-frame IK success and time for every solver, on the seed tree and the "
            "humanoids, treeik poe against modern_robotics.IKinSpace, and cost vs joints and "
            "frames on generated trees; the wall time of `treeik solve` in a new process per "
            "solver (cold start); retargeting frames/s and quality, and a real CMU hop clip on "
            "several humanoids (and --robot) judged on their geometry next to a GMR-style loop "
            "on stock mink; batch throughput on 1 and 2 "
            "workers (process pool and a local Ray cluster). A full run takes about 9 "
            "minutes on 2 quiet cores (with a --model and three --robot humanoids), longer "
            "under load; --only runs some sections. Contestants run interleaved; ratios are "
            "taken pair by pair in the same run. Progress goes to stderr; the Markdown report "
            "goes to --out (with a plot under img/ beside it) or, without --out, to stdout."
        ),
    )
    p.add_argument(
        "--quick", action="store_true", help="small sizes: runs in under a minute (figures noisy)"
    )
    p.add_argument(
        "--out",
        type=path_arg,
        metavar="FILE",
        help="write the Markdown report here and its plot under img/ beside it (folders are "
        "created)",
    )
    p.add_argument(
        "--json", type=path_arg, metavar="FILE", dest="json_path", help="write the raw figures here"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed of problems and trees")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar on stderr (there is none either when stderr is not a terminal)",
    )
    p.add_argument("--note", help="a sentence to print under the report's header")
    p.add_argument(
        "--model",
        metavar="MJCF",
        help="add a robot row to the step section: treeik's tick next to stock mink and pink "
        "on this MJCF file (or bundled model name); needs --frames",
    )
    p.add_argument(
        "--frames",
        metavar="A,B,C",
        help="the --model row's frame tasks: comma-separated site, body or geom names",
    )
    p.add_argument(
        "--robot",
        metavar="MJCF",
        action="append",
        default=[],
        help="add a humanoid to the humanoids section (the hop clip, automatic map, next to a "
        "GMR-style loop); repeatable",
    )
    p.add_argument(
        "--only",
        metavar="SECTION[,SECTION]",
        help="run these sections only (targets of the others: not measured): "
        + ", ".join(SECTIONS),
    )
    p.set_defaults(func=run)


def _check_writable(flag: str, path: Path) -> None:
    """Refuse at once, before minutes of measuring, a path that cannot be written.

    Missing folders are fine (the report's writer creates them) as long as the nearest
    existing one is a writable folder; nothing is created here.
    """
    if path.is_dir():
        raise ConfigurationError(f"{flag} {path} is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigurationError(f"{flag} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK) or (
        path.exists() and not os.access(path, os.W_OK)
    ):
        raise ConfigurationError(f"{flag} {path} is not writable")


def _model_rows(spec: str | None, frames: str | None) -> list[tuple[str, list[str]]]:
    """The ``--model``/``--frames`` row, checked now: the model loads and has the frames."""
    if spec is None and frames is None:
        return []
    if spec is None or not frames:
        raise ConfigurationError("--model and --frames go together: --model MJCF --frames A,B,C")
    from treeik.cli._common import parse_frames
    from treeik.model import load_model

    names = parse_frames(frames) or []
    model = load_model(spec)
    for name in names:
        model.frame(name)  # an unknown name fails here, the valid ones listed
    return [(spec, names)]


def _sections(spec: str | None) -> list[str] | None:
    """``--only``'s sections, checked now (not after minutes of the ones before)."""
    if spec is None:
        return None
    return check_sections([n.strip() for n in spec.split(",") if n.strip()])


def run(args: argparse.Namespace) -> int:
    from treeik.bench import render_markdown, run_bench

    if args.seed < 0:
        raise ConfigurationError(f"--seed must be >= 0, got {args.seed}")
    for flag, path in (("--out", args.out), ("--json", args.json_path)):
        if path:
            _check_writable(flag, Path(path))  # before minutes of measuring, not after
    models = _model_rows(args.model, args.frames)
    only = _sections(args.only)
    for robot in args.robot:  # a robot that is no humanoid: refused now, in one line
        from treeik.bench.humanoids import check_robot

        check_robot(robot)
    res = run_bench(
        quick=args.quick,
        out=args.out,
        json_path=args.json_path,
        progress=not args.no_progress,
        seed=args.seed,
        note=args.note,
        models=models,
        only=only,
        robots=args.robot,
    )
    if not args.out:
        # No report file: the report itself is the output (without the plot, which needs a file).
        print(render_markdown(res, None))
        return 0
    from treeik.bench.targets import target_lines

    print("\n".join(target_lines(res["targets"])))
    humanoids = (res.get("humanoids") or {}).get("targets")
    if humanoids:  # the section judges its own targets (issue 23), printed after the others
        print("\n".join(target_lines(humanoids)))
    print(f"report: {args.out}")
    if args.json_path:
        print(f"json: {args.json_path}")
    return 0
