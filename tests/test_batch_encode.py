"""A batch worker encodes a clip's files in its own thread and leaves its writer thread the
system calls (issue 24 item 2): formatted there, each of the next clip's releases of the GIL
handed the GIL to the writer, and on a loaded host each hand-back waited for a scheduler slot
(docs/scale.md). The files are the bytes the formats write; a write that fails leaves nothing."""

from __future__ import annotations

import dataclasses
import os
import threading

import pytest

from treeik.batch.jobs import Reply, Task, Worker
from treeik.batch.retarget import RetargetJob
from treeik.retarget import formats, load_motion, load_robot, output, retarget
from treeik.retarget.output import OutputSpec, output_files, write_into
from treeik.retarget.robot_clip import RobotClip, resample
from treeik.retarget.samples import sample_clip

ALL = ("treeik", "csv", "mjlab", "gmr")


@pytest.fixture(scope="module")
def result():
    return retarget(load_motion(sample_clip()), load_robot("humanoid"))


def test_the_encoded_files_are_the_bytes_each_format_writes_to_a_file(result, tmp_path):
    spec = OutputSpec(ALL)
    files = output.encode(result, spec)
    assert list(files) == [*spec.files(), "metrics.json"]
    order = spec.order(result.model)
    for name in ALL:  # each format straight into a file, as write_into wrote them before
        fmt = formats.get(name)
        rate = spec.rate(fmt, result.fps)
        clip = RobotClip(result, resample(result.model, result.qpos, result.fps, rate), rate,
                         order)  # fmt: skip
        for file in fmt.files:
            with open(tmp_path / file, "wb") as fh:
                fmt.write(clip, file, fh)
            assert files[file] == (tmp_path / file).read_bytes(), file
    (tmp_path / "out").mkdir()
    write_into(result, tmp_path / "out", plots=False, spec=spec)
    for file, data in files.items():
        assert (tmp_path / "out" / file).read_bytes() == data, file


def _spy_on_formats(monkeypatch) -> list[str]:
    """The threads each format's ``write`` runs on."""
    threads: list[str] = []
    real_get = formats.get

    def get(name: str):
        fmt = real_get(name)

        def write(clip, file, fh):
            threads.append(threading.current_thread().name)
            return fmt.write(clip, file, fh)

        return dataclasses.replace(fmt, write=write)

    monkeypatch.setattr(output.formats, "get", get)
    return threads


def test_a_pool_worker_s_writer_thread_encodes_nothing(tmp_path, monkeypatch):
    threads = _spy_on_formats(monkeypatch)
    out = tmp_path / "out"
    job = RetargetJob(robot="humanoid", out_dir=str(out))
    replies: list[Reply] = []
    worker = Worker(job, "w", send=replies.append)  # with a writer thread, as in the pool
    worker.ready()
    threads.clear()  # the set-up's warm-up clip
    for key in ("a", "b"):
        assert worker.run(Task(key, "x", 1, (sample_clip(), None))).writing
    worker.close()
    assert [r.key for r in replies if r.written and r.ok] == ["a", "b"]
    assert threads == [threading.main_thread().name] * 4  # motion.npz, motion.csv a clip
    for key in ("a", "b"):
        names = sorted(p.name for p in (out / key).iterdir())
        assert names == sorted(output_files(None, plots=False))
        timing = next(r.result["timing"] for r in replies if r.written and r.key == key)
        assert timing["encode_s"] > 0.0 and timing["write_s"] > 0.0


def test_a_write_that_fails_leaves_no_folder_and_no_half_file(tmp_path, monkeypatch):
    out = tmp_path / "out"
    job = RetargetJob(robot="humanoid", out_dir=str(out))
    result, finish = job.run_overlapped(job.setup(), Task("walk", "x", 1, (sample_clip(), None)))
    real_fsync = os.fsync
    calls = {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] == 2:  # the second file's: the first is on disk, the rest not yet synced
            raise OSError(5, "Input/output error")
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(OSError, match="Input/output error"):
        finish()
    assert calls["n"] == 2
    assert list(out.iterdir()) == []  # neither the clip's folder nor its temporary one
    assert isinstance(result["metrics"]["frames"], int)
