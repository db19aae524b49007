"""What a viewer accepts from the network: websocket origins and GUI updates.

**Origins.** A browser lets any web page open a websocket to ``ws://127.0.0.1:8080``; without a
check, a page on another site could drive the robot and make the server open paths through the
scenario field. viser accepts every handshake, so :func:`open_policed_server` hooks the
``process_request`` of the ``websockets`` server viser starts and refuses (HTTP 403) a handshake
whose ``Origin`` header is not the viewer's own page: scheme ``http``, the port the client
connected to, and a host naming this server (the ``--host`` given, the address the client
reached, and ``localhost`` / ``127.0.0.1`` / ``[::1]`` when that address is loopback). Host
names are compared with this fixed set, never with the request's ``Host`` header, which a DNS
rebinding page controls. A handshake without ``Origin`` is accepted: browsers always send it on
websocket requests, so its absence means a program on a machine that can reach the port, which
no origin check could stop. ``allow_origins`` adds origins; ``any_origin`` turns the check off.

**GUI updates.** viser casts a client's ``GuiUpdateMessage`` with ``type(current)(value)`` and
sets any attribute the message names: a string for a slider is a ``ValueError`` traceback on the
server, an unknown name an ``AssertionError`` one, and a name like ``update_cb`` overwrites the
element's internals. :func:`guard_gui_updates` checks each update first and drops the whole
message when any part of it is not what the browser sends: ``value`` only, of the element's kind
(a finite number for a number, a bool for a checkbox or button, one of the options for a
dropdown). Every refusal is one rate-limited line on stderr.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import sys
import threading
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import viser

from treeik import thread_stdout
from treeik.errors import ViewerError
from treeik.viewer.server_log import RateLimit

LOGGER = "treeik.viewer"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
_WILDCARD_HOSTS = ("", "0.0.0.0", "::")
_DEFAULT_PORTS = {"http": 80, "https": 443}


# ---------------------------------------------------------------------------- origins
def parse_origin(text: str) -> tuple[str, str, int]:
    """``scheme://host[:port]`` → (scheme, host, port), lower case, default ports filled in.

    >>> parse_origin("http://LocalHost:8080")
    ('http', 'localhost', 8080)
    >>> parse_origin("https://[::1]")
    ('https', '::1', 443)

    Raises:
        ViewerError: not an http(s) origin (a path, a user name or no host is not an origin).
    """
    try:
        u = urlsplit(text.strip())
        port = u.port
    except ValueError:
        u, port = None, None
    if (
        u is None
        or u.scheme.lower() not in _DEFAULT_PORTS
        or not u.hostname
        or u.path not in ("", "/")
        or u.query
        or u.fragment
        or u.username is not None
    ):
        raise ViewerError(
            f"origin {text!r}: expected scheme://host[:port], e.g. http://localhost:8080"
        )
    scheme = u.scheme.lower()
    return scheme, u.hostname.lower(), port if port is not None else _DEFAULT_PORTS[scheme]


def _ip(host: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        ip = ipaddress.ip_address(host.split("%")[0])  # drop an IPv6 zone
    except ValueError:
        return None
    mapped = getattr(ip, "ipv4_mapped", None)  # ::ffff:127.0.0.1 on a dual-stack socket
    return mapped if mapped is not None else ip


def _same_host(a: str, b: str) -> bool:
    ia, ib = _ip(a), _ip(b)
    return ia == ib if ia is not None and ib is not None else a.lower() == b.lower()


@dataclass
class OriginPolicy:
    """Which websocket origins a viewer accepts (see the module docstring).

    Args:
        host: the address the server listens on (as given to it).
        allow_origins: further origins accepted, ``scheme://host[:port]``.
        any_origin: accept every origin (the check off).
    """

    host: str
    allow_origins: tuple[str, ...] = ()
    any_origin: bool = False
    refused: int = 0  # handshakes refused so far
    _extra: set[tuple[str, str, int]] = field(default_factory=set, repr=False)
    _limit: RateLimit = field(default_factory=RateLimit, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self.allow_origins = tuple(self.allow_origins)
        self._extra = {parse_origin(o) for o in self.allow_origins}

    def own_hosts(self, local_host: str) -> list[str]:
        """The host names of this viewer's page for a client that reached ``local_host``."""
        hosts = [local_host]
        if self.host not in _WILDCARD_HOSTS:
            hosts.append(self.host)
        ip = _ip(local_host)
        if ip is not None and ip.is_loopback:
            hosts += LOOPBACK_NAMES
        return hosts

    def refusal(self, origins: list[str], local: Any) -> str | None:
        """Why a handshake with these ``Origin`` values is refused (None: accepted).

        ``local`` is the connection's local address, ``(host, port, ...)``.
        """
        if self.any_origin or not origins:
            return None  # no Origin: not a browser page (see the module docstring)
        if len(origins) > 1:
            return "more than one Origin header"
        try:
            origin = parse_origin(origins[0])
        except ViewerError:
            return "not an http(s) origin"
        if origin in self._extra:
            return None
        scheme, host, port = origin
        local_host, local_port = str(local[0]), int(local[1])
        own = self.own_hosts(local_host)
        if scheme == "http" and port == local_port and any(_same_host(host, h) for h in own):
            return None
        return "not this viewer's page"

    def refuse(self, origin: str, peer: Any, reason: str) -> None:
        """Count a refusal and log it: one line, at most ``MAX_LINES`` per period."""
        with self._lock:
            self.refused += 1
        left_out = self._limit.admit()
        if left_out is None:
            return
        src = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) and len(peer) >= 2 else ""
        more = f" ({left_out} more not shown)" if left_out else ""
        logging.getLogger(LOGGER).warning(
            "treeik viewer: refused a websocket connection%s with Origin %s (%s; --allow-origin "
            "ORIGIN or --any-origin accepts it)%s",
            src,
            _short(origin),
            reason,
            more,
        )


