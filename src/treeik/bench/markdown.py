"""Markdown pieces of the benchmark report: the one table helper and the number formats
(``—`` for a figure not measured)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any


def table(header: Sequence[object], rows: Iterable[Sequence[object]]) -> list[str]:
    """A Markdown table: the header, its rule and a line per row (an empty cell is ``| |``)."""

    def line(cells: Sequence[object]) -> str:
        return "|" + "".join(f" {c} |" if str(c) else " |" for c in cells)

    return [line(header), line(["---"] * len(header)), *(line(r) for r in rows)]


def fmt_us(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e6:,.1f}"


def fmt_ms(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e3:,.3f}"


def fmt_s(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f}"


def fmt_pct(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def fmt_gap(value: float | None, goal: float, lower_is_better: bool) -> str:
    """How far a figure is from its goal, as a factor (``—`` when met or not measured)."""
    if value is None or not math.isfinite(value) or value <= 0:
        return "—"
    factor = value / goal if lower_is_better else goal / value
    return "—" if factor <= 1 else f"{factor:.1f}x off"


def fmt_hit(h: bool | None) -> str:
    return "not measured" if h is None else ("**hit**" if h else "**miss**")


def fmt_result(t: dict[str, Any]) -> str:
    """Hit or miss, and beside a missed timing target how busy the host was."""
    note = t.get("load_note")
    return fmt_hit(t["hit"]) + (f" ({note})" if note else "")
