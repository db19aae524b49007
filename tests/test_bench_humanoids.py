"""The bench's humanoids section (issue 23 item 5): the real CMU hop clip on several humanoids,
judged on their geometry against issue 23's targets, next to a GMR-style loop on stock mink.

The section runs for real (the ``treeik bench`` command in a new process, cut clip, quick
sizes); the GMR-style peer is checked against treeik's own targets and stock
``mink.solve_ik``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import mink
import numpy as np
import pytest

from treeik.bench import humanoids, report_humanoids
from treeik.bench.config import BenchConfig
from treeik.bench.peers import GMR_DAMPING, GMR_LM_DAMPING, GMR_MAX_ITER, GmrStyleLoop
from treeik.model import load_model
from treeik.retarget import load_motion, retarget
from treeik.retarget.samples import sample_clip

ARGV = [sys.executable, "-m", "treeik", "bench", "--quick", "--no-progress"]
FIGURES = (
    "keypoint_rms_m",
    "nonpenetration_share",
    "nonfloating_share",
    "nonskating_share",
    "feasibility_share",
    "self_penetration_frames",
    "chatter_share",
    "limb_angle_mean_deg",
    "limb_angle_p95_deg",
    "limit_violations",
    "loop_fps",
    "track_fps",
    "end_to_end_fps",
    "first_call_s",
    "gmr_fps",
    "ratio_over_gmr",
    "loop_cpu_fps",
    "gmr_cpu_fps",
    "ratio_over_gmr_cpu",
    "solves_per_frame",
    "target_rms_m",
    "treeik_target_rms_m",
)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """``treeik bench --quick --only humanoids --robot models/humanoid.xml`` in a new process:
    the quick config's 1 s of the hop clip, stderr a pipe."""
    root = tmp_path_factory.mktemp("humanoids")
    out, js = root / "b.md", root / "b.json"
    robot = load_model("humanoid").path
    proc = subprocess.run(
        [*ARGV, "--only", "humanoids", "--robot", str(robot), "--out", str(out), "--json", str(js)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=root,
    )
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads(js.read_text()), out.read_text()


def test_the_section_runs_alone_and_every_row_carries_every_figure(quick):
    proc, results, md = quick
    assert results["sections"] == ["humanoids"] and proc.stderr == ""
    assert "--robot" in results["command"]
    printed = proc.stdout.splitlines()  # the section's targets, after the others
    assert any(line.startswith("gmr_speed       not measured") for line in printed)
    assert any(line.startswith("limits          ") for line in printed)
    sec = results["humanoids"]
    assert sec["clip"] == "cmu_131_03_hop.bvh" and sec["clip_s"] == pytest.approx(1.0, abs=0.02)
    rows = sec["rows"]
    labels = [(r["robot"], r["map"]) for r in rows]
    assert labels[:2] == [("humanoid", "bundled"), ("humanoid", "automatic")]
    assert ("humanoid.xml", "automatic") in labels  # the --robot row
    assert labels[0] != labels[1] and rows[0]["map_source"] != rows[1]["map_source"]
    for r in rows:
        assert r["frames"] == 121 and r["collision"] is False
        for key in FIGURES:
            assert isinstance(r[key], (int, float)) and math.isfinite(r[key]), (r["robot"], key)
        assert 0 <= r["nonpenetration_share"] <= 1 and r["loop_fps"] > 0 and r["gmr_fps"] > 0
        pairs = [a / b for a, b in zip(r["track_fps_runs"], r["gmr_fps_runs"], strict=True)]
        assert len(pairs) == sec["runs"] and r["ratio_over_gmr"] == pytest.approx(
            float(np.median(pairs))
        )
        assert 1 <= r["solves_per_frame"] <= 2 * (1 + GMR_MAX_ITER)
        if r["robot"].startswith("humanoid"):  # both track the clip
            assert r["keypoint_rms_m"] < 0.05 and r["target_rms_m"] < 0.05
        assert set(r["hits"]) == set(humanoids.QUALITY_TARGETS)
    assert set(sec["targets"]) == {*humanoids.QUALITY_TARGETS, "gmr_speed"}
    assert sec["targets"]["gmr_speed"]["hit"] is None  # quick: no collision rows
    assert "## Humanoids (CMU hop clip, 1.0 s at 120 Hz, no map file)" in md
    assert md.count("| humanoid | bundled | off |") == 1
    assert all(r["first_call_s"] > 0 for r in rows)  # each row warmed before its timed call
    assert "The untimed first call of each row" in md and "humanoid.xml off " in md


def test_a_missed_target_is_shown_as_a_miss_with_the_rows_and_the_load():
    """The real section on 0.25 s of the clip, collision on too, judged against bounds no
    row can meet: every quality target and the speed ratio are misses naming every row, the
    timing miss carries the host's load, and the report prints them in bold."""
    cfg = BenchConfig.make(True)
    cfg.humanoids_clip_s, cfg.humanoids_collision = 0.25, True
    sec = humanoids.bench_humanoids(cfg)
    rows = sec["rows"]
    assert {r["collision"] for r in rows} == {False, True}
    strict = {
        k: (metric, goal, (2.0 if at_least else -1.0), at_least)
        for k, (metric, goal, _, at_least) in humanoids.QUALITY_TARGETS.items()
    }
    old = humanoids.QUALITY_TARGETS.copy()
    try:
        humanoids.QUALITY_TARGETS.update(strict)
        humanoids.TARGET_GMR_RATIO, ratio = 1e9, humanoids.TARGET_GMR_RATIO
        t = humanoids.judge_humanoids(rows)
        for r in rows:
            r["hits"] = humanoids.judge_row(r)
    finally:
        humanoids.QUALITY_TARGETS.update(old)
        humanoids.TARGET_GMR_RATIO = ratio
    for key, (metric, *_rest) in strict.items():
        judged = [r for r in rows if r[metric] is not None and humanoids.is_judged(key, r)]
        assert t[key]["hit"] is False and len(t[key]["misses"]) == len(judged), key
    worst = min(r["nonpenetration_share"] for r in rows)
    assert t["nonpenetration"]["value"] == worst
    assert t["gmr_speed"]["hit"] is False
    assert len(t["gmr_speed"]["misses"]) == sum(r["collision"] for r in rows)
    assert t["gmr_speed"]["value"] == min(r["ratio_over_gmr"] for r in rows if r["collision"])
    humanoids_targets = {"gmr_speed": t["gmr_speed"]}
    from treeik.bench.targets import note_load

    note_load(
        humanoids_targets,
        {"machine": {"load_average_1_5_15": [3.0], "cores_usable": 2}},
        now=2.5,
        keys=humanoids.HUMANOIDS_TIMED,
    )
    assert t["gmr_speed"]["load_note"] == (
        "host busy: load average 3.00 at the start and 2.50 at the end on 2 cores"
    )
    assert "load_note" not in t["limits"]  # a quality miss is no timing
    md = "\n".join(report_humanoids.render_humanoids({**sec, "targets": t}))
    assert md.count("**miss**") == len(t)  # every target's result
    assert "host busy: load average 3.00" in md
    assert f"**{rows[0]['limit_violations']} miss**" in md  # the row's figure in bold


@pytest.mark.parametrize(
    ("robot", "message"),
    [
        ("planar_2r", "treeik bench: error: model 'planar_2r' is not a humanoid: "),
        ("no/such/robot.xml", "treeik bench: error: "),
    ],
)
def test_robot_that_is_no_humanoid_is_refused_in_one_line(robot, message, tmp_path):
    out = tmp_path / "b.md"
    proc = subprocess.run(
        [*ARGV, "--only", "humanoids", "--robot", robot, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and not out.exists()
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), proc.stderr


@pytest.fixture(scope="module")
def hop():
    """0.25 s of the hop clip retargeted onto the bundled humanoid (collision off)."""
    motion = load_motion(sample_clip(humanoids.HUMANOIDS_CLIP)).slice(0.0, 0.25)
    return retarget(motion, "humanoid")


def test_gmr_style_loop_aims_at_treeiks_targets(hop):
    """Frame by frame, the peer's FrameTasks aim at the keypoints treeik aimed at (the
    result's ``keypoints``), with treeik's costs: the map's (a planted foot's times the stance
    factor 10; an arm's times at most the size factor on a robot smaller than the actor);
    stage 1 weighs only the feet's positions; stage 2 every target."""
    res = hop
    cols = res.track_keypoints
    contact = res.contact_keypoints[cols]
    peer = GmrStyleLoop(res.model, res.track, contact)
    costs = np.array([res.map.keypoints[k].position_cost for k in cols])
    size_bound = max(1.0, 1.0 / res.metrics["root_scale"]) ** 0.5
    checked = 0
    for t in range(len(res.track)):
        (s1, _), (s2, _) = peer.aim(t)
        for j, k in enumerate(cols):
            task1, task2 = peer.stages[0][j], peer.stages[1][j]
            if costs[j] == 0:
                assert task2 not in s2 or task2.cost[:3].max() == 0
                continue
            assert task2 in s2
            target = task2.transform_target_to_world.translation()
            np.testing.assert_allclose(target, res.keypoints[t, k], atol=1e-12)
            near = res.contacts[max(0, t - 13) : t + 14, k]
            # treeik's own cost of the frame, exactly (the arms' carry the size factor)
            assert task2.cost[:3] == pytest.approx([res.track.position_cost[t, j]] * 3), (t, k)
            if res.contacts[t, k] or not near.any():  # planted, or far from any contact
                want = costs[j] * (10.0 if res.contacts[t, k] else 1.0)
                # the arms' size factor (RetargetSettings.size_cost_exponents: 0.5 on the arms)
                factor = task2.cost[0] / want
                assert 1.0 - 1e-9 <= factor <= size_bound + 1e-9, (t, k, factor)
                checked += 1
            if not contact[j]:  # stage 1: no position cost off the feet
                assert task1 not in s1 or task1.cost[:3].max() == 0
            elif task1 in s1:
                assert task1.cost[:3] == pytest.approx(task2.cost[:3])
    assert checked > 10 * len(res.track)
    assert res.contacts.any()  # the feet were planted: the stance factor was checked


def test_gmr_style_loop_steps_are_stock_mink_solve_ik(hop):
    """Each of the peer's solves is ``mink.solve_ik`` of GMR's settings on the same tasks: a
    configuration and tasks built here from the track give the same velocity to 1e-12; a frame
    takes 1 to 1 + 10 solves per stage and moves the frames toward their targets."""
    res = hop
    peer = GmrStyleLoop(res.model, res.track, res.contact_keypoints[res.track_keypoints])
    q = res.qpos[0].copy()
    peer.configuration.update(q)
    _, (tasks, _) = peer.aim(1)
    mine = mink.Configuration(res.model.mj)
    mine.update(q)
    ref = []
    for task in tasks:
        t = mink.FrameTask(task.frame_name, task.frame_type, position_cost=task.cost[:3],
                           orientation_cost=task.cost[3:], lm_damping=GMR_LM_DAMPING)  # fmt: skip
        t.set_target(task.transform_target_to_world)
        ref.append(t)
    dt = float(res.model.mj.opt.timestep)
    v_ref = mink.solve_ik(mine, ref, dt, "daqp", GMR_DAMPING)
    v = peer.solve_once(tasks)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-12)
    assert np.abs(v).max() > 0
    peer.configuration.update(q)
    before = peer.solves
    qpos = peer.run(q, start=1)
    per_frame = (peer.solves - before) / qpos.shape[0]
    assert 2 <= per_frame <= 2 * (1 + GMR_MAX_ITER)
    assert humanoids.target_rms(res.model, res, qpos) < 0.03
