"""What the commands print: strict JSON from every ``--json``, tables that keep long names
apart, ``-`` / ``null`` for what a frame does not track, and the one-off setup time apart from
the solve's."""

from __future__ import annotations

import fcntl
import importlib
import json
import math
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path
from typing import Any

import pytest

from treeik.cli import main
from treeik.model import bundled_models

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
FAR = "E1=1e308,-1e308,1e308,1,0,0,0"  # a target whose error overflows to inf


def strict_json(text: str) -> Any:
    """``json.loads`` that refuses ``Infinity``, ``-Infinity`` and ``NaN``."""

    def refuse(token: str) -> Any:
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def cli(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_strict_json_refuses_infinity() -> None:
    with pytest.raises(ValueError, match="Infinity"):
        strict_json('{"e": Infinity}')
    assert strict_json('{"e": null}') == {"e": None}


# every command that prints JSON, and the argv that makes it do so
JSON_COMMANDS: list[list[str]] = [
    *(["fk", m, "--json"] for m in bundled_models()),
    *(["screws", m, "--json"] for m in bundled_models()),
    ["fk", "seed_tree", "--method", "poe", "--json"],
    ["solve", "seed_tree", "--target", "E1=0,4,6", "--json"],
    # The far target: poe and poe-damped reported its error as Infinity before.
    ["solve", "seed_tree", "--target", FAR, "--solver", "poe", "--json"],
    ["solve", "seed_tree", "--target", FAR, "--solver", "poe-damped", "--json"],
    ["solve", "seed_tree", "--target", FAR, "--solver", "poe-lm", "--max-iter", "5", "--json"],
    ["run", str(SCENARIOS / "2r_circle.toml"), "--duration", "0.5", "--no-plots", "--json"],
    ["compare", str(SCENARIOS / "2r_line.toml"), "--duration", "0.5", "--json"],
]


@pytest.mark.parametrize("argv", JSON_COMMANDS, ids=lambda a: "-".join(a[:1] + a[-3:-1]))
def test_every_json_output_is_strict_json(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str]
) -> None:
    if argv[0] in ("run", "compare"):
        argv = [*argv, "--out", str(tmp_path / "out")]
    code, out, _ = cli(capsys, argv)
    assert code in (0, 1), out
    payload = strict_json(out)
    assert isinstance(payload, dict) and payload
    for path in tmp_path.rglob("*.json"):  # metrics.json, compare.json
        strict_json(path.read_text())


@pytest.mark.parametrize("solver", ["poe", "poe-damped"])
def test_overflowed_error_is_null(capsys: pytest.CaptureFixture[str], solver: str) -> None:
    code, out, _ = cli(
        capsys, ["solve", "seed_tree", "--target", FAR, "--solver", solver, "--json"]
    )
    payload = strict_json(out)
    assert code == 1 and payload["converged"] is False
    position = payload["errors"]["E1"]["position"]
    # inf (the compiled loop's sum of squares) is null; the NumPy loop's math.dist stays finite
    assert position is None or (math.isfinite(position) and position > 1e307)
    assert math.isfinite(payload["errors"]["E1"]["rotation"])


def test_json_helper_maps_non_finite_to_null() -> None:
    import numpy as np

    from treeik.jsonio import dumps

    text = dumps({"a": [np.inf, -np.inf, np.nan, 1.5], "b": np.float32(2.0), "c": np.int64(3)})
    assert strict_json(text) == {"a": [None, None, None, 1.5], "b": 2.0, "c": 3}


def test_solve_json_reports_setup_apart_from_the_solve(capsys: pytest.CaptureFixture[str]) -> None:
    """setup_s (model load, solver build) and time_s (the solve) are reported apart."""
    start = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "treeik", "solve", "planar_2r", "--target", "tool=2,2,0",
         "--solver", "poe", "--json"],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )  # fmt: skip
    wall = time.perf_counter() - start
    payload = strict_json(res.stdout)
    assert res.returncode == 0 and payload["converged"]
    assert payload["setup_s"] > 0 and payload["time_s"] > 0
    # Neither counts the other (their sum fits in the process's wall time); speeds are benchmarks'.
    assert payload["setup_s"] + payload["time_s"] < wall


