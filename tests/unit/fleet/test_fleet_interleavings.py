"""Random interleavings of agents, discoveries and planning jobs in the fleet engine.

The service runs plans on worker threads, so an agent's request, another agent's discovery
and the end of a planning job can arrive in any order.  Here a seeded scheduler plays that
out with the pure engine (jobs held until the scheduler finishes them, in random order).
Agents walk their tasks in one hidden world as a client would: they ask at the end of each
route and now and then mid-route, follow plan updates, retry a request that is taking long,
report what they see (sometimes with a lifetime), and get cancelled and re-tasked; a scout
reports statuses at random moments.  Under the ``latest`` policy doors also change in the
world: an agent that finds its next hop blocked reports the door closed and asks again.

What must hold whatever the order, checked against the world (not the planner): every request
is answered exactly once, nothing is logged as an internal error, every answer is for the vertex
asked at, a move goes somewhere along connections the world allows (while doors do not change),
every agent ends with ``arrived`` at its goal or ``unreachable`` from where it stands, and every
run replays byte for byte.  Agents may also walk on while a request waits and ask further on:
the earlier request is then ``superseded``.  (A one-vertex move under one such order is how the
recorded integration test once failed in CI; the others were lost requests, a wrong
``unreachable`` and ``position_inconsistent`` for an agent that only walked its routes.)
"""

from __future__ import annotations

import collections
import random
from dataclasses import dataclass, field

import pytest

from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import SimError, World, sample_world
from planner_svc.messages import (
    Action,
    AssignTask,
    CancelTask,
    ErrorReply,
    Event,
    Inbound,
    Logged,
    NextAction,
    Output,
    PlanUpdate,
    SendReply,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    TaskCancelled,
)
from planner_svc.model import UGraph, load_map
from tests.paths import EXAMPLES
from tests.randmaps import random_case

OFFICE = load_map(EXAMPLES / "office.json")
INF = float("inf")


