"""The fleet engine in memory: answers, errors, sharing, queues, caching.

Expected values come from outside the engine: hand-computed plan trees of the bundled maps
(written out below), the paper's Figure 2 formula, and world-by-world simulation
(:mod:`planner_svc.fleet.sim`, which never calls the planner).
"""

from __future__ import annotations

from typing import Any

import pytest

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import World, walk
from planner_svc.fleet.states import TaskState
from planner_svc.messages import (
    Action,
    AssignTask,
    CancelTask,
    ErrorReply,
    Inbound,
    KnowledgeUpdate,
    Logged,
    MapLoaded,
    NextAction,
    Notice,
    PlanDone,
    PlanFinished,
    PlanUpdate,
    SendKnowledge,
    SendReply,
    SendUpdate,
    StartPlan,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    TaskCancelled,
)
from planner_svc.model import load_map, loads_map
from planner_svc.planning import registry
from tests.paths import EXAMPLES, ctp_file

OFFICE = load_map(EXAMPLES / "office.json")
FIG2 = load_map(EXAMPLES / "figure2.json")


def world(graph: Any, **status: bool) -> World:
    """A world of ``graph`` with the named switches open (``lab_door=True``; others closed)."""
    on = 0
    for name, is_open in status.items():
        if is_open:
            on |= 1 << graph.switch_index(name.replace("_", "-"))
    return World(graph, on)


TRAP = loads_map(
    """{"vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
        "edges": [{"from": "a", "to": "b", "weight": 1}],
        "switches": [{"id": "s1", "from": "b", "to": "c", "weight": 1, "p_open": 0.5},
                     {"id": "s2", "from": "a", "to": "c", "weight": 5, "p_open": 0.5}]}"""
)
"""The goal ``c`` is reachable only through a switch: in 1/4 of the worlds not at all."""


def trap() -> SyncDriver:
    d = SyncDriver()
    d.load("t", TRAP.spec)
    assert isinstance(d.request("r", AssignTask("t", "a", "c")), TaskAssigned)
    return d


def office(**kw: Any) -> SyncDriver:
    d = SyncDriver(**kw)
    d.load("office", OFFICE.spec)
    return d


def obs(**status: bool) -> tuple[SwitchObs, ...]:
    return tuple(SwitchObs(k.replace("_", "-"), v) for k, v in status.items())


def action(d: SyncDriver, agent: str, at: str, **status: bool) -> Action:
    a = d.request(agent, NextAction(at, obs(**status)))
    assert isinstance(a, Action), a
    return a


def error(answer: object) -> str:
    assert isinstance(answer, ErrorReply), answer
    return answer.code


def assign(d: SyncDriver, agent: str, start: str, goal: str, **kw: Any) -> TaskAssigned:
    a = d.request(agent, AssignTask("office", start, goal, **kw))
    assert isinstance(a, TaskAssigned), a
    return a


# --------------------------------------------------------------------------- following a plan


def test_office_assign_answers_the_plan_summary() -> None:
    d = office()
    a = assign(d, "r1", "lobby", "lab")
    # Hand-computed from the plan tree (lobby: yard-gate 0.7 ...):
    # 0.7*(15 + 0.9*20 + 0.1*55) + 0.3*(30 + 0.8*20 + 0.2*(40 + 0.5*20 + 0.5*40)) = 44.95
    assert a.summary.expected_cost == pytest.approx(44.95, abs=1e-9)
    assert a.summary.p_success == 1.0 and a.summary.optimal and a.summary.planner == "exact"
    assert (a.agent, a.task, a.state, a.map, a.map_version) == ("r1", 1, "active", "office", "1")
    assert a.map_digest == OFFICE.digest and a.knowledge_version == 0