def test_solve_text_says_converged_once_and_dashes_untracked_rotation(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = cli(capsys, ["solve", "seed_tree", "--target", "E1=-0.395,3.376,6.883"])
    first, header, row, *_ = out.splitlines()
    assert code == 0
    assert first.count("converged") == 1 and "(setup " in first, first
    assert header.split() == ["frame", "position", "[m]", "rotation", "[rad]"]
    assert row.split()[0] == "E1" and row.split()[-1] == "-", row  # position-only: not 0


def test_solve_json_rotation_of_a_position_only_target_is_null(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = cli(
        capsys, ["solve", "seed_tree", "--target", "E1=-0.395,3.376,6.883", "--json"]
    )
    errors = strict_json(out)["errors"]["E1"]
    assert code == 0 and errors["rotation"] is None and errors["position"] < 1e-6


def test_solve_help_lists_every_bundled_model(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, ["solve", "--help"])
    assert code == 0
    text = " ".join(out.split())
    assert f"({', '.join(bundled_models())})" in text and "humanoid" in text


def _columns_apart(lines: list[str]) -> None:
    """Every row has as many whitespace-separated cells as the header has columns."""
    width = len(lines[0].split())
    for line in lines[1:]:
        assert len(line.split()) == width, line


def test_screws_table_keeps_long_joint_names_apart(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, ["screws", "humanoid"])
    lines = out.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("joint"))
    rows = lines[start : start + 30]
    rows = rows[: next((i for i, ln in enumerate(rows) if not ln.strip()), len(rows))]
    rows = [ln for ln in rows if not ln.startswith("locked")]
    assert code == 0 and len(rows) > 20
    _columns_apart(rows)
    longest = max((ln.split()[0] for ln in rows[1:]), key=len)
    assert len(longest) >= 20  # e.g. right_shoulder_pitch: longer than the old 14-wide column


def test_solve_table_keeps_long_joint_names_apart(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, ["solve", "humanoid", "--target", "left_hand=0.2,0.3,1"])
    lines = out.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("joint"))
    rows = [ln for ln in lines[start + 1 :] if not ln.startswith("root")]  # root: 7 numbers
    assert code == 0 and max(len(ln.split()[0]) for ln in rows) >= 20  # right_shoulder_pitch
    for ln in rows:
        _name, value = ln.split()  # two cells, never run together
        float(value)
    assert len({len(ln) for ln in rows}) == 1, rows  # values right-aligned in one column


def test_table_formatter() -> None:
    from treeik.cli._common import table

    lines = table(["name", "a"], [["left_hip_pitchhinge", "-1.5"], ["x", "2"]])
    assert lines == [
        "name                    a",
        "left_hip_pitchhinge  -1.5",
        "x                       2",
    ]
    assert table(["j", "t", "v"], [["long_name", "hinge", "1"]], left=2)[1] == "long_name  hinge  1"


def test_fk_poe_on_a_moved_base_points_to_mujoco(capsys: pytest.CaptureFixture[str]) -> None:
    q = ",".join(["0", "0", "1", "1", "0", "0", "0"] + ["0"] * 29)  # the root moved up 1 m
    code, _, err = cli(capsys, ["fk", "humanoid", "--method", "poe", "--q", q])
    assert code == 2 and err.count("\n") == 1
    assert "--method mujoco" in err and "QP" not in err, err


