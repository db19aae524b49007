"""``treeik retarget``: a motion file (BVH or keypoints) onto a robot, with metrics and plots."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from treeik.atomic import remove_leftovers
from treeik.cli._batch import add_executor_options, run_retarget_many, wants_batch
from treeik.cli._common import (
    add_origin_arguments,
    check_viewer_options,
    interrupts_deferred,
    origin_settings,
    path_arg,
)
from treeik.jsonio import dumps

if TYPE_CHECKING:  # imported when the command runs (the parser is built before NumPy loads)
    from treeik.retarget.settings import RetargetSettings


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "retarget",
        help="retarget a motion (BVH or keypoint .npz) onto a robot: motion.npz, csv, metrics",
        description=(
            "Retarget a human motion onto an MJCF robot: scale the skeleton to the robot, align "
            "the rest poses, detect foot contacts and keep planted feet in place on the ground, "
            "then solve the first frame statically and every later frame with warm-started QP "
            "ticks at the clip's rate (joint position and speed limits held). Without --map, "
            "the bundled map for the clip's naming dialect (CMU or LAFAN1, from its joint names) "
            "and the robot is used, else the robot's automatic map, found from its kinematic "
            "tree and rest pose (one stderr line says so; treeik map MODEL writes it to edit; "
            "how to write one: python -m pydoc treeik.retarget.mapping). Writes "
            "the motion in each --format (default treeik: motion.npz, motion.csv), metrics.json "
            "and plots into --out, all at once (the formats' fields: python -m pydoc "
            "treeik.retarget.formats). Exit 0 when done, 2 on bad input."
        ),
    )
    p.add_argument(
        "motion",
        metavar="MOTION",
        help=f"a motion file, its format by suffix: {_listed('sources', '.')} (the formats: "
        "python -m pydoc treeik.retarget.sources); several: a glob, a folder or a .txt list",
    )
    p.add_argument(
        "--robot",
        required=True,
        metavar="MODEL",
        help="MJCF path or bundled model name (humanoid); gymnasium_humanoid: gymnasium's (pip "
        "install gymnasium)",
    )
    p.add_argument(
        "--map",
        metavar="MAP.toml",
        help="retargeting map (default: the bundled one for the clip's dialect, else the "
        "robot's automatic map: treeik map MODEL)",
    )
    p.add_argument(
        "--out",
        type=path_arg,
        metavar="DIR",
        help="output folder (default: runs/retarget_<motion name>)",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--start", type=float, metavar="S", help="first time to keep [s]")
    p.add_argument("--end", type=float, metavar="S", help="last time to keep [s]")
    p.add_argument(
        "--ticks", type=int, default=1, metavar="N", help="QP ticks per frame (default 1)"
    )
    p.add_argument(
        "--joint-speed",
        type=float,
        metavar="RAD_S",
        help="speed limit of every hinge joint [rad/s] (default 15)",
    )
    p.add_argument(
        "--sole-passes",
        type=int,
        default=4,
        metavar="N",
        help="solves after the first whose foot targets are corrected from the feet's own "
        "geoms (soles on the floor, not in it), at most N: after 2, only while the feet still "
        "skate, float or dig in (0: one solve, about 3x faster than 2; default 4)",
    )
    on_off = p.add_mutually_exclusive_group()
    on_off.add_argument(
        "--collision",
        action="store_true",
        help="keep the robot's geoms apart: the self-collision limit (the default; a robot "
        "without collision geoms says so and runs without)",
    )
    on_off.add_argument(
        "--no-collision",
        action="store_true",
        help="turn the self-collision limit off (faster; hands may go into the body)",
    )
    p.add_argument(
        "--keep-calibration",
        action="store_true",
        help="keep a leading calibration pose (by default a T-pose frame that the take jumps "
        "away from is detected and left out; metrics say how many frames)",
    )
    p.add_argument(
        "--no-chatter-repair",
        action="store_true",
        help="leave the chatter (a hinge reversing faster than 5 rad/s within 3 frames) as "
        "solved: by default, after the sole passes, each reversal is flattened where no floor "
        "figure gets worse (metrics: chatter_repaired_windows, chatter_frames_unrepaired)",
    )
    p.add_argument("--unit", help="BVH unit: m, cm, mm, inch or cmu (default: detected)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--plots", action="store_true", help="a batch: each clip's PNG plots too (off)")
    p.add_argument(
        "--format",
        action="append",
        metavar="NAME",
        help=f"output format, repeatable: {_listed('formats')} (default treeik: motion.npz and "
        "motion.csv; csv: motion_unitree.csv, Unitree/BeyondMimic rows, base quat xyzw, 30 Hz; "
        "mjlab: motion_mjlab.npz, body poses and velocities in the world, 50 Hz; gmr: "
        "motion_gmr.pkl, GMR's dict at the clip's rate)",
    )
    p.add_argument(
        "--fps",
        type=float,
        metavar="HZ",
        help="frame rate of the csv, mjlab and gmr outputs, resampled (PCHIP for positions and "
        "angles, slerp for quaternions); default: each format's own (30, 50, the clip's)",
    )
    p.add_argument(
        "--joint-order",
        metavar="FILE|actuators",
        help="order of the joint columns of csv and mjlab: a file of joint names, one a line, "
        "every joint once; or 'actuators' (the model's actuator order); default: qpos order",
    )
    p.add_argument(
        "--chunk-s",
        type=float,
        metavar="SECONDS",
        help="stream a long BVH clip in chunks of this many seconds: bounded memory, resumable "
        "(rerun the same command after a kill), no plots (python -m pydoc treeik.retarget.stream)",
    )
    p.add_argument(
        "--viz",
        action="store_true",
        help="then open the retargeting viewer (source skeleton beside the robot, timeline, "
        "gizmo edits saved as motion_edited.npz); serves until Ctrl-C",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="--viz: address to listen on (default 127.0.0.1; any other address exposes the "
        "viewer to the network, without authentication)",
    )
    p.add_argument("--port", type=int, default=8080, help="--viz: TCP port (default 8080; 0: any)")
    add_origin_arguments(p)
    # Several clips (MOTION a glob, a folder or a list file) or --workers/--ray: a batch.
    add_executor_options(p)
    p.set_defaults(func=run_retarget)


def _listed(package: str, prefix: str = "") -> str:
    """The modules of treeik/retarget/PACKAGE (the output ``formats``, the motion ``sources``),
    listed without importing treeik.retarget (the parser is built before NumPy loads)."""
    import pkgutil

    import treeik

    folder = Path(treeik.__file__).parent / "retarget" / package
    names = sorted(m.name for m in pkgutil.iter_modules([str(folder)]) if m.name[0] != "_")
    return ", ".join(prefix + n for n in names)


#: The command's flag of each retarget setting it sets (a bad value's error names the flag).
FLAGS = {"ticks_per_frame": "--ticks", "joint_speed": "--joint-speed",
         "collision": "--collision", "keep_calibration": "--keep-calibration",
         "sole_passes": "--sole-passes", "chunk_s": "--chunk-s",
         "chatter_repair": "--no-chatter-repair"}  # fmt: skip


def settings_from_args(args: argparse.Namespace) -> RetargetSettings:
    """The :class:`~treeik.retarget.settings.RetargetSettings` of the command line, checked
    before any file is read; a bad value is one error naming its flag."""
    from treeik.retarget.settings import (
        DEFAULT_JOINT_SPEED,
        RetargetError,
        RetargetSettings,
        positive_setting,
    )

    try:
        if args.chunk_s is not None:
            positive_setting("chunk_s", args.chunk_s)
        return RetargetSettings(
            ticks_per_frame=args.ticks,
            joint_speed=args.joint_speed if args.joint_speed is not None else DEFAULT_JOINT_SPEED,
            collision=None if args.no_collision else "self",
            keep_calibration=args.keep_calibration,
            sole_passes=args.sole_passes,
            chatter_repair=not args.no_chatter_repair,
        )
    except RetargetError as exc:
        flag = FLAGS.get(exc.field or "")
        if flag is None:
            raise
        named = f"{flag} (retarget setting {exc.field})"
        raise RetargetError(str(exc).replace(f"retarget setting {exc.field}", named, 1)) from None


def out_folder(args: argparse.Namespace) -> Path:
    """One clip's output folder: ``--out``, or ``runs/retarget_<clip>``."""
    return Path(args.out) if args.out else Path("runs") / f"retarget_{Path(args.motion).stem}"


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n] + "..."


