"""The trial report: per agent and for the fleet, with sharing and without, as JSON and text.

Costs are realised travel costs in the trial's hidden world, summed hop by hop by the
simulation (never taken from the planner); ``announced`` is the plan's expected cost
(objective A) when the task was assigned, with no knowledge; ``hindsight`` is the shortest
distance in the hidden world (what an agent that knew every switch would pay; ``None`` if the
goal is unreachable there).  ``saving`` = total without sharing - total with sharing: positive
when sharing saved travel.
"""

from __future__ import annotations

import math

import msgspec

from planner_svc.fleet.sim import World
from planner_svc.messages import SwitchState
from planner_svc.trial.fleetsim import AgentRun

FORMAT = "planner-svc/trial@1"


class AgentResult(msgspec.Struct, frozen=True, omit_defaults=True):
    """One agent in one run (module doc for the costs)."""

    agent: str
    start: str
    goal: str
    realised: float
    steps: int
    decisions: int
    replans: int
    updates: int
    outcome: str
    route: tuple[str, ...]
    announced: float | None = None
    reason: str | None = None  # unreachable: unreachable_from_start or stranded_by_move


class RunResult(msgspec.Struct, frozen=True, omit_defaults=True):
    """One run of the fleet: ``sharing`` or not, its map id, the fleet's total realised cost,
    the agents, and the switches the fleet knew at the end (as discovered)."""

    sharing: bool
    map: str
    total: float
    agents: tuple[AgentResult, ...]
    knowledge: tuple[SwitchState, ...] = ()
    seconds: float = 0.0


class TrialReport(msgspec.Struct, frozen=True, omit_defaults=True):
    """A field trial: the map, the seed, the hidden world, both runs and the comparison."""

    format: str
    map: str
    map_digest: str
    seed: int
    agents: int
    transport: str
    world_open: tuple[str, ...]
    world_closed: tuple[str, ...]
    shared: RunResult
    solo: RunResult
    saving: float
    announced_total: float
    hindsight_total: float
    unreachable_in_world: int = 0
    policy: str = "first"
    replicas: tuple[str, ...] = ()
    failovers: int = 0
    killed: tuple[str, ...] = ()
    retries: int = 0
    recordings: tuple[str, ...] = ()
    plot: str | None = None


def run_result(
    runs: list[AgentRun], sharing: bool, map_id: str, knowledge: tuple[SwitchState, ...], seconds: float
) -> RunResult:
    agents = tuple(
        AgentResult(
            agent=r.agent,
            start=r.start,
            goal=r.goal,
            realised=r.cost,
            steps=r.steps,
            decisions=r.decisions,
            replans=r.replans,
            updates=r.updates,
            outcome=r.outcome,
            route=tuple(r.visited),
            announced=r.announced,
            reason=r.reason,
        )
        for r in runs
    )
    return RunResult(sharing, map_id, sum(r.cost for r in runs), agents, knowledge, round(seconds, 3))


def world_summary(world: World) -> tuple[tuple[str, ...], tuple[str, ...]]:
    g = world.graph
    opened = tuple(s.id for s in g.switches if world.on >> s.index & 1)
    closed = tuple(s.id for s in g.switches if not world.on >> s.index & 1)
    return opened, closed


def hindsight(world: World, runs: list[AgentRun]) -> tuple[float, int]:
    """Sum of the agents' shortest distances in the world (reachable goals) and how many
    goals are unreachable there."""
    total, bad = 0.0, 0
    for r in runs:
        d = world.distance(r.start, r.goal)
        if math.isinf(d):
            bad += 1
        else:
            total += d
    return total, bad


def render(rep: TrialReport) -> str:
    """The report as a table for people."""
    out = [
        f"field trial: map {rep.map} ({rep.map_digest[:12]}), seed {rep.seed}, {rep.agents} agents,"
        f" {rep.transport}, conflict policy {rep.policy}",
        f"hidden world: open {', '.join(rep.world_open) or '-'}; closed {', '.join(rep.world_closed) or '-'}",
    ]
    if rep.replicas:
        out.append(
            f"replicas: {', '.join(rep.replicas)}; killed {', '.join(rep.killed) or 'none'};"
            f" failovers {rep.failovers}; requests asked again {rep.retries}"
        )
    out += [
        "",
        f"{'agent':6} {'task':24} {'announced':>9} | {'shared':>8} {'steps':>5} {'repl':>4} {'upd':>3}"
        f" {'outcome':>11} | {'solo':>8} {'steps':>5} {'repl':>4} {'outcome':>11}",
    ]
    for a, b in zip(rep.shared.agents, rep.solo.agents, strict=True):
        ann = "-" if a.announced is None else f"{a.announced:.2f}"
        out.append(
            f"{a.agent:6} {a.start + ' -> ' + a.goal:24} {ann:>9} | {a.realised:8.2f} {a.steps:5d}"
            f" {a.replans:4d} {a.updates:3d} {a.outcome:>11} | {b.realised:8.2f} {b.steps:5d} {b.replans:4d}"
            f" {b.outcome:>11}"
        )
    pct = 100.0 * rep.saving / rep.solo.total if rep.solo.total else 0.0
    out += [
        "",
        f"fleet total, with sharing:    {rep.shared.total:10.2f}",
        f"fleet total, without sharing: {rep.solo.total:10.2f}",
        f"saving from sharing:          {rep.saving:10.2f}  ({pct:.1f}% of the total without sharing)",
        f"announced (expected, A):      {rep.announced_total:10.2f}",
        f"hindsight (world known):      {rep.hindsight_total:10.2f}"
        + (
            f"  ({rep.unreachable_in_world} goals unreachable in this world)"
            if rep.unreachable_in_world
            else ""
        ),
    ]
    stranded = [a.agent for a in rep.shared.agents if a.reason == "stranded_by_move"]
    if stranded:
        out.append(
            f"stranded by a one-way move (a risk taken): {len(stranded)} ({', '.join(stranded)});"
            " the others that stopped had no way from their start"
        )
    out += [
        "costs: realised in the hidden world; announced = expected cost when assigned;"
        " repl = replans, upd = plan updates received",
    ]
    if rep.plot:
        out.append(f"plot: {rep.plot}")
    if rep.recordings:
        out.append(f"recordings: {', '.join(rep.recordings)} (check: planner-replay check DIR)")
    return "\n".join(out)
