"""``planner-svc plan``, ``validate`` and ``warmup``: a map file in, a conditional plan out.

:func:`plan_report` is the ``plan`` command's work as a function (the ``--json`` object), also
used by the start-up tests.  A small map is planned by the exact planner's Python twin before
numba is even imported (:data:`QUICK_EXPANSIONS`); heavy modules are imported inside the
functions, so that ``planner-svc --help`` does not pay for them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner_svc.cli.common import (
    Parser,
    UsageError,
    add_max_search_bytes,
    check_max_search_bytes,
    positive_int,
)

if TYPE_CHECKING:
    from planner_svc.model.ugraph import UGraph

DEFAULT_PLAN_BUDGET = 2_000_000
"""``plan``'s default work budget (configurations expanded): about 10 s and 1 GB at most on the
public 10-vertex CTP instances, all of which it solves."""


def _load(path: str, fmt: str | None, args: argparse.Namespace | None = None) -> UGraph:
    if args is not None:
        from planner_svc.cli.maps import load_with_options

        return load_with_options(path, fmt, args)  # type: ignore[no-any-return]
    from planner_svc.model.mapfile import load_map, loads_map

    if fmt is None:
        return load_map(path)
    return loads_map(Path(path).read_bytes(), fmt, source=path)


OBJECTIVE_TEXT = {
    "safe": "safe objective: the highest P(success) first, then the lowest cost",
    "A": "objective A: cost until the goal is reached or proven unreachable",
}


QUICK_EXPANSIONS = 500
"""``plan`` first tries the exact planner's Python twin (:func:`~planner_svc.planning.exact.python_twin`)
with at most this many expansions (about 0.2 s): a small map is planned before numba could even be
imported (about 0.6 s of CPU).  Only if that is not enough are the kernels loaded and the task
planned again, compiled: the answer is the same either way (the twin's contract)."""


def plan_report(
    graph: UGraph,
    start: str,
    goal: str,
    planner: str,
    budget: int | None,
    max_nodes: int,
    seed: int = 0,
    objective: str = "safe",
    progress: Callable[[Callable[[], int]], None] | None = None,
    *,
    quick: bool = True,
    max_search_bytes: int = 0,
) -> dict[str, Any]:
    """Plan and return the report printed by ``plan`` (the ``--json`` object).

    ``seconds`` is the planning time alone: kernels are compiled (:mod:`planner_svc._jit`)
    before the clock starts.  ``progress``, if given, receives a probe of the work done so far
    (expansions) that may be read from another thread while the planner runs.  ``quick``: try
    the Python twin first (:data:`QUICK_EXPANSIONS`); ``seconds`` then counts both attempts.
    ``max_search_bytes``: the bound on one decision's search tree (``plan --max-search-bytes``;
    0: none)."""
    from planner_svc.planning.base import Task

    task = Task.by_ids(graph, start, goal)
    outcome, seconds = None, 0.0
    if quick:
        outcome, seconds = _quick_outcome(task, planner, budget, seed, objective, progress)
    if outcome is None:
        from planner_svc import _jit
        from planner_svc.planning.registry import planner_from_spec

        p = planner_from_spec(planner, seed=seed, objective=objective, max_search_bytes=max_search_bytes)
        _jit.ensure_compiled(_jit.groups_for(planner), planner=planner)
        t0 = time.perf_counter()
        outcome = p.plan(task, budget) if progress is None else _plan_observed(p, task, budget, progress)
        seconds += time.perf_counter() - t0
    return _report(graph, start, goal, outcome, seconds, max_nodes)


def _quick_outcome(
    task: Any,
    planner: str,
    budget: int | None,
    seed: int,
    objective: str,
    progress: Callable[[Callable[[], int]], None] | None,
) -> tuple[Any, float]:
    """The Python twin's outcome within :data:`QUICK_EXPANSIONS`, or None (and the seconds spent)."""
    from planner_svc.planning.base import BudgetExceeded
    from planner_svc.planning.exact import python_twin
    from planner_svc.planning.registry import planner_from_spec

    twin = python_twin(planner_from_spec(planner, seed=seed, objective=objective), task)
    if twin is None:
        return None, 0.0
    limit = QUICK_EXPANSIONS if budget is None else min(budget, QUICK_EXPANSIONS)
    t0 = time.perf_counter()
    out = twin.plan(task, limit) if progress is None else twin.plan(task, limit, progress=progress)
    seconds = time.perf_counter() - t0
    if isinstance(out, BudgetExceeded) and limit < (budget or limit + 1):
        return None, seconds  # not enough for the twin: the compiled search plans it
    return out, seconds


def _report(
    graph: UGraph, start: str, goal: str, outcome: Any, seconds: float, max_nodes: int
) -> dict[str, Any]:
    from planner_svc.planning.base import BudgetExceeded
    from planner_svc.planning.plantree import plan_tree

    base: dict[str, Any] = {
        "map": graph.spec.name,
        "map_sha256": graph.digest,
        "start": start,
        "goal": goal,
        "vertices": graph.n_vertices,
        "switches": graph.n_switches,
        "planner": outcome.planner,
        "states_expanded": outcome.states_expanded,
        "seconds": round(seconds, 6),
    }
    if isinstance(outcome, BudgetExceeded):
        base.update(
            status="budget_exceeded",
            budget=outcome.budget,
            expected_cost=None,
            p_success=None,
            optimal=False,
            plan=None,
        )
        return base
    base.update(
        status="solved",
        objective=outcome.objective,
        expected_cost=outcome.expected_cost,
        p_success=outcome.p_success,
        cost_if_success=outcome.cost_if_success,
        optimal=outcome.optimal,
        plan=plan_tree(outcome, max_nodes),
    )
    return base


def _plan_observed(
    p: Any, task: Any, budget: int | None, progress: Callable[[Callable[[], int]], None]
) -> Any:
    import inspect

    if "progress" in inspect.signature(p.plan).parameters:
        return p.plan(task, budget, progress=progress)
    return p.plan(task, budget)


def _print_report(r: dict[str, Any]) -> None:
    from planner_svc.planning.plantree import render_text

    print(f"map:             {r['map'] or '-'} ({r['vertices']} vertices, {r['switches']} switches)")
    print(f"task:            {r['start']} -> {r['goal']}")
    print(f"planner:         {r['planner']}")
    if r["status"] == "budget_exceeded":
        print(f"outcome:         budget exceeded after {r['states_expanded']} states (budget {r['budget']})")
        print(f"seconds:         {r['seconds']:.3f}")
        return
    estimate = "" if r["optimal"] else "estimated by the planner, "
    what = OBJECTIVE_TEXT.get(r["objective"], f"objective {r['objective']}")
    print(f"expected cost:   {r['expected_cost']:.4f}  ({estimate}{what})")
    print(f"P(success):      {r['p_success']:.4f}")
    if r.get("cost_if_success") is not None and r["p_success"] < 1.0:
        print(f"cost if it arrives: {r['cost_if_success']:.4f}  (expected, over the worlds where it does)")
    print(f"proven optimal:  {'yes' if r['optimal'] else 'no'}")
    print(f"states expanded: {r['states_expanded']}")
    print(f"seconds:         {r['seconds']:.3f}")
    print("plan:")
    for line in render_text(r["plan"]).splitlines():
        print("  " + line)


def cmd_plan(args: argparse.Namespace) -> int:
    from planner_svc.planning.registry import parse_spec
    from planner_svc.progress import WorkMeter

    parse_spec(args.planner)  # a bad spec is refused before the map is read
    from planner_svc.planning.registry import planner_from_spec

    check_max_search_bytes(args.max_search_bytes)
    # and before compiling; an option worth more work than --max-budget is limit_exceeded
    planner_from_spec(args.planner, seed=args.seed, objective=args.objective, max_work=args.max_budget)
    graph = _load(args.map, args.format, args)
    start, goal = args.start, args.goal
    if args.format == "ctp" or (args.format is None and args.map.endswith(".graph")):
        start = start or "1"
        goal = goal or graph.vertex_ids[-1]
    if start is None or goal is None:
        raise UsageError(
            "planner-svc plan: --from and --to are required (they default to 1 and N only for CTP maps)"
        )
    graph.vertex(start, "start")  # an unknown vertex is refused before anything compiles
    graph.vertex(goal, "goal")
    if args.budget is None:  # (the default depends on what the planner counts)
        from planner_svc.planning.registry import counts_worlds

        budget = None if counts_worlds(args.planner) else DEFAULT_PLAN_BUDGET
    else:
        budget = None if args.budget == 0 else args.budget
    from planner_svc.planning.base import Task

    task = Task.by_ids(graph, start, goal)
    with WorkMeter("plan", "expansions", total=budget) as meter:
        watch = meter.watch if meter.enabled else None
        quick, spent = _quick_outcome(task, args.planner, budget, args.seed, args.objective, watch)
    if quick is not None:
        report = _report(graph, start, goal, quick, spent, args.max_nodes)
    else:
        from planner_svc import _jit

        _jit.ensure_compiled(_jit.groups_for(args.planner), planner=args.planner)  # before the meter
        with WorkMeter("plan", "expansions", total=budget) as meter:
            report = plan_report(
                graph,
                start,
                goal,
                args.planner,
                budget,
                args.max_nodes,
                args.seed,
                args.objective,
                progress=meter.watch if meter.enabled else None,
                quick=False,
                max_search_bytes=args.max_search_bytes,
            )
        report["seconds"] = round(report["seconds"] + spent, 6)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    if report["status"] != "solved":
        print(
            f"hint: the plan needs more than {report['budget']:,} expansions:"
            " use --budget N (0: no limit), or --planner auto",
            file=sys.stderr,
        )
        return 3
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    graph = _load(args.map, args.format, args)
    print(
        f"{args.map}: ok ({graph.n_vertices} vertices, {len(graph.spec.edges)} edges,"
        f" {graph.n_switches} switches)"
    )
    from planner_svc.cli.maps import describe_map

    print("\n".join(describe_map(graph.spec)))
    return 0


def cmd_warmup(args: argparse.Namespace) -> int:
    from planner_svc import _jit

    cache = _jit.configure()
    seconds = _jit.ensure_compiled(force=True)
    if seconds is None:
        print("the JIT is off (NUMBA_DISABLE_JIT or PLANNER_SVC_NO_JIT): nothing to compile")
    else:
        print(f"kernels compiled or loaded in {seconds:.1f} s; cache: {cache}")
    return 0


_MAP_HELP = (
    "map file: .json or .yaml/.yml (planner-svc's format, or an Open-RMF nav graph),"
    " .graph (CTP benchmark), .geojson (Nav2 route graph)"
)


def plan_parser() -> Parser:
    from planner_svc.cli.maps import add_import_arguments
    from planner_svc.fleet.jobs import EngineConfig
    from planner_svc.model.mapfile import FORMATS
    from planner_svc.planning.registry import PLANNERS

    p = Parser(
        prog="planner-svc plan",
        description="Plan a task on a map and print the conditional plan, its expected cost and its"
        " probability of success.",
        epilog="exit codes: 0 solved, 2 bad input, 3 budget exceeded (then: --budget N, or --planner auto)",
    )
    p.add_argument("map", help=_MAP_HELP)
    p.add_argument("--from", dest="start", metavar="VERTEX", help="start vertex id (CTP maps: 1)")
    p.add_argument("--to", dest="goal", metavar="VERTEX", help="goal vertex id (CTP maps: the last, N)")
    p.add_argument(
        "--format", choices=FORMATS, help="map format (default: from the file's suffix and content)"
    )
    p.add_argument(
        "--planner",
        default="exact",
        metavar="SPEC",
        help=f"planner NAME[:key=value,...]; names: {', '.join(sorted(PLANNERS))}",
    )
    p.add_argument(
        "--objective",
        choices=("safe", "A"),
        default="safe",
        help="safe: the highest P(success), then the lowest expected cost; A: the paper's"
        " lowest expected cost until the goal is reached or proven unreachable, which on maps with"
        " one-way traps may walk into a dead end on purpose (it is charged nothing after that)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the randomised planners (hop, oro, ucto)")
    p.add_argument(
        "--budget",
        type=_budget,
        default=None,
        metavar="N",
        help=f"work budget: configurations expanded (exact, auto; default {DEFAULT_PLAN_BUDGET:,}) or"
        " sampled worlds per decision (optimistic, hop, oro, ucto; default: the planner's own"
        " samples or rollouts); 0: no limit",
    )
    p.add_argument(
        "--max-budget",
        type=positive_int,
        default=EngineConfig().max_budget,
        metavar="N",
        help="the most work units a planner option may ask for (rollouts, samples, plan_samples,"
        " announce, exact_budget; enumerate_up_to=k counts 2^k): a larger one is refused"
        " (limit_exceeded, exit 2), as serve --max-budget refuses it",
    )
    add_max_search_bytes(p, EngineConfig().max_search_bytes)
    p.add_argument(
        "--max-nodes", type=positive_int, default=40, metavar="N", help="decision nodes of the plan to print"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    add_import_arguments(p)
    return p


def _budget(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 (no limit) or positive, not {value}")
    return value


def validate_parser() -> Parser:
    from planner_svc.cli.maps import add_import_arguments
    from planner_svc.model.mapfile import FORMATS

    v = Parser(
        prog="planner-svc validate", description="Check a map file and report every problem, with its path."
    )
    v.add_argument("map", help=_MAP_HELP)
    v.add_argument(
        "--format", choices=FORMATS, help="map format (default: from the file's suffix and content)"
    )
    add_import_arguments(v)
    return v


def warmup_parser() -> Parser:
    return Parser(
        prog="planner-svc warmup",
        description="Compile the planner's kernels into the user cache now, so that the first plan does not"
        " wait (the Docker image does this at build time). Cache: $PLANNER_SVC_CACHE_DIR/numba,"
        " else $XDG_CACHE_HOME/planner-svc/numba or ~/.cache/planner-svc/numba.",
    )
