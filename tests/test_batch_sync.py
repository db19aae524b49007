"""A clip's outputs reach the disk once (issue 24 item 2): a batch worker's files are fsynced
once each, when their folder is renamed into place (a second fsync of each cost a clip ~20 ms
of wall time here), and a one-clip run still fsyncs each file before renaming it."""

from __future__ import annotations

import os
import re
from collections import Counter
from pathlib import Path

import pytest

from treeik.batch.jobs import Task
from treeik.batch.retarget import RetargetJob
from treeik.retarget import load_motion, load_robot, retarget
from treeik.retarget.output import output_files, write_outputs
from treeik.retarget.samples import sample_clip

pytestmark = pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")

#: A staged file's temporary name: ``.NAME.XXXXXXXX.tmp``.
_STAGED = re.compile(r"\.(.+)\.[a-z0-9_]{8}\.tmp")


def _count_fsyncs(monkeypatch: pytest.MonkeyPatch) -> Counter[str]:
    """Count each regular file's fsyncs by its output name (a staged name read as its file's)."""
    counts: Counter[str] = Counter()
    real = os.fsync

    def fsync(fd: int) -> None:
        path = Path(os.readlink(f"/proc/self/fd/{fd}"))
        if path.is_file():
            m = _STAGED.fullmatch(path.name)
            counts[m.group(1) if m else path.name] += 1
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return counts


def test_a_batch_clip_s_files_are_fsynced_once_each(tmp_path: Path, monkeypatch) -> None:
    job = RetargetJob(robot="humanoid", out_dir=str(tmp_path / "out"))
    state = job.setup()
    counts = _count_fsyncs(monkeypatch)
    reply = job.run(state, Task("walk", "x", 1, (sample_clip(), None)))
    names = output_files(None, plots=False)
    assert sorted(p.name for p in (tmp_path / "out" / "walk").iterdir()) == sorted(names)
    assert dict(counts) == dict.fromkeys(names, 1)
    assert reply["timing"]["write_s"] > 0.0


def test_a_one_clip_run_fsyncs_each_file_before_its_rename(tmp_path: Path, monkeypatch) -> None:
    result = retarget(load_motion(sample_clip()), load_robot("humanoid"))
    counts = _count_fsyncs(monkeypatch)
    write_outputs(result, tmp_path / "one", plots=False)
    assert dict(counts) == dict.fromkeys(output_files(None, plots=False), 1)


def test_a_batch_clip_s_files_are_written_in_place_not_staged(tmp_path: Path, monkeypatch) -> None:
    """Inside a worker's temporary folder (renamed whole, removed on an error) each file is
    written at its own name: no staging file and no rename per file (3 of each a clip, ~1 ms
    of CPU and ~2.5 ms of wall time here), the same bytes and permissions as a staged write."""
    import stat
    import tempfile

    from treeik.retarget.output import write_into

    result = retarget(load_motion(sample_clip()), load_robot("humanoid"))
    staged, direct = tmp_path / "staged", tmp_path / "direct"
    staged.mkdir()
    direct.mkdir()
    write_into(result, staged, plots=False, sync=True)
    opened: list[str] = []
    real_replace, real_mkstemp = os.replace, tempfile.mkstemp

    def replace(src, dst, **kw):
        opened.append(f"replace {Path(dst).name}")
        return real_replace(src, dst, **kw)

    def mkstemp(*args, **kw):
        opened.append(f"mkstemp {kw.get('prefix')}")
        return real_mkstemp(*args, **kw)

    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr("tempfile.mkstemp", mkstemp)
    write_into(result, direct, plots=False, sync=False)
    names = output_files(None, plots=False)
    assert opened == []
    assert sorted(p.name for p in direct.iterdir()) == sorted(names)
    for n in names:
        assert (direct / n).read_bytes() == (staged / n).read_bytes(), n
        mode = stat.S_IMODE((direct / n).stat().st_mode)
        assert mode == stat.S_IMODE((staged / n).stat().st_mode), n
