"""The exact planner on one-way maps beside the same maps undirected (issue 12, item 2).

Prints a markdown table: for each map family and size, the undirected map and its one-way
variants, the search mode the exact planner chose (the compiled objective-A search where no agent
can strand itself, else the safe objective's search), P(success), expected cost, expansions and
CPU seconds (median of ``--repeat`` runs, each planning afresh in this process; the kernels are
compiled before timing).  A run that reaches ``--budget`` expansions says so.

    python benchmarks/bench_oneway.py                    # buildings 100x100 (10,000 vertices), Delaunay
    python benchmarks/bench_oneway.py --doors 10 --repeat 1

Map families (``planner_svc.model.generate``):

- building: a 100 x 100 grid of corridors in 5 x 4 rooms, ``--doors`` doors, corner to corner.
  ``aisles``: every row one-way, alternating (a warehouse; columns two-way, no traps);
  ``serpentine``: also the certain openings between rooms one-way along the serpentine (a
  one-way circulation: nothing leads back through an opening).
- delaunay: ``--points`` random points (60), ``--switches`` switches (20), farthest pair;
  ``one-way p``: a fraction p of the connections one-way in a random direction (traps appear).
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

from planner_svc.model.generate import delaunay_map, grid_task, grid_with_doors
from planner_svc.model.spec import MapSpec
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import BudgetExceeded, Task
from planner_svc.planning.exact import ExactPlanner, trap_free


def _run(spec: MapSpec, start: str, goal: str, budget: int, repeat: int) -> dict[str, Any]:
    g = UGraph(spec)
    task = Task.by_ids(g, start, goal)
    times: list[float] = []
    out: Any = None
    for _ in range(repeat):
        t0 = time.process_time()
        out = ExactPlanner().plan(task, budget)
        times.append(time.process_time() - t0)
    free = trap_free(g)
    row: dict[str, Any] = {
        "V": g.n_vertices,
        "doors": g.n_switches,
        "trap-free": "yes" if free else "no",
        "search": "objective A (compiled)" if free else "safe (compiled)",
        "expanded": out.states_expanded,
        "cpu_s": statistics.median(times),
    }
    if isinstance(out, BudgetExceeded):
        row.update(P="-", cost=f"budget {budget:,} exceeded")
    else:
        row.update(P=f"{out.p_success:.4f}", cost=f"{out.expected_cost:.2f}")
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--doors", type=int, default=20, help="doors of the building maps (default 20)")
    ap.add_argument("--switches", type=int, default=20, help="switches of the Delaunay maps (default 20)")
    ap.add_argument("--points", type=int, default=60, help="vertices of the Delaunay maps (default 60)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="map seeds (default 0 1)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per map, median reported (default 3)")
    ap.add_argument("--budget", type=int, default=1_000_000, help="expansions per plan (default 1,000,000)")
    a = ap.parse_args()
    warm = grid_with_doors(10, 10, 2, seed=0, rooms=(2, 2), one_way="serpentine")
    _run(warm, *grid_task(10, 10), a.budget, 1)  # compile both searches before timing
    _run(grid_with_doors(10, 10, 2, seed=0, rooms=(2, 2)), *grid_task(10, 10), a.budget, 1)
    rows: list[tuple[str, str, str, dict[str, Any]]] = []
    for seed in a.seeds:
        for ow in ("none", "aisles", "serpentine"):
            spec = grid_with_doors(100, 100, a.doors, seed=seed, one_way=ow)
            rows.append(("building", str(seed), ow, _run(spec, *grid_task(100, 100), a.budget, a.repeat)))
    for seed in a.seeds:
        for p in (0.0, 0.5, 0.8):
            spec, s, t = delaunay_map(a.points, seed=seed, switches=a.switches, one_way=p)
            rows.append(
                (
                    "delaunay",
                    str(seed),
                    "none" if p == 0 else f"one-way {p}",
                    _run(spec, s, t, a.budget, a.repeat),
                )
            )
    head = [
        "map",
        "seed",
        "one-way",
        "V",
        "doors",
        "trap-free",
        "search",
        "P(success)",
        "expected cost",
        "expanded",
        "CPU s (median)",
    ]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for fam, seed, ow, r in rows:
        cells = [
            fam,
            seed,
            ow,
            f"{r['V']:,}",
            str(r["doors"]),
            r["trap-free"],
            r["search"],
            r["P"],
            r["cost"],
            f"{r['expanded']:,}",
            f"{r['cpu_s']:.2f}",
        ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
