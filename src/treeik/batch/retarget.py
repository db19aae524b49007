"""Many motion clips retargeted onto one robot: one clip per task.

Inputs (:func:`expand_inputs`): a glob (``'DIR/*.bvh'``, ``**`` recursive), a folder (every
``.bvh`` and ``.npz`` in it and its subfolders) or a list file (``.txt``: one path per line,
relative to the list's folder; ``#`` starts a comment). Clip ``DIR/a/walk.bvh`` writes
``OUTDIR/a/walk/`` (the motion in the chosen formats, metrics.json; the PNG plots only with
``plots``: see :mod:`treeik.retarget.output`), renamed into place whole;
``OUTDIR/manifest.jsonl`` records each clip (input hash, status, error, headline metrics, where
its time went) and lets a rerun skip what is done. At the end the dataset report
(:mod:`treeik.batch.report`) is written.

Workers on this machine (the process pool, a local Ray cluster) read their clip and rename its
output folder into place themselves, and reply with its metrics only; a pool worker writes a
clip's folder (formats, fsyncs, renames) in a background thread while it solves the next
clip. For workers on other machines of a Ray cluster a task carries the clip's bytes and the
reply the output files', which the parent writes: they need no shared file system. Clips run
longest first (their lengths come from the files' headers), so that the workers finish close
together.
"""

from __future__ import annotations

import glob
import importlib
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from treeik.atomic import make_temp_dir
from treeik.batch.engine import EventHook, Executor, Summary, run_batch
from treeik.batch.files import (
    remove_leftovers,
    replace_dir,
    sha256_bytes,
    sha256_file,
    write_dir_atomic,
)
from treeik.batch.jobs import Job, Task, parent_gone
from treeik.batch.manifest import MANIFEST_NAME, Manifest
from treeik.batch.report import REPORT_NAMES
from treeik.errors import BatchError, TreeikError

if TYPE_CHECKING:
    from treeik.retarget.output import OutputSpec
    from treeik.retarget.settings import RetargetSettings

#: Metrics copied into each clip's manifest record (the whole set is in its metrics.json).
HEADLINE = (
    "frames",
    "fps",
    "frames_per_s",
    "keypoint_rms_m",
    "stance_slide_p95_m",
    "limit_violations",
    "speed_violations",
    "solve_s",
)
#: [s] of the procedural walk a worker retargets in its set-up (:meth:`RetargetJob._warm_up`).
WARM_UP_S = 0.1


def is_many(spec: str) -> bool:
    """Whether a ``treeik retarget`` input names several clips: a glob, a folder or a list."""
    path = Path(spec)
    return glob.has_magic(spec) or path.is_dir() or path.suffix.lower() == ".txt"


def expand_inputs(spec: str, out: Path | None = None) -> tuple[Path, list[Path]]:
    """The clips a spec names, sorted, and the folder their output names are relative to.

    ``out``: the batch's output folder. A folder or glob that reaches into it does not take its
    files as clips (a rerun would retarget the last run's ``motion.npz`` files); a list file
    or a single clip naming a file in it is refused.

    Raises:
        BatchError: nothing matches, a listed file is missing or a list file is not UTF-8
            text, a named clip is inside ``out``, or a clip's output name is unusable
            (:func:`check_output_names`).
    """
    from treeik.retarget.sources import suffixes  # the motion formats' registry

    path = Path(spec)
    searched = glob.has_magic(spec) or path.is_dir()
    if glob.has_magic(spec):
        files = [Path(p) for p in glob.glob(spec, recursive=True) if Path(p).is_file()]
        root = Path(_glob_root(spec))
    elif path.is_dir():
        files = [p for p in path.rglob("*") if p.suffix.lower() in suffixes() and p.is_file()]
        root = path
    elif path.suffix.lower() == ".txt":
        if not path.is_file():
            raise BatchError(f"list file not found: {path}")
        root, files = path.parent, []
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            line_no = path.read_bytes()[: exc.start].count(b"\n") + 1
            raise BatchError(f"{path}:{line_no}: not UTF-8 text ({exc.reason})") from None
        for n, line in enumerate(text.splitlines(), 1):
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
    if out is not None:
        inside = [f for f in files if out.resolve() in f.resolve().parents]
        if inside and not searched:
            raise BatchError(f"{inside[0]} is inside --out {out}; a batch's outputs are no input")
        files = [f for f in files if f not in inside]
    if not files:
        raise BatchError(f"{spec!r} matches no motion files ({', '.join(suffixes())})")
    check_output_names(root, files, out)
    return root, files


