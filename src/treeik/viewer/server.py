"""The viser server of every viewer: opened on loopback by default behind the Origin guard,
its URL, the warning for a network-facing host, the start banner."""

from __future__ import annotations

import contextlib
import socket
import sys
import threading
from collections.abc import Sequence

import viser

from treeik.errors import ViewerError
from treeik.thread_stdout import drop, pop_route, push_route, routed
from treeik.viewer.guard import OriginPolicy, open_policed_server
from treeik.viewer.server_log import quiet_connection_errors

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def check_port(port: int) -> None:
    """ViewerError unless ``port`` is a TCP port (0: any free one)."""
    if not 0 <= port <= 65535:
        raise ViewerError(f"port must be in 0..65535, got {port}")


def open_server(
    host: str = "127.0.0.1",
    port: int = 8080,
    *,
    allow_origins: Sequence[str] = (),
    any_origin: bool = False,
) -> viser.ViserServer:
    """Start a viser server on exactly ``host:port`` (``port=0``: any free port).

    viser silently moves to the next port when the requested one is busy, and retries an address
    it cannot bind a thousand times; both become a :class:`ViewerError` here instead. Websocket
    handshakes from another web page's origin are refused unless ``allow_origins`` lists it or
    ``any_origin`` is set (:mod:`treeik.viewer.guard`); so are client GUI updates viser would
    choke on.

    Raises:
        ViewerError: the address cannot be bound, the port is in use, or an origin is malformed.
    """
    policy = OriginPolicy(host, tuple(allow_origins), any_origin)
    check_port(port)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ViewerError(f"cannot resolve host {host!r}: {exc.strerror or exc}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # asyncio binds with SO_REUSEADDR too, so this probe fails exactly when viser's bind would.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(addr)
        except OSError as exc:
            if exc.errno == 98:  # EADDRINUSE
                raise ViewerError(
                    f"port {port} on {host} is already in use; pass another --port "
                    "(or --port 0 for any free port)"
                ) from None
            raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    quiet_connection_errors()  # garbage from a client: one line, not a traceback
    server = open_policed_server(host, port, policy)
    if port != 0 and server.get_port() != port:
        # Lost a race with another process between the probe and viser's bind.
        stop_server(server)
        raise ViewerError(f"port {port} on {host} is already in use; pass another --port")
    return server


def stop_server(server: viser.ViserServer) -> None:
    """Stop a viser server without its "Server stopped" line: after Ctrl-C the command's own
    line is the one line printed.

    viser prints it with ``rich.print`` from its event-loop thread as the loop ends; only that
    thread's stdout (and this one's while viser stops) is dropped, through
    :mod:`treeik.thread_stdout`. ``redirect_stdout`` (as before) dropped every other thread's
    line printed meanwhile too.
    """
    routes = _LoopRoute()
    # RuntimeError: the loop is closed, stopped already, nothing left to print.
    with contextlib.suppress(RuntimeError):
        # Runs on the loop thread before viser's own stop callback (the loop's callbacks run
        # in order), so before the line.
        server.get_event_loop().call_soon_threadsafe(routes.enter)
    try:
        with routed(drop):
            server.stop()
    finally:
        routes.leave()


class _LoopRoute:
    """The event-loop thread's stdout dropped from :meth:`enter` (called on that thread) to
    :meth:`leave` (called on the stopping one); an ``enter`` after ``leave`` does nothing."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ident: int | None = None
        self._left = False

    def enter(self) -> None:
        with self._lock:
            if not self._left:
                self._ident = threading.get_ident()
                push_route(self._ident, drop)

    def leave(self) -> None:
        with self._lock:
            self._left = True
            if self._ident is not None:
                pop_route(self._ident)


def server_url(server: viser.ViserServer) -> str:
    host = server.get_host()
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{server.get_port()}"


def network_warning(host: str) -> str | None:
    """The warning to print when ``host`` is not loopback, else ``None``."""
    if host in LOOPBACK_HOSTS:
        return None
    return (
        f"warning: listening on {host}: the viewer (and control of the IK targets) is reachable "
        "from the network by anyone who can reach this address; there is no authentication"
    )


def print_start(url: str, host: str, stream=None, wait: bool = False) -> None:
    """The lines a command prints when its viewer is up; ``wait``: it waits for a browser."""
    out = stream or sys.stdout
    if wait:
        print(
            f"treeik viewer: open {url}  (the run starts when a browser connects; "
            "--no-wait starts at once; Ctrl-C to stop)",
            file=out,
            flush=True,
        )
    else:
        print(f"treeik viewer: open {url}  (Ctrl-C to stop)", file=out, flush=True)
    warning = network_warning(host)
    if warning:
        print(warning, file=sys.stderr, flush=True)
