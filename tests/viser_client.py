"""A small websocket client speaking viser's wire format, for tests and measurements.

It does what the browser does, minus drawing: connects with the ``viser-v<version>`` subprotocol,
announces a camera (viser registers a client only after its first ``ViewerCameraMessage``), keeps
the latest pose of every scene node and every GUI element it is told about, and sends gizmo drags
and GUI clicks.

Wire format (viser 1.1.1):

* client → server: one binary frame ``msgpack({"type": <message class name>, **fields})``;
* server → client: ``[u64 LE raw_len][u64 LE zstd_len][zstd(msgpack{"messages": [...]})]``
  followed by raw binary buffers (mesh arrays), which this client does not need.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
import viser
import websockets.exceptions
import websockets.sync.client
import zstandard


def subprotocol() -> str:
    """The subprotocol viser accepts; anything else is closed with code 1002."""
    return f"viser-v{viser.__version__}"


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server → client websocket frame."""
    raw_len = int.from_bytes(frame[0:8], "little")
    zstd_len = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(
        frame[16 : 16 + zstd_len], max_output_size=raw_len
    )
    payload = msgspec.msgpack.decode(inner)
    return list(payload.get("messages", ()))


def encode_message(type_: str, **fields: Any) -> bytes:
    """One client → server frame."""
    return msgspec.msgpack.encode({"type": type_, **fields})


@dataclass
class PoseEvent:
    """One received ``SetPositionMessage`` (``kind == "position"``) or orientation message."""

    t: float  # perf_counter() when the frame arrived [s]
    name: str
    kind: str
    value: tuple[float, ...]


@dataclass
class SceneNode:
    """A scene node as created: message type (``BoxMessage``, ``MeshMessage``, ...) and props."""

    name: str
    type: str
    props: dict[str, Any]
    updates: int = 0  # SceneNodeUpdateMessages received since creation


@dataclass
class GuiElement:
    uuid: str
    type: str
    label: str
    value: Any
    props: dict[str, Any] = field(default_factory=dict)


class ViserClient:
    """A headless viser client.

    Args:
        url: ``ws://host:port`` or ``http://host:port``.
        timeout: seconds to wait for the connection and in :meth:`wait_for`.
        image_size: the (height, width) [px] announced in the camera message.
        origin: the ``Origin`` header sent, as a browser sends its page's (None: none).
    """

    def __init__(
        self,
        url: str,
        timeout: float = 10.0,
        image_size: tuple[int, int] = (720, 1280),
        origin: str | None = None,
    ):
        self.url = url.replace("http://", "ws://").replace("https://", "wss://")
        self.origin = origin
        self.timeout = timeout
        self.image_size = image_size
        self.positions: dict[str, np.ndarray] = {}
        self.wxyzs: dict[str, np.ndarray] = {}
        self.gui: dict[str, GuiElement] = {}
        self.nodes: dict[str, SceneNode] = {}
        self.events: list[PoseEvent] = []
        self.frames_received = 0
        self.message_counts: dict[str, int] = {}
        self._cond = threading.Condition()
        self._ws: websockets.sync.client.ClientConnection | None = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> ViserClient:
        self._ws = websockets.sync.client.connect(
            self.url,
            subprotocols=[subprotocol()],  # type: ignore[list-item]
            origin=self.origin,  # type: ignore[arg-type]
            open_timeout=self.timeout,
            max_size=None,
            compression=None,
        )
        self._thread = threading.Thread(target=self._receive, name="viser-client", daemon=True)
        self._thread.start()
        self.send_camera()
        return self

    def close(self) -> None:
        self._closed = True
        if self._ws is not None:
            self._ws.close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> ViserClient:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ receiving
    def _receive(self) -> None:
        assert self._ws is not None
        try:
            for frame in self._ws:
                t = time.perf_counter()
                if isinstance(frame, str):
                    continue
                messages = decode_frame(frame)
                with self._cond:
                    self.frames_received += 1
                    for m in messages:
                        self._apply(t, m)
                    self._cond.notify_all()
        except websockets.exceptions.ConnectionClosed:
            pass
        except BaseException as exc:  # surfaced by wait_for, not lost in a thread
            self.error = exc
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()

    def _apply(self, t: float, m: dict[str, Any]) -> None:
        kind = m.get("type", "")
        self.message_counts[kind] = self.message_counts.get(kind, 0) + 1
        if kind == "SetPositionMessage":
            self.positions[m["name"]] = np.array(m["position"], dtype=float)
            self.events.append(PoseEvent(t, m["name"], "position", tuple(m["position"])))
        elif kind == "SetOrientationMessage":
            self.wxyzs[m["name"]] = np.array(m["wxyz"], dtype=float)
            self.events.append(PoseEvent(t, m["name"], "wxyz", tuple(m["wxyz"])))
        elif kind == "SceneNodeUpdateMessage" and m.get("name") in self.nodes:
            self.nodes[m["name"]].props.update(m.get("updates", {}))
            self.nodes[m["name"]].updates += 1
        elif kind == "RemoveSceneNodeMessage":
            self.nodes.pop(m.get("name", ""), None)
        elif "name" in m and isinstance(m.get("props"), dict) and not kind.startswith("Gui"):
            self.nodes[m["name"]] = SceneNode(m["name"], kind, dict(m["props"]))
        elif kind == "GuiUpdateMessage" and m["uuid"] in self.gui:
            el = self.gui[m["uuid"]]
            updates = m.get("updates", {})
            if "value" in updates:
                el.value = updates["value"]
            el.props.update({k: v for k, v in updates.items() if k != "value"})
        elif kind == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif kind.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
            props = m["props"]
            self.gui[m["uuid"]] = GuiElement(
                m["uuid"], kind, str(props.get("label") or ""), m.get("value"), dict(props)
            )

    def wait_for(self, predicate: Callable[[], bool], timeout: float | None = None) -> bool:
        """Wait until ``predicate()`` (called under the client's lock) is true; False on timeout."""
        deadline = time.perf_counter() + (self.timeout if timeout is None else timeout)
        with self._cond:
            while not predicate():
                if self.error is not None:
                    raise RuntimeError(f"viser client failed: {self.error!r}") from self.error
                left = deadline - time.perf_counter()
                if left <= 0 or self._closed:
                    return bool(predicate())
                self._cond.wait(timeout=min(left, 0.1))
            return True

    def pose_events(self, name: str, since: float = -np.inf) -> list[PoseEvent]:
        with self._cond:
            return [e for e in self.events if e.name == name and e.t >= since]

    def position(self, name: str) -> np.ndarray | None:
        with self._cond:
            p = self.positions.get(name)
            return None if p is None else p.copy()

    def element(self, label: str, type_: str | None = None) -> GuiElement:
        """The GUI element with this label (and message type, e.g. ``GuiButtonMessage``)."""
        with self._cond:
            found = [
                e
                for e in self.gui.values()
                if e.label == label and (type_ is None or e.type == type_)
            ]
        if not found:
            raise KeyError(f"no GUI element labelled {label!r}; have {sorted(self.labels())}")
        return found[0]

    def labels(self) -> list[str]:
        with self._cond:
            return [e.label for e in self.gui.values()]

    # ------------------------------------------------------------------ sending
    def send(self, type_: str, **fields: Any) -> None:
        assert self._ws is not None, "connect() first"
        self._ws.send(encode_message(type_, **fields))

    def send_camera(
        self,
        position: Iterable[float] = (10.0, -4.0, 8.0),
        look_at: Iterable[float] = (0.0, 0.0, 3.0),
    ) -> None:
        # The pose is only informative here; the server needs the message to register us.
        self.send(
            "ViewerCameraMessage",
            wxyz=[1.0, 0.0, 0.0, 0.0],
            position=[float(x) for x in position],
            fov=1.3,
            near=0.01,
            far=1000.0,
            image_height=self.image_size[0],
            image_width=self.image_size[1],
            look_at=[float(x) for x in look_at],
            up_direction=[0.0, 0.0, 1.0],
        )

    def drag_start(self, name: str) -> None:
        self.send("TransformControlsDragStartMessage", name=name, owner="")

    def drag_update(self, name: str, position: Iterable[float], wxyz: Iterable[float]) -> None:
        self.send(
            "TransformControlsUpdateMessage",
            name=name,
            wxyz=[float(x) for x in wxyz],
            position=[float(x) for x in position],
            owner="",
        )

    def drag_end(self, name: str) -> None:
        self.send("TransformControlsDragEndMessage", name=name, owner="")

    def drag(self, name: str, position: Iterable[float], wxyz: Iterable[float]) -> float:
        """A whole one-step drag; returns perf_counter() when the update was sent [s]."""
        self.drag_start(name)
        t = time.perf_counter()
        self.drag_update(name, position, wxyz)
        self.drag_end(name)
        return t

    def set_value(self, label: str, value: Any, type_: str | None = None) -> None:
        """Change a GUI input as a user would (slider, checkbox, dropdown)."""
        el = self.element(label, type_)
        self.send("GuiUpdateMessage", uuid=el.uuid, updates={"value": value})

    def click(self, label: str) -> None:
        """Click the button with this label."""
        self.set_value(label, True, "GuiButtonMessage")


