"""A retargeted clip on disk: ``motion.npz``, ``motion.csv``, ``metrics.json`` and plots.

* ``motion.npz``: ``qpos`` ``(T, nq)``, ``fps``, ``joint_names`` (the robot's joints in qpos
  order), ``qpos_names`` (one name per qpos column), ``frame_names`` and ``source_names`` (the
  keypoints), ``keypoints`` ``(T, K, 3)`` (the scaled source keypoints the robot aimed at [m]),
  ``robot_points`` ``(T, K, 3)``, ``contacts`` ``(T, K)``.
* ``motion.csv``: ``time`` [s] then one column per qpos coordinate.
* ``metrics.json``: :func:`treeik.retarget.metrics.compute_metrics` and the timings.
* ``keypoint_errors.png`` (error of each keypoint over time), ``feet.png`` (contact keypoint
  heights with the detected contact phases shaded), ``joint_speeds.png`` (each joint's speed
  as a share of its limit, the DoFs nearest their limits named), ``geometry.png`` (the lowest
  point of the robot's geoms and of each foot against the −1 cm / +1 cm bands of
  :mod:`treeik.retarget.quality`).

Everything is written into a temporary folder beside ``out_dir`` and renamed into place, so
``out_dir`` holds either the complete set or (on any error) nothing new.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from treeik.atomic import make_temp_dir
from treeik.errors import TreeikError
from treeik.jsonio import dumps
from treeik.retarget.metrics import joint_speeds
from treeik.retarget.pipeline import RetargetResult
from treeik.retarget.quality import FLOATING_M, PENETRATION_M, floor_heights

__all__ = ["OUTPUT_FILES", "qpos_names", "write_into", "write_outputs"]

OUTPUT_FILES = ("motion.npz", "motion.csv", "metrics.json")
PLOT_FILES = ("keypoint_errors.png", "feet.png", "joint_speeds.png", "geometry.png")
_DPI = 100


def qpos_names(result: RetargetResult) -> list[str]:
    """One name per qpos coordinate: ``root_x .. root_qz`` for a free joint, ``name`` for a
    hinge or slide, ``name_qw ..`` for a ball."""
    names: list[str] = []
    for j in result.model.joints:
        if j.type == "free":
            names += [f"{j.name}_{a}" for a in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        elif j.type == "ball":
            names += [f"{j.name}_{a}" for a in ("qw", "qx", "qy", "qz")]
        else:
            names.append(j.name)
    return names


def write_outputs(result: RetargetResult, out_dir: str | Path, *, plots: bool = True) -> Path:
    """Write the outputs into ``out_dir`` (created; existing files of the same names replaced).

    Raises:
        TreeikError: ``out_dir`` exists and is not a folder.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise TreeikError(f"{out}: output path exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(out)  # .OUT.XXXXXXXX.tmp: remove_leftovers finds it after a kill
    try:
        write_into(result, tmp, plots)
        if out.exists():
            # Replace our own files in an existing folder one by one (each a rename).
            for f in tmp.iterdir():
                f.replace(out / f.name)
            tmp.rmdir()
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def write_into(result: RetargetResult, folder: Path, plots: bool = True) -> None:
    """Write the output files into the existing ``folder``, as they come (not atomically): for
    a caller that renames the folder into place itself (a batch worker)."""
    names = qpos_names(result)
    with open(folder / "motion.npz", "wb") as fh:
        np.savez_compressed(
            fh,
            qpos=result.qpos,
            fps=np.float64(result.fps),
            joint_names=np.array(result.joint_names),
            qpos_names=np.array(names),
            frame_names=np.array(result.frame_names),
            source_names=np.array(result.source_names),
            keypoints=result.keypoints,
            robot_points=result.robot_points,
            contacts=result.contacts,
        )
    times = np.arange(result.qpos.shape[0]) / result.fps
    table = np.column_stack([times, result.qpos])
    header = ",".join(["time", *names])
    np.savetxt(folder / "motion.csv", table, delimiter=",", header=header, comments="", fmt="%.9g")
    (folder / "metrics.json").write_text(dumps(result.metrics, indent=2) + "\n", encoding="utf-8")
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


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=False))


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
        for a, b in _runs(result.contacts[:, i]):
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
        for a, b in _runs(result.contacts[:, kp].any(axis=1)):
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
