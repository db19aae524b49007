"""Sole passes re-solve only the frames they change (:mod:`treeik.retarget.sole_windows`).

Real retargets of the shipped hop clip on the bundled humanoid; each pass's
:func:`~treeik.retarget.sole_windows.resolve` is watched (the real function runs, its input and
output are kept) to check what it leaves alone and how it joins.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from real_robots import T1  # a Booster T1 when TREEIK_T1_MJCF names one
from treeik.retarget import passes, sole_windows
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.quality import clip_poses
from treeik.retarget.samples import sample_clip
from treeik.solvers.qp import QPSolver

RESOLVE = sole_windows.resolve  # the real one, watched below
REPAIR = passes.repair_chatter  # likewise: the chatter repair after the passes
CORRECTIONS = passes.sole_corrections  # and the corrections of each pass
FIGURES = ("nonskating_share", "nonpenetration_share", "nonfloating_share", "feasibility_share")


@pytest.fixture(scope="module")
def hop():
    return load_motion(sample_clip("cmu_131_03_hop.bvh"))


def _watched(
    monkeypatch, hop, **settings: Any
) -> tuple[Any, list[dict[str, Any]], list[tuple[int, int]]]:
    """The retarget, each sole pass's input and output, and the windows the chatter repair
    edited after the passes."""
    calls: list[dict[str, Any]] = []
    repaired: list[tuple[int, int]] = []

    def watch(robot, old, windows, follow, first, speed, fps, feet):
        new, solved, changed = RESOLVE(robot, old, windows, follow, first, speed, fps, feet)
        calls.append(dict(old=old.copy(), new=new, solved=solved, changed=changed, speed=speed,
                          fps=fps))  # fmt: skip
        return new, solved, changed

    def watch_repair(*args: Any) -> tuple[np.ndarray, Any]:
        out, repair = REPAIR(*args)
        repaired.extend(repair.windows)
        return out, repair

    monkeypatch.setattr(sole_windows, "resolve", watch)
    monkeypatch.setattr(passes, "repair_chatter", watch_repair)
    return retarget(hop, "humanoid", **settings), calls, repaired


def test_changed_windows_start_early_and_merge() -> None:
    moved = np.zeros(40, dtype=bool)
    moved[[1, 2, 10, 11, 12, 15, 30]] = True
    assert sole_windows.changed_windows(moved, lead=2) == [(0, 3), (8, 16), (28, 31)]
    assert sole_windows.changed_windows(np.zeros(5, dtype=bool)) == []


def test_frames_outside_the_windows_keep_their_qpos_and_the_edges_do_not_step(
    monkeypatch, hop
) -> None:
    """Each sole pass leaves the frames it does not change (solve or blend) bit-equal to the
    last pass's, solves fewer than all of them, and every window edge and blended frame is a
    step within the solver's speed limits (per DoF, |Δq| per frame ≤ limit × dt)."""
    r, calls, repaired = _watched(monkeypatch, hop, collision=None)
    robot = load_robot("humanoid")
    assert len(calls) == 2  # the two sole passes
    T = r.qpos.shape[0]
    for c in calls:
        old, new, solved, changed = c["old"], c["new"], c["solved"], c["changed"]
        assert 0 < solved.sum() < T and np.all(changed >= solved)
        assert np.array_equal(new[~changed], old[~changed])  # bit-equal
        edges = np.flatnonzero(np.diff(changed.astype(np.int8)) != 0)  # t: t and t + 1 differ
        assert edges.size > 0
        blended = np.flatnonzero(changed & ~solved)  # the blends and the frame after each
        steps = np.unique(np.concatenate([edges, blended - 1, blended]))
        steps = steps[(steps >= 0) & (steps < T - 1)]
        v = sole_windows.velocities(robot, new[steps], new[steps + 1], 1.0 / c["fps"])
        assert np.all(np.abs(v) <= c["speed"] * (1.0 + 1e-9)), np.abs(v).max()
    # the result is the last pass's, but for the windows the chatter repair edited after it
    kept = np.ones(T, dtype=bool)
    for a, b in repaired:
        kept[a:b] = False
    assert np.array_equal(calls[-1]["new"][kept], r.qpos[kept])
    assert kept.sum() >= 0.95 * T


