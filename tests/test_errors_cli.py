"""A battery of bad inputs through every CLI command: exit code 2, one stderr line, no traceback.

Each case runs ``treeik.cli.main`` in-process (an unexpected exception fails the test, as a
traceback would), and asserts: exit code 2, exactly one line on stderr of the form
``treeik CMD: error: ...``, and the line contains the words that name the problem (and the
valid choices where there are choices). A few cases run the real console script as a
subprocess: the busy port, an unreadable file (root without its file-access capabilities), and a
sample of the others, to see the real stderr.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_one_line_error, run_cli
from treeik.errors import (
    ConfigurationError,
    FrameNotFoundError,
    ModelError,
    ScenarioError,
    SolverError,
    TargetError,
    TreeikError,
    UnsupportedJointError,
)
from treeik.model import load_model
from treeik.retarget.samples import sample_clip
from treeik.solvers import make_solver, make_target
from treeik.solvers.base import Target, check_targets

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"
CIRCLE = SCENARIOS / "2r_circle.toml"
DEFAULT_BACKEND = "daqp"  # always installed
NQ9 = ",".join(["0"] * 9)

BALL_ONLY = """<mujoco><worldbody><body name="b"><joint name="ball" type="ball"/>
<geom size="0.1"/><site name="tip" pos="0 0 1"/></body></worldbody></mujoco>"""
ZERO_AXIS = """<mujoco><worldbody><body><joint type="hinge" axis="0 0 0"/>
<geom size="0.1"/></body></worldbody></mujoco>"""


@pytest.fixture(scope="module")
def files() -> Iterator[dict[str, Path]]:
    """Bad models and scenarios written once for the module."""
    root = Path(tempfile.mkdtemp(prefix="treeik-bad-"))
    f: dict[str, Path] = {"dir": root}
    (root / "ball.xml").write_text(BALL_ONLY)
    f["ball"] = root / "ball.xml"
    (root / "zero_axis.xml").write_text(ZERO_AXIS)
    f["zero_axis"] = root / "zero_axis.xml"
    (root / "junk.xml").write_text("this is not xml\n")
    f["junk"] = root / "junk.xml"
    circle = CIRCLE.read_text()

    def scenario(name: str, old: str, new: str, base: str = circle) -> None:
        assert old in base, old
        p = root / f"{name}.toml"
        p.write_text(base.replace(old, new, 1))
        f[name] = p

    scenario("bad_toml", "rate = 10.0", "rate = = 10")
    scenario("missing_key", "duration = 20.0         # [s]\n", "")
    scenario("wrong_type", "rate = 10.0", 'rate = "ten"')
    scenario("out_of_range", "rate = 10.0", "rate = -5")
    scenario("nan_value", "radius = 0.7071067811865476", "radius = nan")
    scenario("inf_tolerance", "max_position = 1e-6", "max_position = inf")
    scenario("nan_cost", "position_only = true ", "position_only = true\nposition_cost = nan ")
    scenario("neg_cost", "position_only = true ", "position_only = true\nposition_cost = -1 ")
    scenario("bad_trajectory", 'type = "circle"', 'type = "spiral"')
    scenario("unknown_frame", "[frames.tool]", "[frames.gripper]")
    scenario("unknown_solver", 'name = "poe"', 'name = "magic"')
    # Huge numbers: what would allocate or run absurdly, or overflow.
    scenario("huge_rate", "rate = 10.0", "rate = 1e12")
    scenario("huge_duration", "duration = 20.0", "duration = 1e15")
    scenario("huge_iterations", "iterations = 10 ", "iterations = 1000000000000 ")
    scenario("huge_radius", "radius = 0.7071067811865476", "radius = 1e308")
    # In range, but r·2π/period overflows: caught by sampling the trajectory at load time.
    scenario("overflow_speed", "radius = 0.7071067811865476, period = 20.0",
             "radius = 1e6, period = 1e-303")  # fmt: skip
    line = (SCENARIOS / "2r_line.toml").read_text()
    scenario("huge_end", "end = [3.0, 3.0, 0.0]", "end = [1e308, 1e308, 0]", base=line)
    scenario("negative_waypoint_time", 'type = "circle", center = [2.5, 2.5, 0.0], radius = '
             '0.7071067811865476, period = 20.0', 'type = "via", waypoints = [{ t = -1, position'
             ' = [2, 2, 0] }, { t = 20, position = [3, 3, 0] }]')  # fmt: skip
    scenario("unknown_model", 'model = "planar_2r"', 'model = "no_such_robot"')
    scenario("no_frames", "[frames.tool]", "[unused]")
    scenario("zero_quat", 'center = [2.5, 2.5, 0.0],', "center = [2.5, 2.5, 0.0], "
             "orientation = [0.0, 0.0, 0.0, 0.0],")  # fmt: skip
    scenario("start_len", 'start = "home"', "start = [0.1]")
    scenario("start_nan", 'start = "home"', "start = [nan, 0.0]")
    # An empty target set: frames = {} (before the first table, so it is a top-level key).
    head, tail = circle.index("[solver]"), circle.index("[frames.tool]")
    (root / "empty_frames.toml").write_text(circle[:head] + "frames = {}\n" + circle[head:tail])
    f["empty_frames"] = root / "empty_frames.toml"
    ball_sc = circle.replace("[frames.tool]", "[frames.tip]")
    ball_sc = ball_sc.replace('model = "planar_2r"', f'model = "{f["ball"]}"')
    ball_sc = ball_sc.replace('start = "home"', "start = [1.0, 0.0, 0.0, 0.0]")
    (root / "ball_poe.toml").write_text(ball_sc)
    f["ball_poe"] = root / "ball_poe.toml"
    f["a_file"] = root / "ball.xml"
    _bad_inputs(root, f, scenario)
    (root / "busy" / "metrics.json").mkdir(parents=True)  # an output file that is a directory
    (root / "busy2" / "compare.txt").mkdir(parents=True)
    yield f
    shutil.rmtree(root, ignore_errors=True)


DEEP = "x = " + "[" * 3000 + "]" * 3000 + "\n"  # tomllib: RecursionError
DEEP40 = "x = " + "[" * 40 + "]" * 40 + "\n"  # parses, but past MAX_DEPTH
KEYPOINTS = "[[keypoints]]\nframe = 'pelvis'\nsource = 'Hips'\n"
CLIP = sample_clip()


def _bad_inputs(root: Path, f: dict[str, Path], scenario) -> None:
    """Issue 25's inputs: deep or undecodable TOML, absurd numbers, damaged clips."""

    def write(name: str, data: str | bytes) -> None:
        key = name.replace(".", "_")  # a placeholder may not hold a dot
        f[key] = root / name
        if isinstance(data, bytes):
            f[key].write_bytes(data)
        else:
            f[key].write_text(data)

    # TOML nested 3,000 deep, 40 deep, invalid UTF-8, a 5,000-digit integer
    scenario("deep", "rate = 10.0", "rate = 10.0\n" + DEEP)
    scenario("deep40", "rate = 10.0", "rate = 10.0\n" + DEEP40)
    scenario("bigint", "rate = 10.0", "rate = 1" + "0" * 5000)
    write("latin1.toml", CIRCLE.read_bytes().replace(b"# [s]", b"# \xe9t\xe9"))
    scenario("huge_cost", "position_only = true ", "position_only = true\nposition_cost = 1e308 ")
    scenario("task_dt0", "[solver]", '[[tasks]]\nkind = "KineticEnergyRegularizationTask"\n'
             'cost = 1.0\ndt = 0\n\n[solver]')  # fmt: skip
    scenario("hold_yes", "[solver]", '[[tasks]]\nkind = "DampingTask"\ncost = 1.0\n'
             'hold = "yes"\n\n[solver]')  # fmt: skip
    sc = f["hold_yes"].read_text().replace('name = "poe"', 'name = "qp"')
    f["hold_yes"].write_text(sc)
    f["task_dt0"].write_text(f["task_dt0"].read_text().replace('name = "poe"', 'name = "qp"'))
    write("deep_map.toml", KEYPOINTS + DEEP.replace("x =", "[t]\nx ="))
    write("cost_map.toml", KEYPOINTS + "position_cost = 1e308\n")
    write("utf8_map.toml", KEYPOINTS.encode() + b"# \xff\n")
    write("deep_tasks.toml", DEEP)
    write("nan_tasks.toml", '[[tasks]]\nkind = "FrameTask"\nframe = "E1"\nposition_cost = 1.0\n'
          'orientation_cost = 0.0\nlm_damping = nan\n')  # fmt: skip
    write("vel_tasks.toml", '[[limits]]\nkind = "VelocityLimit"\nvelocities = { J1 = nan }\n')
    # Clips: a frame rate that sized arrays of 745 GiB, positions of 1e308, 1_0 read as 10
    clip = CLIP.read_text()
    write("ft.bvh", clip.replace("Frame Time: .0083333", "Frame Time: 1e-12"))
    motion = clip.split("Frame Time: .0083333\n")
    rows = ["1e308 " + r.split(" ", 1)[1] for r in motion[1].splitlines()]
    write("far.bvh", motion[0] + "Frame Time: .0083333\n" + "\n".join(rows) + "\n")
    write("under.bvh", clip.replace("\n0.0265 16.2134", "\n0.0265 1_6.2134", 1))
    npz = root / "kp.npz"
    np.savez(npz, fps=1e12, Hips=np.zeros((5, 3)))
    f["fps_npz"] = npz
    np.savez(root / "fps0.npz", fps=0.0, Hips=np.zeros((5, 3)))
    f["fps0_npz"] = root / "fps0.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)}
    )
    fps = io.BytesIO()
    np.save(fps, np.array(30.0))
    with zipfile.ZipFile(root / "lie.npz", "w") as z:
        z.writestr("fps.npy", fps.getvalue())
        z.writestr("Hips.npy", header.getvalue() + bytes(240))
    f["lie_npz"] = root / "lie.npz"
    np.savez_compressed(root / "zlib.npz", fps=30.0, Hips=np.ones((400, 3)))
    raw = bytearray((root / "zlib.npz").read_bytes())
    at = raw.index(b"Hips.npy") + 40
    raw[at : at + 40] = b"\xff" * 40
    write("zlib.npz", bytes(raw))