def test_office_walk_in_one_world_step_by_step() -> None:
    d = office()
    assign(d, "r1", "lobby", "lab")
    a = action(d, "r1", "lobby", yard_gate=False)
    assert (a.kind, a.purpose, a.path, a.next_hop) == (
        "move",
        "explore",
        ("lobby", "hall_w", "storage"),
        "hall_w",
    )
    assert a.path_cost == 30 and a.expected_cost == pytest.approx(30 + 0.8 * 20 + 0.2 * 70)
    assert a.knowledge_version == 1 and a.plan == 1 and a.state == "active"
    # every other field too (answers.action builds an Action positionally):
    assert (a.agent, a.task, a.at, a.map, a.planner, a.optimal) == ("r1", 1, "lobby", "office", "exact", True)
    assert (a.map_version, a.p_success, a.reason) == (OFFICE.spec.version, 1.0, None)
    a = action(d, "r1", "storage", storage_door=False)
    assert a.path == ("storage", "hall_w", "hall_e") and a.expected_cost == pytest.approx(
        40 + 0.5 * 20 + 0.5 * 40
    )
    a = action(d, "r1", "hall_e", lab_door=True)
    assert (a.kind, a.purpose, a.path, a.expected_cost) == ("move", "goal", ("hall_e", "lab"), 20)
    a = action(d, "r1", "lab")
    assert (a.kind, a.state, a.expected_cost, a.p_success) == ("arrived", "arrived", 0.0, 1.0)
    assert d.engine.state_of("r1") is TaskState.ARRIVED
    assert len({x.decision for x in [a]}) == 1
    again = action(d, "r1", "lab")  # idempotent at the goal
    assert again.kind == "arrived" and again.decision > a.decision


def walk_all_worlds(
    d_factory: Any, graph: Any, start: str, goal: str, agent: str = "r1"
) -> tuple[float, float]:
    """(announced expected cost, probability-weighted realised cost) over every world."""
    from planner_svc.fleet.sim import worlds

    announced = None
    total = 0.0
    for p, w in worlds(graph):
        d = d_factory()
        a = d.request(agent, AssignTask("m", start, goal))
        assert isinstance(a, TaskAssigned), a
        announced = a.summary.expected_cost if announced is None else announced
        assert a.summary.expected_cost == announced

        def ask(at: str, o: tuple[SwitchObs, ...], d: SyncDriver = d) -> Action:
            r = d.request(agent, NextAction(at, o))
            assert isinstance(r, Action), r
            return r

        res = walk(ask, w, start)
        clairvoyant = w.distance(start, goal)
        if clairvoyant == float("inf"):
            assert res.outcome == "unreachable"
        else:
            assert res.outcome == "arrived" and res.visited[-1] == goal
            assert res.cost >= clairvoyant - 1e-9
        total += p * res.cost
    assert announced is not None
    return announced, total


@pytest.mark.parametrize(
    ("graph", "start", "goal", "expected"),
    [
        (OFFICE, "lobby", "lab", 44.95),
        (OFFICE, "yard", "storage", None),
        (OFFICE, "workshop", "lobby", None),
        (FIG2, "A", "B", min(9, 2 + 0.8 * (3 + 1) + 0.2 * (2 + 9))),  # the paper's Figure 2 formula
        (TRAP, "a", "c", None),
    ],
)
def test_realised_cost_over_every_world_is_the_announced_cost(
    graph: Any, start: str, goal: str, expected: float | None
) -> None:
    def factory() -> SyncDriver:
        d = SyncDriver()
        d.load("m", graph.spec)
        return d

    announced, realised = walk_all_worlds(factory, graph, start, goal)
    assert realised == pytest.approx(announced, rel=1e-9, abs=1e-9)
    if expected is not None:
        assert announced == pytest.approx(expected, abs=1e-9)


CTP_VALUES = {"test00_5": 76.57, "test01_5": 26.34, "test03_5": 41.88}  # exact_5_to_7.csv (two solvers)


