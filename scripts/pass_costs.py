"""Where a retarget's sole passes spend their time: per pass, the frames solved again and the CPU
time of each part.

Each sole pass (:func:`treeik.retarget.passes.refine`) corrects the foot targets from the solved
feet (:func:`treeik.retarget.feet.sole_corrections`, the floor heights read over the whole clip),
then solves again the windows of frames the corrections move
(:func:`treeik.retarget.sole_windows.resolve`: each window is followed on until it joins the
old trajectory, and windows closer than a blend are one). After two passes one more runs only
while the soles are not settled: that check is the next call of the corrections (none then), a
row without windows below; such a late pass re-solves only the windows with a frame where a foot
floats, skates or is in the floor (the others are left as they were). The chatter repair follows
(:func:`treeik.retarget.chatter_repair.repair_chatter`). This retargets a clip (the shipped hop
clip by default) onto each robot with the default settings and prints, per pass, the frames
whose targets the corrections moved by more than
:data:`~treeik.retarget.sole_windows.CHANGE_TOL_M`, the frames of the windows left (no fault in
them), the windows re-solved, the frames they cover, the frames followed and the CPU time [ms]
of the corrections and of the re-solve; then the loop's parts: the first solve (the static first
frame and one track of the clip), the passes, the repair with its first judge call apart (that
call makes the self-penetration pass's copy of the model, kept per model: the metrics reuse it)
and the targets rebuilt after each pass (knees, feet within reach, the target stream); last,
the whole ``retarget()`` call and its parts outside the loop: the collision limit's choice of
pairs (once per model in a process: its out-of-reach bounds,
:mod:`treeik.solvers.collision_reach`) and the metrics, with three of their parts: the watched
pairs' minimum distance over the clip (:class:`treeik.retarget.pair_bounds.PairBounds`), the
self-penetration pass
(:mod:`treeik.retarget.self_penetration`) and the geoms' lowest points
(:func:`treeik.retarget.floor.lowest_points`; on the first call a visual mesh's hull).

    .venv/bin/python scripts/pass_costs.py path/to/robot.xml [more robots] [--clip FILE]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

from treeik.retarget import chatter_repair, metrics, passes, pipeline, quality, sole_windows
from treeik.retarget.motion import load_motion
from treeik.retarget.pipeline import load_robot, retarget
from treeik.retarget.samples import sample_clip
from treeik.solvers import collision_pairs


@dataclass
class Pass:
    """One call of the corrections and the re-solve after it (none: the settled check)."""

    corrections_ms: float
    moved: int = 0  # the frames whose targets moved by more than CHANGE_TOL_M
    left: int = 0  # the frames of the windows left as they were (a late pass's: no fault in them)
    windows: int = 0
    window_frames: int = 0  # the frames the windows cover
    followed: int = 0  # the frames solved again (the windows followed on until they join)
    resolve_ms: float = 0.0


@dataclass
class Costs:
    """A retarget's loop, its CPU time [ms] by part (module docstring)."""

    frames: int
    solve_ms: float  # the solve loop (metrics ``solve_cpu_s``)
    refine_ms: float = 0.0  # the passes and the repair
    repair_ms: float = 0.0
    first_judge_ms: float = 0.0
    targets_ms: float = 0.0
    passes: list[Pass] = field(default_factory=list)
    whole_ms: float = 0.0  # the whole retarget() call
    pairs_ms: float = 0.0  # the collision limit's choice of pairs (0: kept from an earlier call)
    metrics_ms: float = 0.0
    minimum_ms: float = 0.0  # in the metrics: the watched pairs' minimum
    self_ms: float = 0.0  # the self-penetration pass
    lowest_ms: float = 0.0  # the lowest points


def _cpu_ms() -> float:
    return time.process_time() * 1e3