def assert_one_line(code: int, err: str, command: str | None, *words: str) -> str:
    """Exit 2, one stderr line ``treeik CMD: error: ...`` containing every word."""
    assert code == 2, err
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, repr(err)
    # Usage errors the top-level parser catches (an unknown option) say ``treeik: error:``.
    prefixes = ("treeik: error: ",) + ((f"treeik {command}: error: ",) if command else ())
    assert err.startswith(prefixes), err
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"
    return err


# (case id, argv with {placeholders} from ``files``, words the line must contain)
CASES: list[tuple[str, list[str], list[str]]] = [
    # --- model path: missing, directory, unknown bundled name, MuJoCo rejects
    ("fk-missing", ["fk", "{dir}/nope.xml"], ["not found", "nope.xml"]),
    ("fk-directory", ["fk", "{dir}"], ["not a file"]),
    ("fk-unknown-bundled", ["fk", "no_such_robot"], ["no_such_robot", "planar_2r, seed_tree"]),
    ("fk-xml-parse", ["fk", "{junk}"], ["MuJoCo rejected", "XML parse error"]),
    ("fk-mujoco-rejects", ["fk", "{zero_axis}"], ["MuJoCo rejected", "axis too small"]),
    ("screws-missing", ["screws", "{dir}/nope.xml"], ["not found"]),
    ("screws-directory", ["screws", "{dir}"], ["not a file"]),
    ("solve-mujoco-rejects", ["solve", "{zero_axis}", "--target", "x=0,0,0"], ["axis too small"]),
    ("drag-missing", ["drag", "{dir}/nope.xml", "--port", "0"], ["not found"]),
    ("drag-mujoco-rejects", ["drag", "{junk}", "--port", "0"], ["XML parse error"]),
    # --- unknown frame: valid names, closest first
    ("fk-frame", ["fk", "seed_tree", "--frames", "E4"], ["'E4'", "valid", ": E1, E2, E3"]),
    ("screws-frame", ["screws", "seed_tree", "--frames", "E1,E7"], ["'E7'", ": E1, E2, E3"]),
    ("fk-frame-kind", ["fk", "seed_tree", "--frames", "site:L1"], ["valid sites: E1, E2, E3"]),
    ("solve-frame", ["solve", "seed_tree", "--target", "E9=0,0,0"], ["'E9'", "E1, E2, E3"]),
    ("drag-frame", ["drag", "seed_tree", "--frames", "E1,hand", "--port", "0"], ["'hand'"]),
    ("fk-frames-empty", ["fk", "seed_tree", "--frames", ","], ["--frames is empty"]),
    # --- wrong q length, NaN / inf in q
    ("fk-q-length", ["fk", "seed_tree", "--q", "1,2"], ["2 values", "nq = 9", "J1, J2"]),
    ("fk-q-nan", ["fk", "seed_tree", "--q", "nan," + NQ9[2:]], ["--q", "'nan' is not finite"]),
    ("fk-q-inf", ["fk", "seed_tree", "--q", NQ9[:-1] + "inf"], ["'inf' is not finite"]),
    ("fk-q-text", ["fk", "seed_tree", "--q", "a,b"], ["'a' is not a number"]),
    ("solve-q0-length", ["solve", "seed_tree", "--target", "E1=0,4,6", "--q0", "0"], ["nq = 9"]),
    (
        "solve-q0-inf",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--q0", "-inf," + NQ9[2:]],
        ["--q0", "not finite"],
    ),
    ("fk-ball-zero-quat", ["fk", "{ball}", "--q", "0,0,0,0"], ["ball", "quaternion", "zero"]),
    # --- NaN / inf in targets, costs, tolerances
    ("solve-target-nan", ["solve", "seed_tree", "--target", "E1=nan,0,0"], ["E1", "not finite"]),
    (
        "solve-target-inf-quat",
        ["solve", "seed_tree", "--target", "E1=0,4,6,inf,0,0,0"],
        ["not finite"],
    ),
    ("solve-target-count", ["solve", "seed_tree", "--target", "E1=1,2"], ["3 numbers", "or 7"]),
    # --- solve --collision (docs/collision.md)
    (
        "solve-collision-name",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--collision", "L5:nosuch"],
        ["collision.pairs[0][1]", "no geom or body named 'nosuch'"],
    ),
    (
        "solve-collision-pair-form",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--collision", "L5"],
        ["--collision", "'L5' is not a pair A:B"],
    ),
    (
        "solve-collision-negative",
        [
            "solve",
            "seed_tree",
            "--target",
            "E1=0,4,6",
            "--collision",
            "self",
            "--min-distance",
            "-0.1",
        ],
        ["minimum_distance must be a number >= 0"],
    ),
    (
        "solve-collision-inverted",
        [
            "solve",
            "seed_tree",
            "--target",
            "E1=0,4,6",
            "--collision",
            "self",
            "--min-distance",
            "0.2",
            "--detection-distance",
            "0.1",
        ],
        ["detection_distance (0.1 m) must exceed minimum_distance (0.2 m)"],
    ),
    (
        "solve-collision-empty",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--collision", "L5:L5_vis"],
        ["no geom pair left to watch", "cannot collide"],
    ),
    (
        "solve-collision-penetrating",
        [
            "solve",
            "seed_tree",
            "--target",
            "E1=0,4,6",
            "--collision",
            "L2:L4_collision",
            "--min-distance",
            "0.9",
            "--detection-distance",
            "1",
        ],
        ["(L2_collision, L4_collision) is 760.0 mm apart at the start"],
    ),
    (
        "solve-collision-flag-alone",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--min-distance", "0.1"],
        ["--min-distance needs --collision"],
    ),
    (
        "solve-collision-poe",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--solver", "poe", "--collision", "self"],
        ["--collision", "solver 'poe' has no collision avoidance"],
    ),
    ("solve-target-syntax", ["solve", "seed_tree", "--target", "E1"], ["NAME=x,y,z"]),
    (
        "solve-target-twice",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--target", "E1=0,4,6"],
        ["'E1' has two targets"],
    ),
    (
        "solve-tol-nan",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tol-pos", "nan"],
        ["--tol-pos", "finite"],
    ),
    (
        "solve-tol-inf",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tol-rot", "inf"],
        ["--tol-rot", "finite"],
    ),
    (
        "solve-tol-neg",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tol-pos", "-1"],
        ["--tol-pos", "> 0"],
    ),
    (
        "solve-tol-text",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tol-pos", "x"],
        ["--tol-pos", "invalid float"],
    ),
    (
        "solve-max-iter",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--max-iter", "-3"],
        ["--max-iter", ">= 0"],
    ),
    (
        "drag-cost-nan",
        ["drag", "seed_tree", "--orientation-cost", "nan", "--port", "0"],
        ["orientation_cost", "finite"],
    ),
    (
        "drag-cost-neg",
        ["drag", "seed_tree", "--orientation-cost", "-1", "--port", "0"],
        ["orientation_cost", ">= 0"],
    ),
    ("drag-rate-nan", ["drag", "seed_tree", "--rate", "nan", "--port", "0"], ["rate", "nan"]),
    ("drag-rate-zero", ["drag", "seed_tree", "--rate", "0", "--port", "0"], ["rate", "Hz"]),
    ("drag-cost-frame", ["drag", "seed_tree", "--cost", "E4=1", "--port", "0"], ["'E4'", "E1"]),
    ("drag-cost-text", ["drag", "seed_tree", "--cost", "E1=x", "--port", "0"], ["'x'"]),
    ("drag-cost-form", ["drag", "seed_tree", "--cost", "E1", "--port", "0"], ["FRAME=POS"]),
    ("drag-cost-neg", ["drag", "seed_tree", "--cost", "E1=1,-2", "--port", "0"], [">= 0"]),
    ("run-duration-nan", ["run", str(CIRCLE), "--duration", "nan"], ["--duration", "nan"]),
    ("run-rate-inf", ["run", str(CIRCLE), "--rate", "inf"], ["--rate", "inf"]),
    ("compare-rate-neg", ["compare", str(CIRCLE), "--rate", "-1"], ["--rate", "> 0"]),
    # --- not a rotation
    (
        "solve-zero-quat",
        ["solve", "seed_tree", "--target", "E1=0,4,6,0,0,0,0"],
        ["'E1'", "quaternion has zero norm"],
    ),
    # --- joint types the POE baseline does not support
    (
        "solve-poe-ball",
        ["solve", "{ball}", "--target", "tip=0,0,1", "--solver", "poe"],
        ["ball", "no hinge or slide joints"],
    ),
    (
        "fk-poe-ball-moved",
        ["fk", "{ball}", "--method", "poe", "--q", "0.6,0.8,0,0"],
        ["ball joint 'ball'", "locks"],
    ),
    ("run-poe-ball", ["run", "{ball_poe}", "--out", "{dir}/o"], ["ball"]),
    # --- unknown solver / backend: valid ones listed
    (
        "solve-solver",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--solver", "magic"],
        ["'magic'", "qp, poe, poe-damped, poe-lm, poe-broyden"],
    ),
    (
        "solve-backend",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--backend", "nosuch"],
        ["'nosuch'", "installed backends:", DEFAULT_BACKEND],
    ),
    (
        "solve-backend-poe",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--solver", "poe", "--backend", "daqp"],
        ["--backend: solver 'poe' has no QP backends"],
    ),
    ("run-solver", ["run", str(CIRCLE), "--solver", "magic"], ["'magic'", "'qp', 'poe'"]),
    ("run-backend", ["run", str(CIRCLE), "--backend", "nosuch"], ["'nosuch'", DEFAULT_BACKEND]),
    (
        "compare-solvers",
        ["compare", str(CIRCLE), "--solvers", "qp,magic"],
        ["'magic'", "qp, poe"],
    ),
    ("compare-solvers-empty", ["compare", str(CIRCLE), "--solvers", ","], ["--solvers is empty"]),
    ("drag-solver", ["drag", "seed_tree", "--solver", "magic"], ["'magic'", "'qp'"]),
    (
        "drag-backend",
        ["drag", "seed_tree", "--backend", "nosuch", "--port", "0"],
        ["'nosuch'", DEFAULT_BACKEND],
    ),
    ("fk-method", ["fk", "seed_tree", "--method", "kdl"], ["'kdl'", "'mujoco', 'poe'"]),
    ("drag-port-range", ["drag", "seed_tree", "--port", "70000"], ["port", "70000"]),
    ("drag-port-text", ["drag", "seed_tree", "--port", "http"], ["--port", "'http'"]),
    # --- scenario files: file, key, reason
    ("run-missing", ["run", "{dir}/nope.toml"], ["nope.toml", "not found"]),
    ("run-directory", ["run", "{dir}"], ["a directory, not a scenario file"]),
    ("run-bad-toml", ["run", "{bad_toml}"], ["bad_toml.toml", "invalid TOML", "line"]),
    ("run-not-toml", ["run", "{junk}"], ["junk.xml", "invalid TOML"]),
    ("run-missing-key", ["run", "{missing_key}"], ["missing_key.toml: duration:"]),
    ("run-wrong-type", ["run", "{wrong_type}"], ["wrong_type.toml: rate:", "'ten'"]),
    ("run-out-of-range", ["run", "{out_of_range}"], ["out_of_range.toml: rate:", "-5"]),
    ("run-nan", ["run", "{nan_value}"], ["nan_value.toml: frames.tool.trajectory.radius:"]),
    ("run-inf-tol", ["run", "{inf_tolerance}"], ["inf_tolerance.toml: tolerance.max_position:"]),
    ("run-nan-cost", ["run", "{nan_cost}"], ["nan_cost.toml: frames.tool.position_cost:"]),
    ("run-neg-cost", ["run", "{neg_cost}"], ["neg_cost.toml: frames.tool.position_cost:"]),
    (
        "run-trajectory-type",
        ["run", "{bad_trajectory}"],
        ["frames.tool.trajectory.type:", "'spiral'", "circle"],
    ),
    ("run-unknown-frame", ["run", "{unknown_frame}"], ["frames.gripper", "tool"]),
    ("run-unknown-solver", ["run", "{unknown_solver}"], ["solver.name:", "'magic'", "qp"]),
    ("run-unknown-model", ["run", "{unknown_model}"], ["model:", "no_such_robot"]),
    ("run-no-frames", ["run", "{no_frames}"], ["no_frames.toml: frames: missing"]),
    ("run-empty-frames", ["run", "{empty_frames}"], ["frames: no frames", "[frames.NAME]"]),
    ("compare-empty-frames", ["compare", "{empty_frames}"], ["frames: no frames"]),
    ("run-zero-quat", ["run", "{zero_quat}"], ["frames.tool.trajectory.orientation:"]),
    ("run-start-length", ["run", "{start_len}"], ["start:", "nq"]),
    ("run-start-nan", ["run", "{start_nan}"], ["start:"]),
    (
        "drag-scenario-missing",
        ["drag", "seed_tree", "--port", "0", "--scenario", "{dir}/nope.toml"],
        ["nope.toml", "not found"],
    ),
    (
        "drag-scenario-bad-toml",
        ["drag", "planar_2r", "--port", "0", "--scenario", "{bad_toml}"],
        ["bad_toml.toml", "invalid TOML"],
    ),
    (
        "drag-scenario-model",
        ["drag", "seed_tree", "--port", "0", "--scenario", str(CIRCLE)],
        ["'2r_circle' is for model 'planar_2r'", "'seed_tree'"],
    ),
    ("compare-bad-toml", ["compare", "{bad_toml}"], ["bad_toml.toml", "invalid TOML"]),
    ("compare-missing-key", ["compare", "{missing_key}"], ["missing_key.toml: duration:"]),
    ("compare-out-of-range", ["compare", "{out_of_range}"], ["out_of_range.toml: rate:"]),
    (
        "run-out-unwritable",
        ["run", str(CIRCLE), "--duration", "0.2", "--out", "{a_file}/o"],
        ["cannot create output folder"],
    ),
    (
        "run-out-file-is-dir",
        ["run", str(CIRCLE), "--duration", "0.2", "--no-plots", "--out", "{dir}/busy"],
        ["Is a directory", "metrics.json"],
    ),
    (
        "compare-out-file-is-dir",
        ["compare", str(CIRCLE), "--duration", "0.2", "--out", "{dir}/busy2"],
        ["Is a directory", "compare.txt"],
    ),
    # --- huge numbers: one line naming the key, the limit and the count it would make
    (
        "run-huge-rate",
        ["run", "{huge_rate}"],
        ["huge_rate.toml: duration, rate:", "2e+13 samples", "limit of 1,000,000"],
    ),
    (
        "run-huge-duration",
        ["run", "{huge_duration}"],
        ["huge_duration.toml: duration, rate:", "1e+16 samples", "1,000,000"],
    ),
    ("compare-huge-rate", ["compare", "{huge_rate}"], ["duration, rate:", "2e+13 samples"]),
    (
        "run-huge-rate-flag",
        ["run", str(CIRCLE), "--rate", "1e12"],
        ["--rate:", "2e+13 samples", "1,000,000"],
    ),
    (
        "compare-huge-duration-flag",
        ["compare", str(CIRCLE), "--duration", "1e15"],
        ["--duration:", "1e+16 samples", "1,000,000"],
    ),
    (
        "run-huge-iterations",
        ["run", "{huge_iterations}"],
        ["solver.iterations:", "1,000,000,000,000", "limit of 1,000,000"],
    ),
    (
        "solve-huge-max-iter",
        [
            "solve",
            "planar_2r",
            "--target",
            "tool=2,2,0",
            "--solver",
            "poe",
            "--max-iter",
            "1000000000000",
        ],
        ["--max-iter", "1,000,000,000,000", "limit of 1,000,000 iterations"],
    ),
    (
        "run-huge-radius",
        ["run", "{huge_radius}"],
        ["huge_radius.toml: frames.tool.trajectory.radius:", "at most 1e+06"],
    ),
    (
        "run-huge-end",
        ["run", "{huge_end}"],
        ["huge_end.toml: frames.tool.trajectory.end:", "at most 1e+06"],
    ),
    ("compare-huge-end", ["compare", "{huge_end}"], ["huge_end.toml: frames.tool.trajectory.end:"]),
    (
        "run-overflow-speed",
        ["run", "{overflow_speed}"],
        ["overflow_speed.toml: frames.tool.trajectory:", "overflow", "not finite at t = 0 s"],
    ),
    (
        "run-negative-waypoint-time",
        ["run", "{negative_waypoint_time}"],
        ["frames.tool.trajectory.waypoints[0].t:", ">= 0", "got -1"],
    ),
    # --- issue 25: TOML nested deep (RecursionError), undecodable, absurd numbers
    ("run-deep-toml", ["run", "{deep}"], ["deep.toml: invalid TOML: nested deeper than 32"]),
    ("run-deep40-toml", ["run", "{deep40}"], ["deep40.toml: invalid TOML: nested deeper than 32"]),
    ("run-bigint-toml", ["run", "{bigint}"], ["bigint.toml: invalid TOML", "4300 digits"]),
    ("run-latin1", ["run", "{latin1_toml}"], ["latin1.toml: cannot read: not UTF-8 text"]),
    ("run-device", ["run", "/dev/zero"], ["/dev/zero"]),
    (
        "run-huge-cost",
        ["run", "{huge_cost}"],
        ["huge_cost.toml: frames.tool.position_cost: must be at most 1e+06", "1e+308"],
    ),
    (
        "run-task-dt-zero",
        ["run", "{task_dt0}"],
        ["task_dt0.toml: tasks[0].dt: must be a number >= 1e-06", "got 0"],
    ),
    ("run-hold-yes", ["run", "{hold_yes}"], ["tasks[0].hold must be true or false, got 'yes'"]),
    (
        "solve-tasks-deep",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tasks", "{deep_tasks_toml}"],
        ["deep_tasks.toml: invalid TOML: nested deeper than 32 levels"],
    ),
    (
        "solve-tasks-nan-damping",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tasks", "{nan_tasks_toml}"],
        ["nan_tasks.toml: tasks[0].lm_damping: must be a number >= 0", "got nan"],
    ),
    (
        "solve-tasks-nan-velocity",
        ["solve", "seed_tree", "--target", "E1=0,4,6", "--tasks", "{vel_tasks_toml}"],
        ["vel_tasks.toml: limits[0].velocities['J1']: must be a number > 0", "got nan"],
    ),
    (
        "retarget-map-deep",
        [
            "retarget",
            str(CLIP),
            "--robot",
            "humanoid",
            "--map",
            "{deep_map_toml}",
            "--out",
            "{dir}/r",
        ],
        ["deep_map.toml: invalid TOML: nested deeper than 32 levels"],
    ),
    (
        "retarget-map-cost",
        [
            "retarget",
            str(CLIP),
            "--robot",
            "humanoid",
            "--map",
            "{cost_map_toml}",
            "--out",
            "{dir}/r",
        ],
        ["cost_map.toml: keypoints[0].position_cost must be a number >= 0 and <= 1e+06"],
    ),
    (
        "retarget-map-utf8",
        [
            "retarget",
            str(CLIP),
            "--robot",
            "humanoid",
            "--map",
            "{utf8_map_toml}",
            "--out",
            "{dir}/r",
        ],
        ["utf8_map.toml: cannot read map: not UTF-8 text (byte"],
    ),
    (
        "retarget-frame-time",
        ["retarget", "{ft_bvh}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["ft.bvh:187: Frame Time 1e-12 s is 1e+12 frames per second, outside 1 to 10,000 Hz"],
    ),
    (
        "retarget-far-bvh",
        ["retarget", "{far_bvh}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["far.bvh:188: a joint is beyond 10000 m of the origin"],
    ),
    (
        "retarget-underscore",
        ["retarget", "{under_bvh}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["under.bvh:188: not a number: '1_6.2134'"],
    ),
    (
        "retarget-npz-fps",
        ["retarget", "{fps_npz}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["kp.npz: key 'fps': 1e+12 frames per second is outside 1 to 10,000 Hz"],
    ),
    (
        "retarget-npz-fps0",
        ["retarget", "{fps0_npz}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["fps0.npz: key 'fps' must be positive"],
    ),
    (
        "retarget-npz-lying-header",
        ["retarget", "{lie_npz}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["lie.npz: key 'Hips': its header claims shape (1000000000000, 3)", "holds 240 bytes"],
    ),
    (
        "retarget-npz-zlib",
        ["retarget", "{zlib_npz}", "--robot", "humanoid", "--out", "{dir}/r"],
        ["zlib.npz: key 'Hips' is not readable (Error -3 while decompressing"],
    ),
    # --- bench: bad options
    ("bench-option", ["bench", "--bogus"], ["unrecognized arguments: --bogus"]),
    ("bench-seed", ["bench", "--seed", "-1"], ["--seed", ">= 0"]),
    ("bench-seed-text", ["bench", "--seed", "abc"], ["--seed", "'abc'"]),
    ("bench-json-no-value", ["bench", "--json"], ["--json", "expected one argument"]),
    # checked before any measuring, so these fail at once
    # (a missing folder is created, so the bad case is a file where a folder should be)
    ("bench-out-under-a-file", ["bench", "--out", "{junk}/sub/b.md"], ["--out", "not a folder"]),
    ("bench-json-folder", ["bench", "--json", "/tmp"], ["--json", "is a folder"]),
    # --- top level
    ("no-command", [], ["required"]),
    ("unknown-command", ["fly"], ["'fly'", "'fk', 'screws', 'solve'"]),
]


@pytest.mark.parametrize(("argv", "words"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], files: dict[str, Path], argv: list[str], words: list[str]
) -> None:
    argv = [a.format(**files) for a in argv]
    code, _, err = run_cli(capsys, argv)
    argparse_level = not argv or argv[0] not in {
        "fk", "screws", "solve", "run", "compare", "drag", "bench", "retarget"
    }  # fmt: skip
    assert_one_line(code, err, None if argparse_level else argv[0], *words)


HUGE = [c for c in CASES if "huge" in c[0] or "overflow" in c[0] or "waypoint" in c[0]]


@pytest.mark.parametrize(("argv", "words"), [c[1:] for c in HUGE], ids=[c[0] for c in HUGE])
def test_huge_numbers_fail_at_once_without_warnings(
    capsys: pytest.CaptureFixture[str], files: dict[str, Path], argv: list[str], words: list[str]
) -> None:
    """Huge numbers fail before anything runs or allocates, and no RuntimeWarning comes first."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning becomes an exception: no exit 2
        t0 = time.perf_counter()
        code, _, err = run_cli(capsys, [a.format(**files) for a in argv])
        elapsed = time.perf_counter() - t0
    assert_one_line(code, err, argv[0], *words)
    assert elapsed < 30.0  # at load time, not after a run (measured: < 2 s)


def test_huge_end_subprocess_prints_one_line_and_no_warning(files: dict[str, Path]) -> None:
    """The real stderr: before the fix, two RuntimeWarnings and an error naming no file."""
    res = _script("run", str(files["huge_end"]), "--out", str(files["dir"] / "huge_end_out"))
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "Warning" not in res.stderr, res.stderr
    assert "huge_end.toml: frames.tool.trajectory.end:" in res.stderr
    assert not (files["dir"] / "huge_end_out").exists()  # nothing half-written


def test_a_long_bad_array_is_quoted_short(capsys: pytest.CaptureFixture[str], files) -> None:
    """A 10^5-entry start vector of NaN: the line quotes its start (before, all 500 kB)."""
    p = files["dir"] / "long_start.toml"
    p.write_text(CIRCLE.read_text().replace('start = "home"', "start = [" + "nan, " * 10**5 + "]"))
    code, _, err = run_cli(capsys, ["run", str(p)])
    assert_one_line(code, err, "run", "long_start.toml: start:", "[nan, nan")
    assert len(err) < 300, len(err)


def test_every_command_is_covered() -> None:
    covered = {c[1][0] for c in CASES if c[1]}
    assert covered >= {"fk", "screws", "solve", "run", "compare", "drag", "bench"}


# ---------------------------------------------------------------------- subprocess cases
def _script(*argv: str, timeout: float = 60.0, no_dac: bool = False) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "treeik", *argv]
    if no_dac:
        # Root without the capabilities that let it read any file (uid stays 0: the venv may
        # live where other users cannot reach it).
        drop = "-dac_override,-dac_read_search"
        cmd = ["setpriv", f"--bounding-set={drop}", f"--inh-caps={drop}", *cmd]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, cwd=tempfile.gettempdir()
    )


def test_port_in_use_subprocess() -> None:
    """``treeik drag --port P`` with P already bound: one line naming the port, exit 2."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = _script("drag", "seed_tree", "--port", str(port), "--no-ghost", timeout=60)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if not ln.startswith("[:")]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith("treeik drag: error: ") and str(port) in lines[0]
    assert "in use" in lines[0]


def test_unreadable_model_subprocess() -> None:
    """A model file without read permission: 'cannot read' and the OS's reason."""
    folder = Path(tempfile.mkdtemp(prefix="treeik-unreadable-"))
    try:
        folder.chmod(0o755)
        p = folder / "secret.xml"
        p.write_text(BALL_ONLY)
        p.chmod(0)
        as_user = os.geteuid() == 0  # root reads anything: drop the capabilities that allow it
        if as_user and shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv")
        res = _script("fk", str(p), no_dac=as_user)
        assert res.returncode == 2, res.stderr
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
        assert "cannot read model file" in res.stderr and "Permission denied" in res.stderr
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.parametrize(
    "argv",
    [
        ["fk", "seed_tree", "--frames", "E4"],
        ["solve", "seed_tree", "--target", "E1=nan,0,0"],
        ["run", str(CIRCLE), "--solver", "magic"],
        ["bench", "--seed", "-1"],
    ],
    ids=["fk", "solve", "run", "bench"],
)
def test_console_script_real_stderr(argv: list[str]) -> None:
    res = _script(*argv)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr, res.stderr


# ---------------------------------------------------------------------- the API's errors
def test_every_api_error_is_a_treeik_error() -> None:
    for cls in (ModelError, FrameNotFoundError, ConfigurationError, TargetError,
                UnsupportedJointError, SolverError, ScenarioError):  # fmt: skip
        assert issubclass(cls, TreeikError)


_raises = assert_one_line_error


def test_api_errors(seed_tree, files) -> None:
    qp = make_solver("qp", seed_tree)
    poe = make_solver("poe", seed_tree)
    good = make_target("E1", [0, 4, 6])
    R_bad = np.eye(4)
    R_bad[:3, :3] = [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]  # not orthonormal
    R_flip = np.diag([1.0, 1.0, -1.0, 1.0])  # orthonormal, det -1
    _raises(ModelError, lambda: load_model(files["dir"] / "nope.xml"), "not found")
    _raises(ModelError, lambda: load_model(files["zero_axis"]), "axis too small")
    _raises(FrameNotFoundError, lambda: seed_tree.frame("E4"), "E1, E2, E3")
    _raises(ConfigurationError, lambda: seed_tree.fk(np.zeros(3)), "nq = 9")
    for s in (qp, poe):
        _raises(TargetError, lambda s=s: s.solve([]), "empty target set")
        _raises(TargetError, lambda s=s: s.step(seed_tree.qpos0, [], 0.01), "empty target set")
        _raises(TargetError, lambda s=s: s.solve([Target("E1", R_bad)]), "not a rotation")
        _raises(TargetError, lambda s=s: s.solve([Target("E1", R_flip)]), "det = -1")
        _raises(ConfigurationError, lambda s=s: s.solve([good], np.full(9, np.nan)), "non-finite")
        _raises(ConfigurationError, lambda s=s: s.step(np.zeros(8), [good], 0.01), "nq = 9")
        _raises(SolverError, lambda s=s: s.solve([good], tol_pos=float("nan")), "tol_pos")
        _raises(SolverError, lambda s=s: s.solve([good], tol_rot=float("inf")), "tol_rot")
    _raises(TargetError, lambda: make_target("E1", [0, 0, 0], [0, 0, 0, 0]), "zero norm")
    _raises(TargetError, lambda: make_target("E1", [0, np.inf, 0]), "finite")
    _raises(SolverError, lambda: make_solver("magic", seed_tree), "qp, poe")
    _raises(SolverError, lambda: make_solver("qp", seed_tree, backend="nosuch"), "daqp")
    _raises(SolverError, lambda: make_solver("qp", seed_tree, damping=float("nan")), "damping")
    _raises(UnsupportedJointError, lambda: make_solver("poe", load_model(files["ball"])), "ball")


@pytest.mark.parametrize(
    ("solver", "settings", "words"),
    [
        # issue 25, 6: finite but absurd, or of the wrong type; each was accepted before
        ("qp", {"posture_cost": 1e308},
         "QP setting posture_cost must be a number >= 0 and <= 1e+06"),
        ("qp", {"lm_damping": 1e300}, "QP setting lm_damping must be a number >= 0 and <= 1e+06"),
        ("qp", {"velocity_limits": {"J1": 1e300}}, "velocity_limits['J1'] must be a number > 0"),
        ("qp", {"backend_options": {"primal_tol": float("nan")}},
         "QP setting backend_options['primal_tol'] must be a finite number, got nan"),
        ("qp", {"collision": {"environment": 5}}, "collision.environment must be a list"),
        ("qp", {"collision": {"minimum_distance": 1e300}}, "minimum_distance must be a number"),
        ("poe-lm", {"rcond": 1e308}, "rcond must be a number > 0 and <= 0.5, got 1e+308"),
        ("poe-lm", {"mu0": 1e308}, "mu0 must be a number > 0 and <= 1e+06, got 1e+308"),
        ("poe", {"iterations_per_step": True}, "iterations_per_step must be an int from 1"),
    ],
)  # fmt: skip
def test_absurd_solver_settings_are_refused_by_name(seed_tree, solver, settings, words) -> None:
    _raises(SolverError, lambda: make_solver(solver, seed_tree, **settings), words)


@pytest.mark.parametrize("solver", ["qp", "poe"])
@pytest.mark.parametrize(
    ("field", "value"),
    [("position_cost", float("nan")), ("orientation_cost", float("nan")),
     ("orientation_cost", float("inf")), ("position_cost", -1.0),
     ("linear_velocity", np.array([0.0, np.nan, 0.0]))],
)  # fmt: skip
def test_bad_costs_rejected_on_every_tick(seed_tree, solver, field, value) -> None:
    """A bad cost or velocity is rejected also once the frame set is cached (the fast path)."""
    s = make_solver(solver, seed_tree)
    T = seed_tree.fk(seed_tree.home_q(), ["E1"])["E1"]
    q = s.step(seed_tree.home_q(), [Target("E1", T)], 0.01)  # caches the frame set
    bad = Target("E1", T, **{field: value})
    with pytest.raises(TargetError, match=field):
        s.step(q, [bad], 0.01)
    with pytest.raises(TargetError, match=field):
        s.solve([bad], q)


def test_check_targets_rejects_non_targets(seed_tree) -> None:
    _raises(TargetError, lambda: check_targets(seed_tree, [("E1", np.eye(4))]), "expected a Target")


def test_validated_targets_are_read_only_and_accepted_as_they_are(seed_tree) -> None:
    T = seed_tree.fk(seed_tree.home_q(), ["E1"])["E1"]
    raw = Target("E1", T, linear_velocity=[0.1, 0.0, 0.0])
    (checked,) = check_targets(seed_tree, [raw])
    assert checked is not raw and checked.T_world_target is not T
    assert check_targets(seed_tree, [checked])[0] is checked  # no second copy per tick
    for arr in (checked.T_world_target, checked.linear_velocity):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = np.nan
    T[0, 3] = np.nan  # the caller's array stays theirs; the checked copy is unaffected
    assert np.isfinite(checked.T_world_target).all()
    assert check_targets(seed_tree, [checked])[0] is checked
    # An unvalidated target built from a mutated array is checked again.
    _raises(TargetError, lambda: check_targets(seed_tree, [Target("E1", T)]), "non-finite")
    moved = make_target("E1", [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="read-only"):
        moved.T_world_target[:3, 3] += 1.0
