"""The plan cache's byte estimate against the process's resident memory (issue 15).

In memory (no zenoh): ``--plans`` agents each get a task on the bundled 8-vertex CTP instance
``test00_8`` with a distinct seed (so every plan is its own cache entry, planned afresh), then
every task is cancelled.  ``plan_cache_bytes`` is set to ``--bound`` MB.  After each phase the
table shows the plans cached, the engine's estimate of the bytes its plans hold
(``PlanCache.held``, :mod:`planner_svc.fleet.plancache`) and the process's resident set size
(``/proc/self/statm``), and its growth since the first plan (the numba kernels and the first
plan's compilation are in the baseline).  After the cancellations the estimate must be within
the bound; RSS falls back only as far as the allocator returns memory (``malloc_trim``).

    python benchmarks/bench_plan_memory.py --plans 60 --bound 10
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import sys
from pathlib import Path

from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import AssignTask, CancelTask, Inbound, MapLoaded, Output, PlanFinished, StartPlan
from planner_svc.model import load_map

MB = 1e6
EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "planner_svc" / "examples"


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def trim() -> None:
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):  # (not glibc: RSS as it is)
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plans", type=int, default=60, help="distinct plans (default 60)")
    ap.add_argument("--bound", type=float, default=10.0, help="plan_cache_bytes in MB (default 10)")
    args = ap.parse_args(argv)
    g = load_map(EXAMPLES_DIR / "test00_8.graph")
    e = Engine(EngineConfig(plan_cache_bytes=int(args.bound * MB)))
    t = 0

    def apply(ev: object) -> list[Output]:
        nonlocal t
        outs = e.apply(ev)  # type: ignore[arg-type]
        for o in outs:
            if isinstance(o, StartPlan):
                t += 1
                outs.extend(e.apply(PlanFinished(t, o.job)))
        return outs

    def assign(agent: str, seed: int) -> None:
        nonlocal t
        t += 1
        apply(Inbound(t, agent, AssignTask("m", g.vertex_ids[0], g.vertex_ids[-1], seed=seed), t))

    t += 1
    apply(MapLoaded(t, "m", g.spec))
    assign("warm-up", -1)  # (compiles the kernels)
    t += 1
    apply(Inbound(t, "warm-up", CancelTask(release=True), t))
    trim()
    base = rss()
    rows = []

    def row(phase: str) -> None:
        trim()
        r = rss()
        rows.append((phase, len(e.cache), e.cache.held / MB, r / 2**20, (r - base) / MB))

    row("start (kernels compiled, no plan held)")
    for i in range(args.plans):
        assign(f"a{i}", i)
    row(f"{args.plans} plans, each followed by a task")
    for i in range(args.plans):
        t += 1
        apply(Inbound(t, f"a{i}", CancelTask(), t))
    row("every task cancelled (cache trimmed to the bound)")
    py = sys.version.split()[0]
    print(f"plan memory: estimate vs RSS (Python {py}; test00_8, bound {args.bound:g} MB)\n")
    print("| phase | plans cached | estimate held | RSS | RSS growth |")
    print("|---|---:|---:|---:|---:|")
    for phase, n, held, r, grow in rows:
        print(f"| {phase} | {n} | {held:.1f} MB | {r:.0f} MiB | {grow:+.1f} MB |")
    held_after = rows[-1][2]
    print(f"\nestimate after the cancellations within the bound: {held_after <= args.bound}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