def _glob_root(pattern: str) -> str:
    """The longest leading part of a glob without wildcards (``data/cmu/*.bvh`` → ``data/cmu``)."""
    parts = []
    for part in Path(pattern).parts[:-1]:
        if glob.has_magic(part):
            break
        parts.append(part)
    return os.path.join(*parts) if parts else "."


def check_output_names(root: Path, files: list[Path], out: Path | None = None) -> None:
    """Refuse (one line naming the clip) output names that would not be a clip's own folder.

    Clip ``DIR/a/walk.bvh`` writes ``OUTDIR/a/walk/``, so each part of the name must be an
    ordinary folder name: not ``.`` or ``..`` (clip ``..bvh`` would write OUTDIR itself,
    ``...bvh`` its parent) nor hidden (``.NAME.XXXXXXXX.tmp`` is how a writer's temporary
    folder is named, removed as a leftover). No clip may write the journal
    (``manifest.jsonl.bvh``) nor the dataset report (``report.bvh``, ``report/a.bvh``), two
    clips the same folder (``walk.bvh`` and ``walk.npz``; names compared without case, for
    case-insensitive file systems), nor one clip a folder that holds another's (``a.bvh``
    beside ``a/b.bvh``: replacing ``a/`` would delete ``a/b/``). Nor may a part be too long
    for the file system of ``out`` (the working folder if None) once the writer's temporary
    name is made of it (:func:`treeik.retarget.output.long_name`): found before any solve.
    """
    from treeik.retarget.output import long_name

    seen: dict[str, tuple[str, Path]] = {}
    for f in files:
        key = output_name(f, root)
        if (long := long_name(key, out if out is not None else ".")) is not None:
            raise BatchError(
                f"{f}: its output folder name {long[0][:20]}... has {len(os.fsencode(long[0]))} "
                f"bytes, more than the {long[1]} the file system of --out takes; rename the clip"
            )
        bad = next((p for p in key.split("/") if p in ("", ".", "..") or p.startswith(".")), None)
        if bad is not None:
            raise BatchError(
                f"{f}: its output folder name {bad!r} is empty, '.', '..' or hidden (starts "
                "with '.'); rename the clip"
            )
        if key.casefold() == MANIFEST_NAME.casefold():
            raise BatchError(f"{f} would write over the batch's journal {MANIFEST_NAME}; rename it")
        if key.split("/")[0].casefold() in REPORT_NAMES:
            raise BatchError(
                f"{f} would write over the dataset report {key.split('/')[0]}; rename it"
            )
        folded = key.casefold()
        if folded in seen:
            raise BatchError(f"{seen[folded][1]} and {f} would both write {key}/; rename one")
        seen[folded] = (key, f)
    for folded, (key, f) in seen.items():
        parts = folded.split("/")
        for i in range(1, len(parts)):
            holder = seen.get("/".join(parts[:i]))
            if holder is not None:
                raise BatchError(
                    f"{holder[1]} would write {holder[0]}/, which holds {f}'s output {key}/; "
                    "rename one"
                )


def output_name(clip: Path, root: Path) -> str:
    """The clip's output folder relative to OUTDIR: its path under ``root``, suffix dropped."""
    try:
        rel = clip.resolve().relative_to(root.resolve())
    except ValueError:  # a listed file outside the list's folder
        rel = Path(clip.name)
    return rel.with_suffix("").as_posix()