@pytest.mark.parametrize("name", sorted(CTP_VALUES))
def test_ctp_instances_against_published_exact_values(name: str) -> None:
    """One engine, one agent per world planning with its own observations (``share: false``):
    the first plan is computed once and cached; every agent then follows it."""
    from planner_svc.fleet.sim import worlds

    g = load_map(ctp_file(f"{name}.graph"))
    d = SyncDriver()
    d.load("m", g.spec)
    goal = g.vertex_ids[-1]
    total = 0.0
    starts = 0
    for i, (p, w) in enumerate(worlds(g)):
        agent = f"w{i}"
        a = d.request(agent, AssignTask("m", "1", goal, share=False))
        assert isinstance(a, TaskAssigned)
        assert a.summary.expected_cost == pytest.approx(CTP_VALUES[name], abs=0.005)
        res = walk(lambda at, o, agent=agent: action_of(d, agent, at, o), w, "1")
        total += p * res.cost
        starts += sum(isinstance(o, StartPlan) for outs in d.outputs for o in outs)
    assert total == pytest.approx(a.summary.expected_cost, rel=1e-9)
    assert sum(isinstance(o, StartPlan) for outs in d.outputs for o in outs) == 1  # cached after that


def action_of(d: SyncDriver, agent: str, at: str, o: tuple[SwitchObs, ...]) -> Action:
    r = d.request(agent, NextAction(at, o))
    assert isinstance(r, Action), r
    return r


def test_unreachable_goal_is_an_answer_not_an_error() -> None:
    d = trap()
    a = action_of(d, "r", "a", obs(s2=False))
    assert a.path == ("a", "b") and a.purpose == "explore" and a.p_success == 0.5
    a = action_of(d, "r", "b", obs(s1=False))
    assert (a.kind, a.state, a.expected_cost, a.p_success, a.path) == (
        "unreachable",
        "unreachable",
        0.0,
        0.0,
        ("b",),
    )
    assert d.engine.state_of("r") is TaskState.UNREACHABLE
    again = action_of(d, "r", "b", ())
    assert again.kind == "unreachable"


def test_mid_route_query_returns_the_rest_of_the_route() -> None:
    d = office()
    assign(d, "r1", "lobby", "lab")
    a = action(d, "r1", "lobby", yard_gate=False)
    same = action(d, "r1", "lobby")  # a retry at the same vertex
    assert same.path == a.path and same.expected_cost == a.expected_cost and same.decision > a.decision
    mid = action(d, "r1", "hall_w")  # hall_w has no switches: nothing new learnt
    assert (mid.path, mid.path_cost) == (("hall_w", "storage"), 20)
    assert mid.expected_cost == pytest.approx(a.expected_cost - 10)
    assert not [o for o in d.outputs[-1] if isinstance(o, StartPlan)]


def test_interrupted_walks_still_realise_the_plan() -> None:
    """Asking at every vertex of a route (hall_w, stairs: no switches) changes nothing."""
    from planner_svc.fleet.sim import worlds

    total = 0.0
    for p, w in worlds(OFFICE):
        d = office()
        assign(d, "r1", "lobby", "lab")
        res = walk(
            lambda at, o, d=d: action_of(d, "r1", at, o),
            w,
            "lobby",
            interrupt=lambda v: v in ("hall_w", "stairs"),
        )
        total += p * res.cost
    assert total == pytest.approx(44.95, abs=1e-9)


# --------------------------------------------------------------------------- errors


