"""The bench's "stance drift <= 5 mm" (bench/retarget.py) on the synthetic walk: gymnasium's
humanoid misses it because its feet are balls rigid on its shins, and the bench says so with
the run's figures. Over a stance the shin (and the ball) turns 0.79–0.84 rad; rolling without
skidding carries the ball's centre, the contact point, by radius × angle (~60 mm). Holding the
centre instead (no sole passes) keeps it within 0.2 mm but skids the ball: non-skating falls
from ~99 % to ~54 %. The bundled humanoid (ankle joints, box feet) keeps the target."""

from __future__ import annotations

import pytest

from treeik.bench.report_batch import render_retarget
from treeik.bench.retarget import TARGET_DRIFT_M, judge_retarget, stance_roll
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.synth import make_clip


@pytest.fixture(scope="module")
def walk():
    return make_clip("walk", "cmu", fps=120, duration=2.0).motion


def test_a_ball_foot_drifts_by_its_roll(walk) -> None:
    pytest.importorskip("gymnasium")
    robot = load_robot("gymnasium_humanoid")
    res = retarget(walk, robot)
    roll = stance_roll(res)
    assert roll is not None
    assert roll["drift_m"] == pytest.approx(res.metrics["stance_drift_max_m"], abs=1e-12)
    assert roll["drift_m"] > 10 * TARGET_DRIFT_M  # the miss is real: ~60 mm
    assert roll["turn_rad"] > 0.6 and roll["height_m"] == pytest.approx(0.075, abs=0.002)
    # It is the roll: radius x turn within 6 % of the drift (since the clip's first solve runs
    # without the collision limit the worst stance is the first, frames 0-73: 0.84 rad, roll
    # 63.0 mm against a 59.95 mm drift; before, frames 120-193: 0.79 rad, 59.6 against 59.9).
    assert roll["roll_m"] == pytest.approx(roll["drift_m"], rel=0.06)
    rolled_skating = res.metrics["nonskating_share"]
    held = retarget(walk, robot, sole_passes=0).metrics  # the ball's centre held in place
    assert held["stance_drift_max_m"] < 0.001
    assert rolled_skating > 0.97 and held["nonskating_share"] < 0.7


def test_the_bundled_humanoid_keeps_the_target(walk) -> None:
    res = retarget(walk, load_robot("humanoid"))
    roll = stance_roll(res)
    assert roll is not None and roll["drift_m"] <= TARGET_DRIFT_M
    assert roll["turn_rad"] < 0.1  # its feet stay flat: the ankles turn, not the soles


def _row(robot: str, drift: float, roll: dict | None) -> dict:
    return {"robot": robot, "dialect": "cmu", "collision": True, "loop_fps": 2500.0,
            "stance_drift_max_m": drift, "keypoint_rms_m": 0.015, "limit_violations": 0,
            "speed_violations": 0, "stance_roll": roll}  # fmt: skip


def test_a_missed_stance_drift_says_why() -> None:
    """The targets table is followed by the worst row's roll figures when the drift misses,
    and by nothing when it hits."""
    roll = {"frame": "left_foot", "drift_m": 0.05997, "turn_rad": 0.79, "height_m": 0.0754,
            "roll_m": 0.05963, "frames": [180, 253]}  # fmt: skip
    rows = [_row("humanoid", 0.00248, None), _row("gymnasium_humanoid", 0.05997, roll)]
    targets = judge_retarget(rows)
    why = targets["stance_drift"]["why"]
    assert targets["stance_drift"]["hit"] is False
    assert why.startswith("gymnasium_humanoid cmu with self-collision: the left_foot point")
    assert "59.97 mm" in why and "0.79 rad" in why and "59.6 mm (99% of the drift)" in why
    lines = render_retarget({"clip_s": 10.0, "runs": 1, "rows": [], "targets": targets})
    assert "Why the misses missed (figures of this run):" in lines
    assert f"- {why}" in lines
    hit = judge_retarget(rows[:1])
    assert hit["stance_drift"]["hit"] is True and hit["stance_drift"]["why"] is None
    shown = render_retarget({"clip_s": 10.0, "runs": 1, "rows": [], "targets": hit})
    assert not any(line.startswith("Why") for line in shown)
