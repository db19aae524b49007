"""A retargeted clip on disk: its motion in the chosen formats, ``metrics.json`` and plots.

* The motion, in each format asked for (:mod:`treeik.retarget.formats`, one module per format;
  ``treeik`` when none is): ``motion.npz`` and ``motion.csv`` (treeik's own), ``motion_unitree.csv``
  (``csv``), ``motion_mjlab.npz`` (``mjlab``), ``motion_gmr.pkl`` (``gmr``); each format's
  module documents its fields. :class:`OutputSpec` holds the choice: formats, ``fps`` (the
  resampling rate, for the formats that resample) and the joint order.
* ``metrics.json``: :func:`treeik.retarget.metrics.compute_metrics` and the timings.
* ``keypoint_errors.png`` (error of each keypoint over time), ``feet.png`` (contact keypoint
  heights with the detected contact phases shaded), ``joint_speeds.png`` (each joint's speed
  as a share of its limit, the DoFs nearest their limits named), ``geometry.png`` (the lowest
  point of the robot's geoms and of each foot against the −1 cm / +1 cm bands of
  :mod:`treeik.retarget.quality`).

Everything is written into a temporary folder beside ``out_dir`` and renamed into place, so
``out_dir`` holds either the complete set or (on any error) nothing new; each file is itself
written through :func:`treeik.atomic.stage_file` (fsynced, ordinary permissions).
"""

from __future__ import annotations

import io
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from treeik.atomic import make_temp_dir, merge_dir, stage_file
from treeik.errors import MotionError, TreeikError
from treeik.jsonio import dumps
from treeik.model import RobotModel
from treeik.retarget import formats
from treeik.retarget.contacts import runs_of
from treeik.retarget.floor import floor_heights
from treeik.retarget.mapping import RetargetMap, robot_with_points
from treeik.retarget.metrics import joint_speeds
from treeik.retarget.motion import check_fps
from treeik.retarget.pipeline import RetargetResult
from treeik.retarget.quality import FLOATING_M, PENETRATION_M
from treeik.retarget.robot_clip import (
    ACTUATORS,
    RobotClip,
    joint_order,
    read_joint_names,
    resample,
)

__all__ = [
    "OUTPUT_FILES",
    "OutputSpec",
    "encode",
    "long_name",
    "output_files",
    "output_spec",
    "qpos_names",
    "remove_stale",
    "write_into",
    "write_outputs",
]

#: The files of a clip written in the default format.
OUTPUT_FILES = ("motion.npz", "motion.csv", "metrics.json")
PLOT_FILES = ("keypoint_errors.png", "feet.png", "joint_speeds.png", "geometry.png")
_DPI = 100


@dataclass(frozen=True)
class OutputSpec:
    """What a clip's motion is written as.

    Attributes:
        formats: Format names (:func:`treeik.retarget.formats.names`), each once.
        fps: Frame rate [Hz] of the formats that resample; None: each format's default.
        joint_order: The joint columns' order: None (the model's), ``"actuators"``, or the
            joint names (read from a ``--joint-order`` file).
    """

    formats: tuple[str, ...] = formats.DEFAULT_FORMATS
    fps: float | None = None
    joint_order: str | tuple[str, ...] | None = None

    def is_default(self) -> bool:
        return self == OutputSpec()

    def to_dict(self) -> dict[str, Any]:
        """JSON values (a batch's manifest records them)."""
        order = self.joint_order
        return {
            "formats": list(self.formats),
            "fps": self.fps,
            "joint_order": list(order) if isinstance(order, tuple) else order,
        }

    def files(self) -> tuple[str, ...]:
        """The motion files the formats write."""
        return tuple(f for name in self.formats for f in formats.get(name).files)

    def rate(self, fmt: formats.Format, clip_fps: float) -> float:
        """The frame rate ``fmt`` is written at for a clip at ``clip_fps`` [Hz]."""
        if not fmt.resamples:
            return clip_fps
        return self.fps or fmt.fps or clip_fps

    def check(self, model: RobotModel) -> None:
        """Raise now (MotionError, one line) what writing a clip of ``model`` would: a joint
        order that does not fit its joints, a format the robot cannot be written in."""
        order = self.order(model)
        for name in self.formats:
            fmt = formats.get(name)
            if fmt.check is not None:
                fmt.check(model, order)

    def order(self, model: RobotModel) -> Any:
        """The :class:`~treeik.retarget.robot_clip.JointOrder` for ``model``."""
        return joint_order(model, self.joint_order)


