"""PNG plots of a run (matplotlib, Agg backend, no display needed).

* ``path.png`` — desired vs actual path of every frame: planar (x–y) when the whole run stays
  in one horizontal plane, as for the 2R arm; 3D otherwise.
* ``joints.png`` — joint time histories, one panel per joint, like the report's figures, with
  the joint limits dashed and the region past them shaded.
* ``errors.png`` — position [m] and rotation [rad] tracking error vs time, log scale (only the
  parts each frame tracks).
* ``collision.png`` — with measured collision pairs: the signed distance [m] of the closest
  pairs vs time, with ``minimum_distance`` and contact (0) marked.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from treeik.runner import RunResult

_DPI = 110
#: matplotlib's ten categorical colours; :func:`distinct_styles` repeats them with other dashes.
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
            "tab:pink", "tab:gray", "tab:olive", "tab:cyan")  # fmt: skip
_DASHES = ("-", "--", ":", "-.")
# Below this, errors are drawn at this floor so a log axis can show exact tracking.
_ERROR_FLOOR = 1e-16


def distinct_styles(n: int) -> list[dict[str, str]]:
    """``n`` line styles (``color``, ``ls``) told apart in a legend: the ten categorical colours
    solid, then dashed, dotted and dash-dotted (40 distinct; more repeat).

    >>> styles = distinct_styles(13)
    >>> len({(s["color"], s["ls"]) for s in styles}), styles[10]
    (13, {'color': 'tab:blue', 'ls': '--'})
    """
    k = len(_COLOURS)
    return [{"color": _COLOURS[i % k], "ls": _DASHES[(i // k) % len(_DASHES)]} for i in range(n)]


def is_planar(result: RunResult, tol: float = 1e-9) -> bool:
    """True when every desired and actual point shares one z value (within ``tol`` [m])."""
    z = np.concatenate(
        [result.p_target[f][:, 2] for f in result.frames]
        + [result.p_actual[f][:, 2] for f in result.frames]
    )
    return bool(np.ptp(z) < tol)


def _title(result: RunResult) -> str:
    return f"{result.scenario.name}: {result.solver} ({result.mode}, {result.scenario.rate:g} Hz)"


def plot_paths(result: RunResult, path: Path) -> Path:
    """Desired vs actual path per frame."""
    frames = result.frames
    planar = is_planar(result)
    cols = min(3, len(frames))
    rows = math.ceil(len(frames) / cols)
    fig = plt.figure(figsize=(5.2 * cols, 4.8 * rows))
    for i, f in enumerate(frames):
        des, act = result.p_target[f], result.p_actual[f]
        if planar:
            ax = fig.add_subplot(rows, cols, i + 1)
            ax.plot(des[:, 0], des[:, 1], "-", color="tab:blue", lw=2.5, label="desired")
            ax.plot(act[:, 0], act[:, 1], "--", color="tab:orange", lw=1.5, label="actual")
            ax.plot(*des[0, :2], "o", color="tab:green", label="start")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, alpha=0.3)
        else:
            ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
            ax.plot(*des.T, "-", color="tab:blue", lw=2.5, label="desired")
            ax.plot(*act.T, "--", color="tab:orange", lw=1.5, label="actual")
            ax.scatter(*des[0], color="tab:green", label="start")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            both = np.vstack([des, act])
            mid = 0.5 * (both.max(axis=0) + both.min(axis=0))
            half = max(0.5 * float(np.max(np.ptp(both, axis=0))), 0.05)
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_zlim(mid[2] - half, mid[2] + half)
        err = result.frame_metrics[f]
        if err.max_position is None:  # orientation-only: its position is free, not an error
            ax.set_title(f"{f}: orientation only (position free)")
        else:
            ax.set_title(f"{f}: max error {err.max_position:.2e} m")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(_title(result) + " — desired vs actual path")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plot_joints(result: RunResult, path: Path) -> Path:
    """Joint displacement vs time, one panel per joint, limits dashed."""
    joints = [j for j in result.scenario.model.joints if j.type in ("hinge", "slide")]
    cols = 1 if len(joints) <= 3 else 3
    rows = math.ceil(len(joints) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.0 * cols, 2.4 * rows + 0.6), squeeze=False, sharex=True
    )
    for ax, j in zip(axes.flat, joints, strict=False):
        unit = "rad" if j.type == "hinge" else "m"
        x = result.q[:, j.qpos_adr]
        ax.plot(result.t, x, color="tab:blue")
        pad = max(0.15 * float(np.ptp(x)), 0.05)
        lo, hi = float(np.min(x)) - pad, float(np.max(x)) + pad
        if j.range is not None:
            # Both limits always in view (how close the motion comes to them is the point), the
            # region past them shaded.
            lo, hi = min(lo, j.range[0] - pad), max(hi, j.range[1] + pad)
            for bound, beyond in zip(j.range, (lo, hi), strict=True):
                ax.axhline(bound, color="tab:red", ls="--", lw=0.8)
                ax.axhspan(min(bound, beyond), max(bound, beyond), color="tab:red", alpha=0.08)
            ax.text(
                0.99, 0.02, f"limits [{j.range[0]:.3g}, {j.range[1]:.3g}] {unit}",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="tab:red",
            )  # fmt: skip
        ax.set_ylim(lo, hi)
        ax.set_title(f"{j.name} displacement", fontsize=9)
        ax.set_ylabel(f"{j.name} [{unit}]")
        ax.grid(True, alpha=0.3)
    for ax in axes.flat[len(joints) :]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    fig.suptitle(_title(result) + " — joint time histories")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.45 / fig.get_figheight()))  # room for the title
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plot_errors(result: RunResult, path: Path) -> Path:
    """Position and rotation tracking error vs time per frame (log scale)."""
    any_rot = any(not _position_only(result, f) for f in result.frames)
    fig, axes = plt.subplots(
        2 if any_rot else 1, 1, figsize=(8, 6 if any_rot else 3.6), squeeze=False, sharex=True
    )
    for f in result.frames:
        if result.frame_metrics[f].max_position is not None:  # not orientation-only
            axes[0, 0].semilogy(
                result.t, np.maximum(result.position_error[f], _ERROR_FLOOR), label=f"{f}"
            )
        if any_rot and not _position_only(result, f):
            axes[1, 0].semilogy(
                result.t, np.maximum(result.rotation_error[f], _ERROR_FLOOR), label=f"{f}"
            )
    tol = result.tolerance
    if tol.max_position is not None and tol.max_position > 0:
        axes[0, 0].axhline(tol.max_position, color="k", ls=":", lw=1, label="max tolerance")
    axes[0, 0].set_ylabel("position error [m]")
    if any_rot:
        if tol.max_rotation is not None and tol.max_rotation > 0:
            axes[1, 0].axhline(tol.max_rotation, color="k", ls=":", lw=1, label="max tolerance")
        axes[1, 0].set_ylabel("rotation error [rad]")
    for ax in axes[:, 0]:
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # an empty legend would warn
            ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time t [s]")
    fig.suptitle(_title(result) + " — tracking error")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _position_only(result: RunResult, frame: str) -> bool:
    return next(f.position_only for f in result.scenario.frames if f.frame == frame)


#: Pairs drawn in ``collision.png``: the ones that came closest.
CLOSEST_PAIRS = 6


def plot_collision(result: RunResult, path: Path) -> Path:
    """Signed distance of the closest measured pairs vs time [m]."""
    d, pairs = result.collision_distance, result.collision_pairs
    settings = result.scenario.collision_settings()
    assert d is not None and pairs is not None and settings is not None
    fig, ax = plt.subplots(figsize=(8, 4.5))
    order = np.argsort(np.min(d, axis=0))[:CLOSEST_PAIRS]
    for i in order:
        a, b = pairs.names[i]
        ax.plot(result.t, d[:, i], lw=1.5, label=f"{a}–{b}")
    ax.axhline(settings.minimum_distance, color="tab:green", ls="--", lw=1, label="minimum")
    ax.axhline(0.0, color="tab:red", ls="-", lw=1, label="contact")
    top = max(float(settings.detection_distance) * 3, float(np.min(d)) + 0.01)
    ax.set_ylim(min(float(np.min(d)) * 1.1, -0.005), top)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("signed distance [m]")
    on = "on" if result.collision_on else "off"
    ax.set_title(f"{_title(result)}: closest pairs, avoidance {on}")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def save_all(result: RunResult, out_dir: Path) -> list[Path]:
    """Write :data:`treeik.runner.PLOT_FILES`: ``path.png``, ``joints.png``, ``errors.png``
    (and ``collision.png`` when pairs were measured)."""
    from treeik.runner import PLOT_FILES

    path, joints, errors, collision = (out_dir / name for name in PLOT_FILES)
    out = [plot_paths(result, path), plot_joints(result, joints), plot_errors(result, errors)]
    if result.collision_distance is not None and result.collision_distance.size:
        out.append(plot_collision(result, collision))
    return out
