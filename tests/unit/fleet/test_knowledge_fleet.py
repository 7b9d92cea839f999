"""Shared knowledge in the fleet engine: who replans, who is told, what is recorded.

Office map (``planner_svc/examples/office.json``): lobby - hall_w 10, hall_w - hall_e 20,
hall_w - storage 20, hall_e - stairs 10, stairs - workshop 20, workshop - lab 10, yard - stairs 25;
switches lab-door (hall_e - lab 20, p 0.5), storage-door (storage - lab 20, p 0.8), yard-gate
(lobby - yard 15, p 0.7), fire-door (yard -> workshop 10, p 0.9).  Expected costs below are
worked out by hand from these numbers.
"""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    EVENT_DECODER,
    Action,
    AssignTask,
    ErrorReply,
    KnowledgeUpdate,
    Logged,
    NextAction,
    Notice,
    PlanDone,
    PlanUpdate,
    SendKnowledge,
    SendReply,
    SwitchObs,
    SwitchReport,
    TaskAssigned,
    encode,
)
from planner_svc.model import load_map, validate
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")


def office(policy: str = "first", **kw: Any) -> SyncDriver:
    d = SyncDriver(config=EngineConfig(conflict_policy=policy), **kw)
    d.load("office", OFFICE.spec)
    return d


def obs(**status: bool) -> tuple[SwitchObs, ...]:
    return tuple(SwitchObs(k.replace("_", "-"), v) for k, v in status.items())


def assign(d: SyncDriver, agent: str, start: str, goal: str) -> TaskAssigned:
    a = d.request(agent, AssignTask("office", start, goal))
    assert isinstance(a, TaskAssigned), a
    return a


def act(d: SyncDriver, agent: str, at: str, o: tuple[SwitchObs, ...] = ()) -> Action:
    a = d.request(agent, NextAction(at, o))
    assert isinstance(a, Action), a
    return a


def uses(path: tuple[str, ...], u: str, v: str) -> bool:
    return any({a, b} == {u, v} for a, b in itertools.pairwise(path))


def test_a_closed_switch_found_by_a_on_bs_route_reroutes_b_without_b_observing_it() -> None:
    """The issue's check: B plans through the storage door; A finds it closed; B gets a plan
    update, and B's next answer avoids the door although B never saw it.  C, whose plan
    cannot change, hears nothing."""
    d = office()
    assign(d, "b", "lobby", "lab")
    b1 = act(d, "b", "lobby", obs(yard_gate=False))
    assert b1.path == ("lobby", "hall_w", "storage") and b1.purpose == "explore"
    assign(d, "c", "stairs", "lobby")
    assert act(d, "c", "stairs").path == ("stairs", "hall_e", "hall_w", "lobby")
    assign(d, "a", "storage", "hall_w")
    act(d, "a", "storage", obs(storage_door=False))
    (u,) = d.updates("b")
    assert isinstance(u, PlanUpdate) and u.supersedes == b1.decision and u.reason == "route_changed"
    assert u.action.path == ("lobby", "hall_w", "hall_e") and u.action.knowledge_version == 2
    assert u.action.expected_cost == pytest.approx(30 + 0.5 * 20 + 0.5 * 40)
    assert d.updates("c") == []
    b2 = act(d, "b", "hall_w")  # no observations from B: the door's status came from A
    assert b2.path == ("hall_w", "hall_e") and not uses(b2.path, "storage", "lab")
    b3 = act(d, "b", "hall_e", obs(lab_door=False))
    assert b3.path == ("hall_e", "stairs", "workshop", "lab") and b3.purpose == "goal"
    snap = d.engine.knowledge_snapshot("office")
    door = next(s for s in snap.switches if s.switch == "storage-door")
    assert (door.open, door.source, door.at) == (False, "a", "storage")