def output_spec(
    format_names: list[str] | tuple[str, ...] | None = None,
    fps: float | None = None,
    joint_order_spec: str | os.PathLike[str] | None = None,
    model: RobotModel | None = None,
) -> OutputSpec:
    """An :class:`OutputSpec` from the command line's ``--format`` (repeatable), ``--fps`` and
    ``--joint-order`` (``actuators`` or a file of joint names, read here and, with ``model``,
    checked against its joints).

    Raises:
        MotionError: one line: an unknown format, a rate outside what clips may have
            (:func:`treeik.retarget.motion.check_fps`), ``--fps`` or ``--joint-order`` with
            no chosen format that it applies to, an unreadable joint-order file.
    """
    chosen = formats.check_formats(format_names)
    if fps is not None:
        check_fps(float(fps), "--fps")
        if not any(f.resamples for f in chosen):
            takers = [n for n in formats.names() if formats.get(n).resamples]
            raise MotionError(
                f"--fps resamples the formats {', '.join(takers)}; "
                f"{', '.join(f.name for f in chosen)} keeps the clip's own frames"
            )
    order: str | tuple[str, ...] | None = None
    if joint_order_spec is not None:
        if not any(f.joint_order for f in chosen):
            takers = [n for n in formats.names() if formats.get(n).joint_order]
            raise MotionError(
                f"--joint-order orders the joint columns of the formats {', '.join(takers)}; "
                f"{', '.join(f.name for f in chosen)} keeps the model's qpos order"
            )
        if str(joint_order_spec) == ACTUATORS:
            order = ACTUATORS
        elif model is not None:  # checked with the file's line numbers
            order = joint_order(model, joint_order_spec).names
        else:
            order = tuple(name for _, name in read_joint_names(joint_order_spec))
    spec = OutputSpec(tuple(f.name for f in chosen), None if fps is None else float(fps), order)
    if model is not None:
        spec.check(as_retargeted(model))
    return spec


def as_retargeted(model: RobotModel) -> RobotModel:
    """``model`` with the free joint retargeting gives a robot fixed to the world by a root
    body without joints (dm_control's CMU humanoid: :func:`robot_with_points`), so that the
    formats needing a floating base are checked against the robot the clip moves (the
    written motion has that base; refused before, from the file as it is); else ``model``."""
    return robot_with_points(model, RetargetMap(keypoints=()), floating=True)


def output_files(spec: OutputSpec | None = None, plots: bool = True) -> tuple[str, ...]:
    """Every file a clip's folder gets: the formats' files, metrics.json and the plots."""
    spec = spec or OutputSpec()
    return (*spec.files(), "metrics.json", *(PLOT_FILES if plots else ()))


def qpos_names(result: RetargetResult) -> list[str]:
    """One name per qpos coordinate: ``root_x .. root_qz`` for a free joint, ``name`` for a
    hinge or slide, ``name_qw ..`` for a ball."""
    from treeik.retarget.formats.treeik import qpos_names as names

    return names(result.model)


