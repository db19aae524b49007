"""A batch worker's kept solver (pipeline.Solvers) serves a file clip whose printed frame time
rounds to a rate just off the warm-up's 120 Hz, and the clip's motion is a fresh run's."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from treeik.batch.jobs import Task
from treeik.batch.retarget import RetargetJob
from treeik.retarget import load_motion, pipeline, retarget
from treeik.retarget.output import write_outputs
from treeik.retarget.samples import sample_clip
from treeik.solvers.qp import QPSolver


def _motion_npz(folder: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(folder / "motion.npz") as z:
        return {n: z.read(n) for n in z.namelist()}


@pytest.mark.parametrize(
    ("frame_time", "built"),
    [
        (".0083333", 0),  # the bundled clips' print: 120.00048 Hz
        ("0.008333", 0),  # CMU's six decimals: 120.0048 Hz
        ("0.00833", 1),  # 120.048 Hz: 3.3 us off 1/120 s, past six decimals' half unit
    ],
)
def test_a_file_clip_after_the_warm_up_runs_on_the_warm_up_s_solver(
    frame_time: str, built: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The worker's set-up builds one solver (its 120 Hz warm-up); a file clip whose frame time
    is 1/120 s within its printed precision is retargeted on it (no solver built), with the
    collision limit on; its motion.npz is the bytes a fresh ``retarget()`` of the file writes."""
    text = sample_clip().read_text(encoding="utf-8")
    assert "Frame Time: .0083333" in text
    clip = tmp_path / "walk.bvh"
    clip.write_text(text.replace("Frame Time: .0083333", f"Frame Time: {frame_time}"))
    assert load_motion(clip).fps == pytest.approx(1 / float(frame_time), rel=1e-12)

    made: list[QPSolver] = []
    inner = pipeline.new_solver

    def counted(*args: object) -> QPSolver:
        made.append(inner(*args))  # type: ignore[arg-type]
        return made[-1]

    monkeypatch.setattr(pipeline, "new_solver", counted)
    job = RetargetJob(robot="humanoid", out_dir=str(tmp_path / "out"), plots=False)
    state = job.setup()
    assert len(made) == 1  # the warm-up's
    out = job.run(state, Task("walk", "x", 1, (str(clip), None)))
    assert out["metrics"]["collision_pairs"] > 0
    assert len(made) == 1 + built

    fresh = retarget(load_motion(clip), "humanoid")
    write_outputs(fresh, tmp_path / "fresh", plots=False)
    assert _motion_npz(tmp_path / "out" / "walk") == _motion_npz(tmp_path / "fresh")


@pytest.mark.parametrize(
    ("fps", "rate"),
    [
        (1 / 0.008333, 120.0),
        (1 / 0.0083333, 120.0),
        (1 / 0.033333, 30.0),  # LAFAN1's print
        (1 / 0.016667, 60.0),
        (1 / 0.004167, 240.0),
        (1 / 0.00833, 1 / 0.00833),
        (29.97, 29.97),  # NTSC: 33 us off 1/30 s
        (120.0, 120.0),
        (0.5, 0.5),
    ],
)
def test_the_solver_rate_is_the_whole_rate_within_the_printed_precision(
    fps: float, rate: float
) -> None:
    assert pipeline.solver_rate(fps) == rate
