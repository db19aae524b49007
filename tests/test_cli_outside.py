"""The CLI attacked from outside, as a new user would: each case is a finding that gave a
traceback-free but wrong answer before (a silent ignore, a stale file passing for this run's,
a warning on stderr, an error found only after the solve, a message naming a temporary file).

The commands run in-process (``treeik.cli.main``) on the bundled models and clips, except the
Ctrl-C case, which needs a real process group: a batch of the bundled hop clip on 2 workers.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import _default_sigint, run_cli
from treeik.cli._common import os_error_line
from treeik.cli.retarget import geometry_line
from treeik.retarget.samples import sample_clip

CLIP = sample_clip()  # 121 frames of a CMU walk, bundled
HOP = Path(CLIP).parent / "cmu_131_03_hop.bvh"  # 1,102 frames, bundled


def one_line(code: int, err: str, command: str, *words: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith(f"treeik {command}: error: "), err
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"


def retarget(tmp: Path, *extra: str) -> list[str]:
    return ["retarget", str(CLIP), "--robot", "humanoid", "--no-collision", "--sole-passes",
            "0", "--out", str(tmp), *extra]  # fmt: skip


def test_a_rerun_into_the_same_folder_leaves_no_file_of_the_previous_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: a run with --format gmr into a folder of a default run left motion.npz and
    motion.csv (the previous run's, maybe another robot's) beside the new metrics.json."""
    out = tmp_path / "o"
    code, _, err = run_cli(capsys, retarget(out, "--no-plots"))
    assert code == 0, err
    (out / "notes.txt").write_text("mine")  # a file of the user's: stays
    code, _, err = run_cli(capsys, retarget(out, "--no-plots", "--format", "gmr"))
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "motion_gmr.pkl", "notes.txt"]


def test_a_streamed_rerun_into_the_same_folder_leaves_no_file_of_the_previous_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before: a --chunk-s run into a folder of a whole-clip run with --format gmr left that
    run's motion_gmr.pkl and plots beside the streamed motion.npz and metrics.json."""
    out = tmp_path / "o"
    code, _, err = run_cli(capsys, retarget(out, "--format", "gmr"))
    assert code == 0, err
    assert (out / "motion_gmr.pkl").is_file() and (out / "keypoint_errors.png").is_file()
    (out / "notes.txt").write_text("mine")  # a file of the user's: stays
    code, _, err = run_cli(capsys, retarget(out, "--chunk-s", "0.5"))
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["metrics.json", "motion.csv", "motion.npz", "notes.txt"], names