def test_errors_are_typed_and_the_engine_keeps_serving() -> None:
    d = office(config=EngineConfig(conflict_policy="first"))  # (first refuses a contradiction)
    assert error(d.request("ghost", NextAction("lobby"))) == "unknown_agent"
    assert error(d.request("ghost", CancelTask())) == "unknown_agent"
    assert error(d.request("r1", AssignTask("nowhere", "a", "b"))) == "unknown_map"
    assert error(d.request("r1", AssignTask("office", "lobby", "moon"))) == "unknown_vertex"
    assert error(d.request("r1", AssignTask("office", "lobby", "lab", objective="B"))) == "invalid_request"
    assert error(d.request("r1", AssignTask("office", "lobby", "lab", planner="magic"))) == "invalid_request"
    assert error(d.request("r1", AssignTask("office", "lobby", "lab", budget=10**9))) == "limit_exceeded"
    assert error(d.request("r/1", AssignTask("office", "lobby", "lab"))) == "invalid_request"
    bad_obs = AssignTask("office", "lobby", "lab", observations=obs(lab_door=True))
    assert error(d.request("r1", bad_obs)) == "invalid_observation"  # lab-door does not end at lobby
    assert d.engine.state_of("r1") is None  # nothing was applied
    assign(d, "r1", "lobby", "lab")
    assert error(d.request("r1", NextAction("lobby"))) == "observations_missing"
    assert error(d.request("r1", NextAction("lab", obs(lab_door=True)))) == "position_inconsistent"
    assert error(d.request("r1", NextAction("lobby", obs(moon_door=True)))) == "unknown_switch"
    both = (SwitchObs("yard-gate", True), SwitchObs("yard-gate", False))
    assert error(d.request("r1", NextAction("lobby", both))) == "invalid_observation"
    assert error(d.request("r1", NextAction("lobby", obs(yard_gate=True), task=99))) == "stale_task"
    assert error(d.request("r1", NextAction("nowhere"))) == "unknown_vertex"
    a = action(d, "r1", "lobby", yard_gate=True)  # still serving, nothing was learnt before
    assert a.path == ("lobby", "yard") and a.knowledge_version == 1
    assert error(d.request("r1", NextAction("lobby", obs(yard_gate=False)))) == "knowledge_conflict"
    assert d.engine.status().conflicts == 1
    d.request("r1", CancelTask("done"))
    assert error(d.request("r1", NextAction("yard"))) == "no_active_task"


def test_report_problems_come_back_as_notices() -> None:
    d = office(config=EngineConfig(conflict_policy="first"))  # (first tells the contradicting reporter)
    outs = d.publish("r1", SwitchReport("lab-door", False))  # no task and no map named
    assert [o.update.code for o in outs if isinstance(o, SendUpdate)] == ["unknown_agent"]
    outs = d.publish("r1", SwitchReport("lab-door", False, map="office", at="lobby"))
    assert [o.update.code for o in outs if isinstance(o, SendUpdate)] == ["invalid_observation"]
    outs = d.publish("r1", SwitchReport("lab-door", False, map="office", at="hall_e", time_ns=77))
    (k,) = [o for o in outs if isinstance(o, SendKnowledge)]
    assert k.update.version == 1 and k.update.changed[0].time_ns == 77 and k.update.changed[0].at == "hall_e"
    outs = d.publish("r2", SwitchReport("lab-door", True, map="office"))
    (n,) = [o.update for o in outs if isinstance(o, SendUpdate)]
    assert isinstance(n, Notice) and n.code == "knowledge_conflict" and "'r1'" in n.message
    assert not [
        o for o in d.publish("r2", SwitchReport("lab-door", False, map="office")) if not isinstance(o, Logged)
    ]


def test_map_events() -> None:
    d = office()
    (log,) = d.load("office", OFFICE.spec)
    assert isinstance(log, Logged) and log.code == "map_unchanged"
    assign(d, "r1", "lobby", "lab")
    (err,) = d.load("office", FIG2.spec)
    assert isinstance(err, Logged) and err.code == "map_in_use"
    d.request("r1", CancelTask())
    (ok,) = d.load("office", FIG2.spec)
    assert ok.code == "map_loaded"  # type: ignore[union-attr]
    assert d.engine.status().agents == ()  # the finished task on the old map is forgotten
    assert error(d.request("r1", NextAction("A"))) == "unknown_agent"
    assert d.engine.status().maps[0].knowledge_version == 1  # versions of a map id never go back
    (bad,) = d.apply(MapLoaded(1, "bad/id", FIG2.spec))
    assert bad.code == "invalid_request"  # type: ignore[union-attr]


def test_too_many_agents() -> None:
    d = office(config=EngineConfig(max_agents=2))
    assign(d, "a", "lobby", "lab")
    assign(d, "b", "lobby", "lab")
    assert error(d.request("c", AssignTask("office", "lobby", "lab"))) == "limit_exceeded"  # max_agents
    assign(d, "a", "lobby", "stairs")  # re-assigning an existing agent is fine


