"""Exact planner benchmark: prints markdown tables (the README quotes them).

Every measurement runs in a fresh subprocess, so peak resident memory is per instance, and
is repeated ``--repeat`` times (median reported).  Wall-clock limits are applied here, by the
benchmark, never inside the planner (whose budget is counted in expansions).

    python benchmarks/bench_exact.py ctp --sets 10 11          # the issue's targets
    python benchmarks/bench_exact.py ctp --sets 12 13 14 15 --repeat 1 --limit 60
    python benchmarks/bench_exact.py ctp --sets 8 --baseline    # side by side with the full DP
    python benchmarks/bench_exact.py grid                       # 10,000-vertex buildings, 20 doors
    python benchmarks/bench_exact.py delaunay                   # 200 vertices, growing #switches
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CTP = ROOT.parent / "shared" / "benchmarks" / "ctp"


def one(args: argparse.Namespace) -> None:
    """Child process: load, plan, print one JSON line."""
    import resource

    sys.path.insert(0, str(ROOT))
    from planner_svc.model.generate import delaunay_map, grid_task, grid_with_doors
    from planner_svc.model.mapfile import load_map
    from planner_svc.model.ugraph import UGraph
    from planner_svc.planning.base import BudgetExceeded, Task
    from planner_svc.planning.exact import ExactPlanner, relevant_switches
    from planner_svc.planning.exact_dp import DPPlanner

    kind, spec_arg = args.one
    if kind == "ctp":
        g = load_map(spec_arg)
        start, goal = 0, g.n_vertices - 1
    elif kind == "grid":
        w, seed = (int(x) for x in spec_arg.split(":"))
        g = UGraph(grid_with_doors(w, w, 20, seed=seed))
        s, t = grid_task(w, w)
        start, goal = g.index[s], g.index[t]
    else:
        k, seed = (int(x) for x in spec_arg.split(":"))
        spec, s, t = delaunay_map(200, seed=seed, switches=k)
        g = UGraph(spec)
        start, goal = g.index[s], g.index[t]
    planner = DPPlanner() if args.planner == "dp" else ExactPlanner()
    warm = load_map(ROOT / "planner_svc" / "examples" / "figure2.json")  # load compiled kernels
    ExactPlanner().plan(Task(warm, 0, 1))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    out = planner.plan(Task(g, start, goal), budget=args.budget)
    seconds = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        json.dumps(
            {
                "vertices": g.n_vertices,
                "switches": g.n_switches,
                "relevant": len(relevant_switches(g, start, goal)),
                "value": None if isinstance(out, BudgetExceeded) else out.expected_cost,
                "expanded": out.states_expanded,
                "seconds": seconds,
                "rss_mb": rss / 1024,
                "rss_base_mb": rss0 / 1024,
            }
        )
    )


def run(kind: str, arg: str, planner: str, limit: float, budget: int | None) -> dict[str, Any] | None:
    cmd = [sys.executable, __file__, "--one", kind, arg, "--planner", planner]
    if budget is not None:
        cmd += ["--budget", str(budget)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=limit + 15, check=True)
    except subprocess.TimeoutExpired:
        return None
    r: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return None if r["seconds"] > limit else r


def measure(
    kind: str, arg: str, planner: str, repeat: int, limit: float, budget: int | None
) -> dict[str, Any] | None:
    runs = []
    for _ in range(repeat):
        r = run(kind, arg, planner, limit, budget)
        if r is None:
            return None
        runs.append(r)
    out = dict(runs[0])
    out["seconds"] = statistics.median(r["seconds"] for r in runs)
    out["rss_mb"] = max(r["rss_mb"] for r in runs)
    return out


def table(rows: list[list[str]], head: list[str]) -> None:
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print()


def cmd_ctp(a: argparse.Namespace) -> None:
    for size in a.sets:
        rows = []
        times = []
        solved = 0
        files = sorted(CTP.glob(f"test0?_{size}.graph"))
        for f in files:
            r = measure("ctp", str(f), "exact", a.repeat, a.limit, None)
            if r is None:
                rows.append([f.name, "", "", f"> {a.limit:.0f} s", "", "", ""])
                continue
            solved += 1
            times.append(r["seconds"])
            row = [f.name, str(r["vertices"]), str(r["switches"]), f"{r['value']:.4f}", str(r["expanded"])]
            row += [f"{r['seconds']:.3f}", f"{r['rss_mb']:.0f}"]
            if a.baseline:
                b = measure("ctp", str(f), "dp", 1, a.limit * 50, None)
                if b is not None:
                    row += [f"{b['seconds']:.2f}", f"{b['seconds'] / r['seconds']:.0f}x"]
                    assert abs(b["value"] - r["value"]) <= 1e-9 * max(1.0, abs(r["value"])), (f, b, r)
            rows.append(row)
        head = ["instance", "V", "switches", "A_opt", "expanded", "seconds (median)", "peak RSS MB"]
        if a.baseline:
            head += ["full DP s", "speed-up"]
        print(f"### {size}-vertex set: {solved}/{len(files)} solved within {a.limit:.0f} s")
        if times:
            print(f"median {statistics.median(times):.3f} s, slowest {max(times):.3f} s, repeat={a.repeat}\n")
        table(rows, head)


def cmd_grid(a: argparse.Namespace) -> None:
    rows = []
    for w in a.widths:
        for seed in range(a.seeds):
            r = measure("grid", f"{w}:{seed}", "exact", a.repeat, a.limit, None)
            if r is None:
                rows.append([f"{w}x{w}", str(seed), "", "", "", f"> {a.limit:.0f} s", ""])
                continue
            cells = [f"{w}x{w}", str(seed), str(r["vertices"]), f"{r['value']:.3f}", str(r["expanded"])]
            rows.append([*cells, f"{r['seconds']:.3f}", f"{r['rss_mb']:.0f}"])
    print("### Buildings: a grid of corridors in 5x4 rooms, 20 doors (switches), corner to corner\n")
    table(rows, ["grid", "seed", "V", "A_opt", "expanded", "seconds (median)", "peak RSS MB"])


def cmd_delaunay(a: argparse.Namespace) -> None:
    rows = []
    best: dict[int, int] = {}
    for seed in range(a.seeds):
        for k in a.switches:
            r = measure("delaunay", f"{k}:{seed}", "exact", 1, a.limit, None)
            if r is None:
                rows.append([str(seed), str(k), "", "", f"> {a.limit:.0f} s", ""])
                break
            best[seed] = k
            rows.append([str(seed), str(k), f"{r['value']:.3f}", str(r["expanded"]), f"{r['seconds']:.3f}"])
            rows[-1].append(f"{r['rss_mb']:.0f}")
    print(f"### Delaunay, 200 vertices, farthest pair; k random edges are switches; limit {a.limit:.0f} s\n")
    table(rows, ["seed", "switches", "A_opt", "expanded", "seconds", "peak RSS MB"])
    print(
        "largest number of switches solved per seed: " + ", ".join(f"seed {s}: {k}" for s, k in best.items())
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--planner", default="exact", help=argparse.SUPPRESS)
    ap.add_argument("--budget", type=int, default=None, help=argparse.SUPPRESS)
    sub = ap.add_subparsers(dest="cmd")
    c = sub.add_parser("ctp")
    c.add_argument("--sets", nargs="+", type=int, default=[10, 11])
    c.add_argument("--repeat", type=int, default=3)
    c.add_argument("--limit", type=float, default=60.0)
    c.add_argument("--baseline", action="store_true", help="also run the full DP (slow) for the ratio")
    c.set_defaults(func=cmd_ctp)
    g = sub.add_parser("grid")
    g.add_argument("--widths", nargs="+", type=int, default=[100])
    g.add_argument("--seeds", type=int, default=5)
    g.add_argument("--repeat", type=int, default=3)
    g.add_argument("--limit", type=float, default=60.0)
    g.set_defaults(func=cmd_grid)
    d = sub.add_parser("delaunay")
    d.add_argument("--switches", nargs="+", type=int, default=[10, 20, 30, 40, 50, 60, 80, 100, 147])
    d.add_argument("--seeds", type=int, default=3)
    d.add_argument("--limit", type=float, default=10.0)
    d.set_defaults(func=cmd_delaunay)
    a = ap.parse_args()
    if a.one:
        one(a)
    elif a.cmd:
        a.func(a)
    else:
        ap.print_help()


if __name__ == "__main__":
    main()
