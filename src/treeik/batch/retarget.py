"""Many motion clips retargeted onto one robot: one clip per task.

Inputs (:func:`expand_inputs`): a glob (``'DIR/*.bvh'``, ``**`` recursive), a folder (every
``.bvh`` and ``.npz`` in it and its subfolders) or a list file (``.txt``: one path per line,
relative to the list's folder; ``#`` starts a comment). Clip ``DIR/a/walk.bvh`` writes
``OUTDIR/a/walk/`` (motion.npz, motion.csv, metrics.json, plots: see
:func:`treeik.retarget.retarget_file`), renamed into place whole; ``OUTDIR/manifest.jsonl`` records
each clip (input hash, status, error, headline metrics) and lets a rerun skip what is done.

A task carries the clip's bytes, and the worker returns the output files' bytes, so workers on
other machines of a Ray cluster need no shared file system; the parent writes everything.
"""

from __future__ import annotations

import glob
import importlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from treeik.batch.engine import EventHook, Executor, Summary, run_batch
from treeik.batch.files import sha256_bytes, sha256_file, write_dir_atomic
from treeik.batch.jobs import Job, Task
from treeik.batch.manifest import MANIFEST_NAME, Manifest
from treeik.errors import BatchError, TreeikError

MOTION_SUFFIXES = (".bvh", ".npz")
#: Metrics copied into each clip's manifest record (the whole set is in its metrics.json).
HEADLINE = (
    "frames",
    "fps",
    "frames_per_s",
    "keypoint_rms_m",
    "stance_slide_p95_m",
    "limit_violations",
    "speed_violations",
)


def is_many(spec: str) -> bool:
    """Whether a ``treeik retarget`` input names several clips: a glob, a folder or a list."""
    path = Path(spec)
    return glob.has_magic(spec) or path.is_dir() or path.suffix.lower() == ".txt"


def expand_inputs(spec: str) -> tuple[Path, list[Path]]:
    """The clips a spec names, sorted, and the folder their output names are relative to.

    Raises:
        BatchError: nothing matches, a listed file is missing, or two clips would write the
            same output folder (``walk.bvh`` and ``walk.npz`` side by side).
    """
    path = Path(spec)
    if glob.has_magic(spec):
        files = [Path(p) for p in glob.glob(spec, recursive=True) if Path(p).is_file()]
        root = Path(_glob_root(spec))
    elif path.is_dir():
        files = [p for p in path.rglob("*") if p.suffix.lower() in MOTION_SUFFIXES and p.is_file()]
        root = path
    elif path.suffix.lower() == ".txt":
        if not path.is_file():
            raise BatchError(f"list file not found: {path}")
        root, files = path.parent, []
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            entry = line.split("#", 1)[0].strip()
            if not entry:
                continue
            clip = Path(entry) if Path(entry).is_absolute() else path.parent / entry
            if not clip.is_file():
                raise BatchError(f"{path}:{n}: motion file not found: {entry}")
            files.append(clip)
    elif path.is_file():
        root, files = path.parent, [path]
    else:
        raise BatchError(f"no motion file, folder, glob or list file at {spec!r}")
    files = sorted(dict.fromkeys(files))
    if not files:
        raise BatchError(f"{spec!r} matches no motion files ({', '.join(MOTION_SUFFIXES)})")
    seen: dict[str, Path] = {}
    for f in files:
        key = output_name(f, root)
        if key in seen:
            raise BatchError(f"{seen[key]} and {f} would both write {key}/; rename one")
        seen[key] = f
    return root, files


def _glob_root(pattern: str) -> str:
    """The longest leading part of a glob without wildcards (``data/cmu/*.bvh`` → ``data/cmu``)."""
    parts = []
    for part in Path(pattern).parts[:-1]:
        if glob.has_magic(part):
            break
        parts.append(part)
    return os.path.join(*parts) if parts else "."


def output_name(clip: Path, root: Path) -> str:
    """The clip's output folder relative to OUTDIR: its path under ``root``, suffix dropped."""
    try:
        rel = clip.resolve().relative_to(root.resolve())
    except ValueError:  # a listed file outside the list's folder
        rel = Path(clip.name)
    return rel.with_suffix("").as_posix()


