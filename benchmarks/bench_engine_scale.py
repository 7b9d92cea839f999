"""The engine's time per event against the fleet's size (issue 15); prints markdown tables.

In memory (no zenoh, no recording): ``M`` copies of the bundled office map are loaded, each
with a fleet status that has a lifetime (so every map has an expiry pending), and ``A`` agents
get a task (agent ``i`` on map ``i mod M``, its plan from the plan cache).  Then one probe agent
sends events, and the engine time of each kind is measured (median over ``--events`` events):

- ``re-ask``: a next-action where the probe stands, no observations (answered from its plan);
- ``report``: a switch report naming a switch the map does not have (a typed notice);
- ``assign+cancel``: the probe takes a new task and cancels it (two events: the slot is
  taken and freed, ``release``).

Each fleet is measured in a fresh process (a process that once held 1,000 maps stays slower
for every later fleet, whatever its size: not the engine's cost per event).  Each table shows
the median and its ratio to the smallest fleet in the same run.  A switch
report that *changes* the knowledge costs, on top, a check of every active agent on that map
(and a replan of those whose plan it invalidates): that is work per affected agent, not per
fleet, and is not measured here.

    python benchmarks/bench_engine_scale.py            # maps 1..10,000, agents 1..100,000
    python benchmarks/bench_engine_scale.py --quick    # maps 1..1,000, agents 1..10,000
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    Action,
    AssignTask,
    CancelTask,
    Event,
    Inbound,
    MapLoaded,
    NextAction,
    Output,
    PlanFinished,
    SendReply,
    StartPlan,
    SwitchReport,
    TaskAssigned,
)
from planner_svc.model import load_map

OFFICE = Path(__file__).resolve().parents[1] / "planner_svc" / "examples" / "office.json"
KINDS = ("re-ask", "report", "assign+cancel")
LIFETIME = 10**15  # ns: the fleet statuses expire long after the benchmark


class Fleet:
    def __init__(self, maps: int, agents: int) -> None:
        self.engine = Engine(EngineConfig(max_agents=agents + 10, max_status_agents=1000))
        self.t = 0
        self.rid = 0
        spec = load_map(OFFICE).spec
        self.maps = [f"m{i:05d}" for i in range(maps)]
        for m in self.maps:
            self.apply(MapLoaded(self.now(), m, spec))
            self.inbound("scout", SwitchReport("yard-gate", True, at="yard", map=m, ttl_ns=LIFETIME))
        for i in range(agents):
            a = self.inbound(f"a{i:06d}", AssignTask(self.maps[i % maps], "lobby", "lab"), rid=True)
            assert isinstance(a, TaskAssigned), a
        a = self.inbound("probe", AssignTask(self.maps[0], "lobby", "lab"), rid=True)
        assert isinstance(a, TaskAssigned), a

    def now(self) -> int:
        self.t += 1_000
        return self.t

    def apply(self, ev: Event) -> list[Output]:
        outs = self.engine.apply(ev)
        for o in outs:  # (plans run in place: the first of each map's task, then the cache)
            if isinstance(o, StartPlan):
                outs.extend(self.engine.apply(PlanFinished(self.now(), o.job)))
        return outs

    def inbound(self, agent: str, req: object, rid: bool = False) -> object:
        self.rid += 1
        outs = self.apply(Inbound(self.now(), agent, req, self.rid if rid else None))  # type: ignore[arg-type]
        for o in outs:
            if isinstance(o, SendReply) and o.rid == self.rid:
                return o.answer
        return None

    def timed(self, make: Callable[[], list[Event]]) -> float:
        events = make()
        t = time.perf_counter()
        for ev in events:
            self.engine.apply(ev)
        return time.perf_counter() - t


def measure(maps: int, agents: int, n: int) -> dict[str, float]:
    f = Fleet(maps, agents)
    e = f.engine
    probe_map = f.maps[0]

    def reask() -> list[Event]:
        f.rid += 1
        return [Inbound(f.now(), "probe", NextAction("lobby"), f.rid)]

    def report() -> list[Event]:
        return [Inbound(f.now(), "probe", SwitchReport("no-such-switch", True, map=probe_map))]

    def assign_cancel() -> list[Event]:
        f.rid += 2
        return [
            Inbound(f.now(), "probe2", AssignTask(probe_map, "lobby", "lab"), f.rid - 1),
            Inbound(f.now(), "probe2", CancelTask(release=True), f.rid),
        ]

    first = e.apply(reask()[0])
    assert any(isinstance(o, SendReply) and isinstance(o.answer, Action) for o in first), first
    times: dict[str, list[float]] = {k: [] for k in KINDS}
    gc.collect()  # (the previous fleet's garbage is not this one's cost)
    for _ in range(n):
        times["re-ask"].append(f.timed(reask))
        times["report"].append(f.timed(report))
        times["assign+cancel"].append(f.timed(assign_cancel))
    assert len(e.tasks) == agents + 1 and e.state_of("probe2") is None
    return {k: statistics.median(v) for k, v in times.items()}


def table(title: str, axis: str, rows: list[tuple[int, dict[str, float]]]) -> None:
    print(f"\n{title}\n")
    print(f"| {axis} | " + " | ".join(f"{k} (median) | ratio" for k in KINDS) + " |")
    print("|---:|" + "---:|---:|" * len(KINDS))
    base = rows[0][1]
    for x, med in rows:
        cells = " | ".join(f"{med[k] * 1e6:.1f} us | {med[k] / base[k]:.2f}x" for k in KINDS)
        print(f"| {x:,} | {cells} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--events", type=int, default=2000, help="events of each kind per fleet (default 2000)")
    ap.add_argument("--quick", action="store_true", help="smaller fleets (maps to 1,000, agents to 10,000)")
    ap.add_argument("--one", nargs=2, type=int, metavar=("MAPS", "AGENTS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:  # (one fleet, in this process: what the parent runs in a child)
        print(json.dumps(measure(args.one[0], args.one[1], args.events)))
        return 0

    def child(maps: int, agents: int) -> dict[str, float]:
        cmd = [sys.executable, __file__, "--events", str(args.events), "--one", str(maps), str(agents)]
        done = subprocess.run(cmd, check=True, capture_output=True, text=True)
        result: dict[str, float] = json.loads(done.stdout)
        return result

    map_counts = [1, 10, 100, 1_000] + ([] if args.quick else [10_000])
    agent_counts = [1, 10, 100, 1_000, 10_000] + ([] if args.quick else [100_000])
    py = sys.version.split()[0]
    print(f"planner-svc engine time per event against fleet size (Python {py}, in process)")
    rows = [(m, child(m, 100)) for m in map_counts]
    table("By maps loaded (100 agents, one status with a lifetime per map)", "maps", rows)
    rows = [(a, child(1, a)) for a in agent_counts]
    table("By agents with a task (one map)", "agents", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
