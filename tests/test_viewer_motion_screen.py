"""The motion viewer's first screen, as a client receives it, and what its counts say.

A retargeted 1 s walk on the bundled humanoid maps 17 source keypoints onto 15 robot frames
(each foot takes its ankle and its ball). The first screen shows the Motion and IK folders open,
the 15 per-frame folders closed inside one closed folder, and no scenario panel (it plays
scenario files, nothing a motion has). Checked over the wire with the real viser client.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from treeik.retarget import load_robot, retarget
from treeik.retarget.edits import Clip, load_clip
from treeik.retarget.output import write_outputs
from treeik.retarget.synth import make_clip
from treeik.viewer.drag import DragApp
from treeik.viewer.motion_view import MotionApp, summary_lines
from viser_client import ViserClient

TIMEOUT = 20.0  # [s]


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    res = retarget(make_clip("walk", "cmu", fps=30.0, duration=1.0).motion, load_robot("humanoid"))
    out = write_outputs(res, tmp_path_factory.mktemp("walk") / "walk", plots=False)
    return load_clip(out / "motion.npz")


@pytest.fixture(scope="module")
def app(clip: Clip) -> Iterator[MotionApp]:
    a = MotionApp(load_robot("humanoid"), clip, port=0)
    a.start()
    yield a
    a.stop()


def folders(c: ViserClient) -> dict[str, dict]:
    with c._cond:
        return {e.label: e.props for e in c.gui.values() if e.type == "GuiFolderMessage"}


def test_first_screen_opens_only_the_motion_and_ik_folders(app: MotionApp, clip: Clip) -> None:
    assert len(clip.mapped_frames) == 15 and len(clip.frame_names) == 17
    with ViserClient(app.url, timeout=TIMEOUT) as c:
        assert c.wait_for(lambda: "Save edited motion" in c.labels() and len(folders(c)) >= 18)
        f = folders(c)
        shown = {name for name, p in f.items() if p.get("visible", True)}
        opened = {name for name in shown if f[name].get("expand_by_default", True)}
        assert opened == {"Motion", "IK"}, opened
        assert "scenario" not in shown
        assert "frame tasks (15)" in shown
        assert sum(name.startswith("frame ") for name in shown) == 16  # 15 + their folder


def test_the_summary_names_each_count(app: MotionApp) -> None:
    first, second, _ = summary_lines(app, "treeik drag")
    assert "31 frames at 30 Hz (1.00 s)" in first, first
    assert "17 keypoints from the source on 15 robot frames, one gizmo each" in first, first
    assert "left_foot and right_foot carry 2" in first, first
    assert second.startswith("treeik drag: drag a gizmo to edit; Save writes ")


def test_the_drag_viewer_keeps_few_frames_open_and_its_scenario_panel() -> None:
    with DragApp("seed_tree", port=0, ghost=False) as a, ViserClient(a.url) as c:
        assert c.wait_for(lambda: {"frame E1", "frame E3", "scenario"} <= set(folders(c)))
        f = folders(c)
        for name in ("IK", "frame E1", "frame E2", "frame E3"):
            assert f[name].get("expand_by_default", True) and f[name].get("visible", True)
        assert f["scenario"].get("visible", True)