def test_budget_exceeded_is_a_typed_outcome() -> None:
    d = SyncDriver()
    ctp10 = load_map(ctp_file("test00_10.graph"))
    d.load("ctp", ctp10.spec)
    a = d.request("r1", AssignTask("ctp", "1", "10", budget=20))
    assert isinstance(a, TaskAssigned)
    s = a.summary
    assert (s.status, s.states_expanded, s.budget, s.expected_cost, a.state) == (
        "budget_exceeded",
        20,
        20,
        None,
        "failed",
    )
    n = action_of(d, "r1", "1", World(ctp10, 0).observe("1"))
    assert (n.kind, n.reason, n.state) == ("no_plan", "budget_exceeded", "failed")


def test_planner_errors_are_typed(monkeypatch: pytest.MonkeyPatch) -> None:
    class Broken:
        name = "broken"

        def __init__(self, seed: int = 0) -> None:
            pass

        def plan(self, task: object, budget: int | None = None, *, stop: object = None) -> object:
            raise ZeroDivisionError("oops")

    monkeypatch.setitem(registry.PLANNERS, "broken", Broken)
    d = office()
    a = d.request("r1", AssignTask("office", "lobby", "lab", planner="broken"))
    assert error(a) == "internal" and "ZeroDivisionError" in a.message  # type: ignore[union-attr]
    assert d.engine.state_of("r1") is TaskState.FAILED


# --------------------------------------------------------------------------- sharing


def test_a_discovery_on_someone_elses_route_replans_it() -> None:
    d = office()
    assign(d, "b", "lobby", "lab")
    b1 = action(d, "b", "lobby", yard_gate=False)
    assert b1.path == ("lobby", "hall_w", "storage")  # B will check the storage door
    assign(d, "c", "stairs", "lobby")
    c1 = action(d, "c", "stairs")
    assert c1.path == ("stairs", "hall_e", "hall_w", "lobby") and c1.purpose == "goal"
    assign(d, "a", "storage", "lab")
    a1 = action(d, "a", "storage", storage_door=False)  # A sees the storage door closed
    assert a1.path == ("storage", "hall_w", "hall_e") and a1.purpose == "explore"
    (upd,) = d.updates("b")
    assert isinstance(upd, PlanUpdate) and upd.supersedes == b1.decision and upd.reason == "route_changed"
    # B now checks the lab door first: 30 + 0.5*20 + 0.5*40 = 60
    assert upd.action.path == ("lobby", "hall_w", "hall_e") and upd.action.purpose == "explore"
    assert upd.action.expected_cost == 60 and upd.action.knowledge_version == 2
    assert d.updates("c") == []  # C's route cannot change: not disturbed
    # B, already at hall_w on its old route, asks: the rest of the new route, not the storage
    b2 = action(d, "b", "hall_w")
    assert b2.path == ("hall_w", "hall_e") and b2.expected_cost == 50
    assert action(d, "b", "hall_e", lab_door=True).path == ("hall_e", "lab")
    assert action(d, "b", "lab").kind == "arrived"
    assert d.engine.status().agents[1].replans == 1


def test_agents_without_sharing_ignore_others() -> None:
    d = office()
    assign(d, "b", "lobby", "lab", share=False)
    b1 = action(d, "b", "lobby", yard_gate=False)
    d.publish("a", SwitchReport("storage-door", False, map="office"))
    assert d.updates("b") == []
    assert action(d, "b", "hall_w").path == b1.path[1:]


def test_a_discovery_that_proves_the_goal_unreachable_stops_the_agent() -> None:
    d = trap()
    a = action_of(d, "r", "a", obs(s2=False))
    assert a.path == ("a", "b")
    d.publish("scout", SwitchReport("s1", False, map="t"))
    (u,) = d.updates("r")
    assert isinstance(u, PlanUpdate) and u.action.kind == "unreachable" and u.action.state == "unreachable"
    assert d.engine.state_of("r") is TaskState.UNREACHABLE