# ---------------------------------------------------------------------------- browser helpers
CHROMIUM = "/usr/bin/chromium"
# Headless Chromium on a machine without a GPU: SwiftShader's software WebGL, nothing phoning home.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def chromium_missing() -> str | None:
    """Why the browser tests cannot run here (None: they can)."""
    import os

    if not (os.path.exists(CHROMIUM) and os.path.exists("/usr/lib/chromium/chromium")):
        return f"Debian chromium is not installed ({CHROMIUM}); apt-get install -y chromium"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright Python package is not installed (pip install playwright)"
    return None


def require_browser() -> None:
    """Skip the calling test without a browser; fail it under ``CI=true``, where the browser
    test must run (``.ci/run`` installs Chromium)."""
    import os

    import pytest

    reason = chromium_missing()
    if reason and os.environ.get("CI") == "true":
        pytest.fail(f"CI=true and {reason}")
    if reason:
        pytest.skip(reason)


def wait_until(pred: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` [s] passes (a hang guard, not a timing)."""
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return pred()


def project(
    camera_position: Iterable[float],
    camera_wxyz: Iterable[float],
    fov: float,
    image_size: tuple[int, int],
    point: Iterable[float],
) -> tuple[float, float]:
    """Pixel (x right, y down) of a world point in a viser client's view.

    viser reports the camera as ``T_world_camera`` in OpenCV's convention (+z forward, +y down)
    with a vertical field of view ``fov`` [rad] and ``image_size`` (height, width) [px].
    """
    from treeik.model import wxyz_to_rotation

    R = wxyz_to_rotation(np.asarray(list(camera_wxyz), dtype=float))
    p_cam = R.T @ (np.asarray(list(point), dtype=float) - np.asarray(list(camera_position)))
    if p_cam[2] <= 0:
        raise ValueError(f"point {list(point)} is behind the camera")
    height, width = image_size
    f = (height / 2) / np.tan(fov / 2)
    return float(width / 2 + f * p_cam[0] / p_cam[2]), float(height / 2 + f * p_cam[1] / p_cam[2])
