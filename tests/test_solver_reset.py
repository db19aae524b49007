"""A QP solver reset (:meth:`QPSolver.reset`) gives what a new solver gives, to the bit: clips
on one kept solver (a batch worker's :class:`~treeik.retarget.pipeline.Solvers`) in either
order write the same motion.npz and metrics.json as clips each on a new solver."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from test_automap import generate
from treeik.batch.jobs import Task
from treeik.batch.retarget import RetargetJob
from treeik.batch.solve import SolveJob
from treeik.model import RobotModel, load_model
from treeik.retarget import first_frame as ff
from treeik.retarget import pipeline
from treeik.retarget.automap import automatic_map
from treeik.retarget.bvh_write import write_bvh
from treeik.retarget.mapping import RetargetMap
from treeik.retarget.motion import Motion, load_motion
from treeik.retarget.output import write_outputs
from treeik.retarget.pipeline import Solvers, load_robot, retarget
from treeik.retarget.synth import make_clip
from treeik.solvers.base import make_target
from treeik.solvers.qp import QPSolver

#: Metrics that are times (a run's own, never equal twice).
_TIMES = {"solve_s", "frames_per_s", "startup_s", "track_s", "track_frames_per_s", "solve_cpu_s",
          "frames_per_cpu_s", "quality_s", "time_s"}  # fmt: skip


def _clips() -> dict[str, Motion]:
    """Two different clips: a squat and a walk, 0.6 s at 120 Hz."""
    return {m: make_clip(m, "cmu", fps=120, duration=0.6).motion for m in ("squat", "walk")}


def _untimed(metrics: Any) -> Any:
    if isinstance(metrics, dict):
        return {k: _untimed(v) for k, v in metrics.items() if k not in _TIMES}
    return metrics


def _written(result: pipeline.RetargetResult, out: Path) -> tuple[dict[str, bytes], Any]:
    """The clip's motion.npz (each member's bytes) and metrics.json but its times."""
    write_outputs(result, out, plots=False)
    with zipfile.ZipFile(out / "motion.npz") as z:
        members = {n: z.read(n) for n in z.namelist()}
    return members, _untimed(json.loads((out / "metrics.json").read_text()))


def _made(monkeypatch: pytest.MonkeyPatch) -> list[QPSolver]:
    """The clips' QP solvers built from here on."""
    made: list[QPSolver] = []
    inner = pipeline.new_solver

    def counted(*args: Any) -> QPSolver:
        made.append(inner(*args))
        return made[-1]

    monkeypatch.setattr(pipeline, "new_solver", counted)
    return made


def _generated(tmp_path: Path) -> tuple[RobotModel, RetargetMap]:
    """A generated humanoid (random link names) with every geom colliding, and its map."""
    xml = generate(2, free=True, yaw=0.0).xml
    xml = xml.replace('<geom contype="0" conaffinity="0"/>', '<geom contype="1" conaffinity="1"/>')
    path = tmp_path / "gen.xml"
    path.write_text(xml)
    model = load_model(path)
    return model, automatic_map(model, "cmu")


