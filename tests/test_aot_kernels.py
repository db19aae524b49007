"""The QP assembly and the collision kernels built ahead of time (treeik.solvers.aot), as
``make`` builds them: a new process's retarget with collision runs them from its first frame
without importing Numba, they take the JIT's and the Python kernels' steps, MuJoCo's distance
is called from the built loop by its address, and TREEIK_NO_AOT leaves the JIT's policy."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from treeik.solvers import _collision_kernels as ck
from treeik.solvers import aot, collision_jit, qp_jit

CLIP = REPO / "src" / "treeik" / "retarget" / "clips" / "cmu_131_03_hop.bvh"


def _builds_missing() -> str:
    if aot.disabled():
        return "TREEIK_NO_AOT is set"
    for kernel in (qp_jit.KERNEL, collision_jit.KERNEL):
        if kernel.ahead is None or not aot.module_path(kernel.ahead, kernel.sources).is_file():
            return f"no ahead-of-time build of {kernel.label} for these sources (make builds it)"
    return ""


# Under CI=true (`make test` has built them) a missing build fails instead of skipping.
needs_builds = pytest.mark.skipif(
    bool(_builds_missing()) and os.environ.get("CI") != "true", reason=_builds_missing()
)

RETARGET = """
import json, sys
from treeik.cli import main
from treeik.solvers import collision_jit, qp_jit
rc = main(['retarget', sys.argv[1], '--robot', 'humanoid', '--out', sys.argv[2], '--no-plots'])
ks = (qp_jit.KERNEL, collision_jit.KERNEL)
print(json.dumps([rc, [k.built is not None and k.compiled is None for k in ks],
                  [k.python_seconds for k in ks], 'numba' in sys.modules]))
"""


def _retarget(out: Path, **env: str) -> tuple[list, dict]:
    run_env = {k: v for k, v in os.environ.items() if k not in ("TREEIK_NO_JIT", "TREEIK_NO_AOT")}
    proc = subprocess.run(
        [sys.executable, "-c", RETARGET, str(CLIP), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        env={**run_env, **env},
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    return json.loads(proc.stdout.splitlines()[-1]), metrics


@needs_builds
def test_a_new_process_retargets_with_collision_on_the_builds_without_numba(tmp_path):
    """The hop clip onto the bundled humanoid, self-collision on (the retarget's default): the
    QP's assembly and the collision kernels run built ahead of time from the first frame (no
    Python tick, no Numba: 0.3-0.5 s of CPU in a new process); with TREEIK_NO_AOT the same
    retarget runs the JIT's policy (Python first, then Numba) and gives the same figures."""
    assert not _builds_missing(), _builds_missing()
    state, built = _retarget(tmp_path / "built")
    assert state == [0, [True, True], [0.0, 0.0], False], state
    state, jit = _retarget(tmp_path / "jit", TREEIK_NO_AOT="1")
    assert state[0] == 0 and state[1] == [False, False] and state[3] is True, state
    assert state[2][0] > 0.0  # the JIT's policy: the assembly's first ticks in Python
    assert built["feasibility_share"] == 1.0 and built["limit_violations"] == 0
    for key in ("self_penetration_frames", "nonpenetration_share", "nonfloating_share"):
        assert built[key] == jit[key], key
    assert built["keypoint_rms_m"] == pytest.approx(jit["keypoint_rms_m"], rel=1e-3)


STEPS = """
import json, sys
import mujoco
import numpy as np
from treeik.model import load_model
from treeik.solvers import collision_jit, make_solver, make_target, qp_jit
from treeik.solvers.collision import pair_distances

model = load_model("humanoid")
settings = {"pairs": "self", "minimum_distance": 0.02, "detection_distance": 0.08}
targets = [make_target("right_hand", [0.12, 0.0, 1.15]),
           make_target("left_foot", [0.06, 0.085, 0.0])]
starts = []
rng = np.random.default_rng(5)
for _ in range(4):
    q = model.home_q()
    mujoco.mj_integratePos(model.mj, q, rng.normal(0.0, 0.1, model.mj.nv), 1.0)
    starts.append(q)

def run(jit):
    solver = make_solver("qp", model, collision=settings, jit=jit)
    out = []
    for q in starts:
        for _ in range(25):
            q = solver.step(q, targets, 0.02)
            out.append(q)
    return np.array(out)

auto = run(None)  # first: jit=True would load the JIT's kernels, which auto mode then runs
ks = (qp_jit.KERNEL, collision_jit.KERNEL)
state = [[k.built is not None and k.compiled is None for k in ks], "numba" in sys.modules]
data = mujoco.MjData(model.mj)
data.qpos[:] = auto[-1]
mujoco.mj_kinematics(model.mj, data)
pairs = [(a, b) for a in range(model.mj.ngeom) for b in range(a + 1, model.mj.ngeom)]
fromto = np.zeros(6)
mine = pair_distances(model, data, pairs)  # through the built loop
theirs = [mujoco.mj_geomDistance(model.mj, data, a, b, 10.0, fromto) for a, b in pairs]
jit, python = run(True), run(False)
print(json.dumps([state, float(np.abs(auto - jit).max()), float(np.abs(auto - python).max()),
                  bool(np.array_equal(mine, theirs)), len(pairs)]))
"""


@needs_builds
def test_the_builds_take_the_jits_and_the_python_kernels_steps():
    """100 QP ticks with collision on the humanoid (random starts, a hand into the torso): auto
    mode on the builds against ``jit=True`` and ``jit=False``, equal to 1e-9; and every pair's
    distance from the built loop is ``mujoco.mj_geomDistance``'s to the bit."""
    assert not _builds_missing(), _builds_missing()
    env = {k: v for k, v in os.environ.items() if k not in ("TREEIK_NO_JIT", "TREEIK_NO_AOT")}
    proc = subprocess.run(
        [sys.executable, "-c", STEPS], capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, proc.stderr
    state, vs_jit, vs_python, same_distances, pairs = json.loads(proc.stdout.splitlines()[-1])
    assert state == [[True, True], False], state
    assert vs_jit <= 1e-9 and vs_python <= 1e-9, (vs_jit, vs_python)
    assert same_distances and pairs > 100


def test_the_distance_loop_calls_the_c_function_at_its_address_in_python_too():
    """Uncompiled, :func:`~treeik.solvers._collision_kernels.distances` calls the same C
    function through ctypes, from the address the built and the JIT's loops are given."""
    address = collision_jit.geom_distance_c()
    if address is None:
        pytest.skip("no libmujoco beside the mujoco package")
    assert isinstance(address, int)
    probe = list(collision_jit._probe_distances() or ())
    assert probe[0] == address
    ck.distances(*probe)
    dist, fromto = probe[7], probe[8]
    assert dist.tolist() == [0.8]  # two 0.1 m spheres 1 m apart
    assert np.allclose(fromto, [[0.1, 0.0, 0.0, 0.9, 0.0, 0.0]])
