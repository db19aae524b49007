"""A clip cut into pieces (``treeik retarget --start/--end``, ``retarget_file(start=, end=)``)
stands on the whole clip's floor: each piece's targets are the whole clip's same frames, to
round-off. Before, each piece set the floor from its own stances (the 5th-percentile level of
its ankles), 1.2 to 5.5 mm away from the whole clip's on 2 s pieces of the CMU hop clip (the
bundled humanoid). The targets are read where ``prepare`` returns them (the solve skipped)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from treeik.cli import main
from treeik.errors import TreeikError
from treeik.retarget import pipeline
from treeik.retarget.motion import load_motion
from treeik.retarget.prepare import Prepared, prepare

CLIP = Path(pipeline.__file__).parent / "clips" / "cmu_131_03_hop.bvh"
#: Pieces [s] of the hop clip (9.2 s) whose own floors are farthest from the whole clip's.
PIECES = [(2.0, 4.0), (6.0, 8.0)]


class _PreparedError(Exception):
    """Raised by the spy once the targets are made: no solve."""


def _prepared(monkeypatch: pytest.MonkeyPatch, run) -> Prepared:
    seen: list[Prepared] = []

    def spy(*args, **kwargs) -> Prepared:
        seen.append(prepare(*args, **kwargs))
        raise _PreparedError

    monkeypatch.setattr(pipeline, "prepare", spy)
    with pytest.raises(_PreparedError):
        run()
    monkeypatch.undo()
    return seen[0]


def _cli(tmp_path: Path, *cut: str):
    return lambda: main(["retarget", str(CLIP), "--robot", "humanoid", "--no-plots",
                         "--out", str(tmp_path / "out"), *cut])  # fmt: skip


@pytest.mark.parametrize("via", ["cli", "retarget_file"])
def test_pieces_stand_on_the_whole_clips_floor(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, via: str
) -> None:
    whole = _prepared(monkeypatch, _cli(tmp_path))
    times = load_motion(CLIP).times
    for start, end in PIECES:
        if via == "cli":
            run = _cli(tmp_path, "--start", str(start), "--end", str(end))
        else:
            run = lambda: pipeline.retarget_file(CLIP, "humanoid", start=start, end=end)  # noqa: B023, E731
        piece = _prepared(monkeypatch, run)
        first = int(np.searchsorted(times, start - 1e-9))
        same = whole.scaled[first : first + piece.scaled.shape[0]]
        assert piece.scaled.shape[0] > 100
        # z carries the floor; x and y show that the frames are the same ones.
        np.testing.assert_allclose(piece.scaled, same, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(piece.heights, whole.heights)


def test_the_whole_clip_must_be_the_pieces() -> None:
    """A ``whole`` of another skeleton: one clear line, before anything is solved."""
    motion = load_motion(CLIP)
    other = load_motion(CLIP)
    other = type(other)(other.joint_names, other.parents, other.offsets * 1.1,
                        other.positions, other.rotations, other.fps, "other.bvh")  # fmt: skip
    with pytest.raises(TreeikError, match="is not the clip"):
        pipeline.retarget(motion.slice(0.0, 0.5), "humanoid", whole=other)
