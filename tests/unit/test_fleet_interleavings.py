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
    ErrorReply,
    NextAction,
    PlanUpdate,
    SwitchReport,
    TaskAssigned,
)
from planner_svc.model import load_map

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


def run(seed: int, n_agents: int, policy: str = "first") -> tuple[SyncDriver, list[Agent], World]:
    rng = random.Random(seed)
    world = sample_world(OFFICE, rng)
    d = SyncDriver(auto_plan=False, config=EngineConfig(conflict_policy=policy))
    d.load("office", OFFICE.spec)
    names = list(OFFICE.vertex_ids)
    agents, assigned = [], []
    for i in range(n_agents):
        start, goal = rng.sample(names, 2)
        a = Agent(f"a{i}", start, goal)
        share = rng.random() < 0.8  # now and then an agent that plans with its own observations only
        assert d.request(a.name, AssignTask("office", start, goal, share=share)) is None
        agents.append(a)
        assigned.append(d.last_rid)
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
        elif choice < 0.35:
            s = rng.choice(OFFICE.switches)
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
    return d, agents, world


@pytest.mark.parametrize("policy", ["first", "latest"])
@pytest.mark.parametrize("seed", range(100))
def test_any_order_of_requests_discoveries_and_jobs_gives_valid_answers(seed: int, policy: str) -> None:
    d, agents, world = run(seed, 4, policy)
    for a in agents:
        reachable = world.distance(a.answers[0].at, a.goal) < float("inf")
        assert a.outcome == ("arrived" if reachable else "unreachable"), (a.name, a.outcome)
        if a.outcome == "arrived":
            assert a.at == a.goal
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)