def write_outputs(
    result: RetargetResult,
    out_dir: str | Path,
    *,
    plots: bool = True,
    spec: OutputSpec | None = None,
) -> Path:
    """Write the outputs into ``out_dir`` (created; existing files of the same names replaced,
    and a previous run's files of formats or plots this run does not write removed).

    Raises:
        TreeikError: ``out_dir`` exists and is not a folder; MotionError: the motion cannot be
            written in a chosen format (a robot without a floating base, a joint order that
            does not fit); nothing is written then.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise TreeikError(f"{out}: output path exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out)  # .OUT.XXXXXXXX.tmp: remove_leftovers finds it after a kill
    try:
        write_into(result, tmp, plots, spec)
        merge_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    remove_stale(out, output_files(spec, plots))
    return out


def remove_stale(out: Path, written: tuple[str, ...]) -> None:
    """Remove from ``out`` the output files (:func:`output_files` of every format, plots)
    that are not ``written``: a previous run's, which would pass for this run's motion beside
    its metrics.json. Other files are the user's and stay."""
    for name in set(output_files(OutputSpec(tuple(formats.names())))) - set(written):
        (out / name).unlink(missing_ok=True)


#: The bytes a writer's temporary folder adds to the name of the folder it replaces
#: (``.NAME.XXXXXXXX.tmp``, :func:`treeik.atomic.make_temp_dir`).
TEMP_NAME_EXTRA = 14


def long_name(
    path: str | os.PathLike[str], where: str | os.PathLike[str] | None = None
) -> tuple[str, int] | None:
    """The first part of the output folder ``path`` too long for the file system it is on
    (``where``'s, by default its own), with the most bytes it may have; None: all fit.

    Each part may have the file system's NAME_MAX bytes, the last :data:`TEMP_NAME_EXTRA`
    fewer: it is written as a temporary folder named after it. Checked before a solve, so
    that a long name fails now, not when the outputs are written.
    """
    probe = Path(where if where is not None else path).absolute()
    while not os.path.exists(probe) and probe != probe.parent:  # False for a name too long
        probe = probe.parent
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
    except (AttributeError, OSError, ValueError):  # no pathconf (Windows), or no answer
        name_max = 255
    parts = Path(path).parts
    for i, part in enumerate(parts):
        most = name_max - (TEMP_NAME_EXTRA if i == len(parts) - 1 else 0)
        if len(os.fsencode(part)) > most:
            return part, most
    return None


def _write_file(path: Path, write: Any, sync: bool = True) -> None:
    """``write(fh)`` into ``path``: staged and renamed (fsynced with ``sync``); without
    ``sync``, written in place: the caller renames (and fsyncs) the whole folder, which it
    removes on an error, so a staging name and a rename per file buy nothing there."""
    if sync:
        os.replace(stage_file(path, write, sync=True), path)
        return
    with open(path, "wb") as fh:  # the mode stage_file gives: 0o666 less the umask
        write(fh)


def encode(result: RetargetResult, spec: OutputSpec | None = None) -> dict[str, bytes]:
    """The bytes of each motion file of ``spec``'s formats and of ``metrics.json`` (file name ->
    bytes, in the order they are written), made in memory: what :func:`write_into` writes.

    A batch worker encodes its clip in its own thread and leaves its writer thread only the
    system calls (a write per file, the fsyncs, the rename), which release the GIL: when the
    writer thread formatted the files itself, each of the next clip's many releases of the
    GIL (NumPy's larger loops, the compiled kernels) handed it over, and on a loaded host
    each hand-back waited for a scheduler slot (docs/scale.md, "The bench's phases").

    Raises:
        MotionError: a format that cannot be written (:meth:`OutputSpec.check`), before any
            file is encoded.
    """
    spec = spec or OutputSpec()
    spec.check(result.model)  # before any file: a format that cannot be written fails first
    order = spec.order(result.model)
    clips: dict[float, RobotClip] = {}  # one resampling (and its kinematics) per rate
    files: dict[str, bytes] = {}
    for name in spec.formats:
        fmt = formats.get(name)
        rate = spec.rate(fmt, result.fps)
        if rate not in clips:
            clips[rate] = RobotClip(result, resample(result.model, result.qpos, result.fps, rate),
                                    rate, order)  # fmt: skip
        for file in fmt.files:
            buffer = io.BytesIO()
            fmt.write(clips[rate], file, buffer)
            files[file] = buffer.getvalue()
    files["metrics.json"] = (dumps(result.metrics, indent=2) + "\n").encode("utf-8")
    return files


