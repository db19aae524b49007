"""A batch worker pays a robot's once-per-process costs in its set-up, not in its first clip
(issue 24 item 2: workers start warm)."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from treeik.batch.jobs import Task
from treeik.batch.retarget import RetargetJob
from treeik.retarget.samples import sample_clip
from treeik.solvers import collision_reach


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A fresh reach-bound cache (as a new worker process has) and a counter of the bounds
    computed (sampled) rather than read from it."""
    monkeypatch.setattr(collision_reach, "_BOUNDS", {})
    calls = [0]
    inner = collision_reach.Reach.lower_bound

    def lower_bound(self: collision_reach.Reach, *args: object, **kw: object) -> float:
        calls[0] += 1
        return inner(self, *args, **kw)

    monkeypatch.setattr(collision_reach.Reach, "lower_bound", lower_bound)
    return calls


def test_a_worker_s_first_clip_computes_no_reach_bound(counted: list[int], tmp_path: Path) -> None:
    """The collision pairs' reach bounds (their sampling, ~90 ms on the bundled humanoid) are
    computed by the set-up's warm-up; the first clip reads every one from the cache."""
    clip = tmp_path / "walk.bvh"
    shutil.copy(sample_clip(), clip)
    job = RetargetJob(robot="humanoid", out_dir=str(tmp_path / "out"))
    state = job.setup()
    in_setup = counted[0]
    out = job.run(state, Task("walk", "x", 1, (str(clip), None)))
    assert counted[0] == in_setup  # none in the clip
    assert in_setup > 20  # the humanoid's pairs, in the set-up
    assert out["metrics"]["collision_pairs"] > 0
    assert (tmp_path / "out" / "walk" / "motion.npz").is_file()


def test_a_map_no_procedural_skeleton_fits_skips_the_warm_up(tmp_path: Path) -> None:
    """A map naming joints the procedural skeletons lack: the set-up still succeeds."""
    from treeik.retarget import load_robot
    from treeik.retarget.automap import automatic_map

    m = automatic_map(load_robot("humanoid"), "cmu")
    bad = replace(m, keypoints=(replace(m.keypoints[0], source="NoSuchJoint"), *m.keypoints[1:]))
    job = RetargetJob(robot="humanoid", out_dir=str(tmp_path / "out"), mapping=bad)
    assert job.setup().robot.name == "humanoid"
