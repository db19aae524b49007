"""``treeik report OUT/``: the dataset report of a clip batch (report.md, report.csv, plots)."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="the dataset report of a clip batch: every clip's quality, the ones that fall short",
        description=(
            "Read a `treeik retarget` batch's folder (its manifest.jsonl and each clip's "
            "metrics.json) and write OUT/report.md: one table of every clip with its quality "
            "figures (non-penetration, non-floating, non-skating, feasibility, pinned and "
            "forced joints, self-penetration, chatter, limb angles, keypoint RMS, joint speed, "
            "solve rate), "
            "the clips that fall short of the thresholds listed first with why, and "
            "distribution plots (OUT/report/*.png); OUT/report.csv holds the same table at full "
            "precision. A batch writes it at its end too. Exit 0 when written (whether or not "
            "clips fall short), 2 on bad input."
        ),
    )
    p.add_argument("folder", metavar="OUT", help="a batch's --out folder")
    p.add_argument(
        "--thresholds",
        metavar="FILE.toml",
        help="thresholds as NAME = VALUE lines (shares as fractions: nonpenetration = 0.995; "
        "NAME = false: not judged); names: nonpenetration, nonfloating, nonskating, "
        "feasibility, pinned, forced, self_penetration, chatter, limb_angle, keypoint_rms, "
        "speed_ratio",
    )
    p.add_argument(
        "--threshold",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="one threshold, over --thresholds (repeatable; VALUE 'off': not judged). "
        "Defaults: nonpenetration=0.995 nonfloating=0.99 nonskating=0.95 feasibility=0.99 "
        "forced=0.25 self_penetration=0 chatter=0.002 limb_angle=8 (degrees); pinned, "
        "keypoint_rms [m] and speed_ratio off",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG distribution plots")
    p.add_argument("--json", action="store_true", help="print the clips' verdicts as JSON")
    p.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from treeik.batch.report import (
        REPORT_MD,
        damaged_lines,
        default_thresholds,
        load_thresholds,
        parse_threshold,
        write_report,
    )
    from treeik.cli._common import print_json

    limits = load_thresholds(args.thresholds) if args.thresholds else default_thresholds()
    for text in args.threshold:
        limits = parse_threshold(text, limits)
    ds = write_report(args.folder, limits, plots=not args.no_plots)
    if ds.damaged:  # never silent: the clips they recorded are counted from their folders
        what = "not a JSON record" if len(ds.damaged) == 1 else "not JSON records"
        print(
            f"treeik report: warning: {ds.folder / 'manifest.jsonl'}: "
            f"{damaged_lines(ds.damaged)} ({what}); skipped",
            file=sys.stderr,
        )
    short = [r for r in ds.rows if r.shortfalls]
    if args.json:
        print_json(
            {
                "report": str(ds.folder / REPORT_MD),
                "clips": len(ds.rows),
                "short": len(short),
                "verdicts": {r.key: r.shortfalls for r in ds.rows},
            }
        )
        return 0
    print(f"{len(ds.rows)} clips, {len(short)} fall short of the thresholds")
    for r in short:
        print(f"  {r.key}: {'; '.join(r.shortfalls)}")
    print(f"wrote {ds.folder / REPORT_MD}")
    return 0