def check_outputs(args: argparse.Namespace) -> None:
    """The output folder's name and the viewer's options, checked before the solve: a name
    too long for the file system (found when writing, before), without ``--viz`` (ignored,
    silently, before), a ``--viz`` port or origin that the viewer would refuse only after the
    clip is solved and written. A batch checks its clips' names itself."""
    if not wants_batch(args):
        from treeik.retarget.output import long_name
        from treeik.retarget.pipeline import RetargetError

        out = out_folder(args)
        if (long := long_name(out)) is not None:
            part, most = long
            given = "--out" if args.out else "the default output folder (give --out)"
            raise RetargetError(
                f"{given} {_cut(str(out), 60)}: the name {_cut(part, 20)} has "
                f"{len(os.fsencode(part))} bytes, more than the {most} this file system takes"
            )
    check_viewer_options(args)
    if args.viz:
        from treeik.viewer.guard import OriginPolicy
        from treeik.viewer.server import check_port

        check_port(args.port)
        OriginPolicy(args.host, tuple(args.allow_origin), bool(args.any_origin))


def check_motion_path(motion: str) -> None:
    """MOTION that does not exist and has no motion file's suffix (a mistyped folder, a folder
    not made yet): one line saying so, where the suffix check said "unknown motion file type
    ''"; a missing ``clip.bvh`` is its reader's "cannot read"."""
    from treeik.errors import MotionError
    from treeik.retarget.sources import suffixes

    path = Path(motion)
    if not path.exists() and path.suffix.lower() not in suffixes():
        raise MotionError(
            f"{motion}: no such file or folder (MOTION: a motion file, {' or '.join(suffixes())}; "
            "several: a folder, a glob or a .txt list)"
        )


