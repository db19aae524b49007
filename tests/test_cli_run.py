"""``treeik run`` / ``treeik compare``: outputs, exit codes 0 / 1 / 2, one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from treeik.cli import main

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # one-line errors exit through _common.fail
        return int(exc.code or 0)


def test_run_writes_outputs_and_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "circle"
    code = _exit_code(["run", str(SCENARIOS / "2r_circle.toml"), "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0
    payload = json.loads(captured.out)
    assert payload["passed"] is True and payload["solver"] == "poe"
    assert payload["frames"]["tool"]["max_position_error_m"] < 1e-6
    assert captured.err == ""  # quiet with --json
    for name in ("metrics.json", "log.npz", "path.png", "joints.png", "errors.png"):
        assert (out / name).stat().st_size > 0


def test_run_overrides_and_human_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(SCENARIOS / "tree_three_effectors.toml"), "--solver", "qp"]
    argv += ["--backend", "daqp", "--duration", "0.5", "--rate", "50", "--out", str(tmp_path)]
    argv += ["--no-plots"]
    assert _exit_code(argv) == 0
    text = capsys.readouterr().out
    assert "26 samples at 50 Hz" in text and "PASS" in text
    assert not (tmp_path / "path.png").exists()


def test_run_exit_1_when_tolerance_missed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (SCENARIOS / "2r_circle.toml").read_text()
    text = text.replace("max_position = 1e-3", "max_position = 1e-9")  # the qp tolerance
    p = tmp_path / "strict.toml"
    p.write_text(text)
    code = _exit_code(["run", str(p), "--solver", "qp", "--duration", "2", "--out", str(tmp_path)])
    assert code == 1
    assert "FAIL: tool: max_position" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("[frames.tool]", "[frames.gripper]", "frames.gripper"),
        ("duration = 20.0         # [s]\n", "", "duration"),
        ("rate = 10.0", 'rate = "ten"', "rate"),
        ("rate = 10.0", "rate = 0", "rate"),
    ],
)
def test_bad_scenario_exit_2_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, key: str
) -> None:
    text = (SCENARIOS / "2r_circle.toml").read_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    assert _exit_code(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{p}: {key}: " in err, err


def test_bad_backend_and_solver_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = str(SCENARIOS / "2r_circle.toml")
    assert _exit_code(["run", sc, "--backend", "nosuch", "--out", str(tmp_path)]) == 2
    assert "nosuch" in capsys.readouterr().err
    assert _exit_code(["run", sc, "--solver", "magic"]) == 2
    assert _exit_code(["compare", sc, "--solvers", "qp,magic"]) == 2


def test_compare_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = str(SCENARIOS / "tree_three_effectors.toml")
    code = _exit_code(["compare", sc, "--duration", "1", "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert code == 0
    header = text.splitlines()[0].split()
    assert header[-2:] == ["qp", "poe"]
    assert "E3 rms pos [m]" in text and "tolerance met" in text
    assert (tmp_path / "compare.txt").read_text().splitlines()[0].split()[-2:] == ["qp", "poe"]
    runs = json.loads((tmp_path / "compare.json").read_text())["runs"]
    assert runs["qp"]["mode"] == "differential" and runs["poe"]["mode"] == "newton"
    assert (tmp_path / "qp" / "metrics.json").exists() and (tmp_path / "poe" / "log.npz").exists()


def test_run_viz_streams_to_a_loopback_viewer(tmp_path: Path) -> None:
    """``--viz`` runs the scenario while a browser client receives the robot's poses."""
    import re
    import subprocess
    import sys
    import threading

    from viser_client import ViserClient

    cmd = [sys.executable, "-m", "treeik", "run", str(SCENARIOS / "2r_line.toml"), "--viz",
           "--port", "0", "--speed", "4", "--duration", "4", "--out", str(tmp_path),
           "--no-plots", "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        assert proc.stderr is not None
        for line in proc.stderr:
            m = re.search(r"open (http://[\d.]+:\d+)", line)
            if m:
                url = m.group(1)
                break
        assert url is not None and url.startswith("http://127.0.0.1:")
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep the pipe drained
        with ViserClient(url) as client:
            # the robot's link2 body swings as the tool runs along the line
            client.wait_for(lambda: len(client.pose_events("/robot/link2")) >= 5, timeout=20)
            moves = client.pose_events("/robot/link2")
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0
    assert len(moves) >= 5  # poses streamed while the run went (1 s of playback at speed 4)
    metrics = json.loads(out)
    assert metrics["frames"]["tool"]["max_position_error_m"] < 1e-6


def test_exit_codes_of_the_real_process_are_the_documented_ones(tmp_path: Path) -> None:
    """`treeik run` as a user runs it: 0 for a run that met its tolerance, 1 for one that ran
    and missed it (its outputs written all the same), 2 for bad input (one stderr line,
    nothing run); `--help` and docs/scenarios.md name each code, 130 too."""
    import subprocess
    import sys

    def treeik(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "treeik", *args],
            capture_output=True, text=True, timeout=300, cwd=tmp_path,
        )  # fmt: skip

    strict = tmp_path / "strict.toml"
    text = (SCENARIOS / "2r_circle.toml").read_text()
    strict.write_text(text.replace("max_position = 1e-3", "max_position = 1e-9"))
    common = ("--duration", "1", "--no-plots")
    passed = treeik("run", str(SCENARIOS / "2r_circle.toml"), *common, "--out", "pass")
    missed = treeik("run", str(strict), "--solver", "qp", *common, "--out", "miss")
    bad = treeik("run", str(SCENARIOS / "2r_circle.toml"), "--rate", "-5", "--out", "bad")
    assert (passed.returncode, missed.returncode, bad.returncode) == (0, 1, 2), bad.stderr
    assert "PASS" in passed.stdout and "FAIL: tool: max_position" in missed.stdout
    assert json.loads((tmp_path / "miss" / "metrics.json").read_text())["passed"] is False
    assert bad.stdout == "" and bad.stderr.count("\n") == 1 and "--rate" in bad.stderr
    assert not (tmp_path / "bad").exists()
    helped = " ".join(treeik("run", "--help").stdout.split())
    says = ("0 the run met the scenario's tolerance", "1 it ran and missed it", "2 bad input",
            "the outputs are written either way", "130 interrupted")  # fmt: skip
    assert [s for s in says if s not in helped] == []
    docs = (SCENARIOS.parent / "docs" / "scenarios.md").read_text()
    codes = re.findall(r"^\| (\d+) \| (\w+)", docs, flags=re.MULTILINE)
    assert codes == [("0", "the"), ("1", "the"), ("2", "bad"), ("130", "interrupted")]
