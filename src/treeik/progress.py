"""The one progress-bar policy of every long run: a tqdm bar on stderr when stderr is a terminal,
nothing otherwise (pipes, log files, captured output stay clean).

tqdm's ``disable=None`` is that rule (tqdm checks ``isatty()`` on its file); ``enabled=False``
turns the bar off even on a terminal (``--json`` output, a viewer's run).
"""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

__all__ = ["end_at_full", "progress_bar", "thread_lock_only", "tqdm"]


def thread_lock_only() -> None:
    """Give tqdm a thread lock for its default multiprocessing one (a named semaphore), in a
    process whose bars no other process shares (a batch worker, which draws none): a worker
    killed while busy (Ctrl-C) never frees the semaphore, and at exit the resource tracker
    warns of it on stderr ("There appear to be 2 leaked semaphore objects")."""
    import threading

    tqdm.set_lock(threading.RLock())


def progress_bar(
    total: int | None,
    *,
    desc: str | None = None,
    unit: str = "it",
    enabled: bool = True,
    delay: float = 0.0,
    mininterval: float = 0.2,
    leave: bool = False,
    **options: Any,
) -> tqdm:
    """A bar on stderr for ``total`` units, drawn only on a terminal and when ``enabled``.

    Args:
        total: units of work (``None``: unknown, a counter).
        desc: the label before the bar.
        unit: what one unit is ("frame", "sample", ...).
        enabled: ``False`` draws nothing even on a terminal.
        delay: seconds [s] before the bar first shows (short runs show none).
        mininterval: seconds [s] between redraws at most.
        leave: keep the finished bar on screen.
        **options: further tqdm keywords (``bar_format``, ...).
    """
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=None if enabled else True,  # None: off unless stderr is a terminal
        delay=delay,
        mininterval=mininterval,
        leave=leave,
        dynamic_ncols=True,
        **options,
    )


def end_at_full(bar: tqdm) -> None:
    """End at 100 % a bar whose total was an upper bound of the work (a clip's sole passes,
    which may stop early or re-solve windows only): its total becomes the units counted."""
    if not bar.disable and bar.total != bar.n:
        bar.total = bar.n
        bar.refresh()