@dataclass(frozen=True)
class RetargetJob(Job):
    """Retarget clips onto one robot with one map and one set of settings (pickled to each
    worker with the job: a :class:`~treeik.retarget.settings.RetargetSettings`)."""

    robot: str
    out_dir: str
    map: str | None = None  # the map file, for the manifest
    mapping: Any = None  # the parsed map (sent to the workers: no shared file system needed)
    plots: bool = False  # a clip's plots cost 4-8 times its solve: asked for, not by default
    retarget_settings: RetargetSettings | None = None  # None: the defaults
    output: OutputSpec | None = None  # formats, fps, joint order; None: the default
    model_sha256: str = ""
    map_sha256: str = ""

    kind = "retarget"
    unit = "clip"

    def settings(self) -> dict[str, Any]:
        out = {
            "robot": self.robot,
            "model_sha256": self.model_sha256,
            "map": self.map,
            "map_sha256": self.map_sha256,
            "plots": self.plots,
            "options": self._settings().to_dict(),
        }
        if self.output is not None:  # absent for the default: earlier manifests still match
            out["output"] = self.output.to_dict()
        return out

    def _settings(self) -> RetargetSettings:
        from treeik.retarget.settings import RetargetSettings

        return self.retarget_settings or RetargetSettings()

    def setup(self) -> _WorkerState:
        from treeik.retarget import bvh_parse, load_robot
        from treeik.solvers import qp_jit

        # One-off costs in the worker's start-up, not in its first clip (1.5-2 s there, against
        # 0.3-0.4 s for the next): the compiled QP assembly, and the output writer with
        # matplotlib (0.8 s) when the clips get plots.
        qp_jit.warm_up()
        bvh_parse.warm_up()  # the frame rows' compiled parse, Numba loaded just above
        output = importlib.import_module("treeik.retarget.output")
        # The readers and writers a clip imports on first use, so the first clip costs what the
        # next do (tests/test_batch_retarget_fast.py).
        from treeik.retarget.sources import suffixes

        suffixes()  # imports every motion format's reader module
        for name in ("bvh", "keypoints", "formats.treeik"):
            importlib.import_module(f"treeik.retarget.{name}")
        if self.plots:
            output.pyplot()
        state = _WorkerState(load_robot(self.robot))  # one model per worker, for every clip
        self._warm_up(state)
        return state

    def _warm_up(self, state: _WorkerState) -> None:
        """Retarget a short procedural clip, so that what a robot costs once per process is
        paid in the worker's start-up and not by its first clip: the collision pairs' reach
        bounds (their sampling: ~90 ms on the bundled humanoid, ~0.6 s on a Unitree G1), the
        robot with the map's keypoint sites, the bundled map, the geometry figures' per-model
        tables. Every cache it fills is keyed by the model's content and gives the values a
        cold worker computes, so the clips' outputs are the same. A map that fits neither
        dialect's procedural skeleton skips it (the first clip pays, as before)."""
        from treeik.retarget import retarget
        from treeik.retarget.synth import make_clip

        for dialect in ("cmu", "lafan1"):
            motion = make_clip("walk", dialect, fps=120, duration=WARM_UP_S).motion
            try:
                mapping = self.mapping if self.mapping is not None else state.bundled_map(motion)
                retarget(motion, state.robot, mapping, self._settings(), solvers=state.solvers)
            except TreeikError:
                continue
            return

    def run(self, state: _WorkerState, task: Task) -> dict[str, Any]:
        result, finish = self.run_overlapped(state, task)
        if finish is not None:
            finish()
        return result

    def run_overlapped(
        self, state: _WorkerState, task: Task
    ) -> tuple[dict[str, Any], Callable[[], None] | None]:
        """Read and retarget the clip and encode its files (``encode_s``); ``finish()`` writes
        them, fsyncs and renames its folder into place (a pool worker's writer does it while the
        next clip is solved: system calls that release the GIL, so that the writer thread does
        not take it from the next clip at each of its releases)."""
        from treeik.retarget.output import encode

        source, data = task.payload
        if data is not None:
            return self._run_remote(state, task), None
        # a worker on the parent's machine: reads the clip, writes its folder in place
        target = self.clip_dir(task)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = make_temp_dir(target)
        try:
            retargeted, timing = self._retarget(state, Path(source), source)
            t0 = time.perf_counter()
            files = encode(retargeted, self.output)
            timing["encode_s"] = time.perf_counter() - t0
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        result = {"metrics": retargeted.metrics, "timing": timing}

        def finish() -> None:
            from treeik.retarget.output import write_into

            t0 = time.perf_counter()
            try:  # fsynced once, by replace_dir
                write_into(retargeted, tmp, self.plots, self.output, sync=False, files=files)
                replace_dir(tmp, target, guard=_batch_alive)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            timing["write_s"] = time.perf_counter() - t0

        return result, finish

    def _run_remote(self, state: _WorkerState, task: Task) -> dict[str, Any]:
        """A worker on another machine: the clip's bytes in, its output files' bytes out."""
        from treeik.retarget.output import write_into

        source, data = task.payload
        work = Path(tempfile.mkdtemp(prefix="treeik-clip-"))
        try:
            clip = work / Path(source).name  # same name and suffix: load_motion reads by suffix
            clip.write_bytes(data)
            out = work / "out"
            out.mkdir()
            retargeted, timing = self._retarget(state, clip, source)
            t0 = time.perf_counter()
            # fsynced once, by the parent's write_dir_atomic
            write_into(retargeted, out, self.plots, self.output, sync=False)
            timing["write_s"] = time.perf_counter() - t0
            files = {
                p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()
            }
        finally:
            shutil.rmtree(work, ignore_errors=True)
        return {"files": files, "metrics": retargeted.metrics, "timing": timing}

    def _retarget(
        self, state: _WorkerState, clip: Path, source: str
    ) -> tuple[Any, dict[str, float]]:
        """Retarget ``clip`` (the user's ``source``): the result and where the task's time
        went (``read_s``, ``retarget_s``; ``encode_s`` and ``write_s`` are filled in by whoever
        encodes and writes it)."""
        from treeik.retarget import load_motion, retarget

        t0 = time.perf_counter()
        try:
            motion = load_motion(clip)
            t1 = time.perf_counter()
            mapping = self.mapping if self.mapping is not None else state.bundled_map(motion)
            result = retarget(motion, state.robot, mapping, self._settings(), solvers=state.solvers)
        except TreeikError as exc:  # name the user's file, not the worker's copy
            raise type(exc)(str(exc).replace(str(clip), source)) from None
        t2 = time.perf_counter()
        return result, {"read_s": t1 - t0, "retarget_s": t2 - t1, "write_s": 0.0}

    def clip_dir(self, task: Task) -> Path:
        return Path(self.out_dir) / task.key

    def output_path(self, task: Task) -> Path:
        return self.clip_dir(task)

    def commit(self, task: Task, result: Any) -> None:
        """Write the clip's folder a remote worker sent (a local one renamed it into place)."""
        if "files" in result:
            target = self.clip_dir(task)
            target.parent.mkdir(parents=True, exist_ok=True)
            write_dir_atomic(target, result["files"])

    def output_exists(self, task: Task) -> bool:
        """Every output file is there (a clip missing ``motion.npz`` is redone)."""
        from treeik.retarget.output import output_files

        names = output_files(self.output, self.plots)
        return all((self.clip_dir(task) / n).is_file() for n in names)

    def record(self, result: Any) -> dict[str, Any]:
        """The headline metrics and the task's time apart (``seconds`` - ``solve_s``: what the
        clip cost beyond its solve)."""
        m = result["metrics"]
        return {**{k: m[k] for k in HEADLINE if k in m}, **result.get("timing", {})}


