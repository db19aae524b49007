"""The one reader of treeik's TOML inputs (maps, task files, scenarios) and the one check of
numbers read from them or given as settings.

:func:`read_toml` turns every way a file can fail into one line naming it: unreadable, not a
regular file, too large, not UTF-8, not TOML, nested too deeply (``tomllib`` recurses once per
level and raises ``RecursionError`` a few hundred levels down) or an integer too long for
Python. :func:`check_number` is the finite-number check of every setting (NaN, ±inf, booleans,
strings and out-of-range values refused, naming the setting).
"""

from __future__ import annotations

import math
import numbers
import os
import stat
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from treeik.errors import TreeikError, shown

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "MAX_COST",
    "MAX_DEPTH",
    "MAX_MAGNITUDE",
    "MAX_TOML_BYTES",
    "check_number",
    "parse_toml",
    "read_toml",
]

#: Largest TOML input [bytes]: the bundled maps and scenarios are a few kB.
MAX_TOML_BYTES = 16 * 1024 * 1024
#: Deepest nesting of tables and arrays accepted: treeik's files nest 4 levels; past this
#: Python's recursion (tomllib's parser, ``repr`` in messages) is not safe.
MAX_DEPTH = 32
#: Largest magnitude of a length [m] or of any entry of an array in an input file: far beyond
#: any robot's reach, far below what overflows when trajectories square or difference it.
MAX_MAGNITUDE = 1e6
#: Largest cost (or damping) a task may have: the QP squares costs, and 1e308 overflowed
#: every tick to a failed QP; six orders above the usual 1 leave ample room for emphasis.
MAX_COST = 1e6


def parse_toml(text: str, where: str, error: type[TreeikError]) -> dict[str, Any]:
    """``text`` parsed as TOML; ``error`` (one line starting with ``where``) on any fault."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{where}: invalid TOML: nested deeper than {MAX_DEPTH} levels") from None
    except ValueError as exc:  # an integer of more than 4,300 digits (int's own limit)
        raise error(f"{where}: invalid TOML: {' '.join(str(exc).split())[:120]}") from None
    depth = _depth(data)
    if depth > MAX_DEPTH:
        raise error(f"{where}: invalid TOML: nested deeper than {MAX_DEPTH} levels")
    return data


def read_toml(
    path: str | os.PathLike[str], error: type[TreeikError], what: str = ""
) -> dict[str, Any]:
    """The TOML file at ``path``, parsed; ``error`` naming the file on any fault (``what``
    names the kind of file in "cannot read" messages: ``"map"``).

    At most :data:`MAX_TOML_BYTES` are read, so a device (``/dev/zero``) or a huge file fails
    in one line instead of filling the memory.
    """
    p = Path(path)
    cannot = f"{p}: cannot read{' ' + what if what else ''}:"
    try:
        with open(p, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise error(f"{cannot} not a regular file")
            raw = f.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise error(f"{cannot} {exc.strerror or exc}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise error(f"{cannot} larger than {MAX_TOML_BYTES // 2**20} MiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{cannot} not UTF-8 text (byte {exc.start})") from None
    return parse_toml(text, str(p), error)


def _depth(data: Any) -> int:
    """Nesting depth of parsed TOML (tables and arrays), counted without recursion."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        x, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            break
        children = x.values() if isinstance(x, Mapping) else x
        stack.extend((c, d + 1) for c in children if isinstance(c, Mapping | list))
    return deepest


def check_number(
    value: object,
    name: str,
    error: type[TreeikError],
    *,
    low: float = -math.inf,
    high: float = math.inf,
    strict: bool = False,
    unit: str = "",
) -> float:
    """``value`` as a float if it is a finite real number in ``[low, high]`` (``(low, high]``
    with ``strict``); otherwise ``error`` naming ``name``, the bound and the value.

    >>> check_number(2, "gain", TreeikError, low=0, high=5)
    2.0
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)  # NumPy's too
    x = float(value) if ok else math.nan  # type: ignore[arg-type]
    if ok and math.isfinite(x) and (x > low if strict else x >= low) and x <= high:
        return x
    rng = [f"{'>' if strict else '>='} {low:g}" if low > -math.inf else "",
           f"<= {high:g}" if high < math.inf else ""]  # fmt: skip
    want = " and ".join(r for r in rng if r)  # a range excludes NaN and inf already
    kind = f"a number {want}{unit}" if want else f"a finite number{unit}"
    raise error(f"{name} must be {kind}, got {shown(value)}")