def _lab_door_known_open(policy: str) -> tuple[SyncDriver, Action]:
    """B at hall_w heading for the lab through the lab door, which a scout reported open;
    D on its way from the lobby to the stairs."""
    d = office(policy)
    d.publish("scout", SwitchReport("lab-door", True, map="office", at="hall_e", time_ns=5))
    assign(d, "b", "hall_w", "lab")
    b1 = act(d, "b", "hall_w")
    assert b1.path == ("hall_w", "hall_e", "lab") and b1.expected_cost == 40
    assign(d, "d", "lobby", "stairs")
    assert act(d, "d", "lobby", obs(yard_gate=False)).path == ("lobby", "hall_w", "hall_e", "stairs")
    return d, b1


def test_latest_policy_applies_a_contradiction_and_replans_the_agents_it_affects() -> None:
    d, b1 = _lab_door_known_open("latest")
    outs = d.publish("c", SwitchReport("lab-door", False, map="office", at="lab"))
    (log,) = [o for o in outs if isinstance(o, Logged)]
    assert log.code == "knowledge_conflict" and "replacing the record of 'scout'" in log.message
    (k,) = [o.update for o in outs if isinstance(o, SendKnowledge)]
    assert k.version == 3 and [(s.switch, s.open, s.source) for s in k.changed] == [("lab-door", False, "c")]
    (u,) = d.updates("b")
    assert isinstance(u, PlanUpdate) and u.supersedes == b1.decision
    # lab door closed: try the storage door, 20 + 0.8 * 20 + 0.2 * (20 + 60) = 52
    assert u.action.path == ("hall_w", "storage") and u.action.expected_cost == pytest.approx(52)
    assert d.updates("d") == []  # replanned (its plan rested on the old status) but unchanged
    snap = d.engine.knowledge_snapshot("office")
    (c,) = snap.recent_conflicts
    assert (snap.policy, snap.conflicts, c.outcome, c.source, c.known_source, c.version) == (
        "latest",
        1,
        "applied",
        "c",
        "scout",
        3,
    )


def test_first_policy_keeps_the_status_tells_the_reporter_and_disturbs_nobody() -> None:
    d, _ = _lab_door_known_open("first")
    outs = d.publish("c", SwitchReport("lab-door", False, map="office", at="lab"))
    assert not [o for o in outs if isinstance(o, SendKnowledge)]
    (n,) = d.updates("c")
    assert isinstance(n, Notice) and n.code == "knowledge_conflict" and "'scout'" in n.message
    assert d.updates("b") == [] and d.updates("d") == []
    snap = d.engine.knowledge_snapshot("office")
    assert snap.version == 2 and snap.conflicts == 1
    assert [(c.outcome, c.switch, c.reported) for c in snap.recent_conflicts] == [("kept", "lab-door", False)]


def test_first_policy_refuses_a_contradicting_observation_and_records_it() -> None:
    d, _ = _lab_door_known_open("first")
    a = d.request("b", NextAction("hall_e", obs(lab_door=False)))
    assert isinstance(a, ErrorReply) and a.code == "knowledge_conflict"
    snap = d.engine.knowledge_snapshot("office")
    assert snap.conflicts == 1 and snap.recent_conflicts[0].source == "b"
    assert next(s for s in snap.switches if s.switch == "lab-door").open is True


def test_latest_policy_replans_the_requester_who_sees_the_change() -> None:
    d, _ = _lab_door_known_open("latest")
    b2 = act(d, "b", "hall_e", obs(lab_door=False))  # B finds the door shut after all
    assert b2.path == ("hall_e", "stairs", "workshop", "lab") and b2.expected_cost == 40
    assert d.engine.knowledge_snapshot("office").recent_conflicts[0].outcome == "applied"
    assert act(d, "b", "lab").kind == "arrived"


def test_latest_policy_ignores_a_stale_report_of_the_same_source() -> None:
    d = office("latest")
    d.publish("r1", SwitchReport("yard-gate", False, map="office", at="lobby", time_ns=100))
    d.publish("r1", SwitchReport("yard-gate", True, map="office", at="lobby", time_ns=50))
    (n,) = d.updates("r1")
    assert isinstance(n, Notice) and "made later" in n.message
    snap = d.engine.knowledge_snapshot("office")
    assert snap.version == 1 and snap.switches[0].open is False
    assert snap.recent_conflicts[0].outcome == "stale"