def _batch_alive() -> None:
    """Raise when the batch process died: its journal would never record this clip."""
    if parent_gone():
        raise BatchError("the batch process died; the clip's output is not renamed into place")


class _WorkerState:
    """A worker's robot, the bundled map of each skeleton dialect it has met (parsed once), and
    its clips' QP solvers (:class:`~treeik.retarget.pipeline.Solvers`: one per clip rate and
    map, reset before each clip instead of built: with the clear start's companion 8.1 -> 0.4
    ms of CPU a clip on the bundled humanoid, 9.9 -> 0.5 ms on a Unitree G1; docs/scale.md)."""

    def __init__(self, robot: Any):
        from treeik.retarget.pipeline import Solvers

        self.robot = robot
        self._maps: dict[str | None, Any] = {}
        self.solvers = Solvers()

    def bundled_map(self, motion: Any) -> Any:
        """The bundled map for ``motion``'s dialect, else the automatic one, made once per
        dialect; said nowhere: the batch's parent says the automatic map once
        (:func:`retarget_batch`), not each worker."""
        from treeik.retarget.automap import default_map
        from treeik.retarget.mapping import detect_dialect

        dialect = detect_dialect(motion.joint_names)
        if dialect not in self._maps:  # raises: no map
            self._maps[dialect] = default_map(
                self.robot, motion.joint_names, motion.source, announce=False
            )
        return self._maps[dialect]


def clip_seconds(path: Path) -> float:
    """A clip's length [s] from its header (BVH ``Frames`` x ``Frame Time``, a keypoint file's
    frames / fps), without reading its frames; 0 when the header cannot be read or makes no
    sense (the clip's worker reports why: a bad clip fails alone, the batch goes on)."""
    from treeik.retarget.sources import for_path

    try:
        seconds = float(for_path(path).seconds(path))
    except Exception:  # any malformed header (fps = 0, a corrupt member): ordering only
        return 0.0
    return seconds if math.isfinite(seconds) and seconds > 0 else 0.0


def longest_first(files: list[Path]) -> list[Path]:
    """``files`` by clip length, longest first: the last clips to start are short ones, so the
    workers finish close together (the longest-processing-time-first rule)."""
    seconds = {f: clip_seconds(f) for f in files}
    return sorted(files, key=lambda f: -seconds[f])  # stable: equal lengths keep their order


