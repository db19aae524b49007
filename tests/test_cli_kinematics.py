"""``treeik fk`` and ``treeik screws``: JSON output, POE vs MuJoCo, and one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import TEST_MODELS, random_q
from test_models import M1, M2, M3, REPORT_SCREWS
from treeik.cli import main


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err


def test_screws_json_seed_tree(capsys):
    code, out, _ = run_cli(capsys, "screws", "seed_tree", "--json")
    assert code == 0
    doc = json.loads(out)
    screws = {j["name"]: j["screw"] for j in doc["joints"]}
    for name in [f"J{i}" for i in range(1, 8)]:
        np.testing.assert_allclose(screws[name], REPORT_SCREWS[name], atol=1e-12)
    np.testing.assert_allclose(screws["J8"], [0, 0, 1, -3, -3, 0], atol=1e-12)
    np.testing.assert_allclose(screws["J9"], [0, 0, 0, 0, 1, 0], atol=1e-12)
    for name, M in (("E1", M1), ("E2", M2), ("E3", M3)):
        np.testing.assert_allclose(doc["frames"][name]["home"], M, atol=1e-12)
    assert doc["frames"]["E3"]["chain"] == ["J1", "J2", "J3", "J4", "J6", "J7", "J8", "J9"]


def test_fk_json_shape_and_quaternion(capsys):
    code, out, _ = run_cli(capsys, "fk", "seed_tree", "--json", "--frames", "E1")
    assert code == 0
    doc = json.loads(out)
    e1 = doc["frames"]["E1"]
    np.testing.assert_allclose(e1["matrix"], M1, atol=1e-12)
    np.testing.assert_allclose(e1["position"], [0, 4, 6], atol=1e-12)
    s = np.sqrt(0.5)
    np.testing.assert_allclose(e1["wxyz"], [s, s, 0, 0], atol=1e-12)
    assert len(doc["q"]) == 9


@pytest.mark.parametrize("model", [str(TEST_MODELS / "offsets.xml"), "seed_tree", "planar_2r"])
def test_fk_poe_equals_mujoco(capsys, model):
    from treeik.model import load_model

    m = load_model(model)
    rng = np.random.default_rng(5)
    frames = ",".join([*m.site_names(), "body:" + m.names("body")[-1]])
    for _ in range(5):
        q = ",".join(repr(float(x)) for x in random_q(m, rng))
        docs = {}
        for method in ("mujoco", "poe"):
            code, out, _ = run_cli(capsys, "fk", model, "--q", q, "--frames", frames,
                                   "--method", method, "--json")  # fmt: skip
            assert code == 0
            docs[method] = json.loads(out)["frames"]
        for f in docs["mujoco"]:
            np.testing.assert_allclose(
                docs["poe"][f]["matrix"], docs["mujoco"][f]["matrix"], atol=1e-9
            )


BAD = [
    (["fk", "no_such_model"], "unknown model 'no_such_model'"),
    (["fk", "/nonexistent/robot.xml"], "model file not found"),
    (["fk", "seed_tree", "--frames", "E4"], "unknown frame 'E4'"),
    (["fk", "seed_tree", "--q", "1,2,3"], "has 3 values but model 'seed_tree' has nq = 9"),
    (["fk", "seed_tree", "--q", "0,0,0,0,0,0,0,0,nan"], "not finite"),
    (["fk", "seed_tree", "--q", "0,0,x,0,0,0,0,0,0"], "'x' is not a number"),
    (["fk", "seed_tree", "--method", "dh"], "invalid choice: 'dh'"),
    (["screws", "seed_tree", "--frames", "site:E9"], "valid sites: E1, E2, E3"),
    (["fk"], "required: MODEL"),
    (["nope"], "invalid choice: 'nope'"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_exit_2(capsys, argv, needle):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle in lines[0]
    assert "Traceback" not in err


def test_mjcf_rejected_by_mujoco(capsys, tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='hinge' axis='0 0 0'/></body></worldbody>")
    code, _, err = run_cli(capsys, "fk", str(bad))
    assert code == 2
    assert "MuJoCo rejected" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(capsys, "fk", str(tmp_path))
    assert code == 2 and "not a file" in err


def test_console_script_runs_as_a_user_would():
    exe = shutil.which("treeik") or str(Path(sys.executable).parent / "treeik")
    res = subprocess.run([exe, "fk", "seed_tree", "--frames", "E2", "--json"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert res.returncode == 0, res.stderr
    np.testing.assert_allclose(json.loads(res.stdout)["frames"]["E2"]["position"], [3, -3, 5])
    res = subprocess.run([exe, "fk", "seed_tree", "--q", "1"], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert res.returncode == 2 and res.stderr.count("\n") == 1
