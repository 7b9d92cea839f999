"""``planner-svc evaluate``: the command around :mod:`planner_svc.evaluate` (an adapter).

The harness itself is pure: it measures decision times but prints nothing.  This module parses
the command line, refuses what it can before any work starts (planner specs, maps, an optional
dependency, the ``--json`` and ``--plot`` paths), shows progress on a terminal, and writes the
outputs.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from planner_svc import _jit
from planner_svc.cli.common import Parser, UsageError, output_file, positive_int, run
from planner_svc.evaluate import (
    DISTRIBUTIONS,
    _json_default,
    build_report,
    format_table,
    load_instance,
)
from planner_svc.planning.registry import planner_from_spec
from planner_svc.progress import is_terminal
from planner_svc.viz import check_output, require_matplotlib
from planner_svc.viz.evalplot import plot_evaluation

DEFAULT_PLANNERS = ["optimistic", "hop", "oro", "ucto"]


def build_parser() -> Parser:
    ap = Parser(
        prog="planner-svc evaluate",
        description="Run planners on map instances over sampled worlds (the same worlds for every planner)"
        " and report their costs: objectives A and B and P(bad), or C with --worlds solvable.",
    )
    ap.add_argument("maps", nargs="+", metavar="MAP", help="map files (CTP .graph: from vertex 1 to N)")
    ap.add_argument(
        "--planner",
        action="append",
        dest="planners",
        metavar="SPEC",
        help="planner NAME[:key=value,...], repeatable (default: " + ", ".join(DEFAULT_PLANNERS) + ")",
    )
    ap.add_argument("--episodes", type=int, default=200, help="episodes (worlds) per instance, at least 2")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episodes and of the planners")
    ap.add_argument(
        "--worlds",
        choices=DISTRIBUTIONS,
        default="prior",
        help="prior: report A, B, P(bad); solvable: solvable worlds only, report C",
    )
    ap.add_argument(
        "--exact-budget",
        type=positive_int,
        default=None,
        metavar="N",
        help="also compute the exact optimum (objective A) where it takes at most N states",
    )
    ap.add_argument("--json", dest="json_path", metavar="FILE", help="write the report as JSON here")
    ap.add_argument(
        "--plot",
        dest="plot_path",
        metavar="FILE",
        help="write a picture (.png or .svg) of cost against time here (needs planner-svc[plot])",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress lines, even on a terminal")
    return ap


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """``planner-svc evaluate``: the exit status (0 ok, 2 bad input: ``error [code]: message``)."""
    return run(_evaluate, list(argv) if argv is not None else None)


def _evaluate(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    specs = args.planners or DEFAULT_PLANNERS
    if args.episodes < 2:
        raise UsageError("planner-svc evaluate: --episodes must be at least 2")
    # everything that can be refused is refused before the work starts
    for spec in specs:
        planner_from_spec(spec)
    if args.plot_path:
        require_matplotlib("the evaluate plot (--plot)")
        check_output(args.plot_path, option="--plot")
    if args.json_path:
        output_file(args.json_path, "--json file")
    instances = [load_instance(m) for m in args.maps]
    _jit.ensure_compiled(tuple(sorted({g for s in specs for g in _jit.groups_for(s)})))
    progress = None
    if not args.quiet and is_terminal(sys.stderr):
        progress = _Progress(len(instances) * len(specs), args.episodes)
    report = build_report(
        instances, specs, args.episodes, args.seed, args.worlds, args.exact_budget, progress
    )
    report["command"] = "planner-svc evaluate " + " ".join(argv)
    print(format_table(report))
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(report, indent=1, default=_json_default))
    if args.plot_path:
        plot_evaluation(report, args.plot_path)
    return 0


class _Progress:
    """One stderr line per finished (instance, planner) run: runs and episodes done, rate, elapsed."""

    def __init__(self, runs: int, episodes: int) -> None:
        self.runs = runs
        self.episodes = episodes
        self.done = 0
        self.start = time.monotonic()

    def __call__(self, message: str) -> None:
        self.done += 1
        elapsed = time.monotonic() - self.start
        eps = self.done * self.episodes
        print(
            f"[{self.done}/{self.runs} runs, {eps:,} episodes, {eps / max(elapsed, 1e-9):,.0f}/s,"
            f" {elapsed:.1f} s] {message}",
            file=sys.stderr,
            flush=True,
        )


if __name__ == "__main__":
    sys.exit(evaluate_main())
