"""A BVH file's HIERARCHY section: its lines with their numbers (:class:`Lines`, every error
naming one), and the joints with their offsets and channels (:func:`parse_hierarchy`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from treeik.errors import MotionError

#: Rotation channel → its axis; position channel → its component.
ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


@dataclass
class Joint:
    """A joint (or an End Site) as the HIERARCHY declares it, in file units."""

    name: str
    parent: int
    offset: np.ndarray
    channels: list[str] = field(default_factory=list)
    end_site: bool = False
    line: int = 0  # of its OFFSET


class Lines:
    """The file's non-blank lines with their numbers, consumed front to back."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.items = [(i + 1, t) for i, s in enumerate(text.splitlines()) if (t := s.strip())]
        self.pos = 0
        self.last = 0

    def error(self, reason: str, line: int | None = None) -> MotionError:
        n = self.last if line is None else line
        return MotionError(f"{self.path}:{n}: {reason}" if n else f"{self.path}: {reason}")

    def next(self, what: str) -> tuple[int, str]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        n, s = self.items[self.pos]
        self.pos += 1
        self.last = n
        return n, s


def _floats(lines: Lines, tokens: Sequence[str], what: str) -> np.ndarray:
    try:
        values = np.array([number(t) for t in tokens])
    except ValueError:
        raise lines.error(f"{what} is not a number: {' '.join(tokens)!r}") from None
    if not np.all(np.isfinite(values)):
        raise lines.error(f"{what} is not finite: {' '.join(tokens)!r}")
    return values


def number(token: str) -> float:
    """``float(token)`` without the underscores Python allows (``1_0``), which no BVH writer
    emits: a file with them is damaged, not a number format."""
    if "_" in token:
        raise ValueError(token)
    return float(token)


def parse_hierarchy(lines: Lines) -> list[Joint]:
    joints: list[Joint] = []
    _, s = lines.next("HIERARCHY")
    if s.split()[0].upper() != "HIERARCHY":
        raise lines.error(f"expected HIERARCHY, got {s[:40]!r}")
    stack: list[int] = []  # open blocks: joint index
    pending: Joint | None = None  # named, waiting for its '{'
    while True:
        if lines.pos >= len(lines.items):
            raise lines.error("no MOTION section (the file ends in the HIERARCHY)")
        _, s = lines.next("a joint")
        tok = s.split()
        key = tok[0].upper()
        if key == "MOTION":
            _check_closed(lines, stack, pending, joints)
            return joints
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise lines.error(f"{tok[0]} {'inside' if stack else 'outside'} a joint block")
            if len(tok) < 2:
                raise lines.error(f"{tok[0]} without a name")
            name = " ".join(tok[1:])
            pending = Joint(name, stack[-1] if stack else -1, np.zeros(3))
        elif key == "END":
            if not stack:
                raise lines.error("End Site outside a joint block")
            parent = joints[stack[-1]]
            pending = Joint(f"{parent.name}_end", stack[-1], np.zeros(3), end_site=True)
        elif s.startswith("{"):
            if pending is None:
                raise lines.error("'{' without ROOT, JOINT or End Site before it")
            joints.append(pending)
            stack.append(len(joints) - 1)
            pending = None
        elif s.startswith("}"):
            if not stack:
                raise lines.error("'}' without an open block")
            stack.pop()
        elif key == "OFFSET":
            if not stack or pending is not None:
                raise lines.error("OFFSET outside a joint block")
            joints[stack[-1]].offset = _offset(lines, tok)
            joints[stack[-1]].line = lines.last
        elif key == "CHANNELS":
            if not stack or pending is not None:
                raise lines.error("CHANNELS outside a joint block")
            j = joints[stack[-1]]
            if j.end_site:
                raise lines.error("an End Site has no CHANNELS")
            j.channels = _channels(lines, tok)
        else:
            raise lines.error(f"unexpected {tok[0]!r} in the HIERARCHY")


def _check_closed(
    lines: Lines, stack: list[int], pending: Joint | None, joints: list[Joint]
) -> None:
    """At MOTION: every joint block closed, and at least one joint."""
    if stack or pending:
        raise lines.error("MOTION inside an open joint block (a '}' is missing)")
    if not joints:
        raise lines.error("no ROOT before MOTION")


def _offset(lines: Lines, tok: list[str]) -> np.ndarray:
    """The 3 numbers of an ``OFFSET x y z`` line."""
    if len(tok) != 4:
        raise lines.error(f"OFFSET needs 3 numbers, got {len(tok) - 1}")
    return _floats(lines, tok[1:], "OFFSET")


def _channels(lines: Lines, tok: list[str]) -> list[str]:
    """The channel names of a ``CHANNELS n a b c`` line, checked."""
    try:
        count = int(tok[1])
    except (IndexError, ValueError):
        raise lines.error("CHANNELS needs a count") from None
    names = tok[2:]
    if len(names) != count:
        raise lines.error(f"CHANNELS {count} lists {len(names)} channels")
    for c in names:
        if c not in ROTATION_CHANNELS and c not in POSITION_CHANNELS:
            raise lines.error(
                f"unknown channel {c!r} (expected Xposition, Yposition, Zposition, "
                "Xrotation, Yrotation, Zrotation)"
            )
    if len(set(names)) != len(names):
        raise lines.error(f"CHANNELS repeats a channel: {' '.join(names)}")
    return names