@pytest.mark.parametrize("collision", [None, "self"])
def test_windowed_passes_match_the_whole_clip_resolved(monkeypatch, hop, collision) -> None:
    """The quality figures of windowed passes equal those of passes that solve every frame
    again (CHANGE_TOL_M below 0: one window, the whole clip) within 0.5 percentage points, the
    chatter within 3 frames, the limb angle within 0.1 degree and the keypoints within 1 mm; and
    the windowed passes solve fewer frames."""
    # two passes each (a third runs only while the soles are not settled: it may in one only)
    windowed, calls, _ = _watched(monkeypatch, hop, collision=collision, sole_passes=2)
    monkeypatch.setattr(sole_windows, "CHANGE_TOL_M", -1.0)
    whole, whole_calls, _ = _watched(monkeypatch, hop, collision=collision, sole_passes=2)
    a, b = windowed.metrics, whole.metrics
    for figure in FIGURES:
        assert a[figure] == pytest.approx(b[figure], abs=0.005), figure
    assert abs(a["chatter_share"] - b["chatter_share"]) * a["frames"] <= 3
    assert a["limb_angle_mean_deg"] == pytest.approx(b["limb_angle_mean_deg"], abs=0.1)
    assert a["keypoint_rms_m"] == pytest.approx(b["keypoint_rms_m"], abs=0.001)
    assert len(calls) == len(whole_calls) == 2
    assert all(c["solved"].all() for c in whole_calls)
    solved = sum(int(c["solved"].sum()) for c in calls)
    assert solved < 0.95 * sum(int(c["solved"].sum()) for c in whole_calls)


def test_a_first_solve_without_the_limit_is_solved_again_whole(monkeypatch, hop) -> None:
    """With the collision limit, the clip's first solve runs without it (one track of the
    frames after the first on :meth:`~treeik.solvers.qp.QPSolver.without_collision`'s solver)
    and the first sole pass solves every frame again with it: no frame out is the first
    solve's, which self-penetrates where the result does not."""
    rows: list[tuple[bool, int]] = []  # per follow call: with the limit?, its frames
    real = QPSolver.follow

    def follow(self, track, *args: Any, **kwargs: Any) -> np.ndarray:
        rows.append((self.collision is not None, len(track)))
        return real(self, track, *args, **kwargs)

    monkeypatch.setattr(QPSolver, "follow", follow)
    r, calls, _ = _watched(monkeypatch, hop)
    T = r.qpos.shape[0]
    assert [n for limited, n in rows if not limited] == [T - 1]  # the first solve, only
    assert calls[0]["solved"].all() and len(calls) >= 2
    assert not np.any(np.all(r.qpos == calls[0]["old"], axis=1))
    first = clip_poses(r.model, calls[0]["old"]).self_frames
    out = clip_poses(r.model, r.qpos).self_frames
    assert first is not None and out is not None
    assert first.sum() > 0.1 * T and out.sum() == 0 == r.metrics["self_penetration_frames"]
    # without the limit the first solve is the passes' start, joined back onto (no whole pass)
    rows.clear()
    r, calls, _ = _watched(monkeypatch, hop, collision=None)
    assert all(not limited for limited, _ in rows) and not calls[0]["solved"].all()


def test_with_faults_keeps_the_windows_a_fault_is_in() -> None:
    faults = np.zeros(40, dtype=bool)
    faults[[5, 31]] = True
    windows = [(0, 3), (4, 6), (8, 16), (28, 32)]
    assert sole_windows.with_faults(windows, faults) == ([(4, 6), (28, 32)], [(0, 3), (8, 16)])
    assert sole_windows.with_faults(windows, np.zeros(40, dtype=bool)) == ([], windows)