def _short(value: Any, n: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 4] + "...'"


def _checked_request(policy: OriginPolicy, inner: Callable[..., Any] | None) -> Callable[..., Any]:
    """``process_request`` that refuses foreign websocket handshakes, then runs ``inner``."""

    def process_request(connection: Any, request: Any) -> Any:
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origins = request.headers.get_all("Origin")
            reason = policy.refusal(origins, connection.local_address)
            if reason is not None:
                policy.refuse(", ".join(origins), connection.remote_address, reason)
                return connection.respond(403, f"treeik viewer: Origin refused: {reason}\n")
        return inner(connection, request) if inner is not None else None

    return process_request


# The policy the next ``websockets`` server started in this process takes: viser starts its
# server in its own thread while ViserServer() waits for it, so open_policed_server() sets this
# under _pending_lock around that call. A server started outside it gets no check.
_pending: OriginPolicy | None = None
_pending_lock = threading.Lock()


def _install_serve_hook() -> None:
    """Make ``websockets.asyncio.server.serve`` (what viser calls) take the pending policy."""
    from viser.infra import _infra

    # The websockets module viser itself calls (a dependency of viser's, not declared by treeik).
    ws_server = _infra.websockets.asyncio.server
    if getattr(ws_server.serve, "_treeik_policed", False):
        return
    base = ws_server.serve

    class PolicedServe(base):  # type: ignore[misc, valid-type]
        _treeik_policed = True

        def __init__(self, *args: Any, process_request: Any = None, **kwargs: Any) -> None:
            policy = _pending
            if policy is not None:
                process_request = _checked_request(policy, process_request)
            super().__init__(*args, process_request=process_request, **kwargs)

    PolicedServe.__doc__ = base.__doc__
    ws_server.serve = PolicedServe  # type: ignore[misc]


