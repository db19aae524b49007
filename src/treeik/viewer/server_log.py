"""One line, rate-limited, for each websocket connection that viser drops on garbage input.

A client that sends bytes viser cannot decode (malformed msgpack, nesting deep enough for a
RecursionError, an unknown message type) ends its own connection inside viser's handler, and the
``websockets`` library logs ``connection handler failed`` with a full traceback, once per
connection: anyone who can reach the port can fill the terminal. The server keeps serving either
way. :func:`quiet_connection_errors` turns each such record into one line naming the exception
and the peer, and shows at most ``max_lines`` of them per ``period`` seconds; the next line shown
says how many were left out.
"""

from __future__ import annotations

import logging
import threading
import time
import warnings

LOGGER = "websockets.server"  # the logger websockets' asyncio server writes to
HANDLER_FAILED = "connection handler failed"
MAX_LINES = 5  # lines shown per period
PERIOD = 10.0  # [s]
_MAX_TEXT = 160  # characters of the exception's text kept


class RateLimit:
    """At most ``max_lines`` admitted per sliding ``period`` seconds; counts the rest.

    Args:
        max_lines: admissions per ``period``.
        period: length of the window [s].
    """

    def __init__(self, max_lines: int = MAX_LINES, period: float = PERIOD):
        self.max_lines, self.period = max_lines, period
        self.suppressed = 0  # refused since the last admission
        self._shown: list[float] = []  # times admitted in the current window
        self._lock = threading.Lock()

    def admit(self) -> int | None:
        """None: over the rate (counted); else how many were refused since the last one."""
        with self._lock:
            now = time.monotonic()
            self._shown = [t for t in self._shown if now - t < self.period]
            if len(self._shown) >= self.max_lines:
                self.suppressed += 1
                return None
            self._shown.append(now)
            left_out, self.suppressed = self.suppressed, 0
            return left_out


class ConnectionErrorFilter(logging.Filter):
    """Rewrites ``connection handler failed`` records to one line; drops those over the rate.

    Args:
        max_lines: records let through per ``period``.
        period: length of the rate window [s].
    """

    def __init__(self, max_lines: int = MAX_LINES, period: float = PERIOD):
        super().__init__()
        self.limit = RateLimit(max_lines, period)
        self.seen = 0  # every such record
        self._lock = threading.Lock()

    @property
    def suppressed(self) -> int:
        """Records dropped since the last line shown."""
        return self.limit.suppressed

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() != HANDLER_FAILED:
            return True
        with self._lock:
            self.seen += 1
        left_out = self.limit.admit()
        if left_out is None:
            return False
        record.msg = _one_line(record, left_out)
        record.args = None
        record.exc_info = record.exc_text = record.stack_info = None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def _one_line(record: logging.LogRecord, left_out: int) -> str:
    exc = record.exc_info[1] if record.exc_info else None
    what = "unknown error" if exc is None else f"{type(exc).__name__}: {exc}"
    what = " ".join(what.split())  # exception texts may hold newlines
    if len(what) > _MAX_TEXT:
        what = what[: _MAX_TEXT - 3] + "..."
    peer = getattr(getattr(record, "websocket", None), "remote_address", None)
    source = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) and len(peer) >= 2 else ""
    more = f" ({left_out} more since the last such line not shown)" if left_out else ""
    return f"treeik viewer: dropped a websocket connection{source} that sent garbage: {what}{more}"


class MessageErrorFilter(logging.Filter):
    """Rewrites asyncio's "Task exception was never retrieved" records of viser's incoming
    message handler (a client message that made it raise) to one rate-limited line.

    :mod:`treeik.viewer.guard` refuses the bad GUI updates it knows of before viser sees them;
    this catches whatever else a client's message makes viser's handler raise.
    """

    def __init__(self, max_lines: int = MAX_LINES, period: float = PERIOD):
        super().__init__()
        self.limit = RateLimit(max_lines, period)

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if not (text.startswith(TASK_FAILED) and VISER_HANDLER in text):
            return True
        left_out = self.limit.admit()
        if left_out is None:
            return False
        exc = record.exc_info[1] if record.exc_info else None
        what = "unknown error" if exc is None else f"{type(exc).__name__}: {exc}"
        what = " ".join(what.split())[:_MAX_TEXT]
        more = f" ({left_out} more not shown)" if left_out else ""
        record.msg = f"treeik viewer: ignored a client message viser could not handle: {what}{more}"
        record.args = None
        record.exc_info = record.exc_text = record.stack_info = None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


TASK_FAILED = "Task exception was never retrieved"
VISER_HANDLER = "_handle_incoming_message"
_installed: ConnectionErrorFilter | None = None
_install_lock = threading.Lock()


def quiet_connection_errors() -> ConnectionErrorFilter:
    """Install the filter on websockets' server logger once per process; returns it.

    Also rewrites asyncio's record of a client message viser's handler raised on
    (:class:`MessageErrorFilter`), and silences viser's per-field "does not match annotation"
    warnings for client messages: the message is then rejected where it is used (a gizmo
    update counts as ignored and the status says so), so the warning adds only noise on stderr.
    """
    global _installed
    with _install_lock:
        if _installed is None:
            _installed = ConnectionErrorFilter()
            logging.getLogger(LOGGER).addFilter(_installed)
            logging.getLogger("asyncio").addFilter(MessageErrorFilter())
        warnings.filterwarnings(
            "ignore", message=r"\[viser\] .* does not match annotation", category=UserWarning
        )
        return _installed
