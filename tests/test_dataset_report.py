"""The dataset report (issue 24 item 3): a real batch of short clips, one sunk into the floor on
purpose, one broken; ``treeik report OUT/`` and the report a batch writes at its end list the bad
clips first with the right reasons, and every number of the table is the clip's metrics.json."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from treeik.batch.report import CHECKS, INFO
from treeik.retarget import save_motion
from treeik.retarget.synth import make_clip

GOOD = ("walk", "reach", "squat")
#: The good synthetic clips pass these on the bundled humanoid (its limits put every clip's
#: knees and ankles near a limit: feasibility 5-90 %, forced 0-13 %; a synthetic walk skates
#: 22 % of its near-floor foot-frames); the sunk clip falls short of the others.
TOML = "nonskating = 0.5\nfeasibility = false\nforced = false\n"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "treeik", *args], capture_output=True, text=True, timeout=600
    )


def _one_line_exit_2(proc: subprocess.CompletedProcess[str], *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in proc.stderr, proc.stderr


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``treeik retarget CLIPS/ --workers 1``: three good clips, ``sunk`` (a walk whose whole
    body drops 30 cm through the floor for 0.5 s, frames 60-119) and ``broken`` (no MOTION)."""
    root = tmp_path_factory.mktemp("dataset")
    clips = root / "clips"
    clips.mkdir()
    for kind in GOOD:
        save_motion(make_clip(kind, "cmu", fps=120, duration=1.5).motion, clips / f"{kind}.bvh")
    walk = make_clip("walk", "cmu", fps=120, duration=1.5).motion
    sunk = walk.positions.copy()
    sunk[60:120, :, 2] -= 0.3
    save_motion(replace(walk, positions=sunk), clips / "sunk.bvh")
    (clips / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n", encoding="utf-8")
    out = root / "out"
    proc = _cli("retarget", str(clips), "--robot", "humanoid", "--out", str(out), "--workers", "1")
    assert proc.returncode == 1, proc.stderr  # the broken clip failed, the others are done
    assert f"dataset report {out}/report.md" in proc.stdout
    return out


def _metrics(out: Path, clip: str) -> dict:
    return json.loads((out / clip / "metrics.json").read_text(encoding="utf-8"))


def _section(md: str, title: str) -> list[list[str]]:
    """The rows of the Markdown table under ``## title`` (header and rule dropped)."""
    part = md.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]
    lines = [ln for ln in part.splitlines() if ln.startswith("|")][2:]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]