def test_an_expired_status_is_forgotten_published_and_replanned_around() -> None:
    d = office()
    d.publish("scout", SwitchReport("fire-door", False, map="office", at="yard", ttl_ns=5_000))
    expires = d.engine.knowledge_snapshot("office").switches[0].expires_ns
    assign(d, "r", "lobby", "lab")
    r1 = act(d, "r", "lobby", obs(yard_gate=True))
    # the yard is no use; west through storage and east along the hall both cost 30 to the next
    # door and 60 in expectation (a tie, which the exact search may break either way)
    assert r1.path in (("lobby", "hall_w", "storage"), ("lobby", "hall_w", "hall_e"))
    assert r1.path_cost == 30 and r1.expected_cost == 60
    outs: list[Any] = []
    while d._time < (expires or 0):
        outs = d.load("office", OFFICE.spec)  # any event moves time on
    (k,) = [o.update for o in outs if isinstance(o, SendKnowledge)]
    assert k == KnowledgeUpdate("office", 3, (), ("fire-door",))
    (u,) = d.updates("r")
    # the fire door may be open again: 15 + 0.9 * 20 + 0.1 * 55 = 38.5 through the yard
    assert isinstance(u, PlanUpdate) and u.action.path == ("lobby", "yard") and u.action.expected_cost == 38.5
    assert d.engine.knowledge_snapshot("office").switches[0].switch == "yard-gate"


def test_a_reobservation_keeps_a_changeable_status_alive() -> None:
    d = office()
    assign(d, "r", "hall_e", "stairs")
    act(d, "r", "hall_e", (SwitchObs("lab-door", True, ttl_ns=3_000),))
    first = d.engine.knowledge_snapshot("office").switches[0].expires_ns
    act(d, "r", "hall_e", (SwitchObs("lab-door", True, ttl_ns=3_000),))  # a duplicate that refreshes
    snap = d.engine.knowledge_snapshot("office")
    assert snap.version == 1 and (snap.switches[0].expires_ns or 0) > (first or 0)


def test_a_plan_computed_while_a_status_changed_is_not_used() -> None:
    d = office("latest", auto_plan=False)
    d.publish("scout", SwitchReport("lab-door", True, map="office", at="hall_e"))
    d.request("b", AssignTask("office", "hall_w", "lab"))
    d.publish("c", SwitchReport("lab-door", False, map="office", at="lab"))  # while B's plan runs
    outs = d.finish()
    (done,) = [o for o in outs if isinstance(o, PlanDone)]
    assert not done.used and done.note == "knowledge changed meanwhile"
    outs = d.finish()
    (reply,) = [o.answer for o in outs if hasattr(o, "answer")]
    assert isinstance(reply, TaskAssigned) and reply.summary.knowledge_version == 2
    # lab door closed, yard gate unknown: the storage door first, then (if shut) back to hall_w
    # and through the yard, 10 + 0.7 * (15 + 0.9 * 20 + 0.1 * 55) + 0.3 * 70 = 57.95, beats 60:
    # 20 + 0.8 * 20 + 0.2 * (20 + 57.95) = 51.59
    assert reply.summary.expected_cost == pytest.approx(51.59)


def test_runs_with_conflicts_and_lifetimes_replay_byte_for_byte() -> None:
    d, _ = _lab_door_known_open("latest")
    d.publish("c", SwitchReport("lab-door", False, map="office", at="lab", ttl_ns=4_000))
    act(d, "b", "hall_w")
    act(d, "b", "storage", obs(storage_door=True))
    for _ in range(6):
        d.load("office", OFFICE.spec)
    kinds = {type(o).__name__ for outs in d.outputs for o in outs}
    assert {"Logged", "SendKnowledge", "SendUpdate"} <= kinds
    assert any(isinstance(o, SendKnowledge) and o.update.expired for outs in d.outputs for o in outs), (
        "the lab door's status expired"
    )
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]
    cfg = EngineConfig(conflict_policy="latest")
    assert output_bytes(replay(events, cfg)) == output_bytes(d.outputs)
    assert output_bytes(replay(events)) != output_bytes(d.outputs)  # the policy matters


