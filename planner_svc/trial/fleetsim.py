"""A fleet of simulated agents walking a hidden world in simulated time, through a :class:`Port`.

The world fixes every switch's status (drawn from the priors with the trial's seed); the agents
do not know it.  Each agent walks hop by hop, and a hop of cost ``c`` takes ``c`` units of
simulated time, so agents that started together reach places in the order their costs say:
the agent that reaches a door first is the one whose discovery the others can use.

The loop (deterministic for a given world and tasks):

1. every agent is assigned its task, in agent order, before anyone observes anything: the
   *announced* cost is the plan's expected cost (objective A) from the start with no
   knowledge, the same with and without sharing;
2. repeatedly the agent with the earliest clock (ties: agent order) takes its turn.  At the end
   of its route, or if a plan update has arrived for it, it asks for the next action at its
   vertex, reporting every switch it sees there; then it walks one hop;
3. after any answer that names a newer knowledge version than seen so far, the loop waits for
   the service to settle (:meth:`Port.settle`: every replan it caused is done, so every plan
   update has been published) before anyone moves on.

A service that tells an agent to cross a closed switch is a bug (:class:`~planner_svc.fleet.sim.SimError`).
With a port that talks to a live service (zenoh) and one that drives an engine in memory, the
same world gives the same walks: the memory port is the reference.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from planner_svc.errors import PlannerError, remote
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import SimError, World
from planner_svc.messages import (
    Action,
    AssignTask,
    ErrorReply,
    FleetStatus,
    NextAction,
    PlanUpdate,
    SwitchObs,
    TaskAssigned,
    Update,
)
from planner_svc.model.spec import MapSpec
from planner_svc.model.ugraph import UGraph

Task3 = tuple[str, str, str]
"""``(agent, start, goal)``."""


class Port(Protocol):
    """How the simulated agents reach a planning service (every call may raise
    :class:`~planner_svc.errors.PlannerError`)."""

    def assign(self, agent: str, map_id: str, start: str, goal: str, share: bool) -> TaskAssigned: ...

    def next_action(self, agent: str, at: str, observations: tuple[SwitchObs, ...]) -> Action: ...

    def updates(self, agent: str) -> list[Update]:
        """Updates received for ``agent`` since the last call."""
        ...

    def settle(self) -> None:
        """Return once the service runs no planning job (its plan updates are out)."""
        ...

    def status(self) -> FleetStatus: ...


@dataclass(slots=True)
class AgentRun:
    """What one simulated agent did: ``announced`` expected cost, ``cost`` realised in the
    world, ``steps`` (hops walked), ``decisions`` (next-action answers), ``updates`` (plan
    updates received), ``replans`` (the service's count), ``outcome`` and the vertices visited;
    ``reason``: why the goal was unreachable (the service's ``unreachable`` reason)."""

    agent: str
    start: str
    goal: str
    announced: float | None = None
    cost: float = 0.0
    steps: int = 0
    decisions: int = 0
    updates: int = 0
    replans: int = 0
    outcome: str = "running"
    visited: list[str] = field(default_factory=list)
    reason: str | None = None


def make_tasks(graph: UGraph, n: int, rng: random.Random, prefix: str = "a") -> list[Task3]:
    """``n`` tasks with distinct start and goal drawn uniformly (agents ``a00``, ``a01``...)."""
    width = max(2, len(str(n - 1)))
    ids = list(graph.vertex_ids)
    out = []
    for i in range(n):
        start, goal = rng.sample(ids, 2)
        out.append((f"{prefix}{i:0{width}d}", start, goal))
    return out


def draw(graph: UGraph, seed: int, n: int) -> tuple[World, list[Task3]]:
    """The trial's hidden world and tasks for ``seed``: the world is drawn first from
    ``random.Random(seed)`` (each switch open with its prior), then the tasks."""
    from planner_svc.fleet.sim import sample_world

    rng = random.Random(seed)
    world = sample_world(graph, rng)
    return world, make_tasks(graph, n, rng)


def simulate(
    port: Port,
    map_id: str,
    world: World,
    tasks: list[Task3],
    *,
    share: bool = True,
    max_turns: int = 1_000_000,
    on_turn: Callable[[int], None] | None = None,
    look_ahead: bool = False,
) -> list[AgentRun]:
    """Run ``tasks`` in ``world`` through ``port`` (module doc); the runs in task order.

    ``on_turn(n)`` is called before the ``n``-th turn (from 0): a test's hook to break things
    mid-trial.  Raises :class:`SimError` if the service sends an agent through a closed switch
    or the fleet does not finish within ``max_turns``.  ``look_ahead``: an agent whose next hop
    is a closed switch stops and asks again where it stands, reporting what it sees (for
    trials with a lying source, whose "open" the service may have believed: then a route
    through a closed switch is no bug of the service).
    """
    runs = [AgentRun(a, s, g, visited=[s]) for a, s, g in tasks]
    for r in runs:
        r.announced = port.assign(r.agent, map_id, r.start, r.goal, share).summary.expected_cost
    at = [r.start for r in runs]
    route: list[tuple[str, ...]] = [() for _ in runs]
    ask = [True] * len(runs)
    version = -1
    clock: list[tuple[float, int]] = [(0.0, i) for i in range(len(runs))]
    heapq.heapify(clock)
    turn = 0
    while clock:
        if turn >= max_turns:
            raise SimError(f"the fleet did not finish within {max_turns} turns")
        if on_turn is not None:
            on_turn(turn)
        turn += 1
        t, i = heapq.heappop(clock)
        r = runs[i]
        for u in port.updates(r.agent):
            if isinstance(u, PlanUpdate):
                r.updates += 1
                ask[i] = True
        if ask[i] or at[i] == route[i][-1]:
            a = port.next_action(r.agent, at[i], world.observe(at[i]))
            r.decisions += 1
            if a.knowledge_version > version:
                if share:
                    port.settle()
                version = max(version, a.knowledge_version)
            ask[i] = False
            if a.kind != "move":
                r.outcome = a.kind
                r.reason = a.reason if a.kind == "unreachable" else None
                continue
            if a.at != at[i] or len(a.path) < 2:
                raise SimError(
                    f"{r.agent}: an answer at {at[i]!r} must start there and go somewhere: {a.path}"
                )
            route[i] = a.path
        path = route[i]
        nxt = path[path.index(at[i]) + 1]
        try:
            c = world.hop(at[i], nxt)
        except SimError:
            if not look_ahead:
                raise
            ask[i] = True  # sees the door ahead shut: asks again from here
            heapq.heappush(clock, (t, i))
            continue
        r.cost += c
        r.steps += 1
        at[i] = nxt
        r.visited.append(nxt)
        heapq.heappush(clock, (t + c, i))
    replans = {s.agent: s.replans for s in port.status().agents}
    for r in runs:
        r.replans = replans.get(r.agent, 0)
    return runs


class MemoryPort:
    """A :class:`Port` onto an engine in memory (:class:`~planner_svc.fleet.driver.SyncDriver`,
    planning at once, in order): the reference transport, and the fast one for statistics."""

    def __init__(self, maps: dict[str, MapSpec], config: EngineConfig | None = None) -> None:
        self.driver = SyncDriver(config=config)
        for map_id, spec in maps.items():
            self.driver.load(map_id, spec)

    def _ask(self, agent: str, req: AssignTask | NextAction) -> object:
        answer = self.driver.request(agent, req)
        if isinstance(answer, ErrorReply):
            raise remote(answer.code, answer.message)
        if answer is None:  # (auto_plan: cannot happen)
            raise PlannerError(f"no answer to {agent!r}'s {type(req).__name__}")
        return answer

    def assign(self, agent: str, map_id: str, start: str, goal: str, share: bool) -> TaskAssigned:
        a = self._ask(agent, AssignTask(map_id, start, goal, share=share))
        assert isinstance(a, TaskAssigned), a
        return a

    def next_action(self, agent: str, at: str, observations: tuple[SwitchObs, ...]) -> Action:
        a = self._ask(agent, NextAction(at, observations))
        assert isinstance(a, Action), a
        return a

    def updates(self, agent: str) -> list[Update]:
        return self.driver.updates(agent)

    def settle(self) -> None:
        return None

    def status(self) -> FleetStatus:
        return self.driver.engine.status()


def memory_trial(
    spec: MapSpec, world: World, tasks: list[Task3], config: EngineConfig | None = None
) -> tuple[list[AgentRun], list[AgentRun], MemoryPort]:
    """The same tasks in the same world with sharing and without, in memory: ``(with, without,
    port)`` (one engine, the map loaded twice: ``trial`` and ``trial-solo``)."""
    port = MemoryPort({"trial": spec, "trial-solo": spec}, config)
    shared = simulate(port, "trial", world, tasks, share=True)
    solo = simulate(port, "trial-solo", world, tasks, share=False)
    return shared, solo, port
