"""The first frame with the collision limit starts on the way to its pose without the limit
(:func:`~treeik.retarget.self_collision.clear_start`), as far along as every pair stays clear:
from home alone, the ticks can settle in another basin for the whole clip."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

import treeik.retarget.first_frame as ff
from treeik.model import load_model
from treeik.retarget.automap import automatic_map
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import retarget
from treeik.retarget.samples import sample_clip
from treeik.solvers.collision_pairs import pair_distances

HOP = sample_clip("cmu_131_03_hop.bvh")


@pytest.fixture(scope="module")
def cmu() -> Any:
    """dm_control's CMU humanoid (a T-pose at home) and its automatic map."""
    dm_control = pytest.importorskip("dm_control", reason="dm-control is not installed")
    path = Path(dm_control.__file__).parent / "locomotion/walkers/assets/humanoid_CMU_V2020.xml"
    model = load_model(path)
    return model, automatic_map(model, "cmu")


def test_the_arms_follow_the_source_from_a_t_pose_home(cmu: Any) -> None:
    """The CMU humanoid's arms point the source's way with the collision limit on (26-28
    degrees off for its left arm when the first frame's ticks started at home: the elbow on
    its stop, the upper arm twisted), and no pair goes into another."""
    model, m = cmu
    clip = load_motion(HOP).slice(0.0, 1.5)
    x = retarget(clip, model, m, sole_passes=0).metrics
    each = x["limb_angle_mean_each_deg"]
    assert each["left_upper_arm"] < 12.0 and each["left_forearm"] < 12.0, each
    assert x["self_penetration_frames"] == 0
    assert x["limit_violations"] == 0


def test_the_start_keeps_every_pair_clear(cmu: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """The start the first frame's ticks get keeps every watched pair at its distance, and is
    not home: part of the way to the pose without the limit (which presses the upper arm into
    the thorax)."""
    model, m = cmu
    seen: list[tuple[Any, np.ndarray, np.ndarray]] = []
    inner = ff.clear_start

    def spy(solver: Any, home: np.ndarray, *args: Any) -> np.ndarray:
        q = inner(solver, home, *args)
        seen.append((solver, home, q))
        return q

    monkeypatch.setattr(ff, "clear_start", spy)
    retarget(load_motion(HOP).slice(0.0, 0.2), model, m, sole_passes=0)
    assert len(seen) == 1
    solver, home, q = seen[0]
    data = mujoco.MjData(solver.model.mj)
    data.qpos[:] = q
    mujoco.mj_kinematics(solver.model.mj, data)
    pairs = solver.collision_pairs
    gaps = pair_distances(solver.model, data, pairs.pairs) - np.asarray(pairs.minimum)
    assert gaps.min() >= 0.0
    assert np.abs(q[7:] - home[7:]).max() > 0.5  # the joints moved toward the first frame


def test_a_clip_cut_mid_motion_starts_its_arms_the_sources_way(cmu: Any) -> None:
    """The pose without the limit is solved with the solver's own terms (the limbs'
    directions): the hop clip cut at 2.5 s, its right arm raised and bent, started that elbow
    on the other side without them and kept it there for 1.5 s (upper arm 26.8 and forearm
    38.5 degrees off the source's, limb angle mean 11.0; over the same frames of the whole
    clip 11.1, 9.0 and 5.7); with them 11.1, 8.9 and 5.1."""
    model, m = cmu
    clip = load_motion(HOP).slice(2.5, 4.5)
    x = retarget(clip, model, m, sole_passes=0).metrics
    each = x["limb_angle_mean_each_deg"]
    assert each["right_upper_arm"] < 15.0 and each["right_forearm"] < 15.0, each
    assert x["limb_angle_mean_deg"] < 7.0, x["limb_angle_mean_deg"]
    assert x["self_penetration_frames"] == 0
    assert x["limit_violations"] == 0