def run_retarget(args: argparse.Namespace) -> int:
    settings = settings_from_args(args)
    check_outputs(args)
    if not wants_batch(args):
        check_motion_path(args.motion)
    if args.chunk_s is not None:
        return _run_streamed(args, settings)
    if wants_batch(args):
        if args.viz:
            from treeik.retarget.pipeline import RetargetError

            raise RetargetError("--viz shows one clip; it cannot be combined with a batch")
        return run_retarget_many(args, settings)
    from treeik.retarget.motion import load_motion
    from treeik.retarget.output import output_spec, write_outputs
    from treeik.retarget.pipeline import RetargetError, load_robot, retarget

    robot = load_robot(args.robot)
    # The output options are checked before the motion is read and solved: one line, now.
    spec = output_spec(args.format, args.fps, args.joint_order, model=robot)
    if args.viz and "treeik" not in spec.formats:
        raise RetargetError("--viz shows motion.npz: add --format treeik")
    motion = load_motion(args.motion, unit=args.unit) if args.unit else load_motion(args.motion)
    whole = None
    if args.start is not None or args.end is not None:
        # The piece stands on the whole clip's floor (one floor), not its own stances' level.
        whole, motion = motion, motion.slice(args.start, args.end)
    result = retarget(motion, robot, args.map, settings, progress=not args.json, whole=whole)
    out = out_folder(args)
    remove_leftovers([out])  # .OUT.XXXXXXXX.tmp/ of a run killed while writing, as a batch does
    with interrupts_deferred():  # a Ctrl-C while writing: --out whole, then exit 130
        write_outputs(result, out, plots=not args.no_plots, spec=spec)
    m = result.metrics
    if args.json:
        print(dumps({**m, "out": str(out)}), flush=True)
        return _stayed(m, out) if _never_moved(result) else _viz(args, result, out)
    frames = f"{m['frames']} frame{'s' if m['frames'] != 1 else ''}"
    print(f"{frames} at {m['fps']:g} Hz, {m['keypoints']} keypoints " + _rate_line(m))
    print(
        f"keypoint RMS {m['keypoint_rms_m'] * 1000:.1f} mm (max {m['keypoint_max_m'] * 1000:.1f}); "
        f"stance slide p95 {m['stance_slide_p95_m'] * 1000:.2f} mm/frame, drift max "
        f"{m['stance_drift_max_m'] * 1000:.1f} mm over {m['contact_phases']} contacts"
    )
    print(
        f"joint-limit violations {m['limit_violations']}; speed at most "
        f"{m['speed_ratio_max']:.2f} of its limit ({m['speed_violations']} above); jerk RMS "
        f"{m['jerk_rms']:.3g} rad/s^3"
    )
    print(geometry_line(m))
    print(
        f"wrote {out}/: {', '.join(spec.files())}, metrics.json"
        + ("" if args.no_plots else ", plots")
    )
    sys.stdout.flush()
    return _stayed(m, out) if _never_moved(result) else _viz(args, result, out)


def _stayed(m: dict, out: Path) -> int:
    """Exit 1 with one line: the robot never moved (:func:`_never_moved`), with or without
    ``--json`` (a script reading the JSON took exit 0 for a motion before)."""
    print(
        f"treeik retarget: error: {m['failed_ticks']} QP ticks failed and the robot never "
        f"moved from its first frame: {out}/ holds no retargeted motion (see metrics.json)",
        file=sys.stderr,
    )
    return 1


