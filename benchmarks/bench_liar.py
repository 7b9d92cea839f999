"""What one lying agent costs an honest fleet, per conflict policy: seeded field trials in memory.

For each bundled map and seed ``0 .. worlds-1``: draw the hidden world and ``agents`` tasks
(:func:`planner_svc.trial.fleetsim.draw`) and run the honest fleet with shared knowledge
(:func:`planner_svc.trial.fleetsim.simulate` on a :class:`~planner_svc.trial.fleetsim.MemoryPort`)
three ways: with nobody lying; with a liar who, before anyone moves, reports every switch of
the map with the opposite of its true status (remote reports, ``liar=once``); and with a liar
who repeats every lie before every turn of the fleet (``liar=every-turn``).  The same world, the
same tasks, the same engine configuration apart from the policy.  Agents look before every hop
(``simulate(look_ahead=True)``): one told to cross a door the liar called open finds it shut,
stops and asks again where it stands, with what it sees.

Columns: the fleet's total realised cost (sum over worlds) honest, with the liar, and their
ratio; ``worst`` is the largest per-world ratio; ``failed`` counts honest tasks that did not
arrive although the goal is reachable in the world (a liar can make a reachable goal look
unreachable), and ``refused`` the worlds in which the service refused an honest agent's own
observation (``knowledge_conflict``: policy ``first``), which stops that run, and ``stuck`` the
worlds in which the fleet had not finished after 5000 turns (a liar and a policy that let it
flip a door back after every honest observation); totals count only the worlds that finished.
``solo`` is the total without sharing (the fleet that ignores everyone, liars included), over
the same worlds.

    nice -n 10 .venv/bin/python benchmarks/bench_liar.py [--worlds 30] [--agents 4]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner_svc.errors import KnowledgeConflict  # noqa: E402
from planner_svc.fleet.jobs import EngineConfig  # noqa: E402
from planner_svc.fleet.sim import SimError, World  # noqa: E402
from planner_svc.messages import SwitchReport  # noqa: E402
from planner_svc.model import load_map  # noqa: E402
from planner_svc.trial.fleetsim import AgentRun, MemoryPort, Task3, draw, simulate  # noqa: E402

INF = float("inf")


def lie(port: MemoryPort, world: World) -> None:
    g = world.graph
    for s in g.switches:
        port.driver.publish("liar", SwitchReport(s.id, not bool(world.on >> s.index & 1), map="trial"))


MAX_TURNS = 5_000


def fleet(
    world: World, tasks: list[Task3], policy: str, liar: str | None, share: bool = True
) -> list[AgentRun] | str:
    """The honest agents' runs, or why there are none: ``refused`` (the service refused an
    agent's own observation) or ``stuck`` (not finished within :data:`MAX_TURNS` turns)."""
    port = MemoryPort({"trial": world.graph.spec}, EngineConfig(conflict_policy=policy))
    if liar is not None:
        lie(port, world)
    hook = (lambda turn: lie(port, world)) if liar == "every-turn" else None
    try:
        return simulate(
            port, "trial", world, tasks, share=share, on_turn=hook, look_ahead=True, max_turns=MAX_TURNS
        )
    except KnowledgeConflict:
        return "refused"
    except SimError:
        return "stuck"


def rows(names: list[str], agents: int, worlds: int) -> list[str]:
    out = []
    for name in names:
        g = load_map(ROOT / "planner_svc" / "examples" / f"{name}.json")
        for policy in ("witness", "first", "latest"):
            for liar in ("once", "every-turn"):
                honest_total = liar_total = solo_total = 0.0
                worst, failed, refused, stuck = 1.0, 0, 0, 0
                for seed in range(worlds):
                    world, tasks = draw(g, seed, agents)
                    honest = fleet(world, tasks, policy, None)
                    solo = fleet(world, tasks, policy, None, share=False)
                    assert not isinstance(honest, str) and not isinstance(solo, str), (honest, solo)
                    lied = fleet(world, tasks, policy, liar)
                    if isinstance(lied, str):
                        refused += lied == "refused"
                        stuck += lied == "stuck"
                        continue
                    h, li = sum(r.cost for r in honest), sum(r.cost for r in lied)
                    honest_total += h
                    liar_total += li
                    solo_total += sum(r.cost for r in solo)
                    worst = max(worst, li / h if h else (1.0 if li == 0 else INF))
                    failed += sum(
                        r.outcome != "arrived" and world.distance(r.start, r.goal) < INF for r in lied
                    )
                ratio = liar_total / honest_total if honest_total else float("nan")
                out.append(
                    f"| {name} | {policy} | {liar} | {honest_total:.0f} | {liar_total:.0f} | {ratio:.3f}"
                    f" | {worst:.3f} | {failed} | {refused} | {stuck} | {solo_total:.0f} |"
                )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", default="office", help="comma-separated bundled maps (default office)")
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--agents", type=int, default=4)
    args = ap.parse_args()
    print(f"{args.worlds} worlds x {args.agents} honest agents + 1 liar; totals over the worlds")
    print("| map | policy | liar | honest | with liar | ratio | worst | failed | refused | stuck | solo |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for line in rows(args.maps.split(","), args.agents, args.worlds):
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