def test_batch_writes_the_report_bad_clips_first(batch: Path) -> None:
    md = (batch / "report.md").read_text(encoding="utf-8")
    short = _section(md, "Clips that fall short")
    # Default thresholds: every clip is short of feasibility on this robot; the broken clip is
    # first, then the sunk one with the most shortfalls.
    assert [r[0] for r in short][:2] == ["broken", "sunk"]
    assert short[0][1].startswith("retarget failed: MotionError:") and "no MOTION" in short[0][1]
    every = _section(md, "Every clip")
    assert [r[0] for r in every][:2] == ["broken", "sunk"]
    assert sorted(r[0] for r in every) == sorted([*GOOD, "sunk", "broken"])
    for name in ("distributions.png", "shortfalls.png"):
        data = (batch / "report" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert f"](report/{name})" in md


def test_report_names_the_sunk_clip_and_why(batch: Path, tmp_path: Path) -> None:
    toml = tmp_path / "t.toml"
    toml.write_text(TOML, encoding="utf-8")
    proc = _cli("report", str(batch), "--thresholds", str(toml), "--json")
    assert proc.returncode == 0, proc.stderr
    verdicts = json.loads(proc.stdout)["verdicts"]
    assert all(verdicts[k] == [] for k in GOOD), verdicts
    md = (batch / "report.md").read_text(encoding="utf-8")
    short = _section(md, "Clips that fall short")
    assert [r[0] for r in short] == ["broken", "sunk"]
    m = _metrics(batch, "sunk")
    # The reasons, each with the clip's own figure and the threshold it misses: the sunk clip
    # floats its feet (the source's are 0.3 m under the floor); which other figures it misses
    # depends on the retargeting, so they are derived here from its metrics.json, in the
    # report's order, against this file's thresholds (non-skating 0.5; feasibility, forced off).
    assert m["nonfloating_share"] < 0.99
    pct = lambda v: f"{v * 100:.4g} %"  # noqa: E731
    expected = [
        f"{label} {pct(m[key])} < {pct(limit)}"
        for key, label, limit in (
            ("nonpenetration_share", "non-penetration", 0.995),
            ("nonfloating_share", "non-floating", 0.99),
            ("nonskating_share", "non-skating", 0.5),
        )
        if m[key] < limit
    ]
    if m["self_penetration_frames"] > 0:
        expected.append(f"self-penetration {m['self_penetration_frames']} frames > 0 frames")
    if m["chatter_share"] > 0.002:
        expected.append(f"chatter {pct(m['chatter_share'])} > 0.2 %")
    assert short[1][1].split("; ") == expected
    assert verdicts["sunk"] == short[1][1].split("; ")
    every = _section(md, "Every clip")
    assert [r[0] for r in every][:2] == ["broken", "sunk"] and every[1][1] == "short"
    assert {r[0]: r[1] for r in every[2:]} == dict.fromkeys(sorted(GOOD), "done")


def test_table_numbers_are_the_metrics(batch: Path) -> None:
    md = (batch / "report.md").read_text(encoding="utf-8")
    keys = [(c.key, c.unit) for c in CHECKS] + [(k, "") for k, _ in INFO]
    rows = {r[0]: r for r in _section(md, "Every clip")}
    with open(batch / "report.csv", encoding="utf-8", newline="") as f:
        table = {r["clip"]: r for r in csv.DictReader(f)}
    assert sorted(table) == sorted(rows)
    for clip in (*GOOD, "sunk"):
        m = _metrics(batch, clip)
        for i, (key, unit) in enumerate(keys):
            value = m[key]
            assert float(table[clip][key]) == value, (clip, key)  # the CSV: full precision
            shown = float(rows[clip][2 + i])  # Markdown: 4 significant digits, % and mm
            scale = 100.0 if unit == "share" else 1000.0 if unit == "m" else 1.0
            assert shown == pytest.approx(value * scale, rel=5e-4, abs=1e-9), (clip, key)
    assert all(c == "-" for c in rows["broken"][2:]) and table["broken"]["status"] == "failed"


def test_threshold_flags_override(batch: Path) -> None:
    proc = _cli("report", str(batch), "--threshold", "feasibility=off", "--threshold",
                "nonskating=0.5", "--threshold", "nonfloating=0.5", "--threshold",
                "self_penetration=20", "--threshold", "chatter=0.1", "--threshold",
                "nonpenetration=0.9", "--threshold", "forced=off", "--no-plots")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "5 clips, 1 fall short of the thresholds"
    md = (batch / "report.md").read_text(encoding="utf-8")
    assert [r[0] for r in _section(md, "Clips that fall short")] == ["broken"]
    assert "| feasibility (`feasibility_share`) | not judged |" in md
    assert "| chatter (`chatter_share`) | ≤ 10 % |" in md


def test_bad_input_is_one_line_and_writes_nothing(batch: Path, tmp_path: Path) -> None:
    _one_line_exit_2(_cli("report", str(tmp_path / "nope")), "not a folder")
    _one_line_exit_2(_cli("report", str(tmp_path)), "not a batch folder", "manifest.jsonl")
    assert list(tmp_path.iterdir()) == []
    # A copy of the batch with one clip's metrics.json damaged: refused, nothing written.
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(batch, copy)
    for name in ("report.md", "report.csv"):
        (copy / name).unlink()
    shutil.rmtree(copy / "report")
    (copy / "walk" / "metrics.json").write_text('{"nonpenetration_share": 1.0, ', encoding="utf-8")
    _one_line_exit_2(_cli("report", str(copy)), "walk/metrics.json", "damaged metrics.json")
    (copy / "walk" / "metrics.json").write_text('{"chatter_share": "lots"}', encoding="utf-8")
    _one_line_exit_2(_cli("report", str(copy)), "chatter_share", "not a number")
    assert not any((copy / n).exists() for n in ("report.md", "report.csv", "report"))
    assert not [p for p in copy.iterdir() if p.name.startswith(".")]
    # Bad thresholds, and a solve batch's folder.
    _one_line_exit_2(_cli("report", str(batch), "--threshold", "fun=1"), "unknown threshold")
    _one_line_exit_2(_cli("report", str(batch), "--threshold", "chatter=2"), "chatter")
    toml = tmp_path / "bad.toml"
    toml.write_text("nonfloating = [\n", encoding="utf-8")
    _one_line_exit_2(_cli("report", str(batch), "--thresholds", str(toml)), "bad.toml")
    solve = tmp_path / "solve"
    solve.mkdir()
    (solve / "manifest.jsonl").write_text('{"job": "solve", "settings": {}}\n', encoding="utf-8")
    _one_line_exit_2(_cli("report", str(solve)), "solve batch")


def test_a_clip_may_not_write_the_report(tmp_path: Path) -> None:
    clips = tmp_path / "clips"
    (clips / "report").mkdir(parents=True)
    save_motion(make_clip("walk", "cmu", fps=30, duration=0.5).motion, clips / "report" / "a.bvh")
    proc = _cli("retarget", str(clips), "--robot", "humanoid", "--out", str(tmp_path / "out"))
    _one_line_exit_2(proc, "dataset report")


def test_pinned_and_forced_columns_and_the_forced_threshold(batch: Path) -> None:
    """Pinned and forced are columns (pinned shown, never judged by default); a clip whose
    forced share is over the forced threshold falls short with that reason, one under it not."""
    assert _cli("report", str(batch), "--no-plots").returncode == 0  # the default thresholds
    with open(batch / "report.csv", encoding="utf-8", newline="") as f:
        table = {r["clip"]: r for r in csv.DictReader(f)}
    forced = {c: _metrics(batch, c)["forced_share"] for c in (*GOOD, "sunk")}
    for c, v in forced.items():
        assert float(table[c]["forced_share"]) == v
        assert float(table[c]["pinned_share"]) == _metrics(batch, c)["pinned_share"]
    md = (batch / "report.md").read_text(encoding="utf-8")
    assert "| forced (`forced_share`) | ≤ 25 % |" in md
    assert "| pinned (`pinned_share`) | not judged |" in md
    # A threshold between two clips' forced shares: the one above falls short of it alone.
    lo, hi = sorted(set(forced.values()))[-2:]
    assert hi > lo
    limit = (lo + hi) / 2
    off = [f"--threshold={n}=off" for n in ("nonpenetration", "nonfloating", "nonskating",
           "feasibility", "self_penetration", "chatter", "limb_angle")]  # fmt: skip
    proc = _cli("report", str(batch), *off, f"--threshold=forced={limit}", "--no-plots", "--json")
    assert proc.returncode == 0, proc.stderr
    verdicts = json.loads(proc.stdout)["verdicts"]
    for c, v in forced.items():
        pct = f"{v * 100:.4g} %"
        assert verdicts[c] == ([f"forced {pct} > {limit * 100:.4g} %"] if v > limit else []), c


def test_a_damaged_journal_line_is_named_and_its_clip_still_counted(
    batch: Path, tmp_path: Path
) -> None:
    """Before: the done record of one of five clips damaged mid-journal (not UTF-8) made
    ``treeik report`` say "4 clips" without a word. Now the line is named on stderr and in
    report.md, and the clip is listed from its whole metrics.json as short of the journal (its
    settings cannot be checked; a rerun of the batch redoes it), its figures in the table."""
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(batch, copy)
    lines = (copy / "manifest.jsonl").read_bytes().splitlines(keepends=True)
    n = next(i for i, ln in enumerate(lines, 1) if b'"key": "reach"' in ln)
    assert 1 < n < len(lines)  # in the middle of the journal
    lines[n - 1] = lines[n - 1].replace(b'"reach"', b'"r\xffach"')
    (copy / "manifest.jsonl").write_bytes(b"".join(lines))
    proc = _cli("report", str(copy), "--thresholds", str(_toml(tmp_path)), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == (
        f"treeik report: warning: {copy / 'manifest.jsonl'}: line {n} is damaged "
        "(not a JSON record); skipped\n"
    ), proc.stderr
    assert proc.stdout.startswith("5 clips, 3 fall short"), proc.stdout
    assert "  reach: not in the journal" in proc.stdout, proc.stdout
    md = (copy / "report.md").read_text(encoding="utf-8")
    assert f"manifest.jsonl line {n} is damaged" in md
    short = {r[0]: r[1] for r in _section(md, "Clips that fall short")}
    assert short["reach"].startswith("not in the journal (a damaged manifest.jsonl line)"), short
    every = {r[0]: r for r in _section(md, "Every clip")}
    m = _metrics(copy, "reach")
    assert every["reach"][1] == "short"
    assert every["reach"][2] == f"{m['nonpenetration_share'] * 100:.4g}"
    # The broken clip's failed record damaged too: it has no folder to count it from, so it is
    # gone from the table, but both lines are named.
    k = next(i for i, ln in enumerate(lines, 1) if b'"key": "broken"' in ln)
    lines[k - 1] = lines[k - 1][:20] + b"\n"  # torn
    (copy / "manifest.jsonl").write_bytes(b"".join(lines))
    proc = _cli("report", str(copy), "--thresholds", str(_toml(tmp_path)), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    first, second = sorted((n, k))
    assert proc.stderr.count("\n") == 1 and f": lines {first}, {second} are damaged" in proc.stderr
    assert proc.stdout.startswith("4 clips, 2 fall short"), proc.stdout


def _toml(tmp_path: Path) -> Path:
    toml = tmp_path / "t.toml"
    toml.write_text(TOML, encoding="utf-8")
    return toml
