"""One thread's ``sys.stdout`` sent elsewhere, every other thread's left alone.

``contextlib.redirect_stdout`` and ``os.dup2`` change stdout for the whole process: another
thread's line printed meanwhile (a viewer's log, a progress bar, ``--json``'s object) goes
astray. Here ``sys.stdout`` becomes a router while any thread is routed: a routed thread's
text goes to its sink, every other thread's to the stdout the router stands for. Used for
osqp's notices (:mod:`treeik.solvers.qp_backends`) and viser's "Server stopped" line
(:mod:`treeik.viewer.server`).
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

#: Where a routed thread's text goes: called with each piece written.
Sink = Callable[[str], object]

_LOCK = threading.Lock()
#: Each routed thread's sinks, innermost last; while any is, ``sys.stdout`` is a _Router.
_routes: dict[int, list[Sink]] = {}


class _Router:
    """``sys.stdout`` while a thread is routed: that thread's text to its sink, every other
    thread's to the stdout it stands for."""

    def __init__(self, stdout: Any):
        self.stdout = stdout

    def write(self, text: str) -> int:
        sinks = _routes.get(threading.get_ident())
        if not sinks:
            return self.stdout.write(text)
        sinks[-1](text)
        return len(text)

    def __getattr__(self, name: str) -> Any:  # flush, fileno, encoding...: the real stdout's
        return getattr(self.stdout, name)


def drop(text: str) -> None:
    """A sink that keeps nothing."""


def push_route(ident: int, sink: Sink) -> None:
    """From now on, thread ``ident``'s ``sys.stdout`` text goes to ``sink`` (until
    :func:`pop_route`); routes nest, the last pushed wins."""
    with _LOCK:
        if not _routes:
            sys.stdout = _Router(sys.stdout)
        _routes.setdefault(ident, []).append(sink)


def pop_route(ident: int) -> None:
    """Undo thread ``ident``'s last :func:`push_route`; the last one out puts stdout back."""
    with _LOCK:
        sinks = _routes[ident]
        sinks.pop()
        if not sinks:
            del _routes[ident]
        router = sys.stdout
        if not _routes and isinstance(router, _Router):
            sys.stdout = router.stdout


@contextlib.contextmanager
def routed(sink: Sink) -> Iterator[None]:
    """This thread's ``sys.stdout`` text goes to ``sink`` within the block."""
    me = threading.get_ident()
    push_route(me, sink)
    try:
        yield
    finally:
        pop_route(me)