@dataclass(frozen=True)
class RetargetJob(Job):
    """Retarget clips onto one robot with one map and one set of options."""

    robot: str
    out_dir: str
    map: str | None = None  # the map file, for the manifest
    mapping: Any = None  # the parsed map (sent to the workers: no shared file system needed)
    plots: bool = True
    options: tuple[tuple[str, Any], ...] = ()
    model_sha256: str = ""
    map_sha256: str = ""

    kind = "retarget"
    unit = "clip"

    def settings(self) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "model_sha256": self.model_sha256,
            "map": self.map,
            "map_sha256": self.map_sha256,
            "plots": self.plots,
            "options": dict(self.options),
        }

    def setup(self) -> Any:
        from treeik.retarget import load_robot
        from treeik.solvers import qp_jit

        # One-off costs in the worker's start-up, not in its first clip (1.5-2 s there, against
        # 0.3-0.4 s for the next): the compiled QP assembly, and the output writer with
        # matplotlib (0.8 s) when the clips get plots.
        qp_jit.warm_up()
        output = importlib.import_module("treeik.retarget.output")
        if self.plots:
            output.pyplot()
        return load_robot(self.robot)  # one model per worker, for every clip

    def run(self, state: Any, task: Task) -> dict[str, Any]:
        from treeik.retarget import retarget_file

        source, data = task.payload
        work = Path(tempfile.mkdtemp(prefix="treeik-clip-"))
        try:
            clip = work / Path(source).name  # same name and suffix: load_motion reads by suffix
            clip.write_bytes(data)
            out = work / "out"
            try:
                metrics = retarget_file(
                    clip, state, self.mapping, out, plots=self.plots, **dict(self.options)
                )
            except TreeikError as exc:  # name the user's file, not the worker's copy
                raise type(exc)(str(exc).replace(str(clip), source)) from None
            files = {
                p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()
            }
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return {"files": files, "metrics": metrics}

    def clip_dir(self, task: Task) -> Path:
        return Path(self.out_dir) / task.key

    def commit(self, task: Task, result: Any) -> None:
        target = self.clip_dir(task)
        target.parent.mkdir(parents=True, exist_ok=True)
        write_dir_atomic(target, result["files"])

    def output_exists(self, task: Task) -> bool:
        return (self.clip_dir(task) / "metrics.json").is_file()

    def record(self, result: Any) -> dict[str, Any]:
        m = result["metrics"]
        return {k: m[k] for k in HEADLINE if k in m}


def clip_tasks(root: Path, files: list[Path]) -> Iterator[Task]:
    """One task per clip, its bytes read only when a worker is free for it."""
    for f in files:
        data = f.read_bytes()
        yield Task(output_name(f, root), sha256_bytes(data), 1, (str(f), data))


def retarget_batch(
    inputs: str,
    robot: str,
    out_dir: str | os.PathLike[str],
    *,
    executor: Executor,
    map: str | None = None,
    plots: bool = True,
    progress: bool = True,
    on_event: EventHook | None = None,
    **options: Any,
) -> Summary:
    """Retarget every clip ``inputs`` names (:func:`expand_inputs`) into ``out_dir``.

    ``options`` go to :func:`treeik.retarget.retarget` (``ticks_per_frame``, ``joint_speed``,
    ``collision``...). The robot and the map are checked here, before any worker starts.
    """
    from treeik.retarget import load_map, load_robot

    root, files = expand_inputs(inputs)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BatchError(f"--out {out} exists and is not a folder")
    model = load_robot(robot)
    mapping = None if map is None else load_map(map)  # a bad map: one error now, not per clip
    job = RetargetJob(
        robot=str(robot),
        out_dir=str(out),
        map=None if map is None else str(Path(map).resolve()),
        mapping=mapping,
        plots=plots,
        options=tuple(sorted(options.items())),
        model_sha256=sha256_file(model.path) if model.path else "",
        map_sha256=sha256_file(map) if map is not None else "",
    )
    out.mkdir(parents=True, exist_ok=True)
    return run_batch(
        job,
        clip_tasks(root, files),
        Manifest(out / MANIFEST_NAME),
        executor,
        total=len(files),
        total_units=len(files),
        progress=progress,
        on_event=on_event,
    )
