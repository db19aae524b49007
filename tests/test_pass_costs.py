"""scripts/pass_costs.py: each sole pass's frames solved again and CPU time, parts that add up."""

from __future__ import annotations

from pass_costs import costs, report  # scripts/, on the tests' path
from treeik.retarget import passes, sole_windows
from treeik.retarget.feet import MIN_SOLE_PASSES
from treeik.retarget.samples import sample_clip

WALK = sample_clip("cmu_12_01_walk_1s.bvh")


def test_each_pass_is_counted_and_the_parts_add_up() -> None:
    resolve, corrections = sole_windows.resolve, passes.sole_corrections
    c = costs("humanoid", WALK)
    ran = [p for p in c.passes if p.windows]
    assert len(ran) >= MIN_SOLE_PASSES  # the walk's feet are corrected: both passes solve again
    assert all(not p.windows for p in c.passes[len(ran) :])  # only a settled check after them
    for p in ran:
        # A window is solved whole (its first frame excepted at frame 0), then followed on.
        assert p.window_frames - 1 <= p.followed <= c.frames - 1
        # The windows hold every frame the corrections moved but those of windows left alone.
        assert 0 < p.moved <= p.window_frames + p.left
        assert p.resolve_ms > 0.0 and p.corrections_ms > 0.0
    parts = sum(p.corrections_ms + p.resolve_ms for p in c.passes) + c.repair_ms + c.targets_ms
    assert parts <= c.refine_ms + 0.5  # disjoint parts of the passes' time [ms]
    assert 0.0 < c.refine_ms < c.solve_ms
    assert c.first_judge_ms <= c.repair_ms
    # The whole call holds the loop, the pair choice (collision is on by default) and metrics.
    assert c.pairs_ms > 0.0 and c.metrics_ms > 0.0
    assert c.solve_ms + c.pairs_ms + c.metrics_ms <= c.whole_ms + 0.5
    # Three of the metrics' parts, disjoint: the pairs' minimum, self-penetration, lowest points.
    assert min(c.minimum_ms, c.self_ms, c.lowest_ms) > 0.0
    assert c.minimum_ms + c.self_ms + c.lowest_ms <= c.metrics_ms + 0.5
    # The patches are gone afterwards.
    assert sole_windows.resolve is resolve and passes.sole_corrections is corrections
    lines: list[str] = []
    report("humanoid", c, lines.append)
    assert len(lines) == 4 + len(c.passes) and lines[-2].startswith("  first solve")
    assert lines[-1].startswith("  the whole call")


def test_chatter_causes_rates_patches_the_passes_corrections() -> None:
    """scripts/chatter_causes.py's ``rates`` records the corrections where the passes call them
    (passes.py since d953a54 split it out of pipeline.py: patching pipeline's name raised
    AttributeError). The walk has no chatter on the bundled humanoid: it only has to run."""
    from chatter_causes import rates

    rates("humanoid", WALK, lambda line: None)
