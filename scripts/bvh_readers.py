"""Compare treeik's BVH reader with bvhio, pybvh and bvh on real files (docs/retargeting-io.md).

For each file: the rest offsets and every joint's world position in every frame, in the file's
own frame and units, against treeik's forward kinematics; the time each takes to read a clip
and produce those positions; and what each does with malformed copies of the file.

Needs the three libraries, which treeik does not depend on::

    pip install bvhio pybvh bvh
    python scripts/bvh_readers.py FILE.bvh [FILE.bvh ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import multiprocessing
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from treeik.errors import MotionError
from treeik.retarget.bvh import read_bvh


def _mine(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    m = read_bvh(path, scale=1.0, up="z")  # the file's own frame and units
    return list(m.joint_names), m.offsets, m.positions


def _pybvh(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    import pybvh

    b = pybvh.read_bvh_file(str(path))
    names = [n.name for n in b.nodes]
    offsets = np.array([n.offset for n in b.nodes], float)
    return names, offsets, np.asarray(b.node_positions(), float)


def _bvhio(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    import bvhio

    container = bvhio.readAsBvh(str(path))
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    names = [j.Name for j, _, _ in layout]
    offs: dict[str, np.ndarray] = {}

    def walk(j) -> None:  # the raw offsets as parsed
        offs[j.Name] = np.array(list(j.Offset), float)
        for c in j.Children:
            walk(c)

    walk(container.Root)
    offsets = np.array([offs[n] for n in names])
    T = container.FrameCount
    P = np.zeros((T, len(names), 3))
    for t in range(T):
        root.loadPose(t, recursive=True)
        for k, (j, _, _) in enumerate(layout):
            P[t, k] = list(j.PositionWorld)
    return names, offsets, P


def _bvh(path: Path) -> tuple[list[str], np.ndarray, None]:
    from bvh import Bvh

    b = Bvh(path.read_text())
    names = b.get_joints_names()
    offsets = np.array([b.joint_offset(n) for n in names], float)
    for n in names:  # what a user would do per joint and frame (it has no forward kinematics)
        b.frame_joint_channels(0, n, b.joint_channels(n))
    return names, offsets, None


READERS = {"treeik": _mine, "pybvh": _pybvh, "bvhio": _bvhio, "bvh": _bvh}


def _compare(path: Path) -> None:
    names0, off0, P0 = _mine(path)
    print(f"\n{path.name}: {len(names0)} joints+end sites, {P0.shape[0]} frames")
    for label, reader in READERS.items():
        times = []
        try:
            for _ in range(2):  # the better of two reads: the first one also imports
                t0 = time.perf_counter()
                with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
                    warnings.simplefilter("ignore")
                    names, off, P = reader(path)
                times.append(time.perf_counter() - t0)
        except Exception as exc:
            print(f"  {label:7s} FAILED: {type(exc).__name__}: {str(exc)[:100]}")
            continue
        dt = min(times)
        idx = {n: i for i, n in enumerate(names0)}
        common = [(k, idx[n]) for k, n in enumerate(names) if n in idx]
        a = [k for k, _ in common]
        b = [i for _, i in common]
        off_err = float(np.abs(off[a] - off0[b]).max())
        pos = "no FK" if P is None else f"{float(np.abs(P[:, a] - P0[:, b]).max()):.1e}"
        print(
            f"  {label:7s} {dt * 1e3:8.0f} ms  {len(names):3d} names ({len(common)} shared)  "
            f"offsets max |Δ| {off_err:.1e}  world positions max |Δ| {pos} [file units]"
        )


BAD = {
    "no MOTION": lambda s: s.split("MOTION")[0],
    "short line": lambda s: _edit_line(s, 3, lambda ln: " ".join(ln.split()[:-1])),
    "NaN": lambda s: _edit_line(s, 3, lambda ln: " ".join(["nan", *ln.split()[1:]])),
    "missing frames": lambda s: "\n".join(s.rstrip().splitlines()[:-2]),
    "no Frame Time": lambda s: "\n".join(
        ln for ln in s.splitlines() if not ln.strip().startswith("Frame Time")
    ),
    "Frame Time 0": lambda s: "\n".join(
        "Frame Time: 0" if ln.strip().startswith("Frame Time") else ln for ln in s.splitlines()
    ),
    "bad channel": lambda s: s.replace("Xrotation", "Wrotation", 1),
}


def _edit_line(text: str, after_motion: int, edit) -> str:
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == "MOTION") + after_motion
    lines[k] = edit(lines[k])
    return "\n".join(lines)


def _try(label: str, path: Path, queue) -> None:  # in a child process: bvhio can hang
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            READERS[label](path)
        queue.put("accepted")
    except MotionError as exc:
        queue.put(str(exc).replace(str(path), "FILE"))
    except Exception as exc:
        queue.put(f"{type(exc).__name__}: {str(exc)[:60]}")


def _malformed(path: Path, timeout_s: float = 20.0) -> None:
    text = path.read_text()
    print(f"\nmalformed copies of {path.name}: what each reader does")
    ctx = multiprocessing.get_context("fork")
    with tempfile.TemporaryDirectory() as tmp:
        for case, edit in BAD.items():
            bad = Path(tmp) / f"{case.replace(' ', '_')}.bvh"
            bad.write_text(edit(text))
            print(f"  {case}:")
            for label in READERS:
                queue = ctx.Queue()
                proc = ctx.Process(target=_try, args=(label, bad, queue))
                proc.start()
                proc.join(timeout_s)
                if proc.is_alive():
                    proc.kill()
                    proc.join()
                    outcome = f"still reading after {timeout_s:g} s (killed)"
                else:
                    outcome = queue.get() if not queue.empty() else f"exit {proc.exitcode}"
                print(f"    {label:7s} {outcome}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--malformed", action="store_true", help="also try broken copies")
    args = parser.parse_args()
    for f in args.files:
        _compare(f)
    if args.malformed:
        _malformed(args.files[0])


if __name__ == "__main__":
    main()