def test_an_unknown_conflict_policy_is_an_invalid_request() -> None:
    with pytest.raises(InvalidRequest, match="conflict policy"):
        Engine(EngineConfig(conflict_policy="loudest"))


def test_reaching_the_end_of_an_old_route_while_its_replacement_is_planned() -> None:
    """B walks its route to the storage door while the replan caused by A's discovery (made
    from where B last asked, the lobby) is still running.  The new plan never issued B's route,
    so at its end B gets a fresh plan from where it stands, not an empty move.  (Found by the
    recorded multi-agent integration test, where this interleaving happens under load.)"""
    d = office()
    assign(d, "b", "lobby", "lab")
    b1 = act(d, "b", "lobby", obs(yard_gate=False))
    assert b1.path == ("lobby", "hall_w", "storage")
    assign(d, "a", "storage", "hall_w")
    d.auto_plan = False
    d.publish("a", SwitchReport("storage-door", False, map="office", at="storage"))
    assert len(d.jobs) == 1  # B's replan from the lobby
    assert d.request("b", NextAction("storage", obs(storage_door=False))) is None  # waits
    outs = d.finish()
    assert not [o for o in outs if isinstance(o, SendReply)]  # a plan from the lobby is no answer here
    outs = d.finish()  # the plan from the storage room
    (reply,) = [o for o in outs if isinstance(o, SendReply)]
    b2 = reply.answer
    assert isinstance(b2, Action) and b2.kind == "move"
    # door closed, yard gate closed: 20 + 20 to hall_e, then the lab door 20 or round by the stairs 40
    assert b2.path == ("storage", "hall_w", "hall_e")
    assert b2.expected_cost == pytest.approx(40 + 0.5 * 20 + 0.5 * 40)


def test_a_waiting_request_whose_statuses_expire_is_answered_not_dropped() -> None:
    """B asks at hall_e (seeing the lab door open, as a scout reported it with a lifetime)
    while its plan is still being made; the scout's record expires before the plan is ready.
    B's request is answered ``observations_missing`` (it must look again), never left
    unanswered; asked again with its observation, it gets a move.  (Found by the random
    interleavings in test_fleet_interleavings.py: the request used to be lost.)"""
    d = office()
    d.auto_plan = False
    d.publish("scout", SwitchReport("lab-door", True, map="office", at="hall_e", ttl_ns=3_000))
    assert d.request("b", AssignTask("office", "hall_e", "workshop")) is None
    rid_assign = d.last_rid
    assert d.request("b", NextAction("hall_e", obs(lab_door=True))) is None  # waits for the plan
    rid_next = d.last_rid
    d.publish("c", SwitchReport("yard-gate", True, map="office"))  # time passes: the lifetime ends
    for _ in range(5):
        if not d.jobs:
            break
        d.finish()
    assert isinstance(d.answer(rid_assign), TaskAssigned)
    err = d.answer(rid_next)
    assert isinstance(err, ErrorReply) and err.code == "observations_missing" and "lab-door" in err.message
    again = act(d, "b", "hall_e", obs(lab_door=True))
    assert again.kind == "move" and again.at == "hall_e"


def _answers(d: SyncDriver) -> dict[int, list[str]]:
    """Every request's replies (kind or error code), to see that each got exactly one."""
    got: dict[int, list[str]] = {}
    for outs in d.outputs:
        for o in outs:
            if isinstance(o, SendReply):
                a = o.answer
                got.setdefault(o.rid, []).append(a.code if isinstance(a, ErrorReply) else type(a).__name__)
    return got


