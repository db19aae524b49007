"""Scenario names resolve the same everywhere, and ``treeik list`` shows them.

One resolver (:func:`treeik.resources.scenario_path`): a path that exists, else a bundled name,
else one line listing the closest bundled names; a missing ``scenarios/NAME.toml`` whose NAME is
bundled says to pass the name; a path that is not a regular file says what it is. Used by
``load_scenario``, ``treeik run`` / ``compare``, ``treeik drag --scenario``,
``DragApp.play_scenario`` and the viewer's scenario field.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import interrupt, running_cli, wait_line
from treeik.errors import ScenarioError
from treeik.resources import bundled_models, bundled_scenarios, scenarios_dir
from treeik.scenario import load_scenario
from treeik.viewer.drag import DragApp
from viser_client import ViserClient

TIMEOUT = 20.0  # [s]


@pytest.fixture
def elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working folder outside the repository, as a pip user's."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def one_line(fn, *words: str) -> str:  # type: ignore[no-untyped-def]
    with pytest.raises(ScenarioError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)
    return msg


def test_load_scenario_takes_a_bundled_name(elsewhere: Path) -> None:
    folder = scenarios_dir()
    assert folder is not None
    for spec in ("2r_circle", "2r_circle.toml"):
        sc = load_scenario(spec)
        assert sc.name == "2r_circle" and sc.path == folder / "2r_circle.toml"
        assert sc.duration == pytest.approx(20.0)


def test_an_existing_path_comes_before_the_bundled_name(elsewhere: Path) -> None:
    text = (scenarios_dir() / "2r_circle.toml").read_text()  # type: ignore[operator]
    (elsewhere / "2r_circle.toml").write_text(text.replace('name = "2r_circle"', 'name = "mine"'))
    assert load_scenario("2r_circle.toml").name == "mine"
    assert load_scenario("2r_circle").name == "2r_circle"  # no file named that: the bundled one


def test_unknown_names_and_repo_paths_outside_a_clone_say_what_to_type(elsewhere: Path) -> None:
    msg = one_line(lambda: load_scenario("2r_circl"), "2r_circl: scenario file not found")
    assert msg.split("closest first: ")[1].startswith("2r_circle, "), msg
    assert "treeik list scenarios" in msg
    one_line(
        lambda: load_scenario("scenarios/2r_circle.toml"),
        "scenarios/2r_circle.toml: scenario file not found",
        "2r_circle is a bundled scenario: pass its name (2r_circle)",
    )
    one_line(lambda: load_scenario("scenarios/nope.toml"), "scenarios/nope.toml", "not found")


def test_a_path_that_is_not_a_regular_file_says_what_it_is(elsewhere: Path) -> None:
    os.mkfifo(elsewhere / "pipe.toml")  # opening it would block for ever
    t0 = time.perf_counter()
    one_line(lambda: load_scenario("/dev/zero"), "/dev/zero: a character device, not a scenario")
    one_line(lambda: load_scenario(elsewhere), "a directory, not a scenario file")
    one_line(lambda: load_scenario("pipe.toml"), "pipe.toml: a named pipe, not a scenario file")
    assert time.perf_counter() - t0 < 1.0


def test_drag_app_plays_a_bundled_name(elsewhere: Path) -> None:
    with DragApp("planar_2r", port=0, ghost=False, scenario="2r_circle") as app:
        assert app.gui["scenario"].value == "2r_circle"
        app.play_scenario("2r_square", speed=50.0)
        deadline = time.perf_counter() + TIMEOUT
        while app.playing and time.perf_counter() < deadline:
            time.sleep(0.05)
        assert app.scenario_state.startswith("done 2r_square"), app.scenario_state


def deep_toml(path: Path, depth: int = 3000) -> Path:
    path.write_text("x = " + "[" * depth + "]" * depth + "\n")
    return path


def test_the_viewer_scenario_field_reports_any_load_error_in_one_line(
    elsewhere: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Typed into the field and played through the real client: the status read-out gets one
    line naming the problem; nothing reaches stderr but viser's banner; the viewer runs on."""
    deep = deep_toml(elsewhere / "deep.toml")
    cases = [
        ("/dev/zero", "/dev/zero: a character device, not a scenario file"),
        ("2r_circl", "closest first: 2r_circle"),
        ("scenarios/2r_line.toml", "2r_line is a bundled scenario: pass its name"),
        (str(deep), str(deep)),
        ("2r_line", "playing"),
    ]
    with DragApp("planar_2r", port=0, ghost=False) as app, ViserClient(app.url) as c:
        assert c.wait_for(lambda: "scenario file" in c.labels())
        for text, expected in cases:
            c.set_value("scenario file", text)
            assert c.wait_for(lambda t=text: app.gui["scenario"].value == t)
            before = app.scenario_state
            c.click("Play / pause scenario")
            assert c.wait_for(lambda b=before: app.scenario_state != b, TIMEOUT), text
            state = app.scenario_state
            assert expected in state and "\n" not in state and len(state) < 400, (text, state)
        app.stop_scenario()
        assert app.running
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Error" not in err, err


def treeik(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        check=False,
    )


def test_treeik_list_shows_every_bundled_model_and_scenario(tmp_path: Path) -> None:
    out = treeik("list", cwd=tmp_path)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    listed = [ln.split()[0] for ln in out.stdout.splitlines() if ln.startswith("  ")]
    assert listed == bundled_models() + bundled_scenarios()
    assert len(bundled_models()) >= 3 and len(bundled_scenarios()) >= 12
    row = next(ln for ln in out.stdout.splitlines() if ln.split()[:1] == ["2r_circle"])
    assert row.split()[1] == "planar_2r" and "circle" in row
    only = treeik("list", "models", cwd=tmp_path)
    assert only.returncode == 0
    assert [ln.strip() for ln in only.stdout.splitlines()[1:]] == bundled_models()
    helped = treeik("list", "--help", cwd=tmp_path)
    assert helped.returncode == 0 and "bundled" in helped.stdout
    bad = treeik("list", "robots", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_cli_drag_and_run_take_bundled_names_from_anywhere(tmp_path: Path) -> None:
    with running_cli("drag", "planar_2r", "--scenario", "2r_circle", "--port", "0") as (p, ln):
        wait_line(ln, r"open http://127\.0\.0\.1:\d+")
        interrupt(p)
    out = treeik("run", "scenarios/2r_circle.toml", "--no-plots", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        "treeik run: error: scenarios/2r_circle.toml: scenario file not found; 2r_circle is a "
        "bundled scenario: pass its name (2r_circle) instead of a path"
    ]
    assert not (tmp_path / "runs").exists()
