"""``planner-svc``: command-line entry points (an adapter: it reads files and the clock)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib import resources
from pathlib import Path
from typing import Any

from planner_svc import __version__
from planner_svc.errors import PlannerError
from planner_svc.maptools import add_import_arguments
from planner_svc.model.mapfile import FORMATS, load_map
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import BudgetExceeded, Task
from planner_svc.planning.plantree import plan_tree, render_text
from planner_svc.planning.registry import PLANNERS, planner_from_spec
from planner_svc.viz import mapdraw


def example_path(name: str) -> Path:
    """Path of a bundled example map (``planner_svc/examples/NAME.json``)."""
    return Path(str(resources.files("planner_svc") / "examples" / f"{name}.json"))


def _load(path: str, fmt: str | None, args: argparse.Namespace | None = None) -> UGraph:
    if args is not None:
        from planner_svc.maptools import load_with_options

        return load_with_options(path, fmt, args)  # type: ignore[no-any-return]
    if fmt is None:
        return load_map(path)
    from planner_svc.model.mapfile import loads_map

    return loads_map(Path(path).read_bytes(), fmt, source=path)


OBJECTIVE_TEXT = {
    "safe": "safe objective: the highest P(success) first, then the lowest cost",
    "A": "objective A: cost until the goal is reached or proven unreachable",
}


def plan_report(
    graph: UGraph,
    start: str,
    goal: str,
    planner: str,
    budget: int | None,
    max_nodes: int,
    seed: int = 0,
    objective: str = "safe",
) -> dict[str, Any]:
    """Plan and return the report printed by ``plan`` (the ``--json`` object)."""
    task = Task.by_ids(graph, start, goal)
    p = planner_from_spec(planner, seed=seed, objective=objective)
    t0 = time.perf_counter()
    outcome = p.plan(task, budget)
    seconds = time.perf_counter() - t0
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


def _print_report(r: dict[str, Any]) -> None:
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
    graph = _load(args.map, args.format, args)
    start, goal = args.start, args.goal
    if args.format == "ctp" or (args.format is None and args.map.endswith(".graph")):
        start = start or "1"
        goal = goal or graph.vertex_ids[-1]
    if start is None or goal is None:
        raise _Usage("--from and --to are required (they default to 1 and N only for CTP maps)")
    report = plan_report(
        graph, start, goal, args.planner, args.budget, args.max_nodes, args.seed, args.objective
    )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0 if report["status"] == "solved" else 3


def cmd_validate(args: argparse.Namespace) -> int:
    graph = _load(args.map, args.format, args)
    print(
        f"{args.map}: ok ({graph.n_vertices} vertices, {len(graph.spec.edges)} edges,"
        f" {graph.n_switches} switches)"
    )
    return 0


class _Usage(Exception):
    pass


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="planner-svc", description=__doc__)
    ap.add_argument("--version", action="version", version=f"planner-svc {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plan", help="plan a task on a map file and print the conditional plan")
    p.add_argument(
        "map",
        help="map file: .json, .yaml/.yml, .graph (CTP), .geojson (Nav2 route graph), Open-RMF nav graph",
    )
    p.add_argument("--from", dest="start", help="start vertex id (CTP maps: default 1)")
    p.add_argument("--to", dest="goal", help="goal vertex id (CTP maps: default N)")
    p.add_argument("--format", choices=FORMATS, help="map format (default: from the file suffix and content)")
    p.add_argument(
        "--planner",
        default="exact",
        help=f"planner spec NAME[:key=value,...]; names: {', '.join(sorted(PLANNERS))}",
    )
    p.add_argument(
        "--objective",
        choices=("safe", "A"),
        default="safe",
        help="safe (default): the highest P(success), then the lowest expected cost; A: the paper's"
        " lowest expected cost until the goal is reached or proven unreachable, which on maps with"
        " one-way traps may walk into a dead end on purpose (it is charged nothing after that)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of randomised planners")
    p.add_argument("--budget", type=int, default=None, help="work budget in configurations expanded")
    p.add_argument("--max-nodes", type=int, default=40, help="decision nodes of the plan to print")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_import_arguments(p)
    p.set_defaults(func=cmd_plan)

    sub.add_parser(
        "demo",
        add_help=False,
        help="the main job on an embedded default: the service plus simulated agents on the office map",
    )  # main() hands the arguments of these commands to their own parsers
    sub.add_parser("serve", add_help=False, help="run the planning service on zenoh (see: serve --help)")
    sub.add_parser(
        "evaluate",
        add_help=False,
        help="run planners over sampled worlds; report objectives A, B, C (see: evaluate --help)",
    )  # listed for --help; main() hands its arguments to planner_svc.planning.evaluate
    sub.add_parser(
        "trial",
        add_help=False,
        help="a field trial: simulated agents on a live service, with and without sharing (trial --help)",
    )  # main() hands its arguments to planner_svc.trial.trial_main
    sub.add_parser(
        "voi",
        add_help=False,
        help="value of information of each unknown switch for the fleet (see: voi --help)",
    )  # main() hands its arguments to planner_svc.trial.voi_main

    mapdraw.add_parser(sub)
    v = sub.add_parser("validate", help="validate a map file and report every problem")
    v.add_argument("map")
    v.add_argument("--format", choices=FORMATS)
    add_import_arguments(v)
    v.set_defaults(func=cmd_validate)
    sub.add_parser(
        "export", add_help=False, help="write a map for Nav2, Open-RMF or GeoJSON (see: export --help)"
    )
    sub.add_parser(
        "security", add_help=False, help="certificates and zenoh configs with mTLS + ACL (security --help)"
    )  # main() hands its arguments to planner_svc.security.cli
    return ap


def main(argv: list[str] | None = None) -> int:
    rest = sys.argv[1:] if argv is None else list(argv)
    command, args_rest = (rest[0], rest[1:]) if rest else ("", [])
    if command in ("demo", "serve"):  # these commands have their own parsers
        from planner_svc.bus.commands import demo_main, serve_main

        return demo_main(args_rest) if command == "demo" else serve_main(args_rest)
    if command == "evaluate":
        from planner_svc.viz.evalplot import evaluate_command

        return evaluate_command(args_rest)
    if command == "export":
        from planner_svc.maptools import export_main

        return export_main(args_rest)
    if command == "security":
        from planner_svc.security.cli import security_main

        return security_main(args_rest)
    if command in ("trial", "voi"):
        from planner_svc.trial import trial_main, voi_main

        return trial_main(args_rest) if command == "trial" else voi_main(args_rest)
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args))
    except PlannerError as exc:
        print(f"error [{exc.code}]: {exc.message}", file=sys.stderr)
        return 2
    except _Usage as exc:
        ap.error(str(exc))
    except BrokenPipeError:  # e.g. piped into `head`
        return 0
    except OSError as exc:
        print(f"error [io]: {exc}", file=sys.stderr)
        return 2
    return 0  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
