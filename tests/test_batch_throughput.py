"""Clip throughput of a batch (issue 24 item 2): plots off unless asked for, workers that never
load matplotlib for plot-less clips, and each clip's time accounted for in the manifest (what it
cost beyond its solve). The rates themselves are measured by the bench's batch section."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from treeik.batch import Manifest, make_executor, run_batch
from treeik.batch.jobs import Task
from treeik.batch.retarget import RetargetJob, clip_tasks
from treeik.retarget import save_motion
from treeik.retarget.output import PLOT_FILES
from treeik.retarget.synth import make_clip


def _clips(folder: Path, n: int = 2, seconds: float = 1.0) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        clip = make_clip("walk", "cmu", fps=120, duration=seconds + 0.25 * i).motion
        save_motion(clip, folder / f"walk_{i}.bvh")
    return folder


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def plotless(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``treeik retarget CLIPS/ --workers 1`` with no plot flag."""
    root = tmp_path_factory.mktemp("throughput")
    out = root / "out"
    proc = _cli("retarget", str(_clips(root / "clips")), "--robot", "humanoid", "--out", str(out),
                "--workers", "1")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return out


def test_a_batch_writes_no_plots_unless_asked(plotless: Path, tmp_path: Path) -> None:
    for clip in ("walk_0", "walk_1"):
        assert (plotless / clip / "motion.npz").is_file()
        assert not list((plotless / clip).glob("*.png"))
    out = tmp_path / "out"
    proc = _cli("retarget", str(_clips(tmp_path / "clips", n=1)), "--robot", "humanoid", "--out",
                str(out), "--workers", "1", "--plots")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (out / "walk_0").glob("*.png")) == sorted(PLOT_FILES)


def test_the_manifest_says_where_each_clip_s_time_went(plotless: Path) -> None:
    lines = (plotless / "manifest.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(x) for x in lines if '"key"' in x]
    assert sorted(r["key"] for r in records) == ["walk_0", "walk_1"]
    for r in records:
        metrics = json.loads((plotless / r["key"] / "metrics.json").read_text(encoding="utf-8"))
        assert r["solve_s"] == metrics["solve_s"]
        parts = r["read_s"] + r["retarget_s"] + r["encode_s"]
        assert 0 < r["solve_s"] < r["retarget_s"] and min(r["read_s"], r["write_s"]) > 0
        # The task is the read, the retargeting and the encoding of its files, and any wait for
        # the worker's writer to finish the clip before (its writes overlap the next solve).
        wait = max(q["write_s"] for q in records)
        assert parts <= r["seconds"] <= parts + wait + 0.05


class _Probe(RetargetJob):
    """A retarget job whose reply says whether the worker had matplotlib loaded."""

    def run_overlapped(self, state: Any, task: Task) -> tuple[dict[str, Any], Any]:
        from treeik.solvers import qp_jit

        warm = qp_jit.KERNEL.compiled is not None  # loaded by the worker's set-up, not the clip
        result, finish = super().run_overlapped(state, task)
        return {**result, "matplotlib": "matplotlib" in sys.modules, "warm": warm}, finish

    def record(self, result: Any) -> dict[str, Any]:
        return {**super().record(result), "matplotlib": result["matplotlib"],
                "warm": result["warm"]}  # fmt: skip


@pytest.mark.parametrize("plots", [None, True])
def test_plotless_workers_never_load_matplotlib(tmp_path: Path, plots: bool | None) -> None:
    """A worker of a job built with defaults (plots off) runs its clips without matplotlib (0.8
    s a worker, and a clip's plots cost 4-8 times its solve); one with plots loads it. Either
    way the compiled QP kernels are loaded before the first clip starts (workers start warm)."""
    clips = _clips(tmp_path / "clips", n=2, seconds=0.5)
    out = tmp_path / "out"
    kw = {} if plots is None else {"plots": plots}
    job = _Probe(robot="humanoid", out_dir=str(out), **kw)
    files = sorted(clips.glob("*.bvh"))
    s = run_batch(job, clip_tasks(clips, files, carry=False), Manifest(out / "m.jsonl"),
                  make_executor(1), progress=False)  # fmt: skip
    assert s.done == 2, s.failures
    lines = (out / "m.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(x) for x in lines if '"key"' in x]
    assert [r["matplotlib"] for r in records] == [bool(plots)] * 2
    from treeik.solvers.jit import available

    assert [r["warm"] for r in records] == [available()] * 2


def test_bench_clip_throughput_figures_come_from_the_manifest(plotless: Path) -> None:
    """The bench's ratios (``treeik.bench.batch.clip_times``): beyond the solve = (task time -
    solve) / solve, end to end over the solve rate = solve / (wall x workers), per clip."""
    from types import SimpleNamespace

    from treeik.bench.batch import TARGET_BEYOND_SOLVE, clip_times, render_clip_throughput

    lines = (plotless / "manifest.jsonl").read_text(encoding="utf-8").splitlines()
    records = [json.loads(x) for x in lines if '"key"' in x]
    task = sum(r["seconds"] for r in records)
    solve = sum(r["solve_s"] for r in records)
    summary = SimpleNamespace(task_seconds=task, wall_s=task * 1.25)
    t = clip_times(plotless, summary, 2)
    assert t["beyond_solve"] == pytest.approx((task - solve) / solve, rel=1e-12)
    assert t["e2e_over_solve"] == pytest.approx(solve / (task * 1.25 * 2), rel=1e-12)
    assert t["clip_solve_s"] == pytest.approx(solve / 2, rel=1e-12)
    assert t["clips_per_hour_core"] == pytest.approx(3600 * 2 / (task * 1.25 * 2), rel=1e-12)
    row = {"kind": "clips", "executor": "pool", "workers": 2, **t}
    good = {**row, "beyond_solve": TARGET_BEYOND_SOLVE, "e2e_over_solve": 0.9}
    section = {"rows": [row, good], "target_beyond_solve": 0.1, "target_e2e_over_solve": 0.85}
    table = [x for x in render_clip_throughput(section) if x.startswith("| clips")]
    assert "❌" in table[0] and table[1].count("✅") == 2
