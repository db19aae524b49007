"""Measuring helpers: the progress bar, interleaved timing, paired ratios, summaries, cProfile.

Every comparison runs its contestants interleaved (A B C, B C A, ... round by round), so
machine-load drifts hit all of them alike; ratios are taken pair by pair and then summarised by
their median. Times are wall clock (``time.perf_counter``) in seconds.
"""

from __future__ import annotations

import cProfile
import io
import math
import pstats
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from treeik.progress import progress_bar as _bar
from treeik.progress import tqdm


def progress_bar(total: int, enabled: bool = True) -> tqdm:
    """One progress bar on stderr, in work units (see ``config.W_*``).

    Off with ``enabled=False`` and whenever stderr is not a terminal (``disable=None``), so
    logs, pipes and captured output stay clean. tqdm redraws at most 10 times a second: drawing
    costs no measurable time.
    """
    return _bar(
        max(1, total),
        unit="u",
        enabled=enabled,
        mininterval=0.1,
        leave=True,
        bar_format="{l_bar}{bar}| {elapsed}<{remaining} {postfix}",
    )


def advance(bar: tqdm | None, label: str, n: int = 1) -> None:
    """Move ``bar`` on by ``n`` units and show ``label`` (what runs now) beside it."""
    if bar is None:
        return
    bar.set_postfix_str(label, refresh=False)
    bar.update(n)


def summary(samples: Sequence[float]) -> dict[str, float]:
    """Median, 95th percentile, mean, min and count of samples (NaN-free; empty → NaN)."""
    x = np.asarray([s for s in samples if math.isfinite(s)], dtype=float)
    if x.size == 0:
        return {"median": math.nan, "p95": math.nan, "mean": math.nan, "min": math.nan, "n": 0}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "mean": float(np.mean(x)),
        "min": float(np.min(x)),
        "n": int(x.size),
    }


def interleaved_times(
    fns: dict[str, Callable[[], object]],
    rounds: int,
    inner: int,
    progress: tqdm | None = None,
    label: str = "",
    weight: int = 1,
) -> dict[str, np.ndarray]:
    """Per-call wall time [s] of each function, one sample per round.

    In each round every function runs ``inner`` times back to back and its sample is the mean;
    the order rotates from round to round (A B C, B C A, C A B, ...), so drifts in machine load
    and cache state hit every contestant alike. One warm-up call each runs first.
    """
    names = list(fns)
    for name in names:
        fns[name]()
    out = {name: np.empty(rounds) for name in names}
    for r in range(rounds):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            fn = fns[name]
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            out[name][r] = (time.perf_counter() - t0) / inner
        advance(progress, label, weight)
    return out


def paired_ratio(a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Summary of a[i] / b[i] over pairs measured together (same round or same problem)."""
    ra = np.asarray(a, dtype=float)
    rb = np.asarray(b, dtype=float)
    ok = np.isfinite(ra) & np.isfinite(rb) & (rb > 0)
    return summary((ra[ok] / rb[ok]).tolist())


def profile_top(fn: Callable[[], object], calls: int, top: int = 8) -> dict[str, Any]:
    """cProfile ``calls`` runs of ``fn``; the ``top`` functions by own time (tottime).

    Returns the total profiled time [s] per call and, per entry, the function
    (``module:line(name)``), calls per run, own and cumulative time per run [s] and the share
    of own time in the total.
    """
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        fn()
    prof.disable()
    stats = pstats.Stats(prof, stream=io.StringIO())
    raw = stats.stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in raw.values())
    rows = []
    for (path, line, name), (_cc, nc, tt, ct, _callers) in sorted(
        raw.items(), key=lambda kv: kv[1][2], reverse=True
    )[:top]:
        rows.append(
            {
                "function": f"{_short_path(path)}:{line}({name})",
                "calls_per_run": nc / calls,
                "tottime_s": tt / calls,
                "cumtime_s": ct / calls,
                "share": tt / total if total > 0 else math.nan,
            }
        )
    by_file: dict[str, float] = {}
    for (path, _line, _name), (_cc, _nc, tt, _ct, _callers) in raw.items():
        key = _short_path(path)
        by_file[key] = by_file.get(key, 0.0) + tt
    files = sorted(by_file.items(), key=lambda kv: kv[1], reverse=True)[:6]
    return {
        "per_call_s": total / calls,
        "top": rows,
        "by_file": [{"file": f, "share": tt / total if total > 0 else math.nan} for f, tt in files],
    }


def _short_path(path: str) -> str:
    """``.../site-packages/mink/tasks/task.py`` → ``mink/tasks/task.py``."""
    if path == "~":
        return "(built-ins)"
    p = path.replace("\\", "/")
    for marker in ("site-packages/", "/src/"):
        if marker in p:
            return p.split(marker, 1)[1]
    return p if len(p) < 60 else "…" + p[-57:]