def test_under_latest_an_unreachable_task_stays_ended_when_a_door_reopens() -> None:
    """``unreachable`` is terminal: with doors that change (``latest``) a door reopening later
    does not revive the task (the agent is not told; it asks and hears ``unreachable``); the
    agent assigns again and is planned with what is known now."""
    d = SyncDriver(config=EngineConfig(conflict_policy="latest"))
    d.load("t", TRAP.spec)
    assert isinstance(d.request("r", AssignTask("t", "a", "c")), TaskAssigned)
    assert action_of(d, "r", "a", obs(s2=False)).path == ("a", "b")
    d.publish("scout", SwitchReport("s1", False, map="t"))  # both ways to c closed
    assert d.engine.state_of("r") is TaskState.UNREACHABLE
    d.updates("r")  # (the unreachable update)
    d.publish("scout", SwitchReport("s1", True, map="t", at="b"))  # s1 reopens (replaces: latest)
    known = {st.switch: st.open for st in d.engine.knowledge_snapshot("t").switches}
    assert known == {"s1": True, "s2": False}
    assert d.updates("r") == [] and d.engine.state_of("r") is TaskState.UNREACHABLE
    assert action_of(d, "r", "b", ()).kind == "unreachable"
    assert isinstance(d.request("r", AssignTask("t", "b", "c")), TaskAssigned)
    assert action_of(d, "r", "b", ()).path == ("b", "c")


def test_a_request_applied_twice_changes_nothing_the_agent_sees() -> None:
    """What a retry after a failover does (planner_svc.client._get: the next leader has the
    request from the log and applies it again): the same assignment again is the same task
    under a new id and the same plan; the same next-action again is a re-ask, answered with
    the same route."""
    d = office()
    first = d.request("r1", AssignTask("office", "lobby", "lab"))
    again = d.request("r1", AssignTask("office", "lobby", "lab"))
    assert isinstance(first, TaskAssigned) and isinstance(again, TaskAssigned)
    assert again.task == first.task + 1 and d.engine.state_of("r1") is TaskState.ACTIVE
    assert (again.summary.expected_cost, again.summary.p_success) == (
        first.summary.expected_cost,
        first.summary.p_success,
    )
    a1 = action(d, "r1", "lobby", yard_gate=True)
    a2 = action(d, "r1", "lobby", yard_gate=True)
    assert (a2.path, a2.purpose, a2.expected_cost, a2.task) == (
        a1.path,
        a1.purpose,
        a1.expected_cost,
        a1.task,
    )


# --------------------------------------------------------------------------- queues and jobs


def test_requests_wait_for_the_plan_in_order() -> None:
    d = office(auto_plan=False)
    assert d.request("r1", AssignTask("office", "lobby", "lab")) is None
    rid_assign = d.last_rid
    assert d.request("r1", NextAction("lobby", obs(yard_gate=True))) is None
    rid_next = d.last_rid
    assert d.engine.state_of("r1") is TaskState.PLANNING and len(d.jobs) == 1
    outs = d.finish()
    replies = [o for o in outs if isinstance(o, SendReply)]
    assert [r.rid for r in replies] == [rid_assign, rid_next]
    assert isinstance(replies[1].answer, Action) and replies[1].answer.path == ("lobby", "yard")


def test_a_plan_made_on_old_knowledge_is_not_used() -> None:
    d = office(auto_plan=False)
    d.request("r1", AssignTask("office", "lobby", "lab"))
    d.publish("a", SwitchReport("fire-door", False, map="office"))  # while r1's plan is computed
    outs = d.finish()
    done = [o for o in outs if isinstance(o, PlanDone)]
    assert [x.used for x in done] == [False] and done[0].note == "knowledge changed meanwhile"
    (again,) = [o for o in outs if isinstance(o, StartPlan)]
    assert again.known_closed == ("fire-door",) and again.knowledge_version == 1
    outs = d.finish()
    (reply,) = [o for o in outs if isinstance(o, SendReply)]
    assert isinstance(reply.answer, TaskAssigned) and reply.answer.summary.knowledge_version == 1
    # with the fire door closed the yard is no use (15 + 25 + 20 + 10 = 70): check the storage door
    # first whatever the gate: 30 + 0.8*20 + 0.2*(40 + 0.5*20 + 0.5*40) = 60
    assert reply.answer.summary.expected_cost == pytest.approx(60)