def test_an_output_name_too_long_is_refused_before_the_solve(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before: a clip named with 250 characters (its default folder runs/retarget_<clip>), or
    such an --out, failed with 'File name too long' once the clip was solved; in a batch, the
    clip failed in its worker. The temporary folder's name adds 14 bytes to the last part."""
    import treeik.retarget.pipeline as pipeline

    def solved(*args: object, **kwargs: object) -> None:
        raise AssertionError("solved")

    monkeypatch.setattr(pipeline, "retarget", solved)
    monkeypatch.chdir(tmp_path)
    most = os.pathconf(tmp_path, "PC_NAME_MAX") - 14
    over = most + 14 + 1 - len("retarget_")  # runs/retarget_<clip>: 1 byte over NAME_MAX
    clip = tmp_path / "clips" / ("a" * over + ".bvh")
    clip.parent.mkdir()
    shutil.copy(CLIP, clip)
    code, _, err = run_cli(capsys, ["retarget", str(clip), "--robot", "humanoid"])
    one_line(code, err, "retarget", "the default output folder (give --out)",
             f"has {most + 15} bytes, more than the {most}")  # fmt: skip
    for extra in ([], ["--chunk-s", "0.5"]):
        code, _, err = run_cli(capsys, retarget(Path("o" * (most + 1)), *extra))
        one_line(code, err, "retarget", "--out", f"more than the {most}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips"]  # nothing written
    clip.rename(clip.parent / ("b" * (most + 1) + ".bvh"))  # a batch writes OUT/<stem>/
    code, _, err = run_cli(capsys, ["retarget", str(clip.parent), "--robot", "humanoid",
                                    "--out", "batch", "--workers", "1"])  # fmt: skip
    one_line(code, err, "retarget", "bbbbbbbbbbbbbbbbbbbb...", f"more than the {most}",
             "rename the clip")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips"]


def test_a_motion_file_named_with_a_dash_is_told_how_to_pass_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before: ``treeik retarget -dash.bvh`` said only "required: MOTION" (argparse reads it
    as an unknown option). Both ways the message gives work."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(CLIP, tmp_path / "-dash.bvh")
    code, _, err = run_cli(capsys, ["retarget", "-dash.bvh", "--robot", "humanoid"])
    one_line(code, err, "retarget", "required: MOTION", "-dash.bvh was read as an option",
             "write ./-dash.bvh", "end the command with -- -dash.bvh")  # fmt: skip
    code, _, err = run_cli(capsys, ["retarget", "--robot", "humanoid"])  # no file: no hint
    one_line(code, err, "retarget", "required: MOTION")
    assert "read as an option" not in err
    opts = ["--robot", "humanoid", "--no-collision", "--sole-passes", "0", "--no-plots"]
    for argv in (["./-dash.bvh", *opts, "--out", "a"], [*opts, "--out", "b", "--", "-dash.bvh"]):
        code, _, err = run_cli(capsys, ["retarget", *argv])
        assert code == 0, err
    assert (tmp_path / "a" / "motion.npz").is_file() and (tmp_path / "b" / "motion.npz").is_file()


def test_nan_figures_print_as_not_measured() -> None:
    """A one-frame clip's non-floating share is NaN (null in metrics.json): before, the
    summary line printed 'non-floating nan%'."""
    m = {"nonpenetration_share": 1.0, "nonfloating_share": math.nan, "nonskating_share": None,
         "feasibility_share": 1.0, "pinned_share": 0.5, "forced_share": 0.0,
         "self_penetration_frames": 0, "chatter_share": 0.0, "limb_angle_mean_deg": math.nan,
         "limb_angle_p95_deg": math.nan}  # fmt: skip
    line = geometry_line(m)
    assert "nan" not in line.lower(), line
    assert "non-floating -," in line and "non-penetration 100.0%" in line
    assert "limb angle mean -" in line


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        # before: an empty --out was the default folder (runs/retarget_<clip>), silently
        (["--out", ""], ["argument --out: empty path"]),
        # before: viewer options without --viz were ignored
        (["--host", "0.0.0.0"], ["--host", "needs --viz"]),
        (["--any-origin"], ["--any-origin", "needs --viz"]),
        # before: a bad --viz port was found after the clip was solved and written
        (["--viz", "--port", "99999"], ["port must be in 0..65535, got 99999"]),
        (["--viz", "--allow-origin", "not an origin"], ["origin 'not an origin'"]),
        # before: the error named "retarget setting chunk_s", not the flag
        (["--chunk-s", "0"], ["--chunk-s (retarget setting chunk_s)", "> 0"]),
    ],
)
def test_output_options_are_checked_before_the_solve(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    extra: list[str],
    words: list[str],
) -> None:
    monkeypatch.chdir(tmp_path)  # where the default folder runs/retarget_<clip> would go
    code, out, err = run_cli(capsys, retarget(Path("o"), *extra))  # the last --out wins
    one_line(code, err, "retarget", *words)
    assert out == "" and list(tmp_path.iterdir()) == []  # nothing solved, nothing written


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "2r_line", "--duration", "1", "--out", ""],  # before: runs/2r_line, silently
        ["compare", "2r_line", "--duration", "1", "--out", ""],  # before: nothing written
        ["solve-batch", "targets.npz", "--robot", "seed_tree", "--out", ""],  # before: '.'
        ["bench", "--only", "nosuch", "--json", ""],
    ],
)
def test_an_empty_path_is_a_usage_error(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    argv: list[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, argv)
    one_line(code, err, argv[0], "empty path")
    assert out == "" and list(tmp_path.iterdir()) == []


def test_map_out_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: --out '' printed the map (a silent ignore), --out NEW/x.toml failed on the
    missing folder, --out FOLDER named a temporary file, --out FILE/x.toml said 'File exists'."""
    code, out, err = run_cli(capsys, ["map", "humanoid", "--out", ""])
    one_line(code, err, "map", "argument --out: empty path")
    assert out == ""
    new = tmp_path / "new" / "humanoid.toml"
    code, _, err = run_cli(capsys, ["map", "humanoid", "--out", str(new)])
    assert code == 0 and err == "", err
    assert new.read_text().startswith("# Automatic CMU-dialect map")
    code, _, err = run_cli(capsys, ["map", "humanoid", "--out", str(tmp_path)])
    one_line(code, err, "map", f"--out {tmp_path} is a folder")
    code, _, err = run_cli(capsys, ["map", "humanoid", "--out", f"{new}/x.toml"])
    one_line(code, err, "map", f"{new} is a file, not a folder")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["humanoid.toml", "new"]


def test_os_errors_name_the_users_path(tmp_path: Path) -> None:
    assert os_error_line(FileNotFoundError(2, "No such file", "/x/.clip.ab12cd34.tmp")) == (
        "No such file: /x/clip"
    )
    (tmp_path / "f").write_text("")
    assert os_error_line(FileExistsError(17, "File exists", str(tmp_path / "f"))) == (
        f"{tmp_path / 'f'} is a file, not a folder"
    )
    assert os_error_line(PermissionError(13, "Permission denied")) == "Permission denied"


def test_slice_past_the_clip_names_no_none(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli(capsys, retarget(Path("unused"), "--start", "5"))
    one_line(code, err, "retarget", "no frame between 5 s and the end")
    assert "None" not in err


def test_ctrl_c_in_a_batch_prints_one_line_and_no_warning(tmp_path: Path) -> None:
    """Before: Ctrl-C while workers were busy ended with the resource tracker's 'There appear
    to be 2 leaked semaphore objects' UserWarning on stderr after 'treeik: interrupted'."""
    clips = tmp_path / "clips"
    clips.mkdir()
    for i in range(6):
        shutil.copy(HOP, clips / f"hop{i}.bvh")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "treeik", "retarget", str(clips), "--robot", "humanoid",
         "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        # Both workers hold a clip once two temporary clip folders exist.
        while len(list(out.glob(".hop*.tmp"))) < 2 and proc.poll() is None:
            assert time.monotonic() < deadline, "the batch never started two clips"
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert err == "treeik: interrupted\n", err
    assert not list(out.glob(".*.tmp")), list(out.iterdir())  # the clips in flight: no leftover


def test_unknown_body_lists_valid_bodies(capsys: pytest.CaptureFixture[str]) -> None:
    """Before: 'valid bodys: ...'."""
    code, _, err = run_cli(capsys, ["fk", "seed_tree", "--frames", "body:nosuch"])
    one_line(code, err, "fk", "valid bodies: ")


VIEWER_FLAGS = [["--host", "0.0.0.0"], ["--port", "0"], ["--speed", "2"], ["--keep-open"],
                ["--no-wait"], ["--any-origin"]]  # fmt: skip


@pytest.mark.parametrize("flags", VIEWER_FLAGS)
def test_run_viewer_options_need_viz(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str]
) -> None:
    """Before: ``treeik run`` ignored them without --viz and ran (exit 0)."""
    argv = ["run", "2r_line", "--duration", "1", "--out", str(tmp_path / "o"), *flags]
    code, out, err = run_cli(capsys, argv)
    one_line(code, err, "run", f"{flags[0]} sets up the viewer; it needs --viz")
    assert out == "" and not (tmp_path / "o").exists()