def open_policed_server(host: str, port: int, policy: OriginPolicy) -> viser.ViserServer:
    """``viser.ViserServer(host, port)`` whose websocket handshakes ``policy`` checks, and
    whose GUI updates :func:`guard_gui_updates` checks."""
    global _pending
    _install_serve_hook()
    with _pending_lock:
        _pending = policy
        try:
            # viser prints its address banner on stdout even with verbose=False; stdout is for
            # results (--json), so this thread's banner goes to stderr (other threads' stdout
            # is left alone: a process-wide redirect would send their lines astray too).
            with thread_stdout.routed(lambda text: sys.stderr.write(text)):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            _pending = None
    _policies[server] = policy
    guard_gui_updates(server)
    return server


_policies: weakref.WeakKeyDictionary[viser.ViserServer, OriginPolicy] = weakref.WeakKeyDictionary()


def origin_policy(server: viser.ViserServer) -> OriginPolicy | None:
    """The origin policy of a server :func:`open_policed_server` opened (None: another)."""
    return _policies.get(server)


# ---------------------------------------------------------------------------- GUI updates
_gui_limit = RateLimit()
gui_refusals = 0  # GUI updates refused in this process


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _fits(current: Any, value: Any) -> bool:
    """Whether ``value`` is of the kind of ``current`` (what viser's cast would accept sanely)."""
    if isinstance(current, bool):
        return isinstance(value, bool)
    if _number(current):
        return _number(value) and math.isfinite(value)
    if isinstance(current, str):
        return isinstance(value, str)
    if isinstance(current, tuple):
        return (
            isinstance(value, list | tuple)
            and len(value) == len(current)
            and all(_fits(c, v) for c, v in zip(current, value, strict=True))
        )
    return current is None or isinstance(value, type(current))


def _kind(current: Any) -> str:
    if isinstance(current, bool):
        return "true or false"
    if _number(current):
        return "a finite number"
    if isinstance(current, str):
        return "a string"
    if isinstance(current, tuple):
        return f"a list of {len(current)}"
    return f"a {type(current).__name__}"


def gui_update_refusal(handle: Any, updates: Any) -> str | None:
    """Why a client's update of one GUI element is refused (None: viser may apply it)."""
    if not isinstance(updates, dict):
        return "updates are not a mapping"
    unknown = [k for k in updates if k != "value"]
    if unknown:
        return f"property {_short(unknown[0], 40)} cannot be set by a client"
    if "value" not in updates:
        return None
    value = updates["value"]
    current = handle._impl.value
    label = getattr(handle, "label", "?")
    if not _fits(current, value):
        return f"{label!r}: value {_short(value, 40)} is not {_kind(current)}"
    if isinstance(handle, viser.GuiDropdownHandle) and value not in handle.options:
        return f"{label!r}: value {_short(value, 40)} is not one of its options"
    return None


def guard_gui_updates(server: viser.ViserServer) -> None:
    """Check every client ``GuiUpdateMessage`` before viser applies it; drop a bad one whole.

    viser has no public hook for incoming messages; its GUI API registers one handler per
    message type with the (public) ``register_handler`` of its websocket server, so the handler
    is swapped for a checking wrapper around it.
    """
    from viser import _messages

    ws = server._websock_server
    gui = server.gui
    original = gui._handle_gui_updates

    async def checked(client_id: Any, message: Any) -> None:
        global gui_refusals
        handle = gui._gui_input_handle_from_uuid.get(getattr(message, "uuid", None))
        if handle is not None:
            reason = gui_update_refusal(handle, getattr(message, "updates", None))
            if reason is not None:
                gui_refusals += 1
                left_out = _gui_limit.admit()
                if left_out is not None:
                    more = f" ({left_out} more not shown)" if left_out else ""
                    logging.getLogger(LOGGER).warning(
                        "treeik viewer: refused a GUI update from client %s: %s%s",
                        client_id,
                        reason,
                        more,
                    )
                return
        await original(client_id, message)

    ws.unregister_handler(_messages.GuiUpdateMessage, original)
    ws.register_handler(_messages.GuiUpdateMessage, checked)


def check_origins(origins: Iterable[str]) -> tuple[str, ...]:
    """``--allow-origin`` values, each checked (:class:`ViewerError` for a bad one)."""
    out = tuple(origins)
    for o in out:
        parse_origin(o)
    return out