def test_a_replan_from_the_plan_cache_supersedes_a_running_decision() -> None:
    """B's decision (hop planner: decisions are jobs) is being computed when the fire door's
    lifetime ends; the replan that follows comes from the plan cache.  The running decision is
    superseded (it used to stay in charge, and its stale path dropped B's request)."""
    d = office()
    d.publish("scout", SwitchReport("yard-gate", True, map="office", at="lobby"))
    d.request("b", AssignTask("office", "lobby", "lab", planner="hop"))  # (lobby, {yard-gate}) cached
    d.publish("scout", SwitchReport("fire-door", True, map="office", ttl_ns=4_000))
    d.auto_plan = False
    assert d.request("b", NextAction("lobby", obs(yard_gate=True))) is None  # a decide job
    rid = d.last_rid
    d.now(), d.now()  # the fire door's lifetime ends before the decision comes back
    while d.jobs:
        d.finish()
    assert _answers(d)[rid] == ["Action"]
    assert not [o for outs in d.outputs for o in outs if isinstance(o, Logged) and o.code == "internal"]


def test_a_decision_computed_before_the_agents_own_report_is_not_used() -> None:
    """An agent planning with its own observations (share false, policy latest) reports the
    lab door closed while the decision it asked for, made with the door open, is computed:
    the request is answered afresh, through the stairs, as far as the workshop: the fire door
    ends there, unknown to B, so the decision ends where it becomes visible (issue 19)."""
    d = office("latest")
    d.request("b", AssignTask("office", "hall_e", "lab", planner="hop", share=False))
    d.auto_plan = False
    assert d.request("b", NextAction("hall_e", obs(lab_door=True))) is None
    rid = d.last_rid
    d.publish("b", SwitchReport("lab-door", False, at="hall_e"))
    while d.jobs:
        d.finish()
    (reply,) = [o.answer for outs in d.outputs for o in outs if isinstance(o, SendReply) and o.rid == rid]
    assert isinstance(reply, Action) and reply.path == ("hall_e", "stairs", "workshop")


LINE = validate(
    {
        "name": "line",
        "vertices": [{"id": v} for v in ("a", "b", "c", "goal")],
        "edges": [{"from": "a", "to": "b", "weight": 1}, {"from": "c", "to": "goal", "weight": 1}],
        "switches": [{"id": "door", "from": "b", "to": "c", "p_open": 0.5, "weight": 1}],
    }
)


def test_unreachable_from_where_the_agent_asked_does_not_end_a_task_it_may_have_walked_on_from() -> None:
    """X was sent a -> b -> c -> goal through a door reported open with a lifetime.  After the
    lifetime ends someone finds the door closed: from a the goal is now unreachable, but X may
    be past the door.  X is told (an update from a), the task is not ended, and at c it gets
    the rest of the way.  (In a world whose doors never change, such an update ends the task:
    test_fleet_engine.py::test_a_discovery_that_proves_the_goal_unreachable_stops_the_agent.)"""
    d = SyncDriver()
    d.load("line", LINE)
    d.publish("scout", SwitchReport("door", True, map="line", ttl_ns=5_000))
    d.request("x", AssignTask("line", "a", "goal"))
    first = d.request("x", NextAction("a"))
    assert isinstance(first, Action) and first.path == ("a", "b", "c", "goal")
    for _ in range(3):
        d.now()
    d.publish("y", SwitchReport("door", False, map="line", at="b"))
    (u,) = d.updates("x")
    assert isinstance(u, PlanUpdate) and u.action.kind == "unreachable" and u.action.at == "a"
    assert u.action.state == "active"
    at_c = d.request("x", NextAction("c"))
    assert isinstance(at_c, Action) and at_c.kind == "move" and at_c.path == ("c", "goal")
    back_at_a = SyncDriver()  # the same, but X had not moved: asking at a ends the task
    back_at_a.load("line", LINE)
    back_at_a.publish("scout", SwitchReport("door", True, map="line", ttl_ns=5_000))
    back_at_a.request("x", AssignTask("line", "a", "goal"))
    back_at_a.request("x", NextAction("a"))
    for _ in range(3):
        back_at_a.now()
    back_at_a.publish("y", SwitchReport("door", False, map="line", at="b"))
    at_a = back_at_a.request("x", NextAction("a"))
    assert isinstance(at_a, Action) and at_a.kind == "unreachable" and at_a.state == "unreachable"


