"""Exact planner benchmark: prints markdown tables (the README quotes them).

Every measurement runs in a fresh subprocess, so peak resident memory is per instance, and
is repeated ``--repeat`` times (median reported).  Wall-clock limits are applied here, by the
benchmark, never inside the planner (whose budget is counted in expansions).

    python benchmarks/bench_exact.py ctp --sets 10 11          # the issue's targets
    python benchmarks/bench_exact.py ctp --sets 12 13 14 15 --repeat 1 --limit 60
    python benchmarks/bench_exact.py ctp --sets 11 --base /tmp/base   # beside another checkout
    python benchmarks/bench_exact.py ctp --sets 8 --baseline    # side by side with the full DP
    python benchmarks/bench_exact.py grid                       # 10,000-vertex buildings, 20 doors
    python benchmarks/bench_exact.py delaunay                   # 200 vertices, growing #switches
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CTP = ROOT.parent / "shared" / "benchmarks" / "ctp"  # (--ctp: elsewhere, e.g. a worktree's)


def one(args: argparse.Namespace) -> None:
    """Child process: load, plan, print one JSON line."""
    import resource

    sys.path.insert(0, str(args.root or ROOT))
    import planner_svc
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
    c0 = time.process_time()
    out = planner.plan(Task(g, start, goal), budget=args.budget)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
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
                "cpu_seconds": cpu,
                "rss_mb": rss / 1024,
                "rss_base_mb": rss0 / 1024,
                "code": str(Path(planner_svc.__file__).resolve().parents[1]),
            }
        )
    )


MEM_GB = [4.0]  # address-space cap of every measured child process (--mem-gb)
CPU_LIMIT = [0.0]  # with --cpu: the limit is on the plan's CPU seconds, not the wall clock
COMPILE_CPU = [300]  # CPU seconds a child may spend before the plan (compiling the kernels)


def _cap_memory() -> None:  # pragma: no cover - runs in the child before exec
    import resource

    cap = int(MEM_GB[0] * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    if CPU_LIMIT[0] > 0:
        cpu = int(CPU_LIMIT[0]) + COMPILE_CPU[0]
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu))


def run(
    kind: str, arg: str, planner: str, limit: float, budget: int | None, root: str | None = None
) -> dict[str, Any] | None:
    """One child run; None if it took longer than ``limit`` or failed (its ``why``: see
    :data:`LAST_FAILURE`, e.g. the memory cap)."""
    cmd = [sys.executable, __file__, "--one", kind, arg, "--planner", planner]
    if budget is not None:
        cmd += ["--budget", str(budget)]
    if root is not None:
        cmd += ["--root", root]
    cpu = CPU_LIMIT[0] > 0
    unit = "CPU s" if cpu else "s"
    wall = 20 * limit + 2 * COMPILE_CPU[0] if cpu else limit + 15
    try:
        res = subprocess.run(
            cmd, capture_output=True, text=True, timeout=wall, check=False, preexec_fn=_cap_memory
        )
    except subprocess.TimeoutExpired:
        LAST_FAILURE[0] = f"> {limit:.0f} {unit}" if not cpu else f"> {wall:.0f} s wall"
        return None
    if res.returncode != 0:
        if res.returncode in (-signal.SIGXCPU, -signal.SIGKILL) and cpu:
            LAST_FAILURE[0] = f"> {limit:.0f} {unit}"
            return None
        memory = "MemoryError" in res.stderr or "std::bad_alloc" in res.stderr or res.returncode < 0
        LAST_FAILURE[0] = f"> {MEM_GB[0]:g} GB" if memory else f"failed (exit {res.returncode})"
        return None
    r: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    if r["cpu_seconds" if cpu else "seconds"] > limit:
        LAST_FAILURE[0] = f"> {limit:.0f} {unit}"
        return None
    if root is not None and Path(r["code"]) != Path(root).resolve():
        raise SystemExit(f"the child imported planner_svc from {r['code']}, not {root}")
    return r


LAST_FAILURE = [""]


def measure(
    kind: str,
    arg: str,
    planner: str,
    repeat: int,
    limit: float,
    budget: int | None,
    root: str | None = None,
) -> dict[str, Any] | None:
    runs = []
    for _ in range(repeat):
        r = run(kind, arg, planner, limit, budget, root)
        if r is None:
            return None
        runs.append(r)
    out = dict(runs[0])
    out["seconds"] = statistics.median(r["seconds"] for r in runs)
    out["cpu_seconds"] = statistics.median(r["cpu_seconds"] for r in runs)
    out["rss_mb"] = max(r["rss_mb"] for r in runs)
    return out


def table(rows: list[list[str]], head: list[str]) -> None:
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    print()


def cmd_ctp(a: argparse.Namespace) -> None:
    if a.base:
        cmd_ctp_base(a)
        return
    cpu = CPU_LIMIT[0] > 0  # --cpu: the limit and the summary on the plan's CPU seconds
    for size in a.sets:
        rows = []
        times = []
        solved = 0
        files = sorted(Path(a.ctp).glob(f"test0?_{size}.graph"))
        if a.instances:
            files = [f for f in files if f.stem in a.instances]
        for f in files:
            r = measure("ctp", str(f), "exact", a.repeat, a.limit, None)
            if r is None:
                rows.append([f.name, "", "", LAST_FAILURE[0], "", "", "", *([""] if cpu else [])])
                print("  " + " | ".join(rows[-1]), file=sys.stderr, flush=True)
                continue
            solved += 1
            times.append(r["cpu_seconds" if cpu else "seconds"])
            row = [f.name, str(r["vertices"]), str(r["switches"]), f"{r['value']:.4f}", str(r["expanded"])]
            row += [f"{r['seconds']:.3f}", *([f"{r['cpu_seconds']:.2f}"] if cpu else [])]
            row += [f"{r['rss_mb']:.0f}"]
            if a.baseline:
                b = measure("ctp", str(f), "dp", 1, a.limit * 50, None)
                if b is not None:
                    row += [f"{b['seconds']:.2f}", f"{b['seconds'] / r['seconds']:.0f}x"]
                    assert abs(b["value"] - r["value"]) <= 1e-9 * max(1.0, abs(r["value"])), (f, b, r)
            rows.append(row)
            print("  " + " | ".join(row), file=sys.stderr, flush=True)
        head = ["instance", "V", "switches", "A_opt", "expanded", "seconds (median)"]
        head += [*(["CPU s (median)"] if cpu else []), "peak RSS MB"]
        if a.baseline:
            head += ["full DP s", "speed-up"]
        unit = "CPU s" if cpu else "s"
        print(f"### {size}-vertex set: {solved}/{len(files)} solved within {a.limit:.0f} {unit}")
        if times:
            med = statistics.median(times)
            print(f"median {med:.3f} {unit}, slowest {max(times):.3f}, repeat={a.repeat}\n")
        table(rows, head)


def cmd_ctp_base(a: argparse.Namespace) -> None:
    """Each instance planned by the ``--base`` checkout and by this one, alternately, in one run:
    expansions, CPU seconds of the plan (median of ``--repeat``; CPU, not wall clock, because
    the machine is shared) and peak RSS side by side.  The values must agree to 1e-12 relative
    (the same optimum; another search order may round the sums of the expectations otherwise
    in the last bits: column ``same bits``); a larger difference stops the benchmark."""
    for size in a.sets:
        files = sorted(Path(a.ctp).glob(f"test0?_{size}.graph"))
        if a.instances:
            files = [f for f in files if f.stem in a.instances]
        rows = []
        times: dict[str, list[float]] = {"base": [], "new": []}
        rss: dict[str, list[float]] = {"base": [], "new": []}
        for f in files:
            b = measure("ctp", str(f), "exact", a.repeat, a.base_limit or a.limit, None, a.base)
            why_b = LAST_FAILURE[0]
            r = measure("ctp", str(f), "exact", a.repeat, a.limit, None, str(ROOT))
            why_r = LAST_FAILURE[0]
            if b and r and abs(b["value"] - r["value"]) > 1e-12 * max(1.0, b["value"]):
                raise SystemExit(f"{f.name}: values differ: base {b['value']!r}, new {r['value']!r}")
            for name, x in (("base", b), ("new", r)):
                if x is not None:
                    times[name].append(x["cpu_seconds"])
                    rss[name].append(x["rss_mb"])
            v = next((x for x in (r, b) if x is not None), None)
            row = [f.name, "" if v is None else str(v["switches"]), "" if v is None else f"{v['value']:.4f}"]
            row += [str(b["expanded"]) if b else "", str(r["expanded"]) if r else ""]
            row += [f"{b['cpu_seconds']:.2f}" if b else why_b, f"{r['cpu_seconds']:.2f}" if r else why_r]
            fast = b and r and r["cpu_seconds"] > 0  # (a 5-vertex plan can take 0.00 CPU s)
            row += [f"{b['cpu_seconds'] / r['cpu_seconds']:.1f}x" if fast else ""]
            row += [f"{b['rss_mb']:.0f}" if b else "", f"{r['rss_mb']:.0f}" if r else ""]
            row += [("yes" if b["value"] == r["value"] else "no") if b and r else ""]
            rows.append(row)
            if b and r and b["value"] != r["value"]:  # the two values in full (what "no" means)
                row[-1] += f" ({b['value']!r} / {r['value']!r})"
            print("  " + " | ".join(row), file=sys.stderr, flush=True)
        print(f"### {size}-vertex set, base {a.base} against this checkout, repeat={a.repeat}\n")
        for name in ("base", "new"):
            t, m = times[name], rss[name]
            lim = (a.base_limit or a.limit) if name == "base" else a.limit
            if t:
                print(f"{name}: {len(t)}/{len(files)} solved within {lim:.0f} s;", end=" ")
                print(f"median {statistics.median(t):.2f} CPU s, slowest {max(t):.2f},", end=" ")
                print(f"peak RSS {max(m):.0f} MB\n")
        head = ["instance", "switches", "A_opt", "expanded base", "expanded new", "CPU s base", "CPU s new"]
        table(rows, [*head, "speed-up", "RSS MB base", "RSS MB new", "same bits"])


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
    ap.add_argument("--root", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--mem-gb", type=float, default=4.0, help="address-space cap per child (GB)")
    sub = ap.add_subparsers(dest="cmd")
    c = sub.add_parser("ctp")
    c.add_argument("--sets", nargs="+", type=int, default=[10, 11])
    c.add_argument("--repeat", type=int, default=3)
    c.add_argument("--limit", type=float, default=60.0)
    c.add_argument("--baseline", action="store_true", help="also run the full DP (slow) for the ratio")
    c.add_argument("--base", default=None, help="a checkout of another version, run side by side")
    c.add_argument("--base-limit", type=float, default=None, help="the base's time limit (default --limit)")
    c.add_argument("--cpu", action="store_true", help="limits on CPU seconds (a shared machine)")
    c.add_argument(
        "--compile-cpu", type=float, default=300.0, help="with --cpu: CPU s allowed before the plan"
    )
    c.add_argument("--instances", nargs="+", default=None, help="only these (e.g. test07_11)")
    c.add_argument("--ctp", default=str(CTP), help="the directory of the public instances")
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
    MEM_GB[0] = a.mem_gb
    if getattr(a, "cpu", False):
        COMPILE_CPU[0] = int(a.compile_cpu)  # (kernels already compiled in the cache: a few s)
        CPU_LIMIT[0] = max(a.limit, a.base_limit or 0.0)
    if a.one:
        one(a)
    elif a.cmd:
        a.func(a)
    else:
        ap.print_help()


if __name__ == "__main__":
    main()
