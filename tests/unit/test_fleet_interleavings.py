"""Random interleavings of agents, discoveries and planning jobs in the fleet engine.

The service runs plans on worker threads, so an agent's request, another agent's discovery
and the end of a planning job can arrive in any order.  Here a seeded scheduler plays that
out with the pure engine (jobs held until the scheduler finishes them, in random order):
several agents walk their tasks in one hidden world, ask again mid-route now and then (as
after a plan update), and a scout reports true switch statuses at random moments.

What must hold whatever the order, checked against the world (not the planner): every answer
is for the vertex asked at, a move goes somewhere along connections the world allows, no agent
gets an error, every agent ends with ``arrived`` exactly when the world connects its start to
its goal, and every decision replays byte for byte.  (A one-vertex move under one such order
is how the recorded integration test once failed in CI.)
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import pytest

from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import World, sample_world
from planner_svc.messages import (
    Action,
    AssignTask,
    CancelTask,
    ErrorReply,
    NextAction,
    PlanUpdate,
    SwitchReport,
    TaskAssigned,
    TaskCancelled,
)
from planner_svc.model import UGraph, load_map
from tests.randmaps import random_case

OFFICE = load_map("planner_svc/examples/office.json")


@dataclass
class Agent:
    name: str
    at: str
    goal: str
    rid: int | None = None  # a request waiting for its answer
    route: tuple[str, ...] = ()
    hop: int = 0
    ask: bool = False  # ask at the current vertex before moving on
    outcome: str | None = None
    answers: list[Action] = field(default_factory=list)
    start: str = ""  # of its current task
    tasks: list[int] = field(default_factory=list)  # the assignments' request ids


def request(d: SyncDriver, a: Agent, world: World) -> None:
    answer = d.request(a.name, NextAction(a.at, world.observe(a.at)))
    a.rid = d.last_rid
    a.ask = False
    if answer is not None:
        take(a, answer, world)


def take(a: Agent, answer: object, world: World) -> None:
    if isinstance(answer, ErrorReply) and answer.code == "observations_missing":
        a.rid, a.ask = None, True  # a status seen here was forgotten before the answer: look again
        return
    assert isinstance(answer, Action), f"{a.name} at {a.at}: {answer}"
    assert answer.at == a.at, answer
    a.rid = None
    a.answers.append(answer)
    if answer.kind != "move":
        a.outcome = answer.kind
        return
    assert len(answer.path) >= 2 and answer.path[0] == a.at, f"{a.name}: {answer.path}"
    for u, v in zip(answer.path, answer.path[1:], strict=False):
        world.hop(u, v)  # raises if the world does not allow it
    a.route, a.hop = answer.path, 0


def run(
    seed: int,
    n_agents: int,
    policy: str = "first",
    graph: UGraph = OFFICE,
    planner: str | None = None,
    budget: int | None = None,
    retask: float = 0.0,
) -> tuple[SyncDriver, list[Agent], World]:
    rng = random.Random(seed)
    world = sample_world(graph, rng)
    d = SyncDriver(auto_plan=False, config=EngineConfig(conflict_policy=policy))
    d.load("office", graph.spec)
    names = list(graph.vertex_ids)
    agents, assigned = [], []
    for i in range(n_agents):
        start, goal = rng.sample(names, 2)
        a = Agent(f"a{i}", start, goal, start=start)
        share = rng.random() < 0.8  # now and then an agent that plans with its own observations only
        task = AssignTask("office", start, goal, planner=planner, budget=budget, share=share, seed=seed)
        assert d.request(a.name, task) is None
        agents.append(a)
        assigned.append(d.last_rid)
        a.tasks.append(d.last_rid)
    while d.jobs:  # the initial plans
        d.finish(rng.choice(d.jobs))
    for a, rid in zip(agents, assigned, strict=True):
        assert isinstance(d.answer(rid), TaskAssigned)
        request(d, a, world)
    for _ in range(2_000):
        if all(a.outcome for a in agents):
            break
        for a in agents:  # answers that came with finished jobs, updates
            if a.rid is not None and (answer := d.answer(a.rid)) is not None:
                take(a, answer, world)
            if any(isinstance(u, PlanUpdate) for u in d.updates(a.name)) and not a.outcome:
                a.ask = True
        choice = rng.random()
        if choice < 0.25 and d.jobs:
            d.finish(rng.choice(d.jobs))
        elif retask and choice < 0.25 + retask:  # cancel a task, give a new one from where it stands
            a = rng.choice(agents)
            cancelled = d.request(a.name, CancelTask("changed plans"))
            assert isinstance(cancelled, TaskCancelled), cancelled
            if a.rid is not None:  # its waiting request is answered, not dropped
                gone = d.answer(a.rid)
                assert isinstance(gone, ErrorReply) and gone.code == "no_active_task", gone
                a.rid = None
            a.goal = rng.choice([v for v in names if v != a.at])
            share = rng.random() < 0.8
            task = AssignTask("office", a.at, a.goal, planner=planner, budget=budget, share=share, seed=seed)
            d.request(a.name, task)
            a.tasks.append(d.last_rid)
            a.start, a.route, a.hop, a.ask, a.outcome = a.at, (), 0, True, None
        elif choice < 0.35 + retask:
            if not graph.switches:
                continue
            s = rng.choice(graph.switches)
            ttl = rng.choice([None, None, 2_000, 20_000])  # some statuses are forgotten again
            d.publish("scout", SwitchReport(s.id, bool(world.on >> s.index & 1), map="office", ttl_ns=ttl))
        else:
            movable = [a for a in agents if a.outcome is None and a.rid is None]
            if not movable:
                continue
            a = rng.choice(movable)
            if a.ask or a.hop == len(a.route) - 1:
                request(d, a, world)
                continue
            a.hop += 1
            a.at = a.route[a.hop]
            if a.hop < len(a.route) - 1 and rng.random() < 0.2:
                a.ask = True  # mid-route, as after an update
    else:
        pytest.fail(f"seed {seed}: not every agent finished: {[(a.name, a.outcome) for a in agents]}")
    for a in agents:  # every assignment was answered (or refused: cancelled before its plan was ready)
        *old, last = [d.answer(rid) for rid in a.tasks]
        assert isinstance(last, TaskAssigned), (a.name, last)
        for r in old:
            refused = isinstance(r, ErrorReply) and r.code == "no_active_task"
            assert isinstance(r, TaskAssigned) or refused, r
    return d, agents, world


@pytest.mark.parametrize("policy", ["first", "latest"])
@pytest.mark.parametrize("seed", range(100))
def test_any_order_of_requests_discoveries_and_jobs_gives_valid_answers(seed: int, policy: str) -> None:
    d, agents, world = run(seed, 4, policy)
    for a in agents:  # the office is undirected: the goal is reached whenever the world allows it
        reachable = world.distance(a.start, a.goal) < float("inf")
        assert a.outcome == ("arrived" if reachable else "unreachable"), (a.name, a.outcome)
        if a.outcome == "arrived":
            assert a.at == a.goal
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)


@pytest.mark.parametrize("seed", range(40))
def test_cancelled_and_new_tasks_mid_walk_under_any_order(seed: int) -> None:
    """Agents are also cancelled and given new goals from wherever they stand (mid-route,
    waiting for an answer, or done): waiting requests get ``no_active_task``, every new task
    is assigned and walked to its end."""
    d, agents, world = run(seed, 4, retask=0.03)
    for a in agents:
        reachable = world.distance(a.start, a.goal) < float("inf")
        assert a.outcome == ("arrived" if reachable else "unreachable"), (a.name, a.outcome)
        assert a.at == a.goal or not reachable
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)


@pytest.mark.parametrize("planner", ["optimistic", "hop", "ucto"])
@pytest.mark.parametrize("seed", range(15))
def test_planners_deciding_in_jobs_under_any_order(seed: int, planner: str) -> None:
    """Planners whose decisions are jobs of their own (not answered from a cache) add one more
    kind of job to the interleavings."""
    d, agents, world = run(seed, 3, graph=OFFICE, planner=planner, budget=64)
    for a in agents:
        assert a.outcome in ("arrived", "unreachable"), (a.name, a.outcome)
        assert (a.at == a.goal) if a.outcome == "arrived" else world.distance(a.at, a.goal) == float("inf")
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)


@pytest.mark.parametrize("seed", range(80))
def test_random_maps_under_any_order(seed: int) -> None:
    """Random small maps (one-way connections, p 0 and 1, unreachable goals): an agent may
    strand itself behind a one-way connection, so the check is the sound one: ``arrived`` at
    the goal, or ``unreachable`` from where the agent stands in the world."""
    case = random_case(seed)
    if case.graph.n_vertices < 2:
        return
    d, agents, world = run(seed, 3, graph=case.graph)
    for a in agents:
        assert a.outcome in ("arrived", "unreachable"), (a.name, a.outcome)
        assert (a.at == a.goal) if a.outcome == "arrived" else world.distance(a.at, a.goal) == float("inf")
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)
