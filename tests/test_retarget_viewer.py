"""The retargeting viewer: edits of a retargeted clip (blend, re-solve, save) and the viewer.

The edit logic (:mod:`treeik.retarget.edits`) is tested without a server, with numbers: the
pulled frame reaches the pull, frames outside the window are untouched, joint limits hold. The
viewer is tested server side (timeline, an edit through the gizmo path, Save) and once in a real
browser (Debian's Chromium under Playwright): the page shows the timeline and a keyboard scrub
of its frame slider moves the robot, read back from the server's state.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from treeik.cli import main
from treeik.errors import MotionError, TreeikError
from treeik.retarget import load_robot, retarget
from treeik.retarget.edits import (
    Clip,
    Edit,
    EditSolver,
    cosine_weights,
    load_clip,
    save_edited,
)
from treeik.retarget.output import write_outputs
from treeik.retarget.synth import make_clip
from viser_client import require_browser, wait_until

FPS = 30.0
T0 = 15  # the edited frame
HAND = "left_hand"


@pytest.fixture(scope="module")
def clip_and_model(tmp_path_factory) -> tuple[Clip, object]:
    """A 1 s walk at 30 Hz retargeted onto the bundled humanoid, as ``motion.npz``."""
    res = retarget(make_clip("walk", "cmu", fps=FPS, duration=1.0).motion, load_robot("humanoid"))
    out = write_outputs(res, tmp_path_factory.mktemp("walk") / "walk", plots=False)
    return load_clip(out / "motion.npz"), res.model


@pytest.fixture(scope="module")
def editor(clip_and_model) -> EditSolver:
    clip, model = clip_and_model
    return EditSolver(model, clip.fps, clip.mapped_frames)


def test_cosine_weights() -> None:
    w = cosine_weights(11, 5, 4.0)
    assert w[5] == 1.0 and w[3] == pytest.approx(0.5) and w[7] == pytest.approx(0.5)
    assert np.all(w[:2] == 0.0) and np.all(w[9:] == 0.0) and w[2] == pytest.approx(0.1464, 1e-3)


def test_a_pulled_hand_reaches_the_pull_and_the_rest_of_the_clip_is_untouched(
    clip_and_model, editor
) -> None:
    clip, model = clip_and_model
    goal = editor.pose(clip.qpos[T0], HAND)
    goal[:3, 3] += [0.05, 0.05, 0.10]
    res = editor.apply(clip.qpos, Edit(HAND, T0, goal, window_s=0.25))
    assert res.position_error < 1e-3  # [m] (measured 0.05 mm)
    assert (res.lo, res.hi) == (T0 - 7, T0 + 8)  # ±0.25 s at 30 Hz: |t - t0| < 7.5 frames
    outside = np.r_[0 : res.lo, res.hi : clip.n_frames]
    assert np.abs(res.qpos[outside] - clip.qpos[outside]).max() <= 1e-12
    lo, hi = model.lower_upper()
    assert np.all(res.qpos >= lo - 1e-9) and np.all(res.qpos <= hi + 1e-9)
    assert np.all(np.isfinite(res.qpos))
    # The other mapped frames hold (feet, pelvis, head, the other arm) against the posture
    # task's pull (measured 0.03 mm on the 120 Hz walk); the elbow gives way.
    held = editor.held(HAND)
    assert "left_forearm" not in held and {"pelvis", "left_foot", "right_hand"} <= set(held)
    for f in held:
        moved = editor.pose(res.qpos[T0], f)[:3, 3] - editor.pose(clip.qpos[T0], f)[:3, 3]
        assert np.linalg.norm(moved) < 5e-4, f
    # The blend: the hand's offset follows the cosine weights across the window.
    w = cosine_weights(clip.n_frames, T0, 0.25 * FPS)
    for t in range(res.lo, res.hi):
        offset = editor.pose(res.qpos[t], HAND)[:3, 3] - editor.pose(clip.qpos[t], HAND)[:3, 3]
        assert np.allclose(offset, w[t] * np.array([0.05, 0.05, 0.10]), atol=1e-3), t
    # The edit fades out: the joints move little at the window's ends, and no joint steps
    # further between two frames than the clip's own fastest step (a joint flipping to another
    # branch of the arm from one frame to the next would).
    change = np.abs(res.qpos - clip.qpos).max(axis=1)
    assert max(change[res.lo], change[res.hi - 1]) < 0.1 * change[T0]
    hinge = slice(7, None)  # after the floating base
    step = np.abs(np.diff(res.qpos[:, hinge], axis=0)).max()
    assert step <= 1.05 * np.abs(np.diff(clip.qpos[:, hinge], axis=0)).max()


def test_a_full_pose_edit_reaches_position_and_orientation(clip_and_model, editor) -> None:
    """A pose the left arm's six joints can reach (from a changed arm), orientation edited."""
    clip, model = clip_and_model
    q = clip.qpos[T0].copy()
    for name, delta in (
        ("left_shoulder_pitch", -0.3),
        ("left_elbow", 0.4),
        ("left_wrist_roll", 0.3),
    ):
        j = next(j for j in model.joints if j.name == name)
        q[j.qpos_adr] += delta
    goal = editor.pose(q, HAND)
    res = editor.apply(clip.qpos, Edit(HAND, T0, goal, window_s=0.2, orientation=True))
    assert res.position_error < 1e-3 and res.rotation_error < 1e-2
    lo, hi = model.lower_upper()
    assert np.all(res.qpos >= lo - 1e-9) and np.all(res.qpos <= hi + 1e-9)