def geometry_line(m: dict) -> str:
    """The geometry figures (:mod:`treeik.retarget.quality`) as shares of frames, the field's
    form: on the robot's own geoms, not on the solver's target points."""

    def pct(key: str) -> str:  # NaN (a one-frame clip's floating share): null in metrics.json
        return f"{100 * m[key]:.1f}%" if _finite(m.get(key)) else "-"

    limb = m.get("limb_angle_mean_deg")
    limbs = f"{limb:.1f} deg (p95 {m['limb_angle_p95_deg']:.1f})" if _finite(limb) else "-"
    return (
        f"geometry: non-penetration {pct('nonpenetration_share')}, non-floating "
        f"{pct('nonfloating_share')}, non-skating {pct('nonskating_share')}, feasibility "
        f"{pct('feasibility_share')} (pinned {pct('pinned_share')}, forced "
        f"{pct('forced_share')}), self-penetration "
        f"{m.get('self_penetration_frames', '-')} frames, chatter {pct('chatter_share')}; "
        f"limb angle mean {limbs}"
    )


def _finite(x: object) -> bool:
    try:
        return x is not None and math.isfinite(x)  # type: ignore[arg-type]
    except TypeError:
        return False


def _never_moved(result: object) -> bool:
    """Whether QP ticks failed and the robot stayed where its first frame put it: outputs were
    written, but exiting 0 would pass a robot that never moved for a retargeted motion."""
    import numpy as np

    qpos = result.qpos  # type: ignore[attr-defined]
    failed = result.metrics["failed_ticks"]  # type: ignore[attr-defined]
    return bool(failed) and len(qpos) > 1 and bool(np.all(qpos[1:] == qpos[0]))


def _rate_line(m: dict) -> str:
    """The loop's rate apart from its start-up (the first frame's static solve, and in a new
    process the compiled kernels' load), which a short clip would otherwise be judged on."""
    head = f"({Path(m['map']).name}): "
    startup = "start-up (first-frame solve + compile load)"
    if m["track_frames_per_s"] is None:
        return head + f"solved in {m['solve_s']:.3g} s, all of it {startup}"
    n = m["frames"] - 1
    return head + (
        f"solved {n} frame{'s' if n != 1 else ''} in {m['track_s']:.3g} s "
        f"({m['track_frames_per_s']:,.0f} frames/s) after {m['startup_s']:.3g} s {startup}"
    )


def _viz(args: argparse.Namespace, result: object, out: Path) -> int:
    """``--viz``: the retargeting viewer on the clip just written."""
    if not args.viz:
        return 0
    from treeik.cli.drag import serve_motion
    from treeik.retarget.edits import load_clip
    from treeik.viewer.motion_view import MotionApp

    clip = load_clip(out / "motion.npz")
    app = MotionApp(
        result.model,  # type: ignore[attr-defined]
        clip,
        host=args.host,
        port=args.port,
        **origin_settings(args),
    )
    serve_motion(app, "treeik retarget")
    return 0


def _run_streamed(args: argparse.Namespace, settings: RetargetSettings) -> int:
    """``--chunk-s``: :func:`treeik.retarget.stream.retarget_stream` on one BVH clip."""
    from treeik.retarget.pipeline import RetargetError
    from treeik.retarget.stream import fixed_mmap_threshold, retarget_stream

    clash = [o for o, on in (("--viz", args.viz), ("--start", args.start is not None),
             ("--end", args.end is not None), ("a batch", wants_batch(args)),
             ("--format other than treeik", bool(set(args.format or []) - {"treeik"})),
             ("--fps", args.fps is not None), ("--joint-order", args.joint_order is not None),
             ) if on]  # fmt: skip
    if clash:
        raise RetargetError(
            f"--chunk-s streams one whole clip; it cannot be combined with {clash[0]}"
        )
    from treeik.retarget import sources

    if sources.for_path(args.motion).stream is None:
        can = " and ".join(n.upper() for n in sources.names() if sources.get(n).stream)
        raise RetargetError(f"--chunk-s streams {can} files, not {Path(args.motion).name}")
    out = out_folder(args)
    remove_leftovers([out])
    fixed_mmap_threshold()  # this process streams one clip: no heap creep over its chunks
    m = retarget_stream(
        args.motion, args.robot, out, args.map, settings, chunk_s=args.chunk_s, unit=args.unit,
        progress=not args.json,
    )  # fmt: skip
    if args.json:
        print(dumps({**m, "out": str(out)}), flush=True)
        return 0
    n, chunks = m["frames"], m["streamed"]["chunks"]
    print(f"{n} frame{'s' if n != 1 else ''} at {m['fps']:g} Hz in {chunks} "
          f"chunk{'s' if chunks != 1 else ''} " + _rate_line(m))  # fmt: skip
    print(f"keypoint RMS {m['keypoint_rms_m'] * 1000:.1f} mm (max "
          f"{m['keypoint_max_m'] * 1000:.1f}); joint-limit violations {m['limit_violations']}; "
          f"speed at most {m['speed_ratio_max']:.2f} of its limit")  # fmt: skip
    print(geometry_line(m))
    print(f"wrote {out}/: motion.npz, motion.csv, metrics.json (streamed: no plots)", flush=True)
    return 0
