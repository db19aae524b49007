"""Helpers shared by the subcommands: one-line errors, number parsing, JSON output."""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any, NoReturn

from treeik.errors import ConfigurationError, TreeikError

if TYPE_CHECKING:  # NumPy is imported by the commands that parse numbers, not by --version
    import numpy as np


def fail(command: str | None, message: str) -> NoReturn:
    """Print ``treeik CMD: error: MESSAGE`` on one line and exit with code 2."""
    prefix = f"treeik {command}" if command else "treeik"
    print(f"{prefix}: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(2)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr, exit code 2."""

    _args: Sequence[str] = ()

    def error(self, message: str) -> NoReturn:
        hint = ""
        if message.startswith("the following arguments are required"):
            args = list(self._args)
            options = args[: args.index("--")] if "--" in args else args
            dashed = [a for a in options if _looks_like_a_file(a, self)]
            if dashed:  # argparse took the file for an unknown option
                d = dashed[0]
                hint = f"; {d} was read as an option: write ./{d}, or end the command with -- {d}"
        fail(self.prog.removeprefix("treeik").strip() or None, f"{message}{hint} (see --help)")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        self._args = list(sys.argv[1:] if args is None else args)  # for error()'s hint
        return super().parse_known_args(args, namespace)

    def parse_args(self, args: Sequence[str] | None = None, namespace=None):  # type: ignore[override]
        return super().parse_args(
            join_negative_values(sys.argv[1:] if args is None else args), namespace
        )


def _looks_like_a_file(arg: str, parser: argparse.ArgumentParser) -> bool:
    """``-dash.bvh``: one dash, no option of ``parser``'s, a file's suffix or an existing path."""
    import os

    if not arg.startswith("-") or arg.startswith("--") or _NEGATIVE_VALUE.match(arg):
        return False
    if arg.split("=", 1)[0] in parser._option_string_actions:
        return False
    return os.path.splitext(arg)[1] != "" or os.path.exists(arg)


_NEGATIVE_VALUE = re.compile(r"^-(\.?\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """Let ``--q -0.5,1`` mean ``--q=-0.5,1``: argparse would read ``-0.5,1`` as an option.

    >>> join_negative_values(["fk", "m", "--q", "-0.5,1", "--json"])
    ['fk', 'm', '--q=-0.5,1', '--json']
    >>> join_negative_values(["--q0", "-inf,0"])  # reaches the finiteness check
    ['--q0=-inf,0']
    """
    out: list[str] = []
    i = 0
    argv = list(argv)
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if (
            tok.startswith("--")
            and "=" not in tok
            and nxt is not None
            and _NEGATIVE_VALUE.match(nxt)
        ):
            out.append(f"{tok}={nxt}")
            i += 2
        else:
            out.append(tok)
            i += 1
    return out


def path_arg(text: str) -> str:
    """An argparse ``type`` for a path option: an empty one (``--out ""``, an unset shell
    variable) is a usage error, not the option left out (the default folder, or no file)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    return text


def os_error_line(exc: OSError) -> str:
    """An OS error as one line naming the user's path: not the temporary file written beside
    it, and "is a file" for a folder to create where a file is (``--out FILE/sub``).

    >>> os_error_line(FileNotFoundError(2, "No such file or directory", "/proc/.x.ab12cd34.tmp"))
    'No such file or directory: /proc/x'
    """
    if exc.filename is None:
        return str(exc.strerror or exc)
    from pathlib import Path

    from treeik.atomic import intended_path

    path = intended_path(exc.filename)
    if isinstance(exc, FileExistsError) and Path(path).exists() and not Path(path).is_dir():
        return f"{path} is a file, not a folder"
    return f"{exc.strerror or exc}: {path}"


def parse_floats(text: str, what: str) -> np.ndarray:
    """Parse ``"v1,v2,..."`` into finite floats, naming ``what`` in errors."""
    parts = [p.strip() for p in text.replace(" ", ",").split(",") if p.strip()]
    if not parts:
        raise ConfigurationError(f"{what} is empty; expected comma-separated numbers")
    values = []
    for p in parts:
        try:
            x = float(p)
        except ValueError:
            raise ConfigurationError(
                f"{what}: {p!r} is not a number; expected comma-separated numbers"
            ) from None
        if not math.isfinite(x):
            raise ConfigurationError(f"{what}: {p!r} is not finite")
        values.append(x)
    import numpy as np

    return np.array(values)


def parse_frames(text: str | None) -> list[str] | None:
    """Parse ``"A,B"`` into frame specs; ``None`` means the command's default frames."""
    if text is None:
        return None
    frames = [f.strip() for f in text.split(",") if f.strip()]
    if not frames:
        raise TreeikError("--frames is empty; give comma-separated frame names")
    return frames


def print_json(obj: Any) -> None:
    """One strict JSON object on stdout (non-finite numbers as ``null``, see treeik.jsonio)."""
    from treeik.jsonio import dumps

    print(dumps(obj))


def cell(x: float | None, spec: str = ".6g") -> str:
    """A number as a table cell: ``-`` for ``None`` (not measured). In fixed and general
    formats (coordinates) round-off below 1e-12 shows as 0; an exponent format (``.3e``, errors)
    shows the value itself, so that a tiny error never reads as an exact zero.

    >>> cell(1.9e-13, ".3e"), cell(-3e-17), cell(None)
    ('1.900e-13', '0', '-')
    """
    if x is None:
        return "-"
    x = float(x)
    if abs(x) < 1e-12 and not spec.lower().endswith("e"):
        x = 0.0
    return format(x, spec)


def table(
    header: Sequence[str], rows: Sequence[Sequence[str]], *, left: int = 1, gap: int = 2
) -> list[str]:
    """Lines of a plain-text table: the first ``left`` columns left-aligned, the others
    right-aligned, each as wide as its widest cell, ``gap`` spaces between (long names never
    run together).

    >>> print("\\n".join(table(["frame", "x"], [["left_hip_pitchhinge", "1"], ["E1", "-0.5"]])))
    frame                   x
    left_hip_pitchhinge     1
    E1                   -0.5
    """
    cols = max(len(header), *(len(r) for r in rows)) if rows else len(header)
    grid = [[*header, *[""] * (cols - len(header))]] + [[*r, *[""] * (cols - len(r))] for r in rows]
    widths = [max(len(row[i]) for row in grid) for i in range(cols)]
    sep = " " * gap
    return [
        sep.join(
            c.ljust(w) if i < left else c.rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        ).rstrip()
        for row in grid
    ]


def add_collision_arguments(p: argparse.ArgumentParser) -> None:
    """``--collision`` and its distances (``treeik solve``, ``treeik drag``)."""
    g = p.add_argument_group(
        "collision avoidance (qp solver; python -m pydoc treeik.solvers.collision)"
    )
    g.add_argument(
        "--collision",
        metavar="self|A:B,...",
        help="keep geoms apart: 'self' (every pair that can collide, minus adjacent bodies) or "
        "pairs A:B, each side a geom or body name (a body: its subtree's geoms) or names "
        "joined by +, e.g. right_hand:torso+pelvis",
    )
    g.add_argument(
        "--collision-env",
        metavar="NAMES",
        help="geoms or bodies outside the robot to avoid (floor, obstacles), comma-separated",
    )
    g.add_argument("--collision-exclude", metavar="A:B,...", help="pairs to leave out")
    g.add_argument(
        "--min-distance", type=float, metavar="M", help="distance to keep [m] (default 0.01)"
    )
    g.add_argument(
        "--detection-distance",
        type=float,
        metavar="M",
        help="distance from which a pair is watched [m] (default 0.05)",
    )


def _pairs(text: str, flag: str) -> list[tuple[list[str], list[str]]]:
    out = []
    for item in (x.strip() for x in text.split(",")):
        a, sep, b = item.partition(":")
        sides = [[n for n in side.split("+") if n] for side in (a, b)]
        if not sep or not item or not all(sides):
            raise ConfigurationError(f"{flag}: {item!r} is not a pair A:B (names joined by +)")
        out.append((sides[0], sides[1]))
    return out


def collision_setting(args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``collision`` QP setting from the command line (None without ``--collision``)."""
    given = [
        f
        for f, v in (
            ("--collision-env", args.collision_env),
            ("--collision-exclude", args.collision_exclude),
            ("--min-distance", args.min_distance),
            ("--detection-distance", args.detection_distance),
        )
        if v is not None
    ]
    if args.collision is None:
        if given:
            raise ConfigurationError(f"{given[0]} needs --collision self or --collision A:B")
        return None
    setting: dict[str, Any] = {
        "pairs": "self" if args.collision == "self" else _pairs(args.collision, "--collision")
    }
    if args.collision_env is not None:
        setting["environment"] = [n.strip() for n in args.collision_env.split(",") if n.strip()]
    if args.collision_exclude is not None:
        setting["exclude"] = _pairs(args.collision_exclude, "--collision-exclude")
    if args.min_distance is not None:
        setting["minimum_distance"] = args.min_distance
    if args.detection_distance is not None:
        setting["detection_distance"] = args.detection_distance
    return setting


def add_origin_arguments(p: argparse.ArgumentParser) -> None:
    """``--allow-origin`` / ``--any-origin``: which web pages besides the viewer's own may
    connect to its websocket."""
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="also accept websocket connections from pages of ORIGIN (scheme://host[:port], "
        "e.g. https://proxy.example:8443); repeatable. By default only the viewer's own page "
        "(http://HOST:PORT, and localhost / 127.0.0.1 / [::1] on loopback) may connect",
    )
    p.add_argument(
        "--any-origin",
        action="store_true",
        help="accept websocket connections from any web page (off: a page of another site "
        "open in your browser could drive the robot)",
    )


def check_viewer_options(args: argparse.Namespace, *more: tuple[str, bool]) -> None:
    """ConfigurationError naming the first viewer option given without ``--viz``, which it
    would otherwise ignore in silence: ``--host``, ``--port``, the origins and ``more``
    (flag, given) pairs."""
    if getattr(args, "viz", False):
        return
    given = [
        ("--host", getattr(args, "host", "127.0.0.1") != "127.0.0.1"),
        ("--port", getattr(args, "port", 8080) != 8080),
        ("--allow-origin", bool(getattr(args, "allow_origin", None))),
        ("--any-origin", bool(getattr(args, "any_origin", False))),
        *more,
    ]
    flag = next((f for f, on in given if on), None)
    if flag is not None:
        raise ConfigurationError(f"{flag} sets up the viewer; it needs --viz")


def origin_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The viewer keywords of :func:`add_origin_arguments`' flags."""
    return {"allow_origins": tuple(args.allow_origin), "any_origin": bool(args.any_origin)}


#: Set by Ctrl-C while a command runs (:func:`interrupts_flagged`).
_INTERRUPTED = threading.Event()


def _on_sigint(signum: int, frame: object) -> None:
    _INTERRUPTED.set()
    signal.default_int_handler(signum, frame)  # type: ignore[arg-type]


@contextlib.contextmanager
def interrupts_flagged() -> Iterator[None]:
    """Ctrl-C raises KeyboardInterrupt as usual and also sets a flag that the commands' waits
    check (:func:`check_interrupt`): a library that catches BaseException (trimesh does, in
    about a hundred places, while a viewer builds its meshes) can swallow the exception, and
    ``treeik run --viz`` then waited for a browser for ever after Ctrl-C. A SIGINT that is
    ignored (a background job) or handled by someone else is left alone."""
    _INTERRUPTED.clear()
    ours = threading.current_thread() is threading.main_thread() and (
        signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    if ours:
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        if ours:
            signal.signal(signal.SIGINT, signal.default_int_handler)


def check_interrupt() -> None:
    """KeyboardInterrupt if Ctrl-C came since the command started, even if it was swallowed."""
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt


def _on_sigint_deferred(signum: int, frame: object) -> None:
    if _INTERRUPTED.is_set():  # a second Ctrl-C: the user insists, stop at once
        signal.default_int_handler(signum, frame)  # type: ignore[arg-type]
    _INTERRUPTED.set()


@contextlib.contextmanager
def interrupts_deferred(*, raise_after: bool = True) -> Iterator[None]:
    """Ctrl-C (and SIGTERM) inside the block only set the flag that :func:`check_interrupt`
    and :func:`interrupted` read; a second Ctrl-C raises at once. A KeyboardInterrupt raised
    at any bytecode leaves whatever it lands in half done: a lock of ``threading.Event``
    held (the viewer's stop then hung), a viser server half built, a folder half merged.
    ``raise_after``: KeyboardInterrupt once the block is done if Ctrl-C came in it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # A SIGINT ignored (a background job) or someone else's is left alone.
    ours = signal.getsignal(signal.SIGINT) is _on_sigint
    term = signal.signal(signal.SIGTERM, _on_sigint_deferred)
    if ours:
        signal.signal(signal.SIGINT, _on_sigint_deferred)
    try:
        yield
    finally:
        if ours:
            signal.signal(signal.SIGINT, _on_sigint)
        signal.signal(signal.SIGTERM, term)
    if raise_after:
        check_interrupt()


def interrupted() -> bool:
    """Whether Ctrl-C came since the command started (see :func:`interrupts_deferred`)."""
    return _INTERRUPTED.is_set()