class CheckedDriver(SyncDriver):
    """Counts the replies to every request and keeps what the engine logged."""

    def __init__(self, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.asked: list[int] = []
        self.replies: collections.Counter[int] = collections.Counter()
        self.logged: list[Logged] = []
        self.quiet = {"map_loaded", "knowledge_conflict"}  # logged codes that are no finding

    def _apply(self, event: Event) -> list[Output]:
        if isinstance(event, Inbound) and event.rid is not None:
            self.asked.append(event.rid)
        outs = super()._apply(event)
        for o in outs:
            if isinstance(o, SendReply):
                self.replies[o.rid] += 1
            elif isinstance(o, Logged) and o.code not in self.quiet:
                self.logged.append(o)
        return outs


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
    deaf: bool = False  # often misses plan updates


@dataclass
class Sim:
    rng: random.Random
    d: CheckedDriver
    world: World
    flips: bool  # doors change in the world (policy latest)

    def observe(self, at: str) -> tuple[SwitchObs, ...]:
        seen = self.world.observe(at)
        if self.rng.random() < 0.2:  # a changeable door: seen with a lifetime
            seen = tuple(SwitchObs(o.switch, o.open, ttl_ns=self.rng.choice([3_000, 30_000])) for o in seen)
        return seen

    def request(self, a: Agent) -> None:
        answer = self.d.request(a.name, NextAction(a.at, self.observe(a.at)))
        a.rid = self.d.last_rid
        a.ask = False
        if answer is not None:
            self.take(a, answer)

    def take(self, a: Agent, answer: object) -> None:
        a.rid = None
        if isinstance(answer, ErrorReply) and answer.code in ("observations_missing", "knowledge_conflict"):
            a.ask = True  # forgotten before the answer, or changed since it was seen: look again
            return
        assert isinstance(answer, Action), f"{a.name} at {a.at}: {answer}"
        assert answer.at == a.at, answer
        assert a.at != a.goal or answer.kind == "arrived", answer  # at the goal: always arrived
        a.answers.append(answer)
        if answer.kind != "move":
            a.outcome = answer.kind
            return
        assert len(answer.path) >= 2 and answer.path[0] == a.at, f"{a.name}: {answer.path}"
        if not self.flips:
            for u, v in zip(answer.path, answer.path[1:], strict=False):
                self.world.hop(u, v)  # raises if the world does not allow it
        a.route, a.hop = answer.path, 0

    def step(self, a: Agent) -> None:
        """One hop along the route, or (doors changing) find it blocked and report it."""
        u, v = a.route[a.hop], a.route[a.hop + 1]
        try:
            self.world.hop(u, v)
        except SimError:
            assert self.flips, f"{a.name}: {u} -> {v} is not usable"
            g = self.world.graph
            for w, _, s in g.switch_out[g.vertex(u)]:
                if g.vertex_ids[w] == v and not self.world.on >> s & 1:
                    self.d.publish(a.name, SwitchReport(g.switches[s].id, False, at=u))
            a.ask = True
            return
        a.hop += 1
        a.at = v
        if a.hop < len(a.route) - 1 and self.rng.random() < 0.2:
            a.ask = True  # mid-route, as after an update


def run(
    seed: int,
    n_agents: int,
    policy: str = "first",
    graph: UGraph = OFFICE,
    planner: str | None = None,
    budget: int | None = None,
    retask: float = 0.0,
    heavy: bool = False,
    flips: bool | None = None,
) -> tuple[CheckedDriver, list[Agent], World]:
    """``heavy``: many more reports and door changes, agents that walk on while waiting or do
    not hear updates, and planning jobs of superseded plans left to the end.  ``flips``: doors
    change in the world (default: under policy ``latest``)."""
    rng = random.Random(seed)
    p_job, p_scout, p_rep, impatient = (0.15, 0.4, 0.45, 0.3) if heavy else (0.25, 0.33, 0.36, 0.1)
    world = sample_world(graph, rng)
    d = CheckedDriver(auto_plan=False, config=EngineConfig(conflict_policy=policy))
    sim = Sim(rng, d, world, flips=policy == "latest" if flips is None else flips)
    if sim.flips:  # an honest report without a lifetime, contradicted after the door changed
        d.quiet.add("source_distrusted")
    d.load("office", graph.spec)
    names = list(graph.vertex_ids)
    agents = []

    def assign(a: Agent) -> None:
        share = rng.random() < 0.8  # now and then an agent that plans with its own observations only
        task = AssignTask("office", a.at, a.goal, planner=planner, budget=budget, share=share, seed=seed)
        d.request(a.name, task)
        a.tasks.append(d.last_rid)

    for i in range(n_agents):
        start, goal = rng.sample(names, 2)
        a = Agent(f"a{i}", start, goal, start=start, deaf=heavy and rng.random() < 0.5)
        assign(a)
        agents.append(a)
    while d.jobs:  # the initial plans
        d.finish(rng.choice(d.jobs))
    for a in agents:
        sim.request(a)
    for _ in range(3_000):
        if all(a.outcome for a in agents):
            break
        for a in agents:  # answers that came with finished jobs; updates
            if a.rid is not None and (answer := d.answer(a.rid)) is not None:
                sim.take(a, answer)
            ups = [u for u in d.updates(a.name) if isinstance(u, PlanUpdate)]
            if ups and not a.outcome:
                u = ups[-1].action
                if a.deaf and a.hop < len(a.route) - 1 and rng.random() < 0.8:
                    pass  # did not hear it: walks on
                elif u.kind == "move" and u.at == a.at and a.rid is None and rng.random() < 0.7:
                    sim.take(a, u)  # follow the update from here
                else:
                    a.ask = True
        choice = rng.random()
        if choice < p_job and d.jobs:
            live = [j for j in d.jobs if any(t.job == j for t in d.engine.tasks.values())]
            d.finish(rng.choice(live) if heavy and live and rng.random() < 0.8 else rng.choice(d.jobs))
        elif retask and choice < p_job + retask:  # cancel a task, give a new one from where it stands
            a = rng.choice(agents)
            cancelled = d.request(a.name, CancelTask("changed plans"))
            assert isinstance(cancelled, TaskCancelled), cancelled
            if a.rid is not None:  # its waiting request is answered, not dropped (mostly no_active_task;
                assert d.answer(a.rid) is not None  # a lifetime ending first may have answered it)
                a.rid = None
            a.goal = rng.choice([v for v in names if v != a.at])
            assign(a)
            a.start, a.route, a.hop, a.ask, a.outcome = a.at, (), 0, True, None
        elif choice < p_scout + retask and graph.switches:
            s = rng.choice(graph.switches)
            if sim.flips and rng.random() < (0.5 if heavy else 0.3):
                world = sim.world = World(graph, world.on ^ (1 << s.index))  # the door changes
            ttl = rng.choice([None, None, 2_000, 20_000])  # some statuses are forgotten again
            d.publish("scout", SwitchReport(s.id, bool(world.on >> s.index & 1), map="office", ttl_ns=ttl))
        elif choice < p_rep + retask and graph.switches:  # an agent reports what it sees where it is
            a = rng.choice(agents)
            for o in sim.observe(a.at):
                d.publish(a.name, SwitchReport(o.switch, o.open, at=a.at, ttl_ns=o.ttl_ns))
        else:
            waiting = [a for a in agents if a.outcome is None and a.rid is not None]
            if waiting and rng.random() < 0.1:  # a client retries a request that takes long
                sim.request(rng.choice(waiting))
                continue
            walkers = [a for a in waiting if a.hop < len(a.route) - 1]
            if walkers and rng.random() < impatient:  # or walks on along its route meanwhile, and asks there
                a = rng.choice(walkers)
                keep, before = a.rid, a.at
                sim.step(a)
                if a.at != before:
                    sim.request(a)  # both requests wait in the engine
                else:
                    a.rid, a.ask = keep, False  # blocked: keeps waiting where it is
                continue
            movable = [a for a in agents if a.outcome is None and a.rid is None]
            if not movable:
                continue
            a = rng.choice(movable)
            if a.ask or a.hop == len(a.route) - 1:
                sim.request(a)
            else:
                sim.step(a)
    else:
        pytest.fail(f"seed {seed}: not every agent finished: {[(a.name, a.outcome) for a in agents]}")
    while d.jobs:  # what is still running (superseded jobs) changes nothing that was answered
        d.finish(rng.choice(d.jobs))
    assert not d.logged, d.logged[:3]
    assert [r for r in d.asked if d.replies[r] != 1] == [], "requests not answered exactly once"
    for a in agents:  # every assignment was answered (or refused: cancelled before its plan was ready)
        *old, last = [d.answer(rid) for rid in a.tasks]
        assert isinstance(last, TaskAssigned), (a.name, last)
        for r in old:
            refused = isinstance(r, ErrorReply) and r.code == "no_active_task"
            assert isinstance(r, TaskAssigned) or refused, r
    assert output_bytes(replay(d.events, d.engine.config)) == output_bytes(d.outputs)
    return d, agents, sim.world


def ended_well(agents: list[Agent], world: World, changing: bool = False) -> None:
    """``arrived`` at the goal, or ``unreachable`` from where the agent stands (in a world whose
    doors change, the claim was about what was known then: not checked)."""
    for a in agents:
        assert a.outcome in ("arrived", "unreachable"), (a.name, a.outcome)
        if a.outcome == "arrived":
            assert a.at == a.goal, (a.name, a.at)
        elif not changing:
            assert world.distance(a.at, a.goal) == INF, (a.name, a.at, a.goal)


@pytest.mark.parametrize("seed", range(100))
def test_any_order_of_requests_discoveries_and_jobs_gives_valid_answers(seed: int) -> None:
    _, agents, world = run(seed, 4)
    ended_well(agents, world)
    for a in agents:  # the office is undirected: the goal is reached whenever the world allows it
        assert a.outcome == ("arrived" if world.distance(a.start, a.goal) < INF else "unreachable")


@pytest.mark.parametrize("seed", range(60))
def test_doors_that_change_under_the_latest_policy(seed: int) -> None:
    _, agents, world = run(seed, 4, "latest")
    ended_well(agents, world, changing=True)


@pytest.mark.parametrize("seed", range(30))
def test_doors_that_change_under_the_witness_policy(seed: int) -> None:
    """Policy ``witness`` with doors that change: what an agent sees at a door always lands."""
    _, agents, world = run(seed, 4, "witness", flips=True)
    ended_well(agents, world, changing=True)


@pytest.mark.parametrize("seed", range(40))
def test_cancelled_and_new_tasks_mid_walk_under_any_order(seed: int) -> None:
    """Agents are also cancelled and given new goals from wherever they stand (mid-route,
    waiting for an answer, or done): waiting requests get ``no_active_task``, every new task
    is assigned and walked to its end."""
    _, agents, world = run(seed, 4, retask=0.03)
    ended_well(agents, world)


@pytest.mark.parametrize("policy", ["first", "latest"])
@pytest.mark.parametrize("planner", ["optimistic", "hop", "ucto"])
@pytest.mark.parametrize("seed", range(15))
def test_planners_deciding_in_jobs_under_any_order(seed: int, planner: str, policy: str) -> None:
    """Planners whose decisions are jobs of their own (not answered from a cache) add one more
    kind of job to the interleavings: a decision computed on knowledge that changed meanwhile
    (seed 9 under ``latest``) used to be applied and to drop the waiting requests."""
    _, agents, world = run(seed, 3, policy, planner=planner, budget=32, retask=0.02)
    ended_well(agents, world, changing=policy == "latest")


@pytest.mark.parametrize("seed", range(80))
def test_random_maps_under_any_order(seed: int) -> None:
    """Random small maps (one-way connections, p 0 and 1, unreachable goals): an agent may
    strand itself behind a one-way connection, so the check is the sound one."""
    case = random_case(seed)
    if case.graph.n_vertices < 2:
        return
    _, agents, world = run(seed, 3, "latest" if seed % 3 == 0 else "first", graph=case.graph, retask=0.02)
    ended_well(agents, world, changing=seed % 3 == 0)


@pytest.mark.parametrize("policy", ["first", "latest", "witness"])
@pytest.mark.parametrize("seed", range(40))
def test_heavy_traffic_impatient_and_deaf_agents(seed: int, policy: str) -> None:
    """Many reports and door changes; agents that walk on while a request waits and ask further
    on (the earlier request is superseded), or miss updates.  Office and random maps."""
    _, agents, world = run(seed, 3, policy, retask=0.03, heavy=True)
    ended_well(agents, world, changing=policy == "latest")
    case = random_case(seed)
    if case.graph.n_vertices >= 2:
        _, agents, world = run(seed, 3, policy, graph=case.graph, retask=0.03, heavy=True)
        ended_well(agents, world, changing=policy == "latest")
