"""``python -m planner_svc.cli.schemas [--check] [--dir DIR]``: write (or check) ``schemas/*.json``.

The files are :data:`planner_svc.schemagen.SCHEMAS`, rendered byte-stable by
:func:`planner_svc.schemagen.render`.  ``--check`` writes nothing and exits 1 if a file is
missing or out of date (the CI's check), else 0; bad arguments exit 2 (:func:`.common.run`).
"""

from __future__ import annotations

import sys

from planner_svc.cli.common import Parser, run
from planner_svc.schemagen import DEFAULT_DIR, stale, write_all

COMMAND = "python -m planner_svc.cli.schemas"


def parser() -> Parser:
    ap = Parser(prog=COMMAND, description="generate schemas/*.json")
    ap.add_argument("--check", action="store_true", help="only check that the files are up to date")
    ap.add_argument("--dir", default=str(DEFAULT_DIR), help=f"output directory (default {DEFAULT_DIR})")
    return ap


def main(argv: list[str] | None = None) -> int:
    """The schema generator's entry point; returns the exit code."""
    return run(_main, argv)


def _main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    if args.check:
        bad = stale(args.dir)
        for p in bad:
            print(f"out of date: {p} (run {COMMAND})", file=sys.stderr)
        return 1 if bad else 0
    for p in write_all(args.dir):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
