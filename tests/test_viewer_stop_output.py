"""Stopping the viewer's server (viewer/server.py ``stop_server``) drops viser's "Server
stopped" line only: another thread printing meanwhile keeps every line. A real viser server
on 127.0.0.1; the router itself (treeik/thread_stdout.py) checked directly too."""

from __future__ import annotations

import io
import sys
import threading
import time

import pytest

from treeik import thread_stdout
from treeik.viewer.server import open_server, stop_server


def test_another_threads_lines_survive_stop_server(capsys: pytest.CaptureFixture[str]) -> None:
    """Before: stdout was ``redirect_stdout(StringIO())`` for the whole process while viser
    stopped, so the other threads' lines printed in that window were lost. One thread prints
    in a loop throughout; another prints ``WINDOW`` lines inside the window for certain (from
    ``server.stop`` itself, before viser's own stop)."""
    server = open_server("127.0.0.1", 0)
    capsys.readouterr()  # viser's start banner (on stderr) is not this test's
    stopped = threading.Event()
    printed = [0]
    window = 25

    def chatter() -> None:
        while True:
            done = stopped.is_set()  # read first: a line after the stop is printed too
            print(f"line {printed[0]}")
            printed[0] += 1
            if done:
                return
            time.sleep(0.0002)

    def in_window() -> None:
        for i in range(window):
            print(f"window {i}")

    viser_stop = server.stop

    def stop() -> None:
        other = threading.Thread(target=in_window)
        other.start()
        other.join()
        viser_stop()

    server.stop = stop  # type: ignore[method-assign]
    loop = threading.Thread(target=chatter)
    loop.start()
    while printed[0] < 20:
        time.sleep(0.001)
    stop_server(server)
    stopped.set()
    loop.join(timeout=10)
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert [x for x in lines if x.startswith("line ")] == [f"line {i}" for i in range(printed[0])]
    assert [x for x in lines if x.startswith("window ")] == [f"window {i}" for i in range(window)]
    assert len(lines) == printed[0] + window  # nothing else: no "Server stopped"
    assert "Server stopped" not in out
    assert not isinstance(sys.stdout, thread_stdout._Router)


def test_routes_nest_and_put_stdout_back() -> None:
    """A routed thread's text to its innermost sink, another thread's to stdout; the last
    route out restores ``sys.stdout`` itself."""
    real, sink_a, sink_b = io.StringIO(), io.StringIO(), io.StringIO()
    saved = sys.stdout
    sys.stdout = real
    try:
        with thread_stdout.routed(sink_a.write):
            print("a1")
            with thread_stdout.routed(sink_b.write):
                print("b")
                other = threading.Thread(target=lambda: print("other"))
                other.start()
                other.join()
            print("a2")
        print("after")
        assert sys.stdout is real
    finally:
        sys.stdout = saved
    assert (sink_a.getvalue(), sink_b.getvalue()) == ("a1\na2\n", "b\n")
    assert real.getvalue() == "other\nafter\n"


def test_another_threads_lines_stay_on_stdout_while_the_server_opens(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """viser's start banner goes to stderr (stdout is for results); before, that was a
    process-wide ``redirect_stdout(sys.stderr)``, so another thread's lines printed while
    the server opened went to stderr too. They are printed inside viser's constructor here,
    so they fall in that window for certain."""
    import viser

    window = 25
    viser_init = viser.ViserServer.__init__

    def init(self: viser.ViserServer, *args: object, **kwargs: object) -> None:
        other = threading.Thread(target=lambda: [print(f"window {i}") for i in range(window)])
        other.start()
        other.join()
        viser_init(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(viser.ViserServer, "__init__", init)
    server = open_server("127.0.0.1", 0)
    try:
        captured = capsys.readouterr()
    finally:
        stop_server(server)
    assert captured.out.splitlines() == [f"window {i}" for i in range(window)]
    assert "window" not in captured.err
    assert str(server.get_port()) in captured.err  # the banner, on stderr
    assert not isinstance(sys.stdout, thread_stdout._Router)