def costs(robot: str, clip: Path, **settings: Any) -> Costs:
    """The :class:`Costs` of retargeting ``clip`` onto ``robot`` (``settings``: overrides)."""
    rows: list[Pass] = []
    spent = dict.fromkeys(("refine", "repair", "targets", "pairs", "metrics", "minimum", "self",
                           "lowest"), 0.0)  # fmt: skip
    judged: list[float] = []
    real_corrections, real_resolve = passes.sole_corrections, sole_windows.resolve
    real_changed, real_faults = sole_windows.changed_windows, sole_windows.with_faults

    def timed(fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            c = _cpu_ms()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += _cpu_ms() - c

        return run

    def corrections(*args: Any, **kwargs: Any) -> Any:
        c = _cpu_ms()
        out = real_corrections(*args, **kwargs)
        rows.append(Pass(_cpu_ms() - c))
        return out

    def changed(moved: Any, *args: Any) -> list[tuple[int, int]]:
        rows[-1].moved = int(moved.sum())
        return real_changed(moved, *args)

    def faulty(windows: list[tuple[int, int]], faults: Any) -> Any:
        kept, left = real_faults(windows, faults)
        rows[-1].left = sum(b - a for a, b in left)
        return kept, left

    def resolve(robot_: Any, old: Any, windows: list[tuple[int, int]], follow: Any, *rest: Any):
        row = rows[-1]
        row.windows, row.window_frames = len(windows), sum(b - a for a, b in windows)

        def counted(a: int, b: int, q: Any) -> Any:
            row.followed += b - a
            return follow(a, b, q)

        c = _cpu_ms()
        out = real_resolve(robot_, old, windows, counted, *rest)
        row.resolve_ms = _cpu_ms() - c
        return out

    patches: list[tuple[Any, str, Any]] = [
        (passes, "sole_corrections", corrections),
        (sole_windows, "resolve", resolve),
        (sole_windows, "changed_windows", changed),
        (sole_windows, "with_faults", faulty),
        (pipeline, "refine", timed(pipeline.refine, "refine")),
        (passes, "repair_chatter", timed(passes.repair_chatter, "repair")),
        (collision_pairs, "_select_pairs", timed(collision_pairs._select_pairs, "pairs")),
        (pipeline, "compute_metrics", timed(pipeline.compute_metrics, "metrics")),
        (quality, "self_penetrations", timed(quality.self_penetrations, "self")),
        (quality, "lowest_points", timed(quality.lowest_points, "lowest")),
    ]
    near = getattr(metrics, "_NearPairs", None)  # the metrics' pair minimum, where it has one
    if near is not None:
        patches.append((near, "minimum", timed(near.minimum, "minimum")))
    for name in ("TargetStream", "bend_knee", "reachable_feet"):
        patches.append((passes, name, timed(getattr(passes, name), "targets")))
    judge = getattr(chatter_repair, "_Judge", None)  # the repair's judge, where it has one
    if judge is not None:
        real_judge = judge.__call__

        def first(self: Any, *args: Any, **kwargs: Any) -> Any:
            c = _cpu_ms()
            out = real_judge(self, *args, **kwargs)
            judged.append(_cpu_ms() - c)
            return out

        patches.append((judge, "__call__", first))
    with ExitStack() as stack:
        for owner, name, value in patches:
            stack.enter_context(mock.patch.object(owner, name, value))
        motion, model = load_motion(clip), load_robot(robot)
        c = _cpu_ms()
        res = retarget(motion, model, **settings)
        whole = _cpu_ms() - c
    out = Costs(res.qpos.shape[0], 1e3 * res.metrics["solve_cpu_s"], spent["refine"],
                spent["repair"], judged[0] if judged else 0.0, spent["targets"], rows, whole,
                spent["pairs"], spent["metrics"], spent["minimum"], spent["self"],
                spent["lowest"])  # fmt: skip
    return out


def report(name: str, c: Costs, out: Callable[[str], None] = print) -> None:
    """``c`` as a table of its passes and a line of the loop's parts."""
    again = sum(p.followed for p in c.passes)
    out(f"{name}: {c.frames} frames, {c.frames + again} solved in all (the first solve, then"
        f" {again} again in the passes), solve loop {c.solve_ms:.0f} ms CPU")  # fmt: skip
    out("  pass  moved  left  windows  frames  followed  corrections ms  re-solve ms")
    for i, p in enumerate(c.passes, start=1):
        if p.windows:
            out(f"  {i:4d}  {p.moved:5d}  {p.left:4d}  {p.windows:7d}  {p.window_frames:6d}"
                f"  {p.followed:8d}  {p.corrections_ms:14.1f}  {p.resolve_ms:11.1f}")  # fmt: skip
        else:
            out(f"  check  (settled: no pass)                           {p.corrections_ms:14.1f}")
    resolve = sum(p.resolve_ms for p in c.passes)
    corr = sum(p.corrections_ms for p in c.passes)
    out(f"  first solve {c.solve_ms - c.refine_ms:.0f} ms; passes and repair {c.refine_ms:.0f} ms:"
        f" re-solves {resolve:.0f}, corrections {corr:.0f}, targets rebuilt {c.targets_ms:.0f},"
        f" chatter repair {c.repair_ms:.0f} (first judge call {c.first_judge_ms:.0f})")  # fmt: skip
    rest = c.whole_ms - c.solve_ms - c.pairs_ms - c.metrics_ms
    out(f"  the whole call {c.whole_ms:.0f} ms: beyond the loop, the pair choice {c.pairs_ms:.0f},"
        f" metrics {c.metrics_ms:.0f} (pair minimum {c.minimum_ms:.0f}, self-penetration"
        f" {c.self_ms:.0f}, lowest points {c.lowest_ms:.0f}), the rest {rest:.0f}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=["humanoid"], help="robot names or MJCFs")
    parser.add_argument("--clip", type=Path, default=sample_clip("cmu_131_03_hop.bvh"))
    args = parser.parse_args(argv)
    for robot in args.robots:
        report(Path(robot).stem, costs(robot, args.clip))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
