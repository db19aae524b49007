"""The ``treeik`` command line: one subcommand per job.

Every subcommand module defines ``add_parser(subparsers)``, registering a parser whose
``func(args) -> int`` runs it; :data:`COMMANDS` lists the modules. Errors of treeik's own
types become one line on stderr and exit code 2; argparse's usage errors and OS errors (a file
that cannot be read or written) do the same. A closed output pipe (``| head``) ends the
command quietly with exit code 0.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# No command renders with MuJoCo's OpenGL (the viewer is viser): without this, importing
# mujoco loads GLFW and its shared library, a tenth of a second of every command's start.
os.environ.setdefault("MUJOCO_GL", "disable")

from treeik.cli import _common
from treeik.errors import TreeikError

#: Subcommand modules in the order ``--help`` lists them, with the commands each registers: a
#: new command is its module (``add_parser``) and one line here. Modules are import names
#: resolved from this package (``.solve`` is ``treeik/cli/solve.py``; ``mypkg.cmd``, without
#: the dot, one's own). A command line naming one command imports that module only: ``treeik
#: solve`` does not pay for the batch engine, Ray's or the bench's imports
#: (tests/test_cli_cold.py checks the table).
COMMANDS: dict[str, tuple[str, ...]] = {
    ".kinematics": ("fk", "screws"),
    ".solve": ("solve",),
    ".solve_batch": ("solve-batch",),
    ".run": ("run", "compare"),
    ".retarget": ("retarget",),
    ".map": ("map",),
    ".report": ("report",),
    ".bench": ("bench",),
    ".drag": ("drag",),
    ".listing": ("list",),
}


def command_modules(argv: Sequence[str] | None) -> list[str]:
    """The subcommand modules a command line needs: the named command's one; all of them for
    ``--help`` or an unknown command (whose error lists the choices); none for ``--version``.

    >>> command_modules(["solve", "seed_tree", "--target", "E1=1,2,3"])
    ['.solve']
    >>> command_modules(["--version"])
    []
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    at = next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))
    asks_help = bool({"-h", "--help"} & set(argv[:at]))  # treeik's own --help lists them all
    word = argv[at] if at < len(argv) else None
    for module, names in COMMANDS.items():
        if word in names and not asks_help:
            return [module]
    if word is None and not asks_help:
        return []
    return list(COMMANDS)


def build_parser(
    argv: Sequence[str] | None = None, *, every: bool = True
) -> argparse.ArgumentParser:
    """The ``treeik`` parser: every subcommand, or (``every=False``) those ``argv`` needs."""
    parser = _common.Parser(
        prog="treeik",
        description=(
            "Multi-end-effector inverse kinematics for branched robots: MuJoCo models, mink's QP "
            "and a POE Newton-Raphson baseline. Units: metres and radians; quaternions wxyz."
        ),
        epilog=(
            "Each command has --help. The file formats are documented in the installed modules: "
            "python -m pydoc treeik.scenario (scenario files), treeik.solvers.task_specs "
            "(--tasks), treeik.retarget.mapping (--map), treeik.solvers.collision (--collision); "
            "the API: python -m pydoc treeik. The guides (README.md and its docs folder) are in "
            "treeik's source repository."
        ),
    )
    from treeik import __version__

    parser.add_argument("--version", action="version", version=f"treeik {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_common.Parser)
    sub.required = True
    for name in list(COMMANDS) if every else command_modules(argv):
        importlib.import_module(name, __name__).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``treeik`` console script."""
    parser = build_parser(argv, every=False)
    args = parser.parse_args(argv)
    try:
        with _common.interrupts_flagged():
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
        _common.fail(args.command, _common.os_error_line(exc))
    except KeyboardInterrupt:
        print("treeik: interrupted", file=sys.stderr)
        return 130
    return 2  # pragma: no cover - fail() exits


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