def test_cancel_answers_waiting_requests_and_drops_the_plan() -> None:
    d = office(auto_plan=False)
    d.request("r1", AssignTask("office", "lobby", "lab"))
    rid = d.last_rid
    c = d.request("r1", CancelTask("changed my mind"))
    assert isinstance(c, TaskCancelled) and c.state == "cancelled"
    assert error(d.answer(rid)) == "no_active_task"
    outs = d.finish()
    assert [(type(o).__name__, getattr(o, "used", None)) for o in outs] == [("PlanDone", False)]
    c2 = d.request("r1", CancelTask())
    assert isinstance(c2, TaskCancelled) and c2.state == "cancelled"  # idempotent


def test_a_new_assignment_supersedes_the_old_task() -> None:
    d = office(auto_plan=False)
    d.request("r1", AssignTask("office", "lobby", "lab"))
    old = d.last_rid
    d.request("r1", AssignTask("office", "lobby", "stairs"))
    assert error(d.answer(old)) == "no_active_task"
    assert "superseded" in d.answer(old).message  # type: ignore[union-attr]
    d.finish(), d.finish()
    a = d.answer(d.last_rid)
    assert isinstance(a, TaskAssigned) and a.task == 2
    assert error(d.request("r1", NextAction("lobby", obs(yard_gate=True), task=1))) == "stale_task"


def test_plans_are_cached_across_agents() -> None:
    d = office()
    assign(d, "a", "lobby", "lab")
    assign(d, "b", "lobby", "lab")
    done = [o for outs in d.outputs for o in outs if isinstance(o, PlanDone)]
    assert [x.cached for x in done] == [False, True]
    assert sum(isinstance(o, StartPlan) for outs in d.outputs for o in outs) == 1


def test_status_reports_agents_in_order() -> None:
    d = office()
    assign(d, "zed", "lobby", "lab")
    assign(d, "amy", "hall_e", "lobby")
    s = d.engine.status()
    assert [a.agent for a in s.agents] == ["amy", "zed"]
    assert s.maps[0].map == "office" and s.maps[0].switches == 4 and s.jobs_running == 0
    snap = d.engine.knowledge_snapshot("office")
    assert snap.version == 0 and snap.switches == ()
    assert d.engine.map_document("office").spec == OFFICE.spec


def test_knowledge_updates_are_published_once_per_change() -> None:
    d = office()
    assign(d, "r1", "lobby", "lab")
    outs = d.request("r1", NextAction("lobby", obs(yard_gate=True)))
    ks = [o.update for o in d.outputs[-1] if isinstance(o, SendKnowledge)]
    assert isinstance(outs, Action)
    assert ks == [KnowledgeUpdate("office", 1, ks[0].changed)] and ks[0].changed[0].source == "r1"
    d.request("r1", NextAction("lobby", obs(yard_gate=True)))  # duplicate: nothing published
    assert not [o for o in d.outputs[-1] if isinstance(o, SendKnowledge)]


def test_events_and_outputs_are_plain_records() -> None:
    from planner_svc.messages import EVENT_DECODER, OUTPUT_DECODER, encode

    d = office()
    assign(d, "r1", "lobby", "lab")
    action(d, "r1", "lobby", yard_gate=True)
    for e in d.events:
        assert EVENT_DECODER.decode(encode(e)) == e
    for outs in d.outputs:
        for o in outs:
            assert OUTPUT_DECODER.decode(encode(o)) == o
    assert isinstance(d.events[1], Inbound)