def test_an_agent_that_walked_on_while_waiting_is_answered_where_it_stands() -> None:
    """X asks at b and, while that waits for a replan, walks on through the door and asks at c
    and at its goal; the door closes behind it (policy latest).  The requests at b and c are
    ``superseded`` (error replies: X is not there any more), the one at the goal is ``arrived``
    (it used to be 'unreachable', worked out from b, for all three)."""
    d = SyncDriver(config=EngineConfig(conflict_policy="latest"))
    d.load("line", LINE)
    d.publish("scout", SwitchReport("door", True, map="line", ttl_ns=5_000))
    d.request("x", AssignTask("line", "a", "goal"))
    assert d.request("x", NextAction("a")).path == ("a", "b", "c", "goal")  # type: ignore[union-attr]
    d.auto_plan = False
    for _ in range(5):
        d.now()  # the door's lifetime ends: X is replanned from a (held)
    d.publish("scout", SwitchReport("door", True, map="line"))  # seen open again
    assert d.request("x", NextAction("b", obs(door=True))) is None
    rid_b = d.last_rid
    d.publish("y", SwitchReport("door", False, map="line", at="b"))  # closed behind X
    assert d.request("x", NextAction("c", obs(door=False))) is None
    rid_c = d.last_rid
    assert d.request("x", NextAction("goal")) is None
    rid_goal = d.last_rid
    while d.jobs:
        d.finish()
    got = _answers(d)
    assert got[rid_b] == ["superseded"] and got[rid_c] == ["superseded"] and got[rid_goal] == ["Action"]
    at_goal = d.answer(rid_goal)
    assert isinstance(at_goal, Action) and at_goal.kind == "arrived" and at_goal.state == "arrived"


FORK = validate(
    {
        "name": "fork",
        "vertices": [{"id": v} for v in ("a", "b", "c", "d", "goal")],
        "edges": [
            {"from": "a", "to": "b", "weight": 1},
            {"from": "b", "to": "c", "weight": 1},
            {"from": "b", "to": "d", "weight": 5},
            {"from": "d", "to": "goal", "weight": 5},
        ],
        "switches": [{"id": "door", "from": "c", "to": "goal", "p_open": 0.5, "weight": 1}],
    }
)


def test_a_retry_where_the_agent_waits_is_not_position_inconsistent() -> None:
    """Requests at b and then c wait (X walked on); answering b's used to narrow X's allowed
    positions to the route from b, so a retry at c, where X was still waiting, was refused."""
    d = SyncDriver()
    d.load("fork", FORK)
    d.publish("scout", SwitchReport("door", True, map="fork", ttl_ns=5_000))
    d.request("x", AssignTask("fork", "a", "goal"))
    assert d.request("x", NextAction("a")).path == ("a", "b", "c", "goal")  # type: ignore[union-attr]
    d.auto_plan = False
    for _ in range(5):
        d.now()  # the door's lifetime ends: X is replanned from a (held)
    assert d.request("x", NextAction("b")) is None
    rid_b = d.last_rid
    assert d.request("x", NextAction("c", obs(door=False))) is None
    rid_c = d.last_rid
    d.finish()
    retry = d.request("x", NextAction("c", obs(door=False)))
    while d.jobs:
        d.finish()
    got = _answers(d)
    assert got[rid_b] == ["superseded"] and got[rid_c] == ["Action"]
    if retry is None:
        retry = d.answer(d.last_rid)
    assert isinstance(retry, Action) and retry.path == ("c", "b", "d", "goal")
