"""The dataset report of a clip batch: every clip's quality figures, the clips that fall short.

``write_report(OUT)`` (``treeik report OUT/``, and the end of every ``treeik retarget`` batch)
reads the batch's journal (``OUT/manifest.jsonl``) and each done clip's ``metrics.json``, and
writes, each file atomically:

* ``OUT/report.md``: the thresholds; the clips that fall short, each with why; one table of
  every clip (failed clips first, then those that fall short, then the rest, by name) with its
  geometry figures (:mod:`treeik.retarget.quality`), keypoint RMS, peak joint speed over its
  limit and the solve's rate; the distribution plots.
* ``OUT/report.csv``: the same table, full precision (the values of ``metrics.json``).
* ``OUT/report/``: ``distributions.png`` (a histogram per figure across the dataset, its
  threshold drawn) and ``shortfalls.png`` (clips short of each threshold), renamed into
  place as one folder.

A clip falls short when a judged figure is on the wrong side of its threshold (:data:`CHECKS`:
the field's yardsticks by default, PHUMA's and OmniRetarget's; overridable with
:func:`load_thresholds` and ``--threshold NAME=VALUE``). A figure with nothing to count
(``null``: no foot ever down) is not judged. A clip whose retargeting failed is listed with its
reason. A journal line that is no JSON record (torn, damaged) is named (:attr:`Dataset.damaged`,
``report.md``); a clip folder with a ``metrics.json`` no record names is then listed from it,
short of :data:`UNRECORDED` (the figures are whole, their settings unverified: a dataset keeps
every clip it has, and is told which to redo). Bad input (no folder, no journal, a journal
of another kind of batch, a damaged ``metrics.json``) raises
:class:`~treeik.errors.BatchError` before anything is written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from treeik.atomic import make_temp_dir, remove_leftovers, replace_dir, write_atomic
from treeik.errors import BatchError
from treeik.tomlio import check_number, read_toml

__all__ = [
    "CHECKS",
    "REPORT_NAMES",
    "Check",
    "ClipRow",
    "Dataset",
    "judge",
    "load_dataset",
    "load_thresholds",
    "parse_threshold",
    "write_report",
]

REPORT_MD = "report.md"
REPORT_CSV = "report.csv"
PLOTS_DIR = "report"
PLOT_FILES = ("distributions.png", "shortfalls.png")
#: Names at the top of a batch's folder that the report writes (no clip may write them).
REPORT_NAMES = frozenset({REPORT_MD, REPORT_CSV, PLOTS_DIR})
_MANIFEST = "manifest.jsonl"  # treeik.batch.manifest.MANIFEST_NAME (not imported: stays light)


@dataclass(frozen=True)
class Check:
    """One quality figure of ``metrics.json`` and its threshold.

    Attributes:
        name: The threshold's name in flags and TOML files.
        key: The figure's key in ``metrics.json``.
        label: How the report names it.
        least: True: the figure must be at least the threshold; False: at most.
        default: The threshold (None: the figure is shown, not judged, unless one is given).
        unit: ``share`` (a fraction, shown in %), ``frames``, ``deg``, ``m`` (shown in mm),
            ``ratio``.
    """

    name: str
    key: str
    label: str
    least: bool
    default: float | None
    unit: str


#: The judged figures, in the table's order. Defaults: PHUMA's per-frame shares
#: (non-penetration 99.5 %, non-floating 99 %, non-skating 95 %, feasibility 99 %), no
#: self-penetrating frame, chatter 0.2 % of frames, limb directions within 8 deg on average.
#: Pinned (some hinge on the QP's narrowed stop) is shown, not judged: a straight knee under
#: the actor's straight knee is pinned and right. Forced (pinned where the source does not ask
#: for the stop, :mod:`treeik.retarget.pinned`) is judged at 25 % of frames: the QP's margin
#: keeps feasibility at 100 % on every robot, so forced is where the robot's range changes the
#: motion; on the hop clip ten robots measure 0-42 % (docs/retargeting.md), so 25 % flags the
#: clips a robot's range bends most, where PHUMA's 1 % budget would flag nearly every clip on
#: eight of them and bury the other reasons (``--threshold forced=0.01`` asks for it).
CHECKS: tuple[Check, ...] = (
    Check("nonpenetration", "nonpenetration_share", "non-penetration", True, 0.995, "share"),
    Check("nonfloating", "nonfloating_share", "non-floating", True, 0.99, "share"),
    Check("nonskating", "nonskating_share", "non-skating", True, 0.95, "share"),
    Check("feasibility", "feasibility_share", "feasibility", True, 0.99, "share"),
    Check("pinned", "pinned_share", "pinned", False, None, "share"),
    Check("forced", "forced_share", "forced", False, 0.25, "share"),
    Check("self_penetration", "self_penetration_frames", "self-penetration", False, 0, "frames"),
    Check("chatter", "chatter_share", "chatter", False, 0.002, "share"),
    Check("limb_angle", "limb_angle_mean_deg", "limb angle mean", False, 8.0, "deg"),
    Check("keypoint_rms", "keypoint_rms_m", "keypoint RMS", False, None, "m"),
    Check("speed_ratio", "speed_ratio_max", "joint speed / limit", False, None, "ratio"),
)
_BY_NAME = {c.name: c for c in CHECKS}
#: Shown beside the judged figures (never judged): the clip's length and the solve's rate.
INFO = (("frames", "frames"), ("frames_per_s", "solve frames/s"))

Thresholds = dict[str, float | None]


def default_thresholds() -> Thresholds:
    return {c.name: c.default for c in CHECKS}


def _threshold(name: str, value: object, where: str) -> float | None:
    """``value`` checked as the threshold ``name`` (``False`` / ``"off"``: not judged)."""
    check = _BY_NAME.get(name)
    if check is None:
        raise BatchError(f"{where}: unknown threshold {name!r} (known: {', '.join(_BY_NAME)})")
    if value is False or value == "off":
        return None
    high = 1.0 if check.unit == "share" else math.inf
    return check_number(value, f"{where}: threshold {name}", BatchError, low=0.0, high=high)


def load_thresholds(path: str | os.PathLike[str], base: Thresholds | None = None) -> Thresholds:
    """Thresholds from a TOML file of ``NAME = VALUE`` lines over ``base`` (default: the
    defaults); ``NAME = false`` judges that figure no more. Shares are fractions (0.995).

    Raises:
        BatchError: the file cannot be read or is not TOML, an unknown name, a bad value.
    """
    data = read_toml(path, BatchError, "thresholds")
    out = dict(default_thresholds() if base is None else base)
    for name, value in data.items():
        out[name] = _threshold(name, value, str(path))
    return out


def parse_threshold(text: str, base: Thresholds) -> Thresholds:
    """``base`` with ``NAME=VALUE`` (a command line's ``--threshold``; VALUE ``off``) applied."""
    name, sep, value = text.partition("=")
    if not sep:
        raise BatchError(
            f"--threshold {text!r}: expected NAME=VALUE (known: {', '.join(_BY_NAME)})"
        )
    name, value = name.strip(), value.strip()
    number: object = value
    if value != "off":
        try:
            number = float(value)
        except ValueError:
            raise BatchError(f"--threshold {name}: {value!r} is not a number or 'off'") from None
    return {**base, name: _threshold(name, number, "--threshold")}


@dataclass
class ClipRow:
    """One clip of the report: its journal record, its metrics (done clips), its shortfalls."""

    key: str
    status: str  # done, failed, or "not done" (the batch stopped between attempts)
    record: dict[str, Any]
    metrics: dict[str, Any] | None = None
    shortfalls: list[str] = field(default_factory=list)

    def value(self, key: str) -> float | None:
        v = None if self.metrics is None else self.metrics.get(key)
        return None if v is None else float(v)


@dataclass
class Dataset:
    """A batch's folder read for its report."""

    folder: Path
    rows: list[ClipRow]
    settings: dict[str, Any]
    damaged: list[int] = field(default_factory=list)  # journal lines that are no JSON record


def load_dataset(folder: str | os.PathLike[str]) -> Dataset:
    """Read a clip batch's journal and each done clip's ``metrics.json``.

    Raises:
        BatchError: ``folder`` is not a folder, holds no ``manifest.jsonl``, the journal is
            another kind of batch's or records no clip, or a done clip's ``metrics.json`` is
            missing, not a JSON object, or has a figure that is not a number.
    """
    out = Path(folder)
    if not out.is_dir():
        raise BatchError(f"{out}: not a folder (give a batch's --out folder)")
    journal = out / _MANIFEST
    if not journal.is_file():
        raise BatchError(f"{out}: not a batch folder (no {_MANIFEST})")
    jobs, records, damaged = _read_journal(journal)
    kinds = {j.get("job") for j in jobs}
    if kinds - {"retarget"}:
        raise BatchError(
            f"{journal}: a {'/'.join(sorted(str(k) for k in kinds - {'retarget'}))} batch's "
            "journal, not a clip batch's (treeik retarget)"
        )
    if not records:
        raise BatchError(f"{journal}: records no clip")
    rows = []
    for key, rec in sorted(records.items()):
        status = rec.get("status")
        row = ClipRow(key, status if status in ("done", "failed") else "not done", rec)
        if status == "done":
            row.metrics = _read_metrics(out / key / "metrics.json")
        rows.append(row)
    if damaged:  # the clips those lines recorded: counted from their folders
        rows += [_unrecorded(out, key) for key in _clip_folders(out) if key not in records]
    settings = jobs[-1].get("settings") if jobs else None
    return Dataset(out, rows, settings if isinstance(settings, dict) else {}, damaged)


def _read_journal(
    path: Path,
) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]], list[int]]:
    """The job lines, the last record of each clip and the numbers of the lines that are no
    JSON record (torn by a kill, damaged): skipped, as
    :func:`treeik.batch.manifest.read_records` does (the batch redoes such a clip), but named."""
    jobs: list[dict[str, Any]] = []
    records: dict[str, dict[str, Any]] = {}
    damaged: list[int] = []
    with open(path, "rb") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue  # holds no record to lose
            try:
                rec = json.loads(line.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                rec = None
            if isinstance(rec, dict) and "job" in rec:
                jobs.append(rec)
            elif isinstance(rec, dict) and "key" in rec:
                records[str(rec["key"])] = rec
            else:
                damaged.append(n)
    return jobs, records, damaged


#: Why a clip whose folder holds a metrics.json no journal record names falls short: its
#: figures are shown, but not its inputs' and settings' hashes (another run's output?); the
#: batch redoes it (the record is lost), so a rerun settles it.
UNRECORDED = f"not in the journal (a damaged {_MANIFEST} line): rerun the batch to redo it"


def _clip_folders(out: Path) -> list[str]:
    """The keys (``a/b``) of the folders under ``out`` holding a ``metrics.json``; hidden
    folders (temporaries, streamed work) and the report's own skipped."""
    keys = []
    for top, dirs, files in os.walk(out):
        here = Path(top).relative_to(out)
        dirs[:] = [d for d in dirs if not d.startswith(".") and (here.parts or d != PLOTS_DIR)]
        if here.parts and "metrics.json" in files:
            keys.append(here.as_posix())
    return sorted(keys)


def _unrecorded(out: Path, key: str) -> ClipRow:
    row = ClipRow(key, "unrecorded", {})
    try:
        row.metrics = _read_metrics(out / key / "metrics.json")
    except BatchError as exc:
        row.record["error"] = str(exc)
    return row


def _read_metrics(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BatchError(f"{path}: missing (the journal records the clip done)") from None
    except UnicodeDecodeError:
        raise BatchError(f"{path}: damaged metrics.json (not UTF-8 text)") from None
    try:
        metrics = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BatchError(f"{path}: damaged metrics.json (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(metrics, dict):
        raise BatchError(f"{path}: damaged metrics.json (not a JSON object)")
    for key in [c.key for c in CHECKS] + [k for k, _ in INFO]:
        v = metrics.get(key)
        if v is not None and (
            isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
        ):
            raise BatchError(f"{path}: damaged metrics.json ({key} is {v!r}, not a number)")
    return metrics


def _shown(value: float, unit: str) -> str:
    if unit == "share":
        return f"{value * 100:.4g} %"
    if unit == "m":
        return f"{value * 1000:.4g} mm"
    if unit == "deg":
        return f"{value:.4g}°"
    if unit == "frames":
        return f"{value:g} frame{'s' if value != 1 else ''}"
    return f"{value:.4g}"


def judge(row: ClipRow, thresholds: Mapping[str, float | None]) -> list[str]:
    """Why ``row`` falls short of ``thresholds`` (empty: it does not); a failed clip's reason."""
    if row.metrics is None:
        why = row.record.get("error") or "no result"
        return (
            [UNRECORDED, why] if row.status == "unrecorded" else [f"retarget {row.status}: {why}"]
        )
    reasons = [UNRECORDED] if row.status == "unrecorded" else []
    for c in CHECKS:
        limit = thresholds.get(c.name)
        v = row.value(c.key)
        if limit is None or v is None:
            continue
        if (v < limit) if c.least else (v > limit):
            sign = "<" if c.least else ">"
            reasons.append(f"{c.label} {_shown(v, c.unit)} {sign} {_shown(limit, c.unit)}")
    return reasons


def _cell(value: float | None, unit: str) -> str:
    """A table cell: shares in %, lengths in mm, 4 significant digits; ``-`` for none."""
    if value is None:
        return "-"
    if unit == "share":
        return f"{value * 100:.4g}"
    if unit == "m":
        return f"{value * 1000:.4g}"
    return f"{value:.4g}"


_UNIT_HEAD = {"share": " [%]", "m": " [mm]", "deg": " [°]", "frames": " [frames]", "ratio": ""}


def _order(rows: list[ClipRow]) -> list[ClipRow]:
    """Failed clips first, then those that fall short (most shortfalls first), then the rest;
    by name within each."""
    return sorted(
        rows,
        key=lambda r: (
            0 if r.metrics is None else 1 if r.shortfalls else 2,
            -len(r.shortfalls),
            r.key,
        ),
    )


def _markdown(ds: Dataset, rows: list[ClipRow], thresholds: Thresholds) -> str:
    short = [r for r in rows if r.shortfalls]
    done = sum(r.metrics is not None for r in rows)
    lines = [
        f"# Dataset report: {ds.folder.name or ds.folder}",
        "",
        f"{len(rows)} clips: {done} retargeted, {len(rows) - done} failed or not done; "
        f"**{len(short)} fall short** of the thresholds"
        + (f" (robot {ds.settings['robot']})." if ds.settings.get("robot") else "."),
        "",
    ]
    if ds.damaged:
        lines += [
            f"**{_MANIFEST} {damaged_lines(ds.damaged)}** (skipped): a clip it recorded is "
            "listed from its folder, short of the journal, or (no folder) missing from the table.",
            "",
        ]
    lines += [
        "| figure | threshold |",
        "| --- | --- |",
    ]
    for c in CHECKS:
        limit = thresholds.get(c.name)
        shown = (
            "not judged" if limit is None else f"{'≥' if c.least else '≤'} {_shown(limit, c.unit)}"
        )
        lines.append(f"| {c.label} (`{c.key}`) | {shown} |")
    lines += ["", "## Clips that fall short", ""]
    if short:
        lines += ["| clip | why |", "| --- | --- |"]
        lines += [f"| {_md(r.key)} | {_md('; '.join(r.shortfalls))} |" for r in short]
    else:
        lines.append("None.")
    head = ["clip", "status"] + [f"{c.label}{_UNIT_HEAD[c.unit]}" for c in CHECKS]
    head += [label for _, label in INFO]
    lines += ["", "## Every clip", "", "| " + " | ".join(head) + " |"]
    lines.append("| " + " | ".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + " |")
    for r in rows:
        status = r.status if not r.shortfalls or r.metrics is None else "short"
        cells = [_md(r.key), status] + [_cell(r.value(c.key), c.unit) for c in CHECKS]
        cells += [_cell(r.value(k), "") for k, _ in INFO]
        lines.append("| " + " | ".join(cells) + " |")
    if done:
        lines += ["", "## Distributions", ""]
        lines += [f"![{Path(p).stem}]({PLOTS_DIR}/{p})" for p in PLOT_FILES]
    return "\n".join(lines) + "\n"


def damaged_lines(numbers: list[int]) -> str:
    """``line 5 is damaged``, ``lines 5, 9 are damaged`` (the first 10 numbered)."""
    shown = ", ".join(map(str, numbers[:10]))
    if len(numbers) > 10:
        shown += f" ... ({len(numbers)} in all)"
    return f"line {shown} is damaged" if len(numbers) == 1 else f"lines {shown} are damaged"


def _md(text: str) -> str:
    """``text`` as one Markdown table cell: on one line, its pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _csv(rows: list[ClipRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = [c.key for c in CHECKS] + [k for k, _ in INFO]
    w.writerow(["clip", "status", *keys, "why"])
    for r in rows:
        vals = ["" if r.value(k) is None else repr(r.metrics[k]) for k in keys]  # type: ignore[index]
        w.writerow([r.key, r.status, *vals, "; ".join(r.shortfalls)])
    return buf.getvalue()


def _plots(rows: list[ClipRow], thresholds: Thresholds, folder: Path) -> None:
    """``distributions.png`` and ``shortfalls.png`` into ``folder``."""
    from matplotlib.ticker import MaxNLocator

    from treeik.plots import plt  # matplotlib on its file backend, only when plotting

    done = [r for r in rows if r.metrics is not None]
    panels = list(CHECKS) + [Check(k, k, label, True, None, "") for k, label in INFO[1:]]
    cols = 4
    nrow = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(13, 2.7 * nrow), squeeze=False)
    for ax, c in zip(axes.flat, panels, strict=False):
        vals = [v for r in done if (v := r.value(c.key)) is not None]
        scale = 100.0 if c.unit == "share" else 1000.0 if c.unit == "m" else 1.0
        if vals:
            ax.hist([v * scale for v in vals], bins=min(30, max(5, len(vals))), color="tab:blue")
        limit = thresholds.get(c.name)
        if limit is not None:
            ax.axvline(limit * scale, color="tab:red", ls="--", lw=1.2, label="threshold")
            ax.legend(fontsize=7, loc="upper left")
        ax.set_title(f"{c.label}{_UNIT_HEAD.get(c.unit, '')}", fontsize=9)
        ax.set_ylabel("clips", fontsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
        if not vals:
            ax.text(0.5, 0.5, "nothing to count", ha="center", va="center", transform=ax.transAxes)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"quality figures across {len(done)} clips (dashed: threshold)")
    fig.tight_layout()
    fig.savefig(folder / PLOT_FILES[0], dpi=90)
    plt.close(fig)

    judged = [c for c in CHECKS if thresholds.get(c.name) is not None]
    counts = []
    for c in judged:
        n = 0
        for r in done:
            v = r.value(c.key)
            limit = thresholds[c.name]
            assert limit is not None
            n += v is not None and ((v < limit) if c.least else (v > limit))
        counts.append(n)
    failed = sum(r.metrics is None for r in rows)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    names = [c.label for c in judged] + ["retarget failed"]
    ax.barh(names, [*counts, failed], color=["tab:orange"] * len(judged) + ["tab:red"])
    ax.invert_yaxis()
    ax.set_xlabel(f"clips falling short (of {len(rows)})")
    ax.set_xlim(0, max(1, len(rows)))
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title("clips short of each threshold")
    fig.tight_layout()
    fig.savefig(folder / PLOT_FILES[1], dpi=90)
    plt.close(fig)


def write_report(
    folder: str | os.PathLike[str], thresholds: Thresholds | None = None, *, plots: bool = True
) -> Dataset:
    """Write ``report.md``, ``report.csv`` and (``plots``) ``report/`` into a batch's folder.

    Everything is read and judged before anything is written; the plots' folder is renamed
    into place whole, then the CSV and the Markdown (written last: it names the plots).

    Raises:
        BatchError: see :func:`load_dataset`.
    """
    ds = load_dataset(folder)
    limits = default_thresholds() if thresholds is None else thresholds
    for r in ds.rows:
        r.shortfalls = judge(r, limits)
    ds.rows = _order(ds.rows)
    out = ds.folder
    remove_leftovers([out / PLOTS_DIR, out / REPORT_CSV, out / REPORT_MD])  # of a killed writer
    if plots and any(r.metrics is not None for r in ds.rows):
        tmp = make_temp_dir(out / PLOTS_DIR)
        try:
            _plots(ds.rows, limits, tmp)
            replace_dir(tmp, out / PLOTS_DIR)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    write_atomic(out / REPORT_CSV, _csv(ds.rows))
    write_atomic(out / REPORT_MD, _markdown(ds, ds.rows, limits))
    return ds
