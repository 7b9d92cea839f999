"""``planner-replay``: check, inspect, export and recover planner-svc recordings.

::

    planner-replay check FILE|DIR ...     replay against a fresh engine; exit 1 on any mismatch
    planner-replay info FILE|DIR ...      versions, configuration, maps, agents, counts, time span
    planner-replay export FILE|DIR --format jsonl|csv [-o OUT] [--errors]
    planner-replay recover FILE|DIR ... [-o OUT]
    planner-replay compact FILE|DIR ... [-o OUT]  rewrite finished files in large zstd chunks

A directory is every ``*.mcap`` file in it; the files of one run (``run_id``) are joined as
one recording, in segment order.  Exit codes: 0 success, 1 a replay mismatch, 2 the input
cannot be used (``error [code]: message`` on stderr: ``recording_invalid``,
``recording_too_new``, ``recording_incomplete``, ``io``).  Run as ``python -m planner_replay``
where the console script is not installed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from planner_svc import __version__, _jit
from planner_svc.cli.common import Parser, UsageError, output_file, run
from planner_svc.errors import InvalidRequest

from .progress import ProgressBar

if TYPE_CHECKING:
    from planner_svc.record.reader import Recording


def _progress_arg(ap: argparse.ArgumentParser) -> None:
    g = ap.add_mutually_exclusive_group()
    g.add_argument(
        "--progress", dest="progress", action="store_true", default=None, help="always draw a progress bar"
    )
    g.add_argument("--no-progress", dest="progress", action="store_false", help="never draw one")


def parser() -> Parser:
    ap = Parser(
        prog="planner-replay",
        description="Check, inspect, export and repair planner-svc recordings (MCAP files).\n\n"
        "FILE|DIR: a recording file, or a folder: every *.mcap in it; the files of one run are joined.",
        epilog="exit codes: 0 success, 1 a replay mismatch, 2 the input cannot be used"
        " (error [code]: message on stderr)",
    )
    ap.add_argument("--version", action="version", version=f"planner-replay (planner-svc {__version__})")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", title="commands", parser_class=Parser)
    c = sub.add_parser(
        "check",
        help="replay recordings against a fresh engine and compare every output",
        description="Feed every recorded event to a fresh engine and compare each output with the"
        " recorded one, field by field. Exit 1 on any difference.",
    )
    c.add_argument("paths", nargs="+", metavar="FILE|DIR", help="recordings")
    c.add_argument("--max-diffs", type=int, default=10, help="mismatching events to show (default 10)")
    _progress_arg(c)
    i = sub.add_parser(
        "info",
        help="what a recording holds",
        description="Versions, engine configuration, maps, agents, message counts and time span of each"
        " recording.",
    )
    i.add_argument("paths", nargs="+", metavar="FILE|DIR", help="recordings")
    i.add_argument("--json", action="store_true", help="one JSON object per recording")
    _progress_arg(i)
    e = sub.add_parser(
        "export",
        help="the decisions of a recording as a table",
        description="Write every decision of one recording (one run) as JSON Lines or CSV.",
    )
    e.add_argument("paths", nargs="+", metavar="FILE|DIR", help="the recording (one run)")
    e.add_argument("--format", choices=("jsonl", "csv"), default="jsonl", help="output format")
    e.add_argument("-o", "--output", help="write here (default: stdout)")
    e.add_argument("--errors", action="store_true", help="also error replies")
    _progress_arg(e)
    r = sub.add_parser(
        "recover",
        help="make a file whose writer was killed a valid indexed file",
        description="Rebuild the summary and index of recordings whose writer stopped before closing them,"
        " keeping every complete message.",
    )
    r.add_argument("paths", nargs="+", metavar="FILE|DIR", help="recordings")
    r.add_argument("-o", "--output", help="write here (one file only; default: in place, keeping FILE.orig)")
    k = sub.add_parser(
        "compact",
        help="rewrite recordings in large compressed chunks (smaller files)",
        description="Rewrite finished recordings in large zstd chunks: the same messages, smaller files.",
    )
    k.add_argument("paths", nargs="+", metavar="FILE|DIR", help="recordings")
    k.add_argument("-o", "--output", help="write here (one file only; default: in place)")
    for x in (r, k):
        x.add_argument(
            "--no-scene",
            dest="scene",
            action="store_false",
            help="write no Foxglove scene channel (/planner/scene) into a file that has none",
        )
    k.set_defaults(compact=True)
    r.set_defaults(compact=False)
    return ap


def _bar(rec: Recording, what: str, enabled: bool | None) -> ProgressBar:
    return ProgressBar(rec.total_bytes, f"{what} {rec.label}", enabled=enabled)


def cmd_check(args: argparse.Namespace) -> int:
    from planner_svc.record.reader import open_recordings

    from . import check as check_mod

    code = 0
    recordings = list(open_recordings(args.paths))  # a file that is no recording: refused first
    _jit.ensure_compiled(_jit.groups_for("exact"))  # replanning must not count compile time
    for rec in recordings:
        bar = _bar(rec, "check", args.progress)
        try:
            report = check_mod.check(rec, max_shown=args.max_diffs, progress=bar)
        finally:
            bar.close()
        for line in report.lines():
            print(line, flush=True)
        code = max(code, 0 if report.ok else 1)
    return code


def cmd_info(args: argparse.Namespace) -> int:
    from planner_svc.record.reader import open_recordings

    from . import info as info_mod

    for rec in open_recordings(args.paths):
        bar = _bar(rec, "info", args.progress)
        try:
            s = info_mod.summarize(rec, bar)
        finally:
            bar.close()
        if args.json:
            print(json.dumps(s, sort_keys=True))
        else:
            print("\n".join(info_mod.render(s)))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from planner_svc.record.reader import open_recordings

    from . import export as export_mod

    recs = open_recordings(args.paths)
    if len(recs) != 1:
        raise InvalidRequest(f"export takes one recording; found {len(recs)} runs")
    if args.output:
        output_file(args.output, "--output file")
    rec = recs[0]
    write: Callable[..., int] = export_mod.write_csv if args.format == "csv" else export_mod.write_jsonl
    bar = _bar(rec, "export", args.progress)
    try:
        rows = export_mod.rows(rec, errors=args.errors, progress=bar)
        if args.output:
            with open(args.output, "w", encoding="utf-8", newline="") as f:
                n = write(rows, f)
        else:
            n = write(rows, sys.stdout)
    finally:
        bar.close()
    if args.output:
        print(f"wrote {n} rows to {args.output}", file=sys.stderr)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from planner_svc.record.reader import expand
    from planner_svc.record.recover import recover, remove_stale_temporaries
    from planner_svc.record.scene import SceneBuilder

    files = expand(args.paths)
    if args.output and len(files) != 1:
        raise InvalidRequest("--output needs exactly one input file")
    if args.output:
        output_file(args.output, "--output file")
    for d in sorted({f.parent for f in files}):
        for p in remove_stale_temporaries(d):
            print(f"{p}: removed (the temporary of a rewrite whose process was killed)", flush=True)
    carry: tuple[str, SceneBuilder | None] = ("", None)  # (a run's scene state, file to file)
    for f in files:
        run = f.name.rpartition("_")[0]  # PREFIX-RUNID: the next segment of a run continues its scene
        report = recover(
            f,
            Path(args.output) if args.output else None,
            compact=args.compact,
            scene=carry[1] if carry[0] == run else None,
            scene_channel=args.scene,
        )
        carry = (run, report.scene_end)
        print(report.describe(), flush=True)
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "check": cmd_check,
    "info": cmd_info,
    "export": cmd_export,
    "recover": cmd_recover,
    "compact": cmd_recover,
}


def _main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    if args.command is None:
        raise UsageError("planner-replay: a command is required (see: planner-replay --help)")
    return COMMANDS[args.command](args)


def main(argv: list[str] | None = None) -> int:
    """The ``planner-replay`` console script; returns the exit code."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
