"""The ``treeik`` command line: one subcommand per job.

Every subcommand module defines ``add_parser(subparsers)``, registering a parser whose
``func(args) -> int`` runs it. Errors of treeik's own types become one line on stderr and exit
code 2; argparse's usage errors and OS errors (a file that cannot be read or written) do the
same. A closed output pipe (``| head``) ends the command quietly with exit code 0.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# No command renders with MuJoCo's OpenGL (the viewer is viser): without this, importing
# mujoco loads GLFW and its shared library, a tenth of a second of every command's start.
os.environ.setdefault("MUJOCO_GL", "disable")

from treeik.cli import _common, bench, drag, kinematics, retarget, run, solve, solve_batch
from treeik.errors import TreeikError

# Subcommand modules in the order ``--help`` lists them.
COMMAND_MODULES = [kinematics, solve, solve_batch, run, retarget, bench, drag]


def build_parser() -> argparse.ArgumentParser:
    parser = _common.Parser(
        prog="treeik",
        description=(
            "Multi-end-effector inverse kinematics for branched robots: MuJoCo models, mink's QP "
            "and a POE Newton-Raphson baseline. Units: metres and radians; quaternions wxyz."
        ),
    )
    from treeik import __version__

    parser.add_argument("--version", action="version", version=f"treeik {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_common.Parser)
    sub.required = True
    for module in COMMAND_MODULES:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``treeik`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, so that a closed pipe is caught below, not at exit
        return code
    except BrokenPipeError:
        # The reader went away (``treeik screws humanoid | head``): stop quietly, as cat does.
        # Point stdout at /dev/null so that the interpreter's last flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except TreeikError as exc:
        _common.fail(args.command, str(exc))
    except OSError as exc:  # e.g. an output path that is a directory: one line, not a traceback
        where = f": {exc.filename}" if exc.filename is not None else ""
        _common.fail(args.command, f"{exc.strerror or exc}{where}")
    except KeyboardInterrupt:
        print("treeik: interrupted", file=sys.stderr)
        return 130
    return 2  # pragma: no cover - fail() exits


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