def clip_tasks(root: Path, files: list[Path], carry: bool = True) -> Iterator[Task]:
    """One task per clip, its bytes read (and hashed) only when a worker is free for it.

    ``carry``: the task carries the clip's bytes and its reply the output files' (workers on
    other machines); without, the worker reads the clip at its path and writes its folder in
    place (workers on this machine: nothing large crosses a pipe or Ray's object store)."""
    for f in files:
        data = f.read_bytes()
        yield Task(output_name(f, root), sha256_bytes(data), 1, (str(f), data if carry else None))


def check_robot_fits(model: Any, mapping: Any) -> bool:
    """What no clip can change, refused once before any clip runs or anything is written (one
    line; each clip failed alike after a manifest and a report were written): a map naming a
    frame or rest keyframe the robot lacks; without a map, a robot that no bundled map fits and
    that is not a humanoid (:class:`~treeik.retarget.automap_rest.NotHumanoidError`, as one clip
    says). Returns whether the clips take the automatic map: no map given and no bundled one
    fits (a bundled robot's maps name the same frames in every dialect: one fits, all do)."""
    from treeik.retarget.automap import find_landmarks
    from treeik.retarget.mapping import DIALECTS, bundled_map

    if mapping is not None:
        mapping.check(model, [k.source for k in mapping.keypoints])  # the clips' joints: later
        return False
    for markers in DIALECTS.values():
        try:
            bundled_map(model, markers)
            return False
        except TreeikError:
            continue
    find_landmarks(model)
    return True


def retarget_batch(
    inputs: str,
    robot: str,
    out_dir: str | os.PathLike[str],
    *,
    executor: Executor,
    map: str | None = None,
    plots: bool = False,
    report: bool = True,
    formats: list[str] | tuple[str, ...] | None = None,
    fps: float | None = None,
    joint_order: str | None = None,
    progress: bool = True,
    on_event: EventHook | None = None,
    **options: Any,
) -> Summary:
    """Retarget every clip ``inputs`` names (:func:`expand_inputs`) into ``out_dir``; then, with
    ``report``, write the dataset report over every clip of ``out_dir``
    (:func:`treeik.batch.report.write_report`: ``report.md``, ``report.csv``, ``report/``).

    ``formats``, ``fps``, ``joint_order``: what each clip's motion is written as
    (:func:`treeik.retarget.output.output_spec`). ``options``: ``settings``, a
    :class:`~treeik.retarget.settings.RetargetSettings`, and its fields as overrides
    (``ticks_per_frame``, ``joint_speed``, ``collision``...), as :func:`treeik.retarget.retarget`
    takes them. The settings, the robot, the map and the output options are checked here,
    before any worker starts.
    """
    from treeik.retarget import load_map, load_robot
    from treeik.retarget.output import output_spec
    from treeik.retarget.self_collision import resolve_collision
    from treeik.retarget.settings import settings_from

    settings = settings_from(options.pop("settings", None), options)

    out = Path(out_dir)
    root, files = expand_inputs(inputs, out)
    if out.exists() and not out.is_dir():
        raise BatchError(f"--out {out} exists and is not a folder")
    model = load_robot(robot)
    spec = output_spec(formats, fps, joint_order, model=model)
    mapping = None if map is None else load_map(map)  # a bad map: one error now, not per clip
    if check_robot_fits(model, mapping):  # said once here, by no worker (one per worker before)
        from treeik.retarget.automap import announce_automatic

        announce_automatic(model)
    # No collision geoms: said once here too, and the workers get the setting it leaves.
    settings = resolve_collision(settings, model)
    job = RetargetJob(
        robot=str(robot),
        out_dir=str(out),
        map=None if map is None else str(Path(map).resolve()),
        mapping=mapping,
        plots=plots,
        retarget_settings=settings,
        output=None if spec.is_default() else spec,
        model_sha256=sha256_file(model.path) if model.path else "",
        map_sha256=sha256_file(map) if map is not None else "",
    )
    out.mkdir(parents=True, exist_ok=True)
    remove_leftovers(out / output_name(f, root) for f in files)  # of a run that was killed
    summary = run_batch(
        job,
        clip_tasks(root, longest_first(files), carry=not getattr(executor, "local", False)),
        Manifest(out / MANIFEST_NAME),
        executor,
        total=len(files),
        total_units=len(files),
        progress=progress,
        on_event=on_event,
    )
    if report:
        from treeik.batch.report import write_report

        write_report(out)
    return summary
