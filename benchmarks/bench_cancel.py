"""Cooperative cancel (issue 15): time from ``CancelFlag.set()`` to the planner returning.

For each planner, a plan on a hard map (the CTP instance ``test00_20_T``, 49 switches; every
run below would take minutes without the cancel) runs on a worker thread; the main thread sets
the flag ``--delay`` seconds after the start and measures until the worker has raised
``Cancelled``.  Prints a markdown table: median, max and min over ``--repeat`` runs, plus
whether every run raised ``Cancelled``.  The kernels are compiled before timing.

    python benchmarks/bench_cancel.py                 # 5 runs per planner, set after 0.5 s
    python benchmarks/bench_cancel.py --repeat 3 --delay 1.0
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from pathlib import Path

from planner_svc.errors import Cancelled
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import CancelFlag, Task
from planner_svc.planning.registry import planner_from_spec

EXAMPLES = Path(__file__).resolve().parents[1] / "planner_svc" / "examples"

CASES = [  # (planner spec, budget): budgets at or below the default max_budget (5,000,000)
    ("exact", 5_000_000),
    ("exact:objective=A", 5_000_000),
    ("optimistic", 2_000_000),
    ("hop", 200_000),
    ("oro", 50_000),
    ("ucto", 200_000),
    ("auto:exact_budget=1,rollouts=200000", 200_000),
]


def ctp(name: str) -> Task:
    g = UGraph(parse_ctp((EXAMPLES / name).read_text()))
    return Task(g, 0, g.n_vertices - 1)


def one(spec: str, budget: int, task: Task, delay: float) -> tuple[float, bool]:
    """Seconds from set() to the planner's return, and whether it raised Cancelled."""
    flag = CancelFlag()
    box: list[BaseException | None] = [None]
    finished = threading.Event()

    def run() -> None:
        try:
            planner_from_spec(spec).plan(task, budget, stop=flag)
        except BaseException as exc:
            box[0] = exc
        finished.set()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    if finished.wait(delay):
        return 0.0, False  # finished before the cancel: the map is not hard enough
    t0 = time.perf_counter()
    flag.set()
    finished.wait()
    return time.perf_counter() - t0, isinstance(box[0], Cancelled)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--delay", type=float, default=0.5, help="seconds before the flag is set")
    args = ap.parse_args()
    task = ctp("test00_20_T.graph")
    warm = ctp("test00_5.graph")
    print(f"map test00_20_T ({task.graph.n_vertices} vertices, {task.graph.n_switches} switches),")
    print(f"flag set {args.delay} s after the start, {args.repeat} runs each\n")
    print("| planner | budget | median ms | min ms | max ms | all Cancelled |")
    print("|---|---:|---:|---:|---:|---|")
    for spec, budget in CASES:
        planner_from_spec(spec).plan(warm, 50)  # compile outside the timing
        runs = [one(spec, budget, task, args.delay) for _ in range(args.repeat)]
        ms = [r[0] * 1e3 for r in runs]
        ok = all(r[1] for r in runs)
        print(
            f"| `{spec}` | {budget:,} | {statistics.median(ms):.1f} | {min(ms):.1f} | {max(ms):.1f} |"
            f" {'yes' if ok else 'NO'} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
