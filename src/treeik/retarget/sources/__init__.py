"""The motion formats a clip is read from, one module of this package per format.

Each module ``treeik/retarget/sources/NAME.py`` (``_NAME.py``: not a format) defines
``SOURCE = Source(name="NAME", ...)``: the suffixes it reads (by default ``.NAME``), its reader,
the clip's length from the file's header (the batch orders clips longest first before reading
any), and, when it has them, a writer and a streaming reader (``treeik retarget --chunk-s``).
:func:`treeik.retarget.load_motion` and :func:`~treeik.retarget.save_motion`, the batch's
folder search and clip ordering, and ``treeik retarget --help`` all read this registry, so
adding a format is adding one file. A format of one's own outside the package is one
:func:`register_source` call (in this process: a batch's worker processes do not see it).

* ``bvh``: BVH motion capture (:mod:`treeik.retarget.bvh`); options ``scale``, ``unit``, ``up``;
  written by :func:`~treeik.retarget.bvh.write_bvh`; streamed.
* ``npz``: keypoint files (:mod:`treeik.retarget.keypoints`), in metres, Z up, wxyz.

This module imports nothing heavy; the formats are imported on first use.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from treeik.errors import MotionError

if TYPE_CHECKING:
    from treeik.retarget.motion import Motion

__all__ = ["Source", "for_path", "get", "names", "open_stream", "register_source", "suffixes"]


@dataclass(frozen=True)
class Source:
    """One motion file format that treeik reads.

    Attributes:
        name: The format's name (a package module's own name).
        doc: One line saying what the format is.
        read: ``read(path, **options) -> Motion``; raises MotionError (one line) on bad input.
        seconds: ``seconds(path) -> float``: the clip's length [s] from its header, without
            reading its frames (the batch orders clips by it; whatever it raises counts 0 s).
        suffixes: The file suffixes it reads, lower case with the dot; default ``(".NAME",)``.
        options: The keywords of :func:`~treeik.retarget.load_motion` ``read`` takes (any
            other is refused in one line).
        write: ``write(motion, path, **options) -> Path``, atomic; None: not written.
        stream: ``stream(path, unit=None)``: a reader of the clip's frames in blocks, as
            :func:`~treeik.retarget.bvh.open_bvh_stream` (``treeik retarget --chunk-s``);
            None: read whole only.
    """

    name: str
    doc: str
    read: Callable[..., Motion]
    seconds: Callable[[Path], float]
    suffixes: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    write: Callable[..., Path] | None = None
    stream: Callable[..., Any] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise MotionError(f"motion source name must be an identifier, got {self.name!r}")
        sfx = tuple(s.lower() for s in self.suffixes) or (f".{self.name}",)
        bad = next((s for s in sfx if not (s.startswith(".") and len(s) > 1)), None)
        if bad is not None:
            raise MotionError(f"motion source {self.name!r}: suffix {bad!r} must be like '.ext'")
        object.__setattr__(self, "suffixes", sfx)


#: Formats added with :func:`register_source`, by name.
_REGISTERED: dict[str, Source] = {}


@functools.cache
def _package() -> dict[str, Source]:  # the package's modules, imported once per process
    found = {}
    for m in pkgutil.iter_modules(__path__):
        if m.name[0] == "_":
            continue
        src = getattr(importlib.import_module(f"{__name__}.{m.name}"), "SOURCE", None)
        if not isinstance(src, Source) or src.name != m.name:  # a module's own mistake
            raise MotionError(f"{__name__}.{m.name}: SOURCE must be a Source named {m.name!r}")
        found[m.name] = src
    return found


def _all() -> dict[str, Source]:
    return {**_package(), **_REGISTERED}


def names() -> list[str]:
    """Every format's name: the package's, sorted, then those registered."""
    return list(_all())


def get(name: str) -> Source:
    """The format called ``name``; MotionError (one line listing the formats) if none is."""
    sources = _all()
    if name not in sources:
        raise MotionError(f"unknown motion format {name!r}; formats: {', '.join(sources)}")
    return sources[name]


def suffixes() -> tuple[str, ...]:
    """Every suffix a format reads (``.bvh``, ``.npz``, ...), in the order of :func:`names`."""
    return tuple(s for src in _all().values() for s in src.suffixes)


def for_path(path: str | Path) -> Source:
    """The format that reads ``path``, by its suffix (case-insensitive); MotionError naming
    the file and the suffixes treeik reads if none does."""
    suffix = Path(path).suffix.lower()
    for src in _all().values():
        if suffix in src.suffixes:
            return src
    raise MotionError(
        f"{path}: unknown motion file type {suffix!r} (expected {' or '.join(suffixes())})"
    )


def open_stream(path: str | Path, unit: str | None = None) -> Any:
    """The block reader of the format that reads ``path`` (its ``stream``); MotionError when
    that format is read whole only."""
    source = for_path(path)
    if source.stream is None:
        can = [n for n, s in _all().items() if s.stream is not None]
        raise MotionError(
            f"{path}: {source.name} files are read whole, not streamed (streamed: "
            f"{', '.join(can) or 'none'})"
        )
    return source.stream(Path(path), unit=unit)


def register_source(source: Source) -> Source:
    """Add a format of one's own (in this process); MotionError if ``source`` is not a
    :class:`Source`, or its name or a suffix is already taken. Returns ``source``."""
    if not isinstance(source, Source):
        raise MotionError(f"register_source: expected a Source, got {type(source).__name__}")
    taken = _all()
    if source.name in taken:
        raise MotionError(f"register_source: a motion format {source.name!r} exists already")
    for other in taken.values():
        clash = set(source.suffixes) & set(other.suffixes)
        if clash:
            raise MotionError(
                f"register_source: {source.name!r}: suffix {sorted(clash)[0]!r} is read by "
                f"{other.name!r} already"
            )
    _REGISTERED[source.name] = source
    return source