@pytest.mark.parametrize("seed", range(40))
def test_random_maps_realise_the_announced_cost(seed: int) -> None:
    """Seeded random small U-graphs (``tests/randmaps.py``: directed switches, parallel
    connections, p_open of 0 or 1, start == goal, cut-off goals): the engine's answers, followed
    in every world, realise the announced expected cost; a walk that stops as unreachable stops
    where the world really offers no way to the goal."""
    from planner_svc.fleet.sim import worlds
    from tests.randmaps import random_case

    case = random_case(seed)
    g = case.graph
    start, goal = case.start_id, case.goal_id
    d = SyncDriver()
    d.load("m", g.spec)
    total = 0.0
    announced = None
    for i, (p, w) in enumerate(worlds(g)):
        a = d.request(f"w{i}", AssignTask("m", start, goal, share=False))
        assert isinstance(a, TaskAssigned), (a, case)
        announced = a.summary.expected_cost
        res = walk(lambda at, o, agent=f"w{i}": action_of(d, agent, at, o), w, start)
        if res.outcome == "unreachable":
            assert w.distance(res.visited[-1], goal) == float("inf"), case
        else:
            assert res.outcome == "arrived" and res.visited[-1] == goal, case
        total += p * res.cost
    assert announced is not None
    assert total == pytest.approx(announced, rel=1e-9, abs=1e-9), case


def test_an_outcome_that_is_not_the_jobs_is_recomputed_and_said() -> None:
    """A caller bug (the service handing a job another job's result) must not leave the agent
    waiting forever: the engine says so and computes the job itself."""
    from planner_svc.planning.base import Decision

    d = office(auto_plan=False)
    assert d.request("r1", AssignTask("office", "lobby", "lab")) is None
    rid = d.last_rid
    (job,) = d.jobs
    wrong = Decision("arrived", (0,), 0.0, 0.0, 1.0)
    outs = d.engine.apply(PlanFinished(d.now(), job), wrong)
    assert [o.code for o in outs if isinstance(o, Logged)] == ["internal"]
    (reply,) = [o for o in outs if isinstance(o, SendReply) and o.rid == rid]
    assert isinstance(reply.answer, TaskAssigned)
    assert reply.answer.summary.expected_cost == pytest.approx(44.95)


def _decide_job_waiting() -> tuple[SyncDriver, int, int]:
    """B asked at the lobby; its decision (hop planner: a job) is being computed."""
    d = SyncDriver(Engine(EngineConfig()))  # raise_internal false, as in the service
    d.load("office", OFFICE.spec)
    d.request("b", AssignTask("office", "lobby", "lab", planner="hop"))
    d.auto_plan = False
    assert d.request("b", NextAction("lobby", obs(yard_gate=True))) is None
    (job,) = d.jobs
    return d, d.last_rid, job


def test_a_decision_for_another_configuration_is_not_used() -> None:
    from planner_svc.planning.base import Decision

    d, rid, job = _decide_job_waiting()
    hw, he = OFFICE.vertex("hall_w"), OFFICE.vertex("hall_e")
    outs = d.engine.apply(PlanFinished(d.now(), job), Decision("goal", (hw, he), 20.0, 20.0, 1.0))
    assert [o.code for o in outs if isinstance(o, Logged)] == ["internal"]
    (reply,) = [o.answer for o in outs if isinstance(o, SendReply) and o.rid == rid]
    fresh, _, job2 = _decide_job_waiting()  # the same job, left to the engine to run
    done = fresh.engine.apply(PlanFinished(fresh.now(), job2))
    (own,) = [o.answer for o in done if isinstance(o, SendReply)]
    assert isinstance(reply, Action) and isinstance(own, Action) and reply.at == "lobby"
    assert (reply.kind, reply.path, reply.expected_cost) == (own.kind, own.path, own.expected_cost)


def test_a_decision_that_fails_its_checks_answers_the_request_with_the_error() -> None:
    from planner_svc.planning.base import Decision

    d, rid, job = _decide_job_waiting()
    lobby, hw = OFFICE.vertex("lobby"), OFFICE.vertex("hall_w")
    outs = d.engine.apply(PlanFinished(d.now(), job), Decision("goal", (lobby, hw), 99.0, 99.0, 1.0))
    (reply,) = [o.answer for o in outs if isinstance(o, SendReply) and o.rid == rid]
    assert isinstance(reply, ErrorReply) and reply.code == "internal"
    again = d.request("b", NextAction("lobby", obs(yard_gate=True)))  # and the agent can go on
    assert again is None or isinstance(again, Action)
    while d.jobs:
        d.finish()
    assert isinstance(d.answer(d.last_rid), Action)
