"""``treeik drag``: drag one gizmo per end-effector in the browser; live IK follows."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from treeik.cli._common import (
    add_collision_arguments,
    add_origin_arguments,
    collision_setting,
    interrupted,
    interrupts_deferred,
    origin_settings,
    parse_floats,
    parse_frames,
)
from treeik.errors import ViewerError
from treeik.solvers.registry import check_backend, solver_names

if TYPE_CHECKING:
    from treeik.model import RobotModel

MODEL_HELP = "MJCF file path or bundled model name (default: seed_tree)"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "drag",
        help="interactive viewer: drag end-effector gizmos in a browser, live IK follows",
        description=(
            "Open a viser viewer of MODEL with one transform gizmo per end-effector. Dragging a "
            "gizmo moves that frame's target; the IK loop runs at a fixed rate in its own thread "
            "and the robot follows while the other targets hold. A translucent ghost shows the "
            "POE Newton baseline's solution for the same targets. The GUI picks solver and QP "
            "backend, sets per-frame costs, shows errors and the loop rate. Listens on "
            "127.0.0.1 unless --host says otherwise."
        ),
    )
    p.add_argument("model", metavar="MODEL", nargs="?", default="seed_tree", help=MODEL_HELP)
    p.add_argument(
        "--frames",
        help="comma-separated end-effector frames (site, body or geom names; com: the centre of "
        "mass, with --solver qp); default: all sites",
    )
    p.add_argument(
        "--solver", choices=solver_names(), default="qp", help="solver driving the robot"
    )
    p.add_argument("--backend", help="QP backend for --solver qp (default: the solver's choice)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, this machine only; any other address "
        "makes the viewer reachable from the network, without authentication)",
    )
    p.add_argument("--port", type=int, default=8080, help="TCP port (default 8080; 0: any free)")
    add_origin_arguments(p)
    p.add_argument("--rate", type=float, default=200.0, help="IK loop rate [Hz] (default 200)")
    p.add_argument(
        "--orientation-cost",
        type=float,
        help="initial orientation cost of every frame [cost]/[rad] (default: 1 if the robot has "
        "6 joints per end-effector, else 0: position-only)",
    )
    p.add_argument(
        "--cost",
        action="append",
        default=[],
        metavar="FRAME=POS[,ORI]",
        help="initial costs of one frame, position [cost]/[m] and optionally orientation "
        "[cost]/[rad]; repeatable (e.g. --cost left_foot=10,10 to keep a foot planted)",
    )
    p.add_argument("--no-ghost", action="store_true", help="do not run the POE ghost")
    add_collision_arguments(p)
    p.add_argument(
        "--obstacle",
        action="append",
        default=[],
        metavar="NAME=TYPE:SIZE@X,Y,Z",
        help="add an obstacle to the world, as a scenario's [[obstacles]]: TYPE sphere (SIZE "
        "r), capsule (r,half length, along z) or box (hx,hy,hz) [m] at X,Y,Z [m]; repeatable "
        "(e.g. post=capsule:0.2,0.6@0.75,2.9,5.05). With --collision its geoms join the "
        "environment",
    )
    p.add_argument(
        "--scenario",
        metavar="SCENARIO",
        help="scenario TOML file or bundled name (treeik list scenarios) to offer in the GUI's "
        "play / pause control (same model)",
    )
    p.add_argument(
        "--motion",
        metavar="MOTION.npz",
        help="a retargeted motion.npz (treeik retarget) to play and edit: source skeleton beside "
        "the robot, a timeline, one gizmo per mapped frame; MODEL is the robot it was "
        "retargeted onto (gymnasium_humanoid allowed)",
    )
    p.set_defaults(func=run_drag)


def serve(app: Any, command: str, lines: Callable[[], list[str]]) -> None:
    """Start ``app``, print ``lines()`` once it is up, serve until Ctrl-C or SIGTERM.

    From the server's start to its stop a Ctrl-C is only flagged (the loop below reads it): a
    KeyboardInterrupt raised inside the scene's build, viser's or threading's code left them
    half done (a stop that hung); one during the start stops the viewer once it is up."""
    stopping = False
    with interrupts_deferred(raise_after=False):
        try:
            app.start()
            if not interrupted():
                for line in lines():
                    print(line, flush=True)
                if app.warning:
                    print(f"{command}: {app.warning}", file=sys.stderr, flush=True)
            while not interrupted() and not app.wait(0.25):
                pass
        except KeyboardInterrupt:  # a second Ctrl-C
            stopping = True
        finally:
            if stopping or interrupted():
                print(f"{command}: stopping", file=sys.stderr, flush=True)
            app.stop()


def serve_motion(app: Any, command: str) -> None:
    """Serve a :class:`~treeik.viewer.motion_view.MotionApp` (``retarget --viz``, ``drag
    --motion``)."""
    from treeik.viewer.motion_view import summary_lines

    serve(app, command, lambda: summary_lines(app, command))


def run_motion(args: argparse.Namespace) -> int:
    """``treeik drag MODEL --motion FILE``: the retargeting viewer."""
    from treeik.retarget.edits import load_clip
    from treeik.retarget.pipeline import load_robot
    from treeik.viewer.motion_view import MotionApp

    # The motion viewer's frames are the map's and its solver the retargeting QP: flags of the
    # drag viewer that it would not honour are refused by name, never ignored.
    given = {
        "--frames": args.frames,
        "--scenario": args.scenario,
        "--cost": args.cost,
        "--obstacle": args.obstacle,
        "--collision": collision_setting(args),
        "--solver": args.solver != "qp",
        "--backend": args.backend,
        "--orientation-cost": args.orientation_cost is not None,
        "--no-ghost": args.no_ghost,
    }
    for flag, value in given.items():
        if value:
            raise ViewerError(f"{flag} cannot be combined with --motion")
    clip = load_clip(args.motion)
    model = load_robot(args.model)
    app = MotionApp(
        model, clip, host=args.host, port=args.port, rate=args.rate, **origin_settings(args)
    )
    serve_motion(app, "treeik drag")
    return 0


def _parse_cost(text: str) -> tuple[str, float, float | None]:
    """``FRAME=POS[,ORI]`` → (frame, position cost, orientation cost or None)."""
    name, sep, values = text.partition("=")
    if not sep or not name:
        raise ViewerError(f"--cost {text!r}: expected FRAME=POS[,ORI], e.g. left_foot=10,10")
    nums = parse_floats(values, f"--cost {name}")
    if nums.size not in (1, 2) or np.any(nums < 0):
        raise ViewerError(f"--cost {text!r}: give 1 or 2 costs >= 0 (position[, orientation])")
    return name, float(nums[0]), float(nums[1]) if nums.size == 2 else None


def _parse_obstacle(text: str) -> dict[str, object]:
    """``NAME=TYPE:SIZE@X,Y,Z`` → an ``[[obstacles]]`` table (checked by the scenario's code)."""
    name, sep, rest = text.partition("=")
    kind, sep2, rest = rest.partition(":")
    size, sep3, where = rest.partition("@")
    if not (sep and sep2 and sep3 and name and kind):
        raise ViewerError(
            f"--obstacle {text!r}: expected NAME=TYPE:SIZE@X,Y,Z, e.g. ball=sphere:0.1@0.3,0,1"
        )
    return {
        "name": name,
        "type": kind,
        "size": parse_floats(size, f"--obstacle {name} size").tolist(),
        "position": parse_floats(where, f"--obstacle {name} position").tolist(),
    }


def drag_model(args: argparse.Namespace) -> tuple[RobotModel, dict[str, Any] | None]:
    """The model to drag (with ``--obstacle``s added) and the ``collision`` setting (with
    the obstacles in its environment)."""
    from treeik.model import load_model
    from treeik.scenario import add_obstacles

    model = load_model(args.model)
    collision = collision_setting(args)
    if args.obstacle:
        items = [_parse_obstacle(text) for text in args.obstacle]
        model, names = add_obstacles(model, items)
        if collision is not None:
            env = list(collision.get("environment", []))
            collision["environment"] = env + [n for n in names if n not in env]
    return model, collision


def run_drag(args: argparse.Namespace) -> int:
    if args.motion:
        return run_motion(args)
    from treeik.solvers.base import is_com
    from treeik.viewer.drag import DragApp, summary_lines

    model, collision = drag_model(args)
    backend = check_backend(args.backend) if args.backend else None
    frames = parse_frames(args.frames)
    if frames is not None:
        for f in frames:
            if not is_com(f):  # com: the centre of mass, checked by the app
                model.frame(f)  # unknown names fail here with the valid ones listed
    costs = [_parse_cost(text) for text in args.cost]
    app = DragApp(
        model,
        frames,
        solver=args.solver,
        backend=backend,
        host=args.host,
        port=args.port,
        rate=args.rate,
        ghost=not args.no_ghost,
        orientation_cost=args.orientation_cost,
        scenario=args.scenario,
        collision=collision,
        **origin_settings(args),
    )

    for name, position, orientation in costs:
        app.set_costs(name, position=position, orientation=orientation)

    serve(app, "treeik drag", lambda: summary_lines(app))
    return 0
