"""Field trials with one liar (issue 16, item 4): the honest fleet's cost stays within a stated
bound of the honest-only cost under the default policy ``witness``; under ``first`` the liar's
first reports make the service refuse the honest agents' own observations.

The liar reports every switch of the map with the opposite of its true status before anyone
moves, and again before every turn (``benchmarks/bench_liar.py``, which prints the full table).
Agents look before each hop (``look_ahead``): told to cross a door the liar called open, they
find it shut and ask again where they stand.  In memory, deterministic for each seed.
"""

from __future__ import annotations

import pytest

from planner_svc.errors import KnowledgeConflict
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import World
from planner_svc.messages import SwitchReport
from planner_svc.model import load_map
from planner_svc.trial.fleetsim import AgentRun, MemoryPort, Task3, draw, simulate
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")
SEEDS = range(12)
BOUND_TOTAL = 1.10  # the fleet's total cost over the seeds, with the liar / without
BOUND_WORLD = 1.5  # any one world's
INF = float("inf")


def _lie(port: MemoryPort, world: World) -> None:
    for s in world.graph.switches:
        port.driver.publish("liar", SwitchReport(s.id, not bool(world.on >> s.index & 1), map="trial"))


def _fleet(world: World, tasks: list[Task3], policy: str, liar: bool) -> list[AgentRun]:
    port = MemoryPort({"trial": world.graph.spec}, EngineConfig(conflict_policy=policy))
    if liar:
        _lie(port, world)
    hook = (lambda turn: _lie(port, world)) if liar else None
    runs = simulate(port, "trial", world, tasks, on_turn=hook, look_ahead=True, max_turns=5_000)
    if liar:
        assert port.driver.engine.knowledge_snapshot("trial").distrusted in ((), ("liar",))
    return runs


def test_one_liar_costs_the_honest_fleet_at_most_the_stated_bound() -> None:
    honest_total = liar_total = 0.0
    for seed in SEEDS:
        world, tasks = draw(OFFICE, seed, 4)
        honest = _fleet(world, tasks, "witness", liar=False)
        lied = _fleet(world, tasks, "witness", liar=True)
        for r in lied:  # nobody refused, nobody stuck, and every reachable goal reached
            assert r.outcome == ("arrived" if world.distance(r.start, r.goal) < INF else "unreachable"), (
                seed,
                r,
            )
        h, li = sum(r.cost for r in honest), sum(r.cost for r in lied)
        assert li <= BOUND_WORLD * h, (seed, h, li)
        honest_total += h
        liar_total += li
    assert liar_total <= BOUND_TOTAL * honest_total, (honest_total, liar_total)
    assert liar_total > honest_total  # the liar does cost something: the trial measures it


def test_under_first_the_liar_gets_the_honest_agents_refused() -> None:
    world, tasks = draw(OFFICE, 0, 4)
    with pytest.raises(KnowledgeConflict):
        _fleet(world, tasks, "first", liar=True)
