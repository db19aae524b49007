"""A batch clip's per-clip work beyond its solve (issue 24 item 2): a batch's metrics those of
the one-clip retarget, and workers that start warm."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from treeik.retarget import load_motion, retarget
from treeik.retarget.samples import sample_clip

TIMES = re.compile(r"(_s|per_s|per_cpu_s)$")  # wall and CPU times: not the same twice


def _figures(m: Any, path: str = "") -> dict[str, Any]:
    """The metrics' figures by path, times left out."""
    if isinstance(m, dict):
        out: dict[str, Any] = {}
        for k, v in m.items():
            if not TIMES.search(k):
                out.update(_figures(v, f"{path}.{k}"))
        return out
    return {path: m}


def test_a_batch_gives_the_one_clip_metrics_on_the_sample_clip(tmp_path: Path) -> None:
    """``treeik retarget DIR --workers 1`` (a real worker process) and ``retarget()`` here:
    every figure of metrics.json within 1e-9 relative, the contacts equal."""
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(sample_clip(), clips / "walk.bvh")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "treeik", "retarget", str(clips), "--robot", "humanoid",
         "--out", str(out), "--workers", "1"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    batch = json.loads((out / "walk" / "metrics.json").read_text(encoding="utf-8"))
    res = retarget(load_motion(clips / "walk.bvh"), "humanoid")
    here = json.loads(json.dumps(res.metrics, default=float))
    got, want = _figures(batch), _figures(here)
    assert set(got) - {".source"} == set(want) - {".source"}
    assert len(got) > 60
    for k, v in want.items():
        if k == ".source":
            continue
        if isinstance(v, float) and math.isfinite(v):
            assert math.isclose(got[k], v, rel_tol=1e-9, abs_tol=1e-12), (k, got[k], v)
        else:
            assert got[k] == v, k
    with np.load(out / "walk" / "motion.npz") as z:
        assert np.array_equal(z["contacts"], res.contacts)


WARM = """
import sys
from pathlib import Path
from treeik.batch.retarget import RetargetJob, clip_tasks, expand_inputs
job = RetargetJob(robot="humanoid", out_dir=sys.argv[2])
state = job.setup()
before = set(sys.modules)
root, files = expand_inputs(sys.argv[1])
job.run(state, next(iter(clip_tasks(root, files, carry=False))))
print(" ".join(sorted(m for m in set(sys.modules) - before if m.startswith("treeik"))))
print("scipy.interpolate" in sys.modules)
"""


def test_a_worker_s_first_clip_imports_nothing_of_treeik(tmp_path: Path) -> None:
    """Workers start warm: everything of treeik a clip uses is imported in the worker's
    set-up, not by its first clip (a real process, as a worker is); and nothing it does not
    use: SciPy's splines (0.3-1.6 s of a worker's start, for contact blending's smoothstep)."""
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(sample_clip(), clips / "walk.bvh")
    (tmp_path / "out").mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", WARM, str(clips), str(tmp_path / "out")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["", "False"]
