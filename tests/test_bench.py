"""``treeik bench --quick`` runs end to end: sections present, rates in [0, 1], ratios finite,
JSON and Markdown written. Harness correctness only: no timing is asserted."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from treeik import bench
from treeik.cli import main
from treeik.model import RobotModel


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("bench")
    out, js = out_dir / "benchmarks.md", out_dir / "bench.json"
    code = main(["bench", "--quick", "--no-progress", "--out", str(out), "--json", str(js)])
    return code, out, js


def _rates(results):
    for starts in results["static"]["starts"].values():
        for row in starts.values():
            yield row["success_rate"]
    for starts in results["peers"].get("starts", {}).values():
        for who in ("poe", "IKinSpace"):
            yield starts[who]["success_rate"]
            yield starts[who]["success_in_limits_rate"]
    for row in results["scaling"]["rows"]:
        for s in row.get("static", {}).values():
            yield s["success_rate"]


def test_quick_bench_writes_every_section(quick_run):
    code, out, js = quick_run
    assert code == 0
    results = json.loads(js.read_text())
    for key in ("machine", "step", "static", "peers", "scaling", "targets"):
        assert key in results
    assert results["machine"]["cpu"] and results["machine"]["versions"]["mujoco"]
    assert results["static"]["n"] == 100
    assert results["static"]["starts"], "no static solver ran"
    rates = list(_rates(results))
    assert rates and all(0.0 <= r <= 1.0 for r in rates)
    assert set(results["targets"]) == {
        "step_ratio",
        "static_success",
        "static_median",
        "peer_speedup",
    }
    text = out.read_text()
    for heading in ("## Targets", "## Step latency", "## Static IK", "## Peers", "## Scaling"):
        assert heading in text
    assert (out.parent / "img" / "bench_scaling.png").stat().st_size > 0


def test_quick_bench_ratios_are_finite(quick_run):
    _, _, js = quick_run
    results = json.loads(js.read_text())
    for backend, entry in results["step"]["backends"].items():
        if "times" not in entry:
            continue
        for share in entry["split_share_of_stock"].values():
            assert math.isfinite(share) and share > 0, backend
        if "ratio_treeik_over_stock" in entry:
            assert math.isfinite(entry["ratio_treeik_over_stock"]["median"])
    for starts in results["peers"].get("starts", {}).values():
        assert math.isfinite(starts["speedup_all"]["median"])
    for row in results["scaling"]["rows"]:
        assert row["step_s"]["stock"]["median"] > 0


def test_interleaving_rotates_the_order():
    calls: list[str] = []
    bench.interleaved_times(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, rounds=3, inner=1
    )
    assert calls == ["a", "b", "a", "b", "b", "a", "a", "b"]  # warm-up, then rotating rounds


def test_paired_ratio_and_summary():
    r = bench.paired_ratio([2.0, 4.0, 6.0], [1.0, 2.0, 0.0])  # a zero denominator is dropped
    assert r["n"] == 2 and r["median"] == pytest.approx(2.0)
    assert math.isnan(bench.summary([])["median"])


@pytest.mark.parametrize(("joints", "frames"), [(6, 1), (12, 3), (48, 8)])
def test_scaling_tree_has_the_requested_size(joints, frames):
    mj = mujoco.MjModel.from_xml_string(bench.scaling_tree_xml(joints, frames, seed=3))
    model = RobotModel(mj)
    assert model.nv == joints
    assert sorted(model.site_names()) == sorted(f"tip{b}" for b in range(frames))
    assert bench.scaling_tree_xml(joints, frames, 3) == bench.scaling_tree_xml(joints, frames, 3)
    lo, hi = model.lower_upper()
    q = bench.random_q(model, np.random.default_rng(0))
    assert np.all(q >= lo) and np.all(q <= hi)
