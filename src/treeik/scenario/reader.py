"""Typed reading of one TOML table: every value checked, every error one line
``FILE: key.path: reason``, unread keys rejected as typos."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from treeik.errors import ScenarioError, closest_first, shown
from treeik.model import wxyz_to_rotation
from treeik.tomlio import MAX_MAGNITUDE


class TableReader:
    """Reads one TOML table, tracking the key path for messages ``FILE: key.path: reason``."""

    def __init__(self, file: str, data: Mapping[str, Any], path: str = ""):
        self.file = file
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, key: str | None, reason: str) -> ScenarioError:
        where = key if key else (self.path or "(top level)")
        return ScenarioError(" ".join(f"{self.file}: {where}: {reason}".split()))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ..., *, required: bool = False) -> Any:
        self.used.add(name)
        if name in self.data:
            return self.data[name]
        if required or default is ...:
            raise self.error(self.key(name), "missing required key")
        return default

    def number(
        self,
        name: str,
        default: Any = ...,
        *,
        positive: bool = False,
        nonneg: bool = False,
        nonzero: bool = False,
        unit: str = "",
        maximum: float | None = None,
    ) -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise self.error(
                self.key(name), f"expected a number{unit}, got {type_name(x)} {shown(x)}"
            )
        x = float(x)
        if not math.isfinite(x):
            raise self.error(self.key(name), f"must be finite, got {x}")
        if maximum is None and unit == " [m]":
            maximum = MAX_MAGNITUDE
        if maximum is not None and abs(x) > maximum:
            raise self.error(self.key(name), f"must be at most {maximum:g}{unit}, got {x:g}")
        if positive and x <= 0:
            raise self.error(self.key(name), f"must be > 0{unit}, got {x:g}")
        if nonneg and x < 0:
            raise self.error(self.key(name), f"must be >= 0{unit}, got {x:g}")
        if nonzero and x == 0:
            raise self.error(self.key(name), f"must be non-zero{unit}")
        return x

    def integer(
        self, name: str, default: Any = ..., *, minimum: int = 1, maximum: int | None = None
    ) -> int:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if isinstance(x, bool) or not isinstance(x, int):
            raise self.error(self.key(name), f"expected an integer, got {type_name(x)} {shown(x)}")
        if x < minimum:
            raise self.error(self.key(name), f"must be >= {minimum}, got {x}")
        if maximum is not None and x > maximum:
            raise self.error(self.key(name), f"{x:,} is over the limit of {maximum:,}")
        return x

    def boolean(self, name: str, default: bool) -> bool:
        x = self.raw(name, default)
        if not isinstance(x, bool):
            raise self.error(
                self.key(name), f"expected true or false, got {type_name(x)} {shown(x)}"
            )
        return x

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] = ()) -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        if not isinstance(x, str):
            raise self.error(self.key(name), f"expected a string, got {type_name(x)} {shown(x)}")
        if choices and x not in choices:
            raise self.error(
                self.key(name), f"unknown value {shown(x)}; valid: {closest_first(x, choices)}"
            )
        return x

    def vector(self, name: str, n: int, default: Any = ..., *, unit: str = "") -> Any:
        x = self.raw(name, default)
        if x is default and default is not ...:
            return x
        return read_vector(self, self.key(name), x, n, unit)

    def table(self, name: str, default: Any = ...) -> TableReader | None:
        x = self.raw(name, default)
        if x is None and default is None:  # optional table, absent
            return None
        if not isinstance(x, Mapping):
            raise self.error(self.key(name), f"expected a table, got {type_name(x)} {shown(x)}")
        return TableReader(self.file, x, self.key(name))

    def finish(self) -> None:
        """Reject keys nobody read (typos), naming the valid ones."""
        unknown = [k for k in self.data if k not in self.used]
        if unknown:
            k = unknown[0]
            raise self.error(
                self.key(k),
                f"unknown key; valid keys here: {closest_first(k, sorted(self.used)) or '(none)'}",
            )


def type_name(x: object) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(x), type(x).__name__)


def read_vector(r: TableReader, key: str, x: Any, n: int, unit: str = "") -> np.ndarray:
    if not isinstance(x, list) or len(x) != n:
        raise r.error(key, f"expected an array of {n} numbers{unit}, got {type_name(x)} {shown(x)}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in x):
        raise r.error(key, f"expected an array of {n} numbers{unit}, got {shown(x)}")
    a = np.array(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise r.error(key, f"values must be finite, got {shown(x)}")
    if np.max(np.abs(a), initial=0.0) > MAX_MAGNITUDE:
        raise r.error(
            key, f"values must be at most {MAX_MAGNITUDE:g}{unit} in size, got {shown(x)}"
        )
    return a


def read_quaternion(r: TableReader, key: str, x: Any) -> np.ndarray:
    q = read_vector(r, key, x, 4, " (w, x, y, z)")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise r.error(key, "quaternion has zero norm")
    return wxyz_to_rotation(q / norm)
