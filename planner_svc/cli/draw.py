"""``planner-svc draw``: the command line of :mod:`planner_svc.viz.mapdraw` (which draws).

Everything cheap is checked first (matplotlib, the output path, the arguments), then the map is
loaded, the task planned with the planner registry and the picture drawn.  Exit 0; 3 if the
planning budget is exceeded (nothing written); typed errors exit 2 (:func:`~.common.run`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from planner_svc.cli.common import Parser
from planner_svc.errors import InvalidRequest

if TYPE_CHECKING:
    from planner_svc.viz.planview import Box

DEFAULT_BUDGET = 200_000


def draw_parser() -> Parser:
    p = Parser(
        prog="planner-svc draw",
        description=(
            "Draw a map at its coordinates (or a stable layout): certain connections with their costs,"
            " doors with their p_open, one-way arrows, levels side by side. With --from and --to, also"
            " the conditional plan: its first moves on the map and the plan tree, each branch with its"
            " probability and expected cost. Needs the optional extra 'plot' (matplotlib)."
        ),
    )
    p.add_argument("map", help="map file (.json, .yaml, .graph, .geojson, Open-RMF nav graph)")
    p.add_argument("-o", "--output", required=True, help="the picture to write: FILE.png or FILE.svg")
    p.add_argument("--from", dest="start", help="start vertex id: draw the plan from here (CTP: default 1)")
    p.add_argument("--to", dest="goal", help="goal vertex id (CTP maps: default N)")
    p.add_argument("--planner", default="exact", help="planner spec NAME[:key=value,...] (default: exact)")
    p.add_argument(
        "--budget",
        type=int,
        default=DEFAULT_BUDGET,
        help=f"planning work budget in configurations expanded (default {DEFAULT_BUDGET:,})",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of randomised planners (default 0)")
    p.add_argument(
        "--depth", type=int, default=4, help="decisions along a branch of the plan tree (default 4)"
    )
    p.add_argument("--title", help="the picture's title (default: the map's name and the task)")
    return p


def cmd_draw(args: argparse.Namespace) -> int:
    """``draw``: returns 0, or 3 if the planning budget is exceeded (nothing written); raises
    typed errors (``error [code]``, exit 2) on bad input."""
    from planner_svc.viz import check_output, require_matplotlib

    require_matplotlib("draw")
    out = check_output(args.output)
    if args.budget is not None and args.budget < 1:
        raise InvalidRequest(f"--budget must be a positive number of configurations, got {args.budget}")
    if not 1 <= args.depth <= 12:
        raise InvalidRequest(f"--depth must be between 1 and 12, got {args.depth}")
    ctp = args.map.endswith(".graph")
    if (args.start is None) != (args.goal is None) and not ctp:
        raise InvalidRequest("give both --from and --to to draw a plan, or neither to draw the map alone")
    from planner_svc.planning.registry import planner_from_spec

    planner = planner_from_spec(args.planner, seed=args.seed)  # a bad spec: refused before any work
    from planner_svc.model.mapfile import load_map
    from planner_svc.viz.layout import levels_from_file
    from planner_svc.viz.mapdraw import draw

    graph = load_map(args.map)
    levels = levels_from_file(args.map)
    start, goal = args.start, args.goal
    if ctp and (start is not None or goal is not None):
        start, goal = start or "1", goal or graph.vertex_ids[-1]
    tree: Box | None = None
    summary = ""
    if start is not None and goal is not None:
        from planner_svc.planning.base import BudgetExceeded, Task
        from planner_svc.viz.planview import unroll

        task = Task.by_ids(graph, start, goal)
        outcome = planner.plan(task, args.budget)
        if isinstance(outcome, BudgetExceeded):
            print(
                f"error [budget_exceeded]: {outcome.planner} expanded {outcome.states_expanded}"
                f" configurations (budget {outcome.budget}) without finishing; nothing drawn: use --budget N,"
                " or --planner auto",
                file=sys.stderr,
            )
            return 3
        tree = unroll(outcome, args.depth)
        summary = (
            f"{start} -> {goal}, {outcome.planner}: expected cost {outcome.expected_cost:.4g}"
            f" (objective {outcome.objective}), P(success) {outcome.p_success:.3g}"
            f"{', proven optimal' if outcome.optimal else ''}"
        )
    title = args.title if args.title is not None else (graph.spec.name or Path(args.map).stem)
    draw(graph, out, levels=levels, tree=tree, start=start, goal=goal, title=title, subtitle=summary)
    print(f"wrote {out}")
    return 0