@pytest.mark.parametrize("robot", ["humanoid", "generated"])
def test_clips_on_one_reset_solver_in_either_order_are_new_solvers_clips(
    robot: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The squat then the walk, and the walk then the squat, each pair on one kept solver:
    every clip's motion.npz and metrics.json (but the times) the bytes a new solver's give,
    with the collision limit on (the bundled humanoid; a generated one, its geoms colliding)."""
    model, m = (load_robot("humanoid"), None) if robot == "humanoid" else _generated(tmp_path)
    clips = _clips()
    fresh = {
        name: _written(retarget(clip, model, m), tmp_path / f"fresh-{name}")
        for name, clip in clips.items()
    }
    assert fresh["squat"][1]["collision_pairs"] > 0  # the limit is on
    assert fresh["squat"][0] != fresh["walk"][0]
    made = _made(monkeypatch)
    for order in (("squat", "walk"), ("walk", "squat")):
        solvers = Solvers()
        for name in order:
            out = tmp_path / f"{order[0]}-first-{name}"
            got = _written(retarget(clips[name], model, m, solvers=solvers), out)
            assert got[0] == fresh[name][0], f"{name} after {order[0]}: motion.npz differs"
            assert got[1] == fresh[name][1], f"{name} after {order[0]}: metrics differ"
    assert len(made) == 2  # one solver per order: the second clip ran on the first's
    assert made[0].collision_pairs is not None and made[0].collision_pairs.pairs


def test_a_kept_solver_is_one_per_key_and_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    """Clips at another rate get a solver of their own; a kept solver is handed out again for
    its rate; at most ``size`` are kept (the least recently used goes)."""
    made = _made(monkeypatch)
    model, solvers = load_robot("humanoid"), Solvers(size=2)
    walk = {fps: make_clip("walk", "cmu", fps=fps, duration=0.2).motion for fps in (120, 100, 90)}
    for fps in (120, 100, 120, 90, 100):
        retarget(walk[fps], model, solvers=solvers, collision=None)
    # 120 built, 100 built, 120 kept, 90 built (100 goes: least recent), 100 built again
    assert [s.dt for s in made] == [1 / 120, 1 / 100, 1 / 90, 1 / 100]
    assert len(solvers._kept) == 2


def _targets(robot: RobotModel, q: np.ndarray) -> list[Any]:
    fk = robot.fk(q, ["left_hand", "right_hand", "head"])
    return [make_target(f, T[:3, 3] + [0.1, 0.05, -0.2]) for f, T in fk.items()]


def test_reset_puts_the_counters_memories_and_marks_back() -> None:
    """After ticks into the collision limit, a static solve and a first frame's mark, a reset
    solver's counters and memories are a new one's, and its next ticks are a new one's."""
    robot = load_robot("humanoid")
    settings = {"collision": "self", "dt": 1 / 120}
    used, new = QPSolver(robot, **settings), QPSolver(robot, **settings)
    q0 = robot.home_q()
    targets = _targets(robot, q0)
    q = q0.copy()
    for _ in range(30):
        q = used.step(q, targets)
    used.solve(targets, q0, max_iter=20)
    used.without_collision().step(q0, targets)
    used.marks.add(ff.NOT_FAST)
    limit = used._collision_limit
    assert limit._memo and limit.last is not None and np.isfinite(limit._kept).any()
    assert used._backend._warm and used.last_status == "ok"
    used.reset()
    assert used.marks == set() and used.last_status == "not run" and used.last_dq is None
    assert used.failed_ticks == used.clipped_ticks == used.guarded_ticks == 0
    assert limit._memo == [] and limit.last is None and np.isneginf(limit._kept).all()
    assert not used._backend._warm and not used._without._backend._warm  # type: ignore[union-attr]
    for a, b in ((used, new), (used.without_collision(), new.without_collision())):
        qa, qb = q0.copy(), q0.copy()
        for _ in range(30):
            qa, qb = a.step(qa, targets), b.step(qb, targets)
        assert qa.tobytes() == qb.tobytes()
        assert (a.guarded_ticks, a.failed_ticks) == (b.guarded_ticks, b.failed_ticks)
    assert used.guarded_ticks > 0  # the ticks pressed the collision limit


def test_a_batch_worker_keeps_one_solver_for_its_clips(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A retarget batch worker's clips run on the solver its warm-up built, reset (no solver
    built after the set-up), and write what a clip on a new solver writes."""
    clips = _clips()
    for name, clip in clips.items():
        write_bvh(clip, tmp_path / f"{name}.bvh")
    job = RetargetJob(robot="humanoid", out_dir=str(tmp_path / "out"))
    state = job.setup()
    made = _made(monkeypatch)
    for name in ("walk", "squat"):
        job.run(state, Task(name, "", 1, (str(tmp_path / f"{name}.bvh"), None)))
    # the warm-up's 120 Hz solver, the files' frame time rounded (pipeline.solver_rate)
    assert load_motion(tmp_path / "walk.bvh").fps != 120.0
    assert len(made) == 0
    for name in ("walk", "squat"):
        fresh = retarget(load_motion(tmp_path / f"{name}.bvh"), "humanoid")
        want = _written(fresh, tmp_path / f"fresh-{name}")
        with zipfile.ZipFile(tmp_path / "out" / name / "motion.npz") as z:
            assert {n: z.read(n) for n in z.namelist()} == want[0]
        metrics = json.loads((tmp_path / "out" / name / "metrics.json").read_text())
        assert _untimed(metrics) == want[1]


def _rows(seed: int, robot: RobotModel, frames: list[str]) -> dict[str, np.ndarray]:
    """One problem's hand and foot positions, from a random configuration."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.lower_upper()
    limited = np.isfinite(lo) & np.isfinite(hi)
    out: dict[str, list[np.ndarray]] = {f: [] for f in frames}
    q = robot.home_q().copy()
    q[limited] = rng.uniform(lo[limited], hi[limited])
    for f, T in robot.fk(q, frames).items():
        out[f].append(T[:3, 3])
    return {f: np.array(v) for f, v in out.items()}


def test_a_solve_batch_task_is_a_new_solvers_whatever_ran_before() -> None:
    """A solve-batch worker's task after another gives the rows a new worker gives, bit for
    bit: with the collision limit, a static solve read the distances earlier solves kept
    (problems of seed 103 after 203's: 1.1e-7 rad apart)."""
    frames = ["left_hand", "right_hand", "left_foot", "right_foot"]
    settings = (("collision", "self"), ("restarts", 3))
    job = SolveJob(robot="humanoid", frames=tuple(frames), solver_settings=settings, max_iter=300)
    robot = load_robot("humanoid")
    first, second = (Task(f"t{s}", "", 1, {"targets": _rows(s, robot, frames), "q0": None})
                     for s in (103, 203))  # fmt: skip
    state = job.setup()
    job.run(state, first)
    after = job.run(state, second)
    alone = job.run(job.setup(), second)
    for key in ("q", "converged", "iterations", "errors_position"):
        assert after[key].tobytes() == alone[key].tobytes(), key
