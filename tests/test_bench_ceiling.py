"""The bench's batch rows against the host's ceiling (issue 24 item 2): the ceiling is measured
before and after each pair of 1- and 2-worker runs, each row keeps its lowest and highest, and
the report says beside a missed 2-worker target when the host's ceiling itself was under it."""

from __future__ import annotations

import dataclasses
import itertools
from types import SimpleNamespace
from typing import Any

import pytest

from treeik.bench import batch, report_batch
from treeik.bench.config import BenchConfig


def test_the_ceiling_is_measured_before_and_after_each_pair(monkeypatch) -> None:
    ceilings = itertools.count(start=1.0, step=0.125)  # a new value at every measurement
    monkeypatch.setattr(batch, "host_speedup", lambda: next(ceilings))
    monkeypatch.setattr(batch, "_roundtrip", lambda executor, n, work: 1e-4)
    monkeypatch.setattr(batch, "_clips", lambda cfg, folder: str(folder))
    monkeypatch.setattr(batch, "_uniform_clips", lambda n, seconds, folder: str(folder))
    monkeypatch.setattr(batch, "clip_times", lambda out, s, w: {})

    def run(kind: str, executor: Any, work: Any, inputs: str, chunk: int) -> tuple[Any, float]:
        w = executor.workers
        s = SimpleNamespace(
            failed=0,
            done=4,
            tasks=4,
            throughput=1.0 * w,
            wall_s=4.0 / w,
            task_seconds=4.0,
            task_cpu_s=3.0,
            commit_s=0.0,
            units_done=4,
        )
        return s, 0.1

    monkeypatch.setattr(batch, "_run", run)
    cfg = dataclasses.replace(BenchConfig.make(quick=True), batch_runs=2, batch_problems=4)
    out = batch.bench_batch(cfg)
    kinds = ["solve", "retarget", "clips", "clips10"]
    assert out["host_speedups"] == [1.0 + 0.125 * i for i in range(2 * 2 * len(kinds))]
    for i, kind in enumerate(kinds):
        mine = out["host_speedups"][4 * i : 4 * i + 4]  # before, after, before, after
        for row in (r for r in out["rows"] if r["kind"] == kind):
            assert row["host_speedup_range"] == [min(mine), max(mine)]
            assert row["host_speedup"] == pytest.approx(sum(mine[1:3]) / 2)  # their median
        two = next(r for r in out["rows"] if r["kind"] == kind and r["workers"] == 2)
        assert two["over_ceiling"] == pytest.approx(2.0 / two["host_speedup"])


def _section(speedup: float, low: float, high: float) -> dict[str, Any]:
    row = {"kind": "clips", "executor": "pool", "throughput": 1.0, "cores_used": 1.0,
           "task_s": 0.5, "task_cpu_s": 0.4, "overhead_s": 0.001, "startup_s": 0.3,
           "host_speedup": (low + high) / 2, "host_speedup_range": [low, high]}  # fmt: skip
    rows = [{**row, "workers": 1, "speedup": 1.0},
            {**row, "workers": 2, "speedup": speedup,
             "over_ceiling": speedup / row["host_speedup"]}]  # fmt: skip
    return {
        "problems": 4,
        "chunk": 2,
        "clips": 2,
        "clip_lengths_s": [1.0, 2.0],
        "runs": 1,
        "rows": rows,
        "roundtrip_s": {"pool": 1e-4},
        "target_speedup": 1.8,
        "host_speedup": (low + high) / 2,
        "host_speedups": [low, high],
        "skipped": {},
    }


def test_a_missed_target_under_the_host_s_ceiling_says_so() -> None:
    text = "\n".join(report_batch.render_batch(_section(1.2, 1.1, 1.3)))
    assert "1.20× ❌ (host ceiling ≤ 1.30×)" in text
    assert "before and after each pair of runs: clips pool 1.20× (1.10–1.30)" in text
    text = "\n".join(report_batch.render_batch(_section(1.5, 1.7, 1.95)))
    assert "1.50× ❌ |" in text  # the host allowed 1.8x on this run: a plain miss
    assert "host ceiling ≤" not in text
    text = "\n".join(report_batch.render_batch(_section(1.9, 1.7, 1.95)))
    assert "1.90× ✅" in text
