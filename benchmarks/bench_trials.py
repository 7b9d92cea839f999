"""What sharing discoveries saves a fleet: seeded field trials, with and without sharing.

For each bundled map and each seed ``0 .. worlds-1``: draw a hidden world from the priors and
``agents`` tasks (:func:`planner_svc.trial.fleetsim.draw`), run the fleet once with shared
knowledge and once with each agent on its own, in the same world, and compare the fleet's
total realised cost.  The saving of a world is ``total without - total with``; the table
gives its mean, its standard error (paired, over worlds), and how often sharing was worse,
equal and better (never hidden).  ``hindsight`` is the mean fleet cost with every switch known.

1. **In memory** (the engine driven directly, :class:`~planner_svc.trial.fleetsim.MemoryPort`):
   the 50-world statistics.
2. **Over zenoh** (a router, the service, agents as zenoh clients, :func:`run_trial`) on the
   first ``zenoh_worlds`` seeds, optionally with two replicas and the leader killed mid-run:
   the fleet totals must equal the in-memory ones ("matches").

Runtime is bounded by the sizes (defaults: about 10 s in memory, a few seconds per zenoh
trial on a 2-core machine).  Run with ``nice``::

    nice -n 10 .venv/bin/python benchmarks/bench_trials.py
    nice -n 10 .venv/bin/python benchmarks/bench_trials.py --zenoh-worlds 3 --replicas 2 --kill-leader-at 20
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner_svc.model import load_map  # noqa: E402
from planner_svc.trial.fleetsim import draw, memory_trial  # noqa: E402
from planner_svc.trial.harness import TrialOptions, run_trial  # noqa: E402
from planner_svc.trial.report import hindsight  # noqa: E402


def memory_rows(names: list[str], agents: int, worlds: int, policy: str) -> list[str]:
    from planner_svc.fleet.jobs import EngineConfig

    rows = []
    for name in names:
        g = load_map(ROOT / "planner_svc" / "examples" / f"{name}.json")
        t0 = time.perf_counter()
        shared, solo, saving, hind = [], [], [], []
        for seed in range(worlds):
            w, tasks = draw(g, seed, agents)
            a, b, _ = memory_trial(g.spec, w, tasks, EngineConfig(conflict_policy=policy))
            sa, sb = sum(r.cost for r in a), sum(r.cost for r in b)
            shared.append(sa)
            solo.append(sb)
            saving.append(sb - sa)
            hind.append(hindsight(w, a)[0])
        dt = time.perf_counter() - t0
        se = statistics.stdev(saving) / math.sqrt(len(saving)) if len(saving) > 1 else 0.0
        worse = sum(s < -1e-9 for s in saving)
        equal = sum(abs(s) <= 1e-9 for s in saving)
        better = len(saving) - worse - equal
        m_solo = statistics.mean(solo)
        rows.append(
            f"| {name} | {worlds} | {agents} | {statistics.mean(shared):.2f} | {m_solo:.2f} |"
            f" {statistics.mean(saving):.2f} | {se:.2f} | {100 * statistics.mean(saving) / m_solo:.1f}% |"
            f" {worse} / {equal} / {better} | {min(saving):.0f} .. {max(saving):.0f} |"
            f" {statistics.mean(hind):.2f} | {dt:.1f} |"
        )
    return rows


def zenoh_rows(
    names: list[str], agents: int, worlds: int, replicas: int, kill: int | None, processes: bool
) -> list[str]:
    rows = []
    for name in names:
        g = load_map(ROOT / "planner_svc" / "examples" / f"{name}.json")
        secs, matches, failovers = [], 0, 0
        shared, solo = [], []
        for seed in range(worlds):
            opts = TrialOptions(
                agents=agents, seed=seed, replicas=replicas, processes=processes, kill_leader_at=kill
            )
            t0 = time.perf_counter()
            rep = run_trial(g, name, opts, plot=False)
            secs.append(time.perf_counter() - t0)
            w, tasks = draw(g, seed, agents)
            a, b, _ = memory_trial(g.spec, w, tasks)
            ref = (sum(r.cost for r in a), sum(r.cost for r in b))
            matches += (rep.shared.total, rep.solo.total) == ref
            failovers += rep.failovers
            shared.append(rep.shared.total)
            solo.append(rep.solo.total)
        setup = f"{replicas} replica{'s' if replicas > 1 else ''}" + (
            f", leader killed at turn {kill}" + (" (SIGKILL)" if processes else "")
            if kill is not None
            else ""
        )
        rows.append(
            f"| {name} | {worlds} | {agents} | {setup} | {statistics.mean(shared):.2f} |"
            f" {statistics.mean(solo):.2f} | {matches}/{worlds} | {failovers} |"
            f" {statistics.median(secs):.2f} |"
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", nargs="+", default=["office", "figure2"])
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--worlds", type=int, default=50)
    ap.add_argument("--policy", default="first")
    ap.add_argument("--zenoh-worlds", type=int, default=3, help="seeds also run over zenoh (0: none)")
    ap.add_argument("--replicas", type=int, default=1)
    ap.add_argument("--kill-leader-at", type=int, default=None, metavar="TURN")
    ap.add_argument("--processes", action="store_true", help="replicas in their own processes")
    args = ap.parse_args(argv)
    print(f"## Sharing discoveries: {args.agents} agents, {args.worlds} seeded worlds per map (in memory)\n")
    print(
        "| map | worlds | agents | mean fleet cost, sharing | mean, no sharing | mean saving | SE |"
        " saving % | sharing worse / equal / better | saving range | hindsight | seconds |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in memory_rows(args.maps, args.agents, args.worlds, args.policy):
        print(row, flush=True)
    if args.zenoh_worlds > 0:
        print(f"\n## The same trials over zenoh (seeds 0..{args.zenoh_worlds - 1})\n")
        print(
            "| map | worlds | agents | service | mean, sharing | mean, no sharing | matches memory |"
            " failovers | median s per trial |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for row in zenoh_rows(
            args.maps, args.agents, args.zenoh_worlds, args.replicas, args.kill_leader_at, args.processes
        ):
            print(row, flush=True)
    print(
        "\ncosts: realised in the hidden world, summed over the fleet; saving = no sharing - sharing"
        " (paired per world); SE = standard error of the mean saving"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
