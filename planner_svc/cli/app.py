"""``planner-svc``: the top-level parser and the dispatch to one module per command group.

Each subcommand has its own parser, built only when that subcommand runs, and heavy modules
(numba, numpy, networkx, zenoh) are imported only by the subcommands that use them: ``--help``
and ``--version`` import nothing but this module and :mod:`.common`.  Every
subcommand runs under :func:`planner_svc.cli.common.run`, the one place that turns errors into
``error [code]: message`` and exit codes.

The command groups: :mod:`.plan` (``plan``, ``validate``, ``warmup``), :mod:`.maps` (the map
import options, ``export``), :mod:`.serve` (``serve``, ``demo``), :mod:`.trial` (``trial``,
``voi``), :mod:`.evaluate`, :mod:`.draw`, :mod:`.security`; two process entry points of their
own: :mod:`.replica` (one service replica, for ``trial --processes``) and :mod:`.schemas`
(``python -m planner_svc.cli.schemas``: the JSON Schema files).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from planner_svc import __version__
from planner_svc.cli.common import Parser, UsageError, run

DESCRIPTION = """\
Optimal navigation plans on maps where some connections may be closed (U-graphs): a conditional
plan with its expected cost and probability of success, and a planning service on Eclipse Zenoh
for robot fleets that share what they discover.

  try:           planner-svc plan MAP --from A --to B
                 planner-svc demo
  on a command:  planner-svc COMMAND --help
"""

EPILOG = """\
exit codes: 0 success, 2 bad input (error [code]: message on stderr), 3 planning budget exceeded"""

# name -> one-line help, in the order --help lists them
COMMANDS: dict[str, str] = {
    "plan": "plan a task on a map file and print the conditional plan",
    "validate": "check a map file and report every problem, with where it is",
    "demo": "the service and three simulated agents on the bundled office map",
    "serve": "run the planning service on zenoh",
    "evaluate": "run planners over sampled worlds and compare their costs",
    "trial": "a field trial: simulated agents on a live service, with and without sharing",
    "voi": "how much each unknown connection is worth knowing, for the fleet",
    "draw": "draw a map (and with --from/--to its conditional plan) as a PNG or SVG picture",
    "export": "write a map for Nav2, Open-RMF or GeoJSON",
    "security": "certificates and zenoh configs with mutual TLS and access control (init, add-agent)",
    "warmup": "compile the planner's kernels now (once per install; later runs load them)",
}


def top_parser() -> Parser:
    ap = Parser(prog="planner-svc", description=DESCRIPTION, epilog=EPILOG, add_help=True)
    ap.add_argument("--version", action="version", version=f"planner-svc {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for name, text in COMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    return ap


def _local(
    parser: Callable[[], Parser], cmd: Callable[[argparse.Namespace], int]
) -> Callable[[list[str]], int]:
    def main(argv: list[str]) -> int:
        return cmd(parser().parse_args(argv))

    return main


def _subcommand(name: str) -> Callable[[list[str]], int]:
    if name in ("plan", "validate", "warmup"):
        from planner_svc.cli import plan

        if name == "plan":
            return _local(plan.plan_parser, plan.cmd_plan)
        if name == "validate":
            return _local(plan.validate_parser, plan.cmd_validate)
        return _local(plan.warmup_parser, plan.cmd_warmup)
    if name == "draw":
        from planner_svc.cli.draw import cmd_draw, draw_parser

        return _local(draw_parser, cmd_draw)
    if name == "export":
        from planner_svc.cli.maps import export_main

        return export_main
    if name == "security":
        from planner_svc.cli.security import security_main

        return security_main
    if name in ("demo", "serve"):
        from planner_svc.cli.serve import demo_main, serve_main

        return demo_main if name == "demo" else serve_main
    if name == "evaluate":
        from planner_svc.cli.evaluate import evaluate_main

        return evaluate_main
    if name in ("trial", "voi"):
        from planner_svc.cli.trial import trial_main, voi_main

        return trial_main if name == "trial" else voi_main
    raise AssertionError(name)  # pragma: no cover - COMMANDS and this list agree (tested)


def dispatch(argv: list[str]) -> int:
    """``planner-svc ARGV``: the subcommand's own parser gets everything after its name."""
    if not argv or argv[0] not in COMMANDS:
        ap = top_parser()
        if not argv:
            ap.print_help(sys.stderr)
            raise UsageError("planner-svc: a command is required (see: planner-svc --help)")
        ap.parse_args(argv[:1])  # --help, --version, or a usage error naming the choices
        raise UsageError(f"planner-svc: unknown command {argv[0]!r} (see: planner-svc --help)")
    return _subcommand(argv[0])(argv[1:])


def main(argv: list[str] | None = None) -> int:
    """The ``planner-svc`` console script; returns the exit code."""
    return run(dispatch, argv)


if __name__ == "__main__":
    sys.exit(main())