def write_into(
    result: RetargetResult,
    folder: Path,
    plots: bool = True,
    spec: OutputSpec | None = None,
    *,
    sync: bool = True,
    files: dict[str, bytes] | None = None,
) -> None:
    """Write the output files into the existing ``folder``, each file whole (staged and
    renamed), but not the set atomically: for a caller that renames the folder into place
    itself (a batch worker, :func:`write_outputs`). ``sync=False``: the files are written in
    place, not fsynced, for a caller that fsyncs them when it renames the folder
    (:func:`treeik.atomic.replace_dir`) and removes the folder on an error. ``files``: the
    motion files and metrics.json already encoded (:func:`encode`); None: encoded here."""
    if files is None:
        files = encode(result, spec)
    for name, data in files.items():
        _write_file(folder / name, lambda fh, d=data: fh.write(d), sync)
    if plots:
        plot_keypoint_errors(result, folder / "keypoint_errors.png")
        plot_feet(result, folder / "feet.png")
        plot_joint_speeds(result, folder / "joint_speeds.png")
        plot_geometry(result, folder / "geometry.png")


def pyplot() -> Any:
    """matplotlib's pyplot on the file backend, imported on first use: 0.8 s that a run with
    ``plots=False`` (and a batch worker's start-up) should not pay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def dof_names(result: RetargetResult) -> list[str]:
    """One name per velocity DoF (the columns of :func:`joint_speeds`): ``root_vx .. root_wz``
    for a free joint, ``name_wx ..`` for a ball, ``name`` for a hinge or slide."""
    names: list[str] = []
    for j in result.model.joints:
        if j.type == "free":
            names += [f"{j.name}_{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz")]
        elif j.type == "ball":
            names += [f"{j.name}_{a}" for a in ("wx", "wy", "wz")]
        else:
            names.append(j.name)
    return names


def keypoint_errors_figure(result: RetargetResult) -> Any:
    """The figure of :func:`plot_keypoint_errors`: one line per keypoint, no two styled alike."""
    from treeik.plots import distinct_styles  # imports matplotlib: only when plotting

    plt = pyplot()
    t = np.arange(result.qpos.shape[0]) / result.fps
    err = np.linalg.norm(result.robot_points - result.keypoints, axis=-1)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    shown = [
        i for i in range(len(result.source_names)) if result.map.keypoints[i].position_cost > 0
    ]
    for i, style in zip(shown, distinct_styles(len(shown)), strict=True):
        ax.plot(t, err[:, i] * 1000, lw=1.1, label=result.source_names[i], **style)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("keypoint error [mm]")
    rms = result.metrics["keypoint_rms_m"] * 1000
    ax.set_title(f"keypoint errors (RMS {rms:.1f} mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    fig.tight_layout()
    return fig


def plot_keypoint_errors(result: RetargetResult, path: Path) -> Path:
    """Distance of each robot point from its target over time [m]."""
    fig = keypoint_errors_figure(result)
    fig.savefig(path, dpi=_DPI)
    pyplot().close(fig)
    return path


def plot_feet(result: RetargetResult, path: Path) -> Path:
    """Height of each contact keypoint's robot point, with its detected contacts shaded."""
    plt = pyplot()
    idx = np.flatnonzero(result.contact_keypoints)
    t = np.arange(result.qpos.shape[0]) / result.fps
    fig, axes = plt.subplots(max(1, idx.size), 1, figsize=(10, 1.8 * max(1, idx.size) + 0.6),
                             sharex=True, squeeze=False)  # fmt: skip
    for ax, i in zip(axes[:, 0], idx, strict=False):
        ax.plot(t, result.robot_points[:, i, 2] * 1000, color="tab:blue", lw=1.2, label="robot")
        ax.plot(t, result.keypoints[:, i, 2] * 1000, "--", color="tab:orange", lw=1, label="target")
        for a, b in runs_of(result.contacts[:, i]):
            ax.axvspan(t[a], t[b - 1], color="tab:green", alpha=0.15, lw=0)
        ax.set_ylabel(f"{result.source_names[i]}\nz [mm]", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_title("contact keypoints: height (green: detected contact)")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


#: DoFs named in the joint-speed plot's legend: those that come closest to their limits.
NAMED_DOFS = 8


def joint_speeds_figure(result: RetargetResult) -> Any:
    """The figure of :func:`plot_joint_speeds`: the :data:`NAMED_DOFS` DoFs nearest their
    limits in colour, named in the legend with their peak; the others grey."""
    from treeik.plots import distinct_styles  # imports matplotlib: only when plotting

    plt = pyplot()
    v = joint_speeds(result.model, result.qpos, result.fps)
    ratio = np.abs(v) / result.speed_limits[None] if v.size else np.zeros((0, 0))
    t = np.arange(1, result.qpos.shape[0]) / result.fps
    fig, ax = plt.subplots(figsize=(10, 4.5))
    if ratio.size:
        peak = ratio.max(axis=0)
        top = [int(d) for d in np.argsort(-peak, kind="stable")[:NAMED_DOFS]]
        others = [d for d in range(ratio.shape[1]) if d not in top]
        if others:
            ax.plot(t, ratio[:, others], color="0.7", lw=0.6)
            ax.plot([], [], color="0.7", lw=0.6, label=f"{len(others)} other DoFs")
        names = dof_names(result)
        for d, style in zip(top, distinct_styles(len(top)), strict=True):
            ax.plot(t, ratio[:, d], lw=1.1, label=f"{names[d]} (peak {peak[d]:.2f})", **style)
    ax.axhline(1.0, color="black", ls="--", lw=1.2, label="limit")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|speed| / limit")
    ax.set_ylim(0, 1.5)  # room above the limit for the legend
    ax.set_title("joint speeds against their limits (every DoF)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper center")
    fig.tight_layout()
    return fig


def plot_joint_speeds(result: RetargetResult, path: Path) -> Path:
    """Each DoF's |speed| as a share of its limit (1 = at the limit)."""
    fig = joint_speeds_figure(result)
    fig.savefig(path, dpi=_DPI)
    pyplot().close(fig)
    return path


def plot_geometry(result: RetargetResult, path: Path) -> Path:
    """Height of the robot's lowest geom point and of each foot's [mm], with the
    non-penetration (−1 cm) and non-floating (+1 cm) bands; the source's feet down shaded."""
    plt = pyplot()
    fh = floor_heights(
        result.model, result.qpos, result.fps, result.frame_names, result.contact_keypoints
    )
    t = np.arange(result.qpos.shape[0]) / result.fps
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(t, fh.lowest * 1000, color="black", lw=1.4, label="lowest geom")
    colours = ("tab:blue", "tab:orange", "tab:purple", "tab:brown")
    for f, (name, kp) in enumerate(zip(fh.feet, fh.foot_keypoints, strict=True)):
        c = colours[f % len(colours)]
        ax.plot(t, fh.foot_lowest[:, f, 2] * 1000, color=c, lw=1, label=name)
        for a, b in runs_of(result.contacts[:, kp].any(axis=1)):
            ax.axvspan(t[a], t[b - 1], color=c, alpha=0.08, lw=0)
    ax.axhline(PENETRATION_M * 1000, color="tab:red", ls="--", lw=1, label="−1 cm")
    ax.axhline(FLOATING_M * 1000, color="tab:green", ls="--", lw=1, label="+1 cm")
    m = result.metrics
    ax.set_title(
        f"robot geometry over the floor: non-penetration {m['nonpenetration_share']:.1%}, "
        f"non-floating {m['nonfloating_share']:.1%} (shaded: source foot down)"
    )
    ax.set_xlabel("time [s]")
    ax.set_ylabel("height [mm]")
    ax.set_ylim(min(-30.0, float(np.nanmin(fh.lowest)) * 1000 - 5), 60.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path
