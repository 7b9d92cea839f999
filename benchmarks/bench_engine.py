"""The fleet engine's own time per next-action, in process; prints a markdown table.

One agent walks the bundled office map in a hidden world, again and again (each walk a new
task, its plan from the plan cache): the engine time of each event kind, median over the walks
of each repetition, then the median of the repetitions.  No zenoh, no recording: this is the
part of a next-action answer that ``planner_svc/fleet/engine.py`` costs (inside the running
service it is about twice this, with cold caches between requests; ``bench_service.py``).

    python benchmarks/bench_engine.py
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from pathlib import Path

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.sim import sample_world
from planner_svc.messages import Action, AssignTask, Inbound, NextAction, SendReply
from planner_svc.model import load_map

OFFICE = Path(__file__).resolve().parents[1] / "planner_svc" / "examples" / "office.json"
KINDS = {
    "assign": "assign (plan from the cache)",
    "point": "next-action at a decision point (with observations)",
    "arrived": "next-action at the goal (arrived)",
    "reask": "next-action again where the agent stands (no observations)",
}


def run(walks: int, repeats: int) -> dict[str, float]:
    g = load_map(OFFICE)
    d = SyncDriver()
    d.load("office", g.spec)
    world = sample_world(g, random.Random(11))
    d.request("bench", AssignTask("office", "lobby", "lab"))  # the plan, once
    rid = 1000
    per: dict[str, list[float]] = {k: [] for k in KINDS}
    for _ in range(repeats):
        times: dict[str, list[float]] = {k: [] for k in KINDS}
        for _ in range(walks):
            rid += 1
            ev = Inbound(d.now(), "bench", AssignTask("office", "lobby", "lab"), rid)
            t = time.perf_counter()
            d.apply(ev)
            times["assign"].append(time.perf_counter() - t)
            at = "lobby"
            while True:
                rid += 1
                ev = Inbound(d.now(), "bench", NextAction(at, tuple(world.observe(at))), rid)
                t = time.perf_counter()
                outs = d.apply(ev)
                dt = time.perf_counter() - t
                (a,) = [o.answer for o in outs if isinstance(o, SendReply)]
                assert isinstance(a, Action), a
                times["point" if a.kind == "move" else "arrived"].append(dt)
                if a.kind != "move":
                    break
                at = a.path[-1]
            rid += 1
            ev = Inbound(d.now(), "bench", NextAction(at), rid)
            t = time.perf_counter()
            d.apply(ev)
            times["reask"].append(time.perf_counter() - t)
            d.events.clear()  # (the driver's log: not the engine's cost)
            d.outputs.clear()
        for k, v in times.items():
            per[k].append(statistics.median(v))
    return {k: statistics.median(v) for k, v in per.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--walks", type=int, default=3000, help="walks per repetition (default 3000)")
    ap.add_argument("--repeats", type=int, default=7, help="repetitions (default 7)")
    args = ap.parse_args(argv)
    med = run(args.walks, args.repeats)
    print(f"planner-svc engine benchmark (Python {sys.version.split()[0]}, in process)\n")
    print("| event | engine time (median) |")
    print("|---|---:|")
    for k, label in KINDS.items():
        print(f"| {label} | {med[k] * 1e6:.2f} us |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
