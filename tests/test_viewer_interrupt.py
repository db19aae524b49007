"""Ctrl-C at several moments of the viewer commands, as a user's terminal sends it.

``treeik retarget --viz`` (and ``treeik drag``, ``treeik run --viz``) interrupted while the
viewer's scene is built, while a page's websocket gets the scene, and while it serves: exit 0
or 130, one line after the signal (the command's ``stopping`` or ``treeik: interrupted``), no
traceback, ``--out`` whole (its three files, no temporary beside it).
"""

from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import websockets.exceptions

from conftest import REPO, Lines, running_cli, wait_line
from test_viewer_origin import handshake
from treeik.retarget.samples import sample_clip

#: Lines a viewer command prints while it starts (viser's banner, the command's summary).
STARTUP = re.compile(
    r"^(\s*$|[│╭╰]|treeik (retarget|drag): (humanoid|planar_2r|drag a gizmo|open )|"
    r"treeik viewer: open |treeik run: run finished)"
)
URL = r"(http://127\.0\.0\.1:\d+)"


def _taken(lines: Lines) -> list[str]:
    out = []
    while not lines.empty():
        out.append(lines.get_nowait())
    return out


def _after_signal(lines: Lines) -> list[str]:
    """The lines after the signal that are not start-up lines printed late."""
    return [x.rstrip("\n") for x in lines.rest().splitlines() if not STARTUP.match(x)]


def _assert_one_line_exit(proc, lines: Lines, command: str) -> None:  # type: ignore[no-untyped-def]
    code = proc.wait(timeout=30)
    after = _after_signal(lines)
    assert code in (0, 130), (code, after)
    assert after in ([f"treeik {command}: stopping"], ["treeik: interrupted"]), (code, after)


def _whole(out: Path) -> None:
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "motion.csv", "motion.npz"]
    assert not [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("moment", ["building", "handshake", "serving"])
def test_ctrl_c_on_retarget_viz_is_one_line_and_the_out_folder_whole(
    moment: str, tmp_path: Path
) -> None:
    """building: at viser's banner (the scene is still being built); handshake: while the
    viewer's own page receives the scene; serving: after the command's last start-up line."""
    out = tmp_path / "out"
    args = ("retarget", str(sample_clip()), "--robot", "humanoid", "--no-plots", "--viz")
    with running_cli(*args, "--port", "0", "--out", str(out)) as (proc, lines):
        url = wait_line(lines, URL).group(1)
        if moment == "serving":
            wait_line(lines, r"treeik retarget: open .* in a browser")
        _taken(lines)
        if moment == "handshake":
            timer = threading.Timer(0.2, proc.send_signal, (signal.SIGINT,))
            timer.start()
            # A page of the viewer's own origin, getting the scene; a loaded machine may still
            # be opening it when the viewer stops: the process's exit is what is judged.
            with contextlib.suppress(OSError, websockets.exceptions.WebSocketException):
                handshake(url, url)
            timer.join()
        else:
            proc.send_signal(signal.SIGINT)
        _assert_one_line_exit(proc, lines, "retarget")
    _whole(out)


@pytest.mark.parametrize(
    "args",
    [
        ("drag", "planar_2r", "--port", "0", "--no-ghost"),
        ("run", "2r_circle", "--viz", "--port", "0", "--no-wait", "--duration", "5", "--out", "O"),
    ],
    ids=["drag", "run"],
)
def test_ctrl_c_while_the_viewer_starts_is_one_line(args: tuple[str, ...], tmp_path) -> None:
    """At viser's banner, the scene still being drawn."""
    args = tuple(str(tmp_path / "run") if a == "O" else a for a in args)
    with running_cli(*args) as (proc, lines):
        wait_line(lines, URL)
        _taken(lines)
        proc.send_signal(signal.SIGINT)
        _assert_one_line_exit(proc, lines, args[0])


#: ``treeik drag`` with a SIGINT sent the moment its wait loop, serving, enters the exit of a
#: ``threading.Condition`` (inside ``Event.wait``): where a KeyboardInterrupt, if raised there,
#: leaves the condition's lock held, and the viewer's stop then waited on it for ever.
IN_THE_LOCK = """
import os, signal, sys, threading
armed = []
def hook(frame, event, arg):
    code = frame.f_code
    if event != "call":
        return
    if code.co_name == "wait" and code.co_filename.endswith("viewer/drag.py"):
        armed.append(True)
    elif armed and code.co_name == "__exit__" and code.co_filename == threading.__file__:
        sys.setprofile(None)
        os.kill(os.getpid(), signal.SIGINT)
sys.setprofile(hook)
from treeik.cli import main
sys.exit(main(["drag", "planar_2r", "--port", "0", "--no-ghost"]))
"""


def test_ctrl_c_inside_threading_s_lock_code_still_stops_the_viewer() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", IN_THE_LOCK],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=20,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    after = [x for x in proc.stderr.splitlines() if not STARTUP.match(x)]
    assert proc.returncode == 0 and after == ["treeik drag: stopping"], (proc.returncode, after)
