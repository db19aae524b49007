"""What the viewer accepts from the network: the websocket Origin rule and client GUI updates.

A real viser server (DragApp and ``treeik drag``) and real websocket handshakes: a browser sends
its page's origin in ``Origin``; a page of another site must not get a connection (HTTP 403,
no message), the viewer's own page (and its loopback aliases) must; ``allow_origins`` /
``--allow-origin`` and ``any_origin`` / ``--any-origin`` open it. Client GUI updates viser would
choke on (a string for a slider, a property that is not ``value``) are refused whole with one
rate-limited line, the app's state and the element untouched.
"""

from __future__ import annotations

import shutil
import signal
import time
from collections.abc import Iterator

import pytest
import websockets.exceptions
import websockets.sync.client

from conftest import interrupt, running_cli, wait_line
from treeik.errors import ViewerError
from treeik.viewer import guard
from treeik.viewer.drag import DragApp
from treeik.viewer.server_log import MAX_LINES, PERIOD
from viser_client import ViserClient, subprotocol

TIMEOUT = 15.0  # [s]


def handshake(url: str, origin: str | None) -> tuple[int, int]:
    """(HTTP status of the handshake, messages received within 0.5 s after it)."""
    ws_url = url.replace("http://", "ws://")
    try:
        ws = websockets.sync.client.connect(
            ws_url,
            subprotocols=[subprotocol()],  # type: ignore[list-item]
            origin=origin,  # type: ignore[arg-type]
            open_timeout=TIMEOUT,
        )
    except websockets.exceptions.InvalidStatus as exc:
        return exc.response.status_code, 0
    got = 0
    with ws:
        try:
            while True:
                ws.recv(timeout=0.5)
                got += 1
        except (TimeoutError, websockets.exceptions.ConnectionClosed):
            pass
    return 101, got


@pytest.fixture(scope="module")
def app() -> Iterator[DragApp]:
    a = DragApp("seed_tree", port=0, rate=50.0, ghost=False)
    a.start()
    yield a
    a.stop()


def test_foreign_origins_are_refused_own_page_accepted(app: DragApp) -> None:
    port = int(app.url.rsplit(":", 1)[1])
    policy = guard.origin_policy(app.server)
    assert policy is not None
    refused_before = policy.refused
    for origin in (
        "http://evil.example",
        f"http://evil.example:{port}",  # DNS rebinding: the page's host resolves to us
        f"http://127.0.0.1:{port + 1}",  # another local service's page
        f"https://127.0.0.1:{port}",
        f"http://127.0.0.2:{port}",
        "null",  # sandboxed frames and file:// pages
        "garbage",
    ):
        assert handshake(app.url, origin) == (403, 0), origin
    assert policy.refused - refused_before == 7
    for origin in (
        f"http://127.0.0.1:{port}",
        f"http://localhost:{port}",
        f"http://LOCALHOST:{port}",
        f"http://[::1]:{port}",
        None,  # not a browser page: browsers always send Origin
    ):
        status, got = handshake(app.url, origin)
        assert status == 101 and got > 0, origin
    # The viewer's own page through the real client: registered, sees the scene, drags.
    with ViserClient(app.url, timeout=TIMEOUT, origin=f"http://localhost:{port}") as c:
        assert c.wait_for(lambda: "/targets/E1" in c.wxyzs and "/robot/L9" in c.nodes)
        goal = app.targets["E1"][:3, 3] + [0.0, 0.2, 0.0]
        c.drag("/targets/E1", goal, c.wxyzs["/targets/E1"])
        assert c.wait_for(lambda: abs(app.targets["E1"][1, 3] - goal[1]) < 1e-9)


def test_allow_origin_and_any_origin_open_it() -> None:
    proxy = ["https://proxy.example:8443"]
    with DragApp("planar_2r", port=0, ghost=False, allow_origins=proxy) as a:
        assert handshake(a.url, "https://proxy.example:8443")[0] == 101
        assert handshake(a.url, "https://PROXY.example:8443/")[0] == 101
        assert handshake(a.url, "https://proxy.example")[0] == 403  # another port
        assert handshake(a.url, "http://evil.example")[0] == 403
    with DragApp("planar_2r", port=0, ghost=False, any_origin=True) as a:
        for origin in ("http://evil.example", "null", None):
            assert handshake(a.url, origin)[0] == 101, origin


@pytest.mark.parametrize("bad", ["evil.example", "http://", "http://a/b", "ftp://a", "http://a:x"])
def test_a_malformed_allowed_origin_is_one_line_before_the_server_starts(bad: str) -> None:
    with pytest.raises(ViewerError) as info:
        DragApp("planar_2r", port=0, ghost=False, allow_origins=[bad])
    assert "scheme://host[:port]" in str(info.value) and "\n" not in str(info.value)


def _rest(lines) -> str:  # type: ignore[no-untyped-def]
    out = []
    while not lines.empty():
        out.append(lines.get_nowait())
    return "".join(out)