def _late_watched(
    monkeypatch, hop, robot: str = "humanoid"
) -> tuple[Any, list[np.ndarray], list[list[tuple[int, int]]]]:
    """The retarget (the bundled humanoid by default, collision on: three sole passes), each
    pass's fault frames (:func:`~treeik.retarget.feet.fault_frames` of what it corrects) and
    its windows."""
    faults: list[np.ndarray] = []
    windows: list[list[tuple[int, int]]] = []

    def watch_corrections(*args: Any, **kwargs: Any) -> Any:
        out = CORRECTIONS(*args, **kwargs)
        faults.append(out[2])  # the fault frames it returns
        return out

    def watch(robot, old, wins, *rest):
        windows.append(list(wins))
        return RESOLVE(robot, old, wins, *rest)

    monkeypatch.setattr(passes, "sole_corrections", watch_corrections)
    monkeypatch.setattr(sole_windows, "resolve", watch)
    return retarget(hop, robot), faults, windows


def test_late_passes_resolve_only_the_windows_with_a_fault(monkeypatch, hop) -> None:
    """A pass after the two that always run re-solves only the windows with a frame where a
    foot floats, skates or is in the floor: the figures are no more than 0.1 percentage points
    below those of late passes that re-solve every window their targets moved in (the chatter
    at most 1 frame more, the limb angle within 0.02 degree), with fewer frames solved."""
    late, faults, windows = _late_watched(monkeypatch, hop)
    assert len(windows) == 3  # the two passes that always run and one late pass
    assert windows[2] and all(faults[2][a:b].any() for a, b in windows[2])
    monkeypatch.setattr(sole_windows, "with_faults", lambda w, f: (w, []))  # every window
    every, every_faults, every_windows = _late_watched(monkeypatch, hop)
    assert len(every_windows) == 3 and windows[:2] == every_windows[:2]
    assert any(not every_faults[2][a:b].any() for a, b in every_windows[2])  # some left now
    a, b = late.metrics, every.metrics
    for figure in FIGURES:
        assert a[figure] >= b[figure] - 0.001, figure
    assert a["chatter_frames"] <= b["chatter_frames"] + 1
    assert a["limb_angle_mean_deg"] == pytest.approx(b["limb_angle_mean_deg"], abs=0.02)
    frames = [sum(y - x for x, y in w[2]) for w in (windows, every_windows)]
    assert frames[0] < frames[1]


@pytest.mark.skipif(T1 is None, reason="TREEIK_T1_MJCF names no Booster T1 MJCF")
def test_late_passes_correct_only_near_their_faults(monkeypatch, hop) -> None:
    """A late pass corrects the targets only near its fault frames
    (:func:`~treeik.retarget.feet.near_faults`; a shift through the whole run that reaches
    them): on a Booster T1 (three passes) fewer frames solved again in the late pass than with
    its corrections everywhere (GMR's t1_mocap: 552 against 738 frames in its windows), every
    figure no more than 0.1 percentage points below (chatter at most 1 frame more, limb angle
    within 0.02 degree)."""
    runs = []
    for weights in (passes.near_faults, lambda f, fps: np.ones(f.shape[0])):
        monkeypatch.setattr(passes, "near_faults", weights)
        runs.append(_late_watched(monkeypatch, hop, str(T1)))
    (near, _, windows), (every, _, every_windows) = runs
    assert len(windows) == len(every_windows) == 3 and windows[:2] == every_windows[:2]
    frames = [sum(b - a for a, b in w[2]) for w in (windows, every_windows)]
    assert frames[0] < 0.9 * frames[1], frames
    a, b = near.metrics, every.metrics
    for figure in FIGURES:
        assert a[figure] >= b[figure] - 0.001, figure
    assert a["chatter_frames"] <= b["chatter_frames"] + 1
    assert a["limb_angle_mean_deg"] == pytest.approx(b["limb_angle_mean_deg"], abs=0.02)