def test_bad_edits_are_refused_by_name(clip_and_model, editor) -> None:
    clip, _ = clip_and_model
    T = np.eye(4)
    n = clip.n_frames
    with pytest.raises(TreeikError, match=f"frames 0..{n - 1}"):
        editor.apply(clip.qpos, Edit(HAND, n, T))
    with pytest.raises(TreeikError, match="not a mapped frame"):
        editor.apply(clip.qpos, Edit("nope", 3, T))
    T[0, 3] = np.nan
    with pytest.raises(TreeikError):
        editor.apply(clip.qpos, Edit(HAND, 3, T))


def test_save_writes_the_edited_clip_and_its_edits(clip_and_model, editor, tmp_path) -> None:
    clip, _ = clip_and_model
    goal = editor.pose(clip.qpos[T0], HAND)
    goal[:3, 3] += [0.0, 0.0, 0.08]
    edit = Edit(HAND, T0, goal)
    res = editor.apply(clip.qpos, edit)
    points = editor.move_points(clip, res.qpos)
    npz, js = save_edited(clip, res.qpos, [edit], tmp_path, robot_points=points)
    assert (npz.name, js.name) == ("motion_edited.npz", "motion_edited.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == [js.name, npz.name]  # no temp left
    back = load_clip(npz)
    assert np.array_equal(back.qpos, res.qpos) and back.fps == clip.fps
    assert back.frame_names == clip.frame_names and np.array_equal(back.keypoints, clip.keypoints)
    # Robot points move with their frames: rows outside the window are the original ones, and
    # the hand's point keeps its place in the hand's frame (it is fixed to the hand).
    k = clip.frame_names.index(HAND)
    assert np.array_equal(back.robot_points[: res.lo], clip.robot_points[: res.lo])
    assert np.linalg.norm(back.robot_points[T0, k] - clip.robot_points[T0, k]) > 0.05

    def local(q: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.linalg.solve(editor.pose(q, HAND), np.append(p, 1.0))[:3]

    before = local(clip.qpos[T0], clip.robot_points[T0, k])
    assert np.allclose(local(res.qpos[T0], back.robot_points[T0, k]), before, atol=1e-9)
    doc = json.loads(js.read_text())
    assert doc["edits"][0]["frame"] == HAND and doc["edits"][0]["index"] == T0
    assert doc["edits"][0]["position"] == pytest.approx(goal[:3, 3].tolist())
    with pytest.raises(TreeikError, match="shape"):
        save_edited(clip, res.qpos[:3], [edit], tmp_path / "x", name="bad")
    assert not (tmp_path / "x").exists()


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    return int(code), capsys.readouterr().err.strip().splitlines()


def test_a_file_that_is_not_a_retargeted_motion_is_refused(tmp_path, capsys) -> None:
    bad = tmp_path / "m.npz"
    np.savez(bad, qpos=np.zeros((3, 2)))
    with pytest.raises(MotionError, match="missing fps"):
        load_clip(bad)
    code, err = run_cli(["drag", "humanoid", "--motion", str(bad), "--port", "0"], capsys)
    assert code == 2 and len(err) == 1 and "missing fps" in err[0]


def test_a_clip_for_another_robot_is_refused(clip_and_model, capsys) -> None:
    clip, _ = clip_and_model
    code, err = run_cli(["drag", "seed_tree", "--motion", str(clip.path), "--port", "0"], capsys)
    assert code == 2 and len(err) == 1 and "retargeted for joints" in err[0]


# ---------------------------------------------------------------------- the viewer
@pytest.fixture
def app(clip_and_model, tmp_path) -> Iterator[object]:
    from treeik.viewer.motion_view import MotionApp

    clip, model = clip_and_model
    a = MotionApp(model, clip, port=0, out_dir=tmp_path)
    a.start()
    yield a
    a.stop()


def test_the_viewer_scrubs_edits_and_saves(app, clip_and_model, tmp_path) -> None:
    clip, _ = clip_and_model
    parent = app.parents[clip.frame_names.index(HAND)]  # the bones follow the body tree
    assert clip.frame_names[parent] == "left_forearm"
    g = app.gui
    assert {"play", "frame", "speed", "loop", "overlay", "gizmo", "save"} <= set(g)
    assert [f for f, h in app.app.gizmos.items() if h.visible] == [HAND]  # a hand's, first
    g["gizmo"].value = "right_foot"
    assert [f for f, h in app.app.gizmos.items() if h.visible] == ["right_foot"]
    assert app.app.gizmos["right_foot"].disable_rotations  # position-only edits: no rings
    g["orientation"].value = True
    assert not app.app.gizmos["right_foot"].disable_rotations and app.edit_orientation
    g["orientation"].value = False
    g["frame"].value = 20  # as a client's slider message does: the callback seeks
    assert app.frame == 20 and np.array_equal(app.q, clip.qpos[20])
    assert np.allclose(app.source_points(), clip.keypoints[20] + [0, app.side_offset, 0])
    g["overlay"].value = True
    assert np.allclose(app.source_points(), clip.keypoints[20])
    # A drag through the gizmo path: start hands the robot to the live loop, end re-solves.
    h = app.app.gizmos[HAND]
    goal = np.asarray(h.position) + np.array([0.0, 0.0, 0.1])
    for phase, p in (("start", h.position), ("update", goal), ("end", goal)):
        h.position = p
        event = viser.TransformControlsEvent(client=None, client_id=None, target=h, phase=phase)
        app.app.gizmo_callbacks[HAND](event)
        app._on_gizmo(HAND, phase)
    assert app.wait_edits(60.0)
    assert len(app.edits) == 1 and "mm from the pull" in app.status
    assert np.linalg.norm(app.editor.pose(app.q, HAND)[:3, 3] - goal) < 1e-3
    assert np.array_equal(app.q, app.qpos[20])  # the robot shows the edited frame, held
    time.sleep(0.2)  # the live loop ticks on: the held robot does not move
    assert np.array_equal(app.q, app.qpos[20])
    g["save"].value = True  # a click
    assert (tmp_path / "motion_edited.npz").is_file() and app.saved is not None
    assert np.array_equal(load_clip(tmp_path / "motion_edited.npz").qpos, app.qpos)
    # Play: the frame advances with wall time (no rate asserted), looping over the clip.
    app.set_speed(4.0)
    app.play(True)
    assert wait_until(lambda: app.frame != 20, 10.0)
    app.play(False)


@pytest.mark.browser
def test_the_page_shows_the_timeline_and_a_scrub_moves_the_robot(app, clip_and_model) -> None:
    require_browser()
    from playwright.sync_api import sync_playwright

    from viser_client import CHROMIUM, CHROMIUM_ARGS

    clip, _ = clip_and_model
    last = clip.n_frames - 1
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        try:
            page = browser.new_page(viewport={"width": 960, "height": 600})
            page.goto(app.url)
            assert wait_until(lambda: len(app.server.get_clients()) == 1, 60), (
                "browser never connected"
            )
            for label in ("Play / pause", "speed [×]", "loop", "Save edited motion"):
                page.get_by_text(label, exact=True).first.wait_for(timeout=90_000)
            thumb = page.locator(f'[role="slider"][aria-valuemax="{last}"]')
            thumb.first.wait_for(timeout=90_000)
            assert thumb.count() == 1  # the frame slider, and only it
            assert app.frame == 0
            # SwiftShader's first drawing of the humanoid blocks the page's main thread for
            # 20-30 s on 2 loaded cores: a generous timeout, not a timed assertion.
            thumb.evaluate("e => e.focus()", timeout=180_000)
            page.keyboard.press("End")  # the slider sends its new value to the server
            assert wait_until(lambda: app.frame == last, 20), f"frame {app.frame}"
            assert np.array_equal(app.q, clip.qpos[last])
            assert np.abs(clip.qpos[last] - clip.qpos[0]).max() > 0.1  # the robot moved
            page.keyboard.press("Home")
            assert wait_until(lambda: app.frame == 0, 20)
            assert np.array_equal(app.q, clip.qpos[0])
        finally:
            browser.close()