def test_compare_on_a_com_scenario_suggests_qp(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = cli(capsys, ["compare", str(SCENARIOS / "humanoid_walk.toml")])
    assert code == 2 and err.count("\n") == 1
    assert "centre of mass" in err and "--solvers qp" in err, err


@pytest.mark.parametrize("reader", ["head -1", "true"])
@pytest.mark.parametrize("argv", [["screws", "humanoid"], ["fk", "seed_tree", "--json"]], ids=str)
def test_a_closed_pipe_ends_quietly(argv: list[str], reader: str) -> None:
    """``treeik screws humanoid | head -1``: no "error: Broken pipe", no traceback, exit 0.
    (``true`` reads nothing and exits at once, so the pipe is closed before the first write.)"""
    cmd = f"{sys.executable} -m treeik {' '.join(argv)} | {reader}"
    res = subprocess.run(
        ["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True, timeout=120
    )
    assert res.stdout.count("\n") == (1 if reader.startswith("head") else 0)
    assert res.stderr == "", res.stderr
    assert res.returncode == 0


def _stderr_of(argv: list[str], *, terminal: bool) -> str:
    """What ``argv`` writes to stderr: a pipe, or (``terminal``) a 100-column pseudo-terminal."""
    if not terminal:
        return subprocess.run(argv, capture_output=True, text=True, timeout=300).stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    assert proc.wait(timeout=300) == 0
    return b"".join(chunks).decode(errors="replace")


def test_run_draws_its_progress_bar_on_a_terminal_only(tmp_path: Path) -> None:
    """One policy for every bar (treeik.progress): drawn on a terminal, nothing in a pipe or a
    log. 60,000 samples of the 2R circle keep the loop past the bar's 2 s delay (~4.5 s on a
    quiet 2-core host; 20,000 had taken 6 s once, 1.5 s since: the bar never showed)."""
    argv = [str(Path(sys.executable).parent / "treeik"), "run", "2r_circle", "--rate", "500"]
    argv += ["--duration", "120", "--no-plots", "--out"]
    piped = _stderr_of([*argv, str(tmp_path / "piped")], terminal=False)
    assert piped == "", piped  # was: the bar's redraws, \r-separated, into the pipe
    drawn = _stderr_of([*argv, str(tmp_path / "tty")], terminal=True)
    assert "2r_circle [poe]" in drawn and "sample/s" in drawn, drawn


def test_every_progress_bar_comes_from_treeik_progress() -> None:
    """No module but treeik/progress.py imports tqdm: the terminal-only rule is in one place."""
    src = REPO / "src" / "treeik"
    importers = sorted(
        p.relative_to(src).as_posix()
        for p in src.rglob("*.py")
        if re.search(r"^\s*(from tqdm\b|import tqdm\b)", p.read_text(encoding="utf-8"), re.M)
    )
    assert importers == ["progress.py"]


def test_help_points_at_what_an_installed_treeik_has(capsys: pytest.CaptureFixture[str]) -> None:
    """``--help`` names no repository path a pip user lacks (docs/..., scripts/...); the
    ``python -m pydoc`` modules it names instead exist and document what it says they do."""
    from treeik.cli import COMMANDS

    texts = []
    for argv in [[], *([name] for names in COMMANDS.values() for name in names)]:
        code, out, _ = cli(capsys, [*argv, "--help"])
        assert code == 0
        texts.append(out)
    text = "\n".join(texts)
    assert re.findall(r"\b(?:docs|scripts|tests)/\S*", text) == []
    named = set(re.findall(r"\btreeik(?:\.\w+)+", text.replace("\n", " ")))
    assert {"treeik.scenario", "treeik.solvers.task_specs", "treeik.retarget.mapping"} <= named
    for module in named:  # each documents its format: a docstring with a TOML example
        doc = importlib.import_module(module).__doc__ or ""
        assert len(doc) > 1000, module


def test_run_table_shows_tiny_errors_with_their_exponent(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The POE run of the 2R circle ends ~1e-13 m off: the table prints that figure as
    metrics.json has it, not ``0.000e+00`` (an exact zero it is not)."""
    code, out, _ = cli(capsys, ["run", "2r_circle", "--no-plots", "--out", str(tmp_path)])
    assert code == 0
    frames = json.loads((tmp_path / "metrics.json").read_text())["frames"]["tool"]
    tiny = frames["max_position_error_m"], frames["rms_position_error_m"]
    assert all(0 < e < 1e-12 for e in tiny), tiny  # the case this test is about
    row = next(line for line in out.splitlines() if line.startswith("tool "))
    assert row.split()[1:3] == [f"{e:.3e}" for e in tiny]
