"""bundled_map tries the bundled maps in turn: a candidate that misses a frame builds no error
message (difflib's closest names), while a frame that is truly missing still says them."""

from __future__ import annotations

import sys
from collections.abc import Callable
from importlib import resources
from types import FrameType
from typing import Any

import pytest

from test_automap import generate
from treeik.errors import FrameNotFoundError
from treeik.model import load_model
from treeik.retarget.automap import default_map
from treeik.retarget.mapping import (
    DIALECTS,
    MapError,
    bundled_map,
    bundled_maps,
    load_map,
    parse_map,
)
from treeik.retarget.pipeline import load_robot


def _difflib_calls(work: Callable[[], Any]) -> tuple[Any, int]:
    """``work()``'s result and how many Python calls it made into the difflib module (counted
    by a profile hook: nothing is patched)."""
    calls = [0]

    def hook(frame: FrameType, event: str, arg: object) -> None:
        if event == "call" and frame.f_code.co_filename.endswith("difflib.py"):
            calls[0] += 1

    sys.setprofile(hook)
    try:
        out = work()
    finally:
        sys.setprofile(None)
    return out, calls[0]


def _cmu_joints() -> list[str]:
    return list(DIALECTS["cmu"])


def test_a_candidate_that_misses_builds_no_suggestions() -> None:
    """On the bundled humanoid, gymnasium's map is tried first and misses a frame; the
    humanoid's is returned, and nothing ran in difflib (before: a ratio per model name)."""
    robot = load_robot("humanoid")
    first = bundled_maps()[0]
    assert first == "gymnasium_humanoid.cmu"
    names = {n for kind in ("site", "body", "geom") for n in robot.names(kind)}
    path = resources.files("treeik.retarget") / "maps" / f"{first}.toml"
    frames = [k.frame for k in load_map(str(path)).keypoints]
    missing = [f for f in frames if ":" not in f and f not in names]  # plain names: any kind
    assert missing  # the first candidate misses
    m, calls = _difflib_calls(lambda: bundled_map(robot, _cmu_joints()))
    assert m.robot == "humanoid"
    assert calls == 0

    def missed() -> None:
        with pytest.raises(FrameNotFoundError):
            robot.frame(missing[0])

    _, seen = _difflib_calls(missed)
    assert seen > len(names)  # the hook sees them: a message's suggestions, a ratio per name
    assert robot.find_frame(missing[0]) is None and robot.find_frame("") is None
    assert robot.find_frame("left_foot") == robot.frame("left_foot")


def test_no_candidate_fits_then_the_automatic_map_without_suggestions(tmp_path: Any) -> None:
    """A generated humanoid (random link names): every bundled map misses, bundled_map says so
    in one line, and default_map moves on to the automatic map; neither runs difflib."""
    path = tmp_path / "gen.xml"
    path.write_text(generate(3, free=True).xml)
    robot = load_model(path)

    def refused() -> str:
        with pytest.raises(MapError, match="no bundled cmu map fits model") as err:
            bundled_map(robot, _cmu_joints())
        return str(err.value)

    text, calls = _difflib_calls(refused)
    assert calls == 0
    assert "\n" not in text
    m, calls = _difflib_calls(lambda: default_map(robot, _cmu_joints(), announce=False))
    assert calls == 0
    assert len(m.keypoints) >= 10


def test_a_missing_frame_still_lists_the_closest_names_first() -> None:
    """The messages of a frame that is not there, unchanged: the model's names closest first."""
    robot = load_robot("humanoid")
    with pytest.raises(FrameNotFoundError) as err:
        robot.frame("left_fot")
    text = str(err.value)
    assert text.startswith(
        "unknown frame 'left_fot' in model 'humanoid'; valid sites, bodies or geoms: left_foot, "
    )
    with pytest.raises(FrameNotFoundError, match=r"^unknown frame 'site:left_fot' .*; valid "
                       r"sites: left_foot, "):  # fmt: skip
        robot.frame("site:left_fot")
    with pytest.raises(FrameNotFoundError, match="must be a non-empty string"):
        robot.frame("")
    bad = parse_map({"keypoints": [{"frame": "left_fot", "source": "LeftFoot"}]}, "bad.toml")
    with pytest.raises(MapError, match=r"^bad.toml: keypoints\[0\].frame: unknown frame "
                       r"'left_fot' in model 'humanoid'; valid sites, bodies or geoms: "
                       r"left_foot, "):  # fmt: skip
        bad.check(robot, ["LeftFoot"])
