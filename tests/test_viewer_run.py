"""``treeik run --viz``: the run waits for the first browser unless ``--no-wait`` is given.

Before, a short run finished and closed its server before anyone could open the URL (unless
``--keep-open``). Each test starts the command as a user would and connects a websocket client
speaking viser's protocol.
"""

from __future__ import annotations

import json
import queue
import re
import subprocess
import time
from contextlib import AbstractContextManager
from pathlib import Path

import pytest

from conftest import interrupt, running_cli
from viser_client import ViserClient

REPO = Path(__file__).resolve().parents[1]
SCENARIO = str(REPO / "scenarios" / "2r_line.toml")
TIMEOUT = 60.0  # [s] generous: 2 shared cores


def _run_viz(*args: str) -> AbstractContextManager[tuple[subprocess.Popen[str], queue.Queue[str]]]:
    """``treeik run SCENARIO --viz --port 0 ARGS`` with its stderr lines in a queue."""
    return running_cli("run", SCENARIO, "--viz", "--port", "0", *args, stderr_only=True)


def _url_line(lines: queue.Queue[str]) -> str:
    deadline = time.perf_counter() + TIMEOUT
    seen = []
    while time.perf_counter() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            continue
        seen.append(line)
        if re.search(r"open http://127\.0\.0\.1:\d+", line):
            return line
    raise AssertionError(f"no URL line; got {seen}")


def _url(line: str) -> str:
    m = re.search(r"open (http://127\.0\.0\.1:\d+)", line)
    assert m is not None, line
    return m.group(1)


def test_viz_waits_for_the_first_client_then_runs(tmp_path: Path) -> None:
    args = ("--duration", "1", "--speed", "4", "--out", str(tmp_path), "--json", "--no-plots")
    with _run_viz(*args) as (proc, lines):
        line = _url_line(lines)
        assert "the run starts when a browser connects" in line and "--no-wait" in line, line
        # A 1 s run at 4x takes 0.25 s; 3 s later it must still be waiting, nothing written.
        time.sleep(3.0)
        assert proc.poll() is None, "finished before any client connected"
        assert not (tmp_path / "metrics.json").exists()
        with ViserClient(_url(line), timeout=TIMEOUT) as client:
            # The client sees the run: the arm's second link moves along with the tool.
            assert client.wait_for(lambda: len(client.pose_events("/robot/link2")) >= 3, TIMEOUT)
            out, _ = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0
    metrics = json.loads(out)
    assert metrics["frames"]["tool"]["max_position_error_m"] < 1e-6
    assert (tmp_path / "metrics.json").exists()


def test_viz_no_wait_runs_without_a_client(tmp_path: Path) -> None:
    args = ("--duration", "1", "--speed", "4", "--out", str(tmp_path), "--json", "--no-plots")
    with _run_viz(*args, "--no-wait") as (proc, lines):
        line = _url_line(lines)
        assert "browser connects" not in line, line
        out, _ = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0
    assert json.loads(out)["samples"] > 0 and (tmp_path / "metrics.json").exists()


def test_ctrl_c_while_waiting_closes_the_server_and_writes_nothing(tmp_path: Path) -> None:
    import socket

    with _run_viz("--out", str(tmp_path), "--json") as (proc, lines):
        url = _url(_url_line(lines))
        interrupt(proc, 130, timeout=TIMEOUT)
    rest = "".join(lines.get_nowait() for _ in range(lines.qsize()))
    assert "Traceback" not in rest, rest
    assert not (tmp_path / "metrics.json").exists()
    port = int(url.rsplit(":", 1)[1])
    with socket.socket() as s, pytest.raises(ConnectionRefusedError):
        s.connect(("127.0.0.1", port))


@pytest.mark.parametrize(("tolerance", "code"), [(None, 0), ("1e-20", 1)], ids=["pass", "miss"])
def test_ctrl_c_that_closes_a_kept_open_viewer_exits_with_the_runs_verdict(
    tmp_path: Path, tolerance: str | None, code: int
) -> None:
    """With ``--keep-open`` the run is over when Ctrl-C closes the viewer: its files are
    written and the exit code is its verdict, 0 or 1 (``treeik run --help``). Before: 130,
    "treeik: interrupted", as if the run had been stopped (the Ctrl-C's flag raised again
    after the save)."""
    scenario = SCENARIO
    if tolerance is not None:
        text = Path(SCENARIO).read_text()
        assert "max_position = 1e-6" in text
        scenario = str(tmp_path / "strict.toml")
        Path(scenario).write_text(
            text.replace("max_position = 1e-6", f"max_position = {tolerance}")
        )
    argv = ("run", scenario, "--viz", "--port", "0", "--duration", "0.5", "--speed", "4",
            "--no-wait", "--keep-open", "--no-plots", "--out", str(tmp_path / "out"))  # fmt: skip
    with running_cli(*argv, stderr_only=True) as (proc, lines):
        deadline = time.perf_counter() + TIMEOUT
        while "viewer still open" not in lines.get(timeout=TIMEOUT):
            assert time.perf_counter() < deadline
        interrupt(proc, code, timeout=TIMEOUT, lines=lines)
        out = proc.stdout.read() if proc.stdout is not None else ""
    assert ("PASS" if code == 0 else "FAIL") in out, out
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["passed"] is (code == 0)