def test_cli_refuses_a_foreign_page_with_one_line_rate_limited() -> None:
    """``treeik drag``: a foreign page's handshake is one line naming origin and peer, 20 more
    add no more than the limit; the own page still works; ``--allow-origin`` and
    ``--any-origin`` accept; a malformed ``--allow-origin`` is exit 2 and one line."""
    with running_cli("drag", "planar_2r", "--port", "0", "--no-ghost") as (proc, lines):
        url = wait_line(lines, r"open (http://127\.0\.0\.1:\d+)").group(1)
        t0 = time.perf_counter()
        assert handshake(url, "http://evil.example") == (403, 0)
        line = wait_line(lines, r"refused a websocket connection").string
        assert "'http://evil.example'" in line and "from 127.0.0.1:" in line, line
        assert "--allow-origin" in line
        for _ in range(20):
            assert handshake(url, "http://evil.example")[0] == 403
        elapsed = time.perf_counter() - t0
        with ViserClient(url, timeout=TIMEOUT, origin=url) as c:
            assert c.wait_for(lambda: "/targets/tool" in c.wxyzs)
        interrupt(proc)
    text = _rest(lines)
    assert "Traceback" not in text, text
    refused = text.count("refused a websocket connection")
    windows = 1 + int(elapsed // PERIOD)
    assert refused <= MAX_LINES * windows - 1, (elapsed, text)

    for flags, origin in (
        (["--allow-origin", "http://evil.example"], "http://evil.example"),
        (["--any-origin"], "http://other.example:1234"),
    ):
        with running_cli("drag", "planar_2r", "--port", "0", "--no-ghost", *flags) as (p, ln):
            url = wait_line(ln, r"open (http://127\.0\.0\.1:\d+)").group(1)
            status, got = handshake(url, origin)
            assert status == 101 and got > 0, flags
            if "--allow-origin" in flags:
                assert handshake(url, "http://other.example")[0] == 403
            interrupt(p)

    with running_cli("drag", "planar_2r", "--port", "0", "--allow-origin", "evil.example") as (
        p,
        ln,
    ):
        assert p.wait(timeout=60) == 2
    out = _rest(ln).strip().splitlines()
    assert len(out) == 1 and out[0].startswith("treeik drag: error: origin 'evil.example'"), out


# ---------------------------------------------------------------------------- GUI updates
BAD_UPDATES = [  # (label, updates)
    ("E1 position cost", {"value": "abc"}),  # a string for a slider: ValueError in viser
    ("E1 position cost", {"value": "2.5"}),  # a numeric string: viser would take it
    ("E1 position cost", {"value": float("nan")}),
    ("E1 position cost", {"value": [1.0]}),
    ("E1 position cost", {"bogus": 1}),  # unknown property: AssertionError in viser
    ("E1 position cost", {"update_cb": 3}),  # viser's internals: the slider dead for good
    ("E1 position cost", {"value": 2.0, "removed": True}),
    ("E1 enabled", {"value": "yes"}),
    ("solver", {"value": "no-such-solver"}),
    ("speed", {"value": None}),
]


def test_bad_gui_updates_are_refused_whole_and_the_inputs_keep_working(app: DragApp) -> None:
    with app.state.lock:
        before = {f: (c.position_cost, c.enabled) for f, c in app.controls.items()}
    slider = app.gui["E1.position_cost"]
    value_before = slider.value
    refused = guard.gui_refusals
    with ViserClient(app.url, timeout=TIMEOUT) as c:
        assert c.wait_for(lambda: "E1 position cost" in c.labels() and "speed" in c.labels())
        for label, updates in BAD_UPDATES:
            c.send("GuiUpdateMessage", uuid=c.element(label).uuid, updates=updates)
        assert c.wait_for(lambda: guard.gui_refusals - refused == len(BAD_UPDATES))
        with app.state.lock:
            assert {f: (x.position_cost, x.enabled) for f, x in app.controls.items()} == before
        assert slider.value == value_before and app.solver_name == "qp"
        assert app.gui["speed"].value == 1.0
        # The same slider still works: a good update reaches the app.
        c.set_value("E1 position cost", 2.5)
        assert c.wait_for(lambda: app.controls["E1"].position_cost == 2.5), app.status
    app.set_costs("E1", position=before["E1"][0])


def test_cli_bad_gui_updates_are_one_line_each_rate_limited() -> None:
    with running_cli("drag", "--port", "0", "--no-ghost") as (proc, lines):
        url = wait_line(lines, r"open (http://127\.0\.0\.1:\d+)").group(1)
        t0 = time.perf_counter()
        with ViserClient(url, timeout=TIMEOUT) as c:
            assert c.wait_for(lambda: "E1 position cost" in c.labels())
            uuid = c.element("E1 position cost").uuid
            c.send("GuiUpdateMessage", uuid=uuid, updates={"value": "abc"})
            line = wait_line(lines, r"refused a GUI update").string
            assert "'E1 position cost': value 'abc' is not a finite number" in line, line
            for i in range(20):
                c.send("GuiUpdateMessage", uuid=uuid, updates={"value": "x", "bogus": i})
            c.set_value("E1 position cost", 3.0)  # still served after all that
            time.sleep(0.5)
        elapsed = time.perf_counter() - t0
        interrupt(proc)
    text = _rest(lines)
    assert "Traceback" not in text and "Task exception" not in text, text
    windows = 1 + int(elapsed // PERIOD)
    assert text.count("refused a GUI update") <= MAX_LINES * windows - 1, (elapsed, text)


def test_a_client_message_viser_raises_on_is_one_line_on_a_server_without_the_guard(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A viser server treeik did not open (``Viewer(server=...)``) has no GUI guard: what its
    handler raises on reaches asyncio's "Task exception was never retrieved", which the
    installed filter turns into one line."""
    import viser

    from treeik.viewer.scene import stop_server
    from treeik.viewer.server_log import quiet_connection_errors

    quiet_connection_errors()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        slider = server.gui.add_slider("gain", min=0.0, max=1.0, step=0.1, initial_value=0.5)
        url = f"http://127.0.0.1:{server.get_port()}"
        with ViserClient(url, timeout=TIMEOUT) as c:
            assert c.wait_for(lambda: "gain" in c.labels())
            c.set_value("gain", "abc")
            c.set_value("gain", 0.7)  # still served
            assert c.wait_for(lambda: slider.value == 0.7)
    finally:
        stop_server(server)
    records = [r for r in caplog.records if r.name == "asyncio"]
    assert [(r.levelname, r.getMessage(), r.exc_info) for r in records] == [
        (
            "WARNING",
            "treeik viewer: ignored a client message viser could not handle: ValueError: could "
            "not convert string to float: 'abc'",
            None,
        )
    ]


@pytest.mark.parametrize(
    ("host", "local", "origin", "accepted"),
    [
        # Listening on every interface: the address the browser reached is the page's host.
        ("0.0.0.0", ("192.168.1.7", 8080), "http://192.168.1.7:8080", True),
        ("0.0.0.0", ("192.168.1.7", 8080), "http://192.168.1.8:8080", False),
        ("0.0.0.0", ("192.168.1.7", 8080), "http://localhost:8080", False),  # not loopback
        ("::", ("::ffff:127.0.0.1", 8080, 0, 0), "http://localhost:8080", True),  # dual stack
        ("::1", ("::1", 8080, 0, 0), "http://[::1]:8080", True),
        ("mybox.lan", ("10.0.0.5", 80), "http://mybox.lan", True),  # port 80 implied
        ("mybox.lan", ("10.0.0.5", 8080), "http://mybox.lan.evil.example:8080", False),
    ],
)
def test_own_origin_rule_off_loopback(host: str, local: tuple, origin: str, accepted: bool) -> None:
    policy = guard.OriginPolicy(host)
    assert (policy.refusal([origin], local) is None) == accepted
    assert policy.refusal([origin, origin], local) == "more than one Origin header"


@pytest.mark.parametrize(
    "command",
    [
        # --no-wait: the run plays at once and stays open (the test's handshakes start no run).
        (
            "run",
            "2r_circle",
            "--viz",
            "--port",
            "0",
            "--duration",
            "0.5",
            "--keep-open",
            "--no-wait",
        ),
        ("retarget", "CLIP", "--robot", "humanoid", "--no-plots", "--viz", "--port", "0"),
    ],
    ids=["run", "retarget"],
)
def test_every_viewer_command_has_the_origin_rule_and_its_flags(
    command: tuple[str, ...], tmp_path
) -> None:
    """``treeik run --viz`` and ``treeik retarget --viz`` serve viewers too: a foreign page is
    refused there as in ``drag``, and ``--allow-origin`` opens it."""
    from treeik.retarget.samples import sample_clip

    clip = str(sample_clip())
    args = [clip if a == "CLIP" else a for a in command]
    args += ["--out", str(tmp_path / "out")]  # not the subprocess's cwd: the checkout
    for flags, accepted in (([], False), (["--allow-origin", "http://evil.example"], True)):
        with running_cli(*args, *flags) as (proc, lines):
            url = wait_line(lines, r"(http://127\.0\.0\.1:\d+)").group(1)
            status, _ = handshake(url, "http://evil.example")
            assert status == (101 if accepted else 403), (args, flags)
            assert handshake(url, url)[0] == 101
            if args[0] == "run":
                wait_line(lines, "viewer still open")
            proc.send_signal(signal.SIGINT)  # run: 0 kept open, its folder written then
            code = proc.wait(timeout=20)
            assert code in (0, 130), (args, flags, code, lines.rest())
            if args[0] == "run":  # into tmp_path (runs/2r_circle in the checkout before)
                assert code == 0 and (tmp_path / "out" / "metrics.json").is_file()
                shutil.rmtree(tmp_path / "out")
