"""Learning, expiry and replanning on their own (:mod:`planner_svc.fleet.learning`), and the
roster's idle rule (:mod:`planner_svc.fleet.roster`).

Each piece is built on a bare :class:`~planner_svc.fleet.context.Context` with a tiny map
written here, and the replanning hook is a recorder: which agents are replanned, in which
order, and what is published are written out by hand from the modules' contracts.

The map: ``a`` with switch ``s1`` to ``b`` and switch ``s2`` to ``c``, and a certain edge
``b``-``c``.  Switch indices follow the file order (``s1`` is 0, ``s2`` is 1).
"""

from __future__ import annotations

import json

import pytest

from planner_svc.errors import InvalidObservation, KnowledgeConflict, UnknownSwitch
from planner_svc.fleet.context import Context
from planner_svc.fleet.jobs import EngineConfig, JobReason
from planner_svc.fleet.knowledge import SharedKnowledge
from planner_svc.fleet.learning import Learning, check_conflicts, holds, observations, reported, ttls
from planner_svc.fleet.records import AgentTask, MapEntry, PlanRec
from planner_svc.fleet.roster import Roster
from planner_svc.fleet.states import TaskState
from planner_svc.messages import KnowledgeUpdate, Logged, PlanSummary, SendKnowledge, SwitchObs, SwitchReport
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.mapfile import loads_map

MAP = {
    "vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
    "edges": [{"from": "b", "to": "c", "weight": 1}],
    "switches": [
        {"id": "s1", "from": "a", "to": "b", "p_open": 0.5, "weight": 1},
        {"id": "s2", "from": "a", "to": "c", "p_open": 0.5, "weight": 1},
    ],
}
A, B, C = 0, 1, 2
S1, S2 = 0, 1
SUMMARY = PlanSummary(plan=1, planner="exact", status="solved", origin="a", knowledge_version=0)


def _entry(policy: str = "latest") -> MapEntry:
    g = loads_map(json.dumps(MAP))
    return MapEntry("m", g, SharedKnowledge(g, policy), {s.id: s.index for s in g.switches})


def _task(
    agent: str, *, accounted: int = 0, share: bool = True, state: TaskState = TaskState.ACTIVE
) -> AgentTask:
    t = AgentTask(
        agent=agent,
        task_id=1,
        map_id="m",
        start=A,
        goal=C,
        planner="exact",
        seed=0,
        budget=10,
        share=share,
        state=state,
        pos=B,
    )
    t.plan = PlanRec(1, None, A, accounted, SUMMARY, {})
    return t


class Fleet:
    """A context with map ``m``, a roster and a learning piece whose replans are recorded."""

    def __init__(self, policy: str = "latest", idle: int = 0) -> None:
        self.ctx = Context(EngineConfig(agent_idle_ns=idle))
        self.m = _entry(policy)
        self.ctx.maps["m"] = self.m
        self.roster = Roster(self.ctx)
        self.replans: list[tuple[str, int, JobReason]] = []
        self.learning = Learning(self.ctx, self.roster, replan=self._replan)

    def _replan(self, task: AgentTask, origin: int, reason: JobReason) -> None:
        self.replans.append((task.agent, origin, reason))

    def add(self, task: AgentTask) -> AgentTask:
        self.roster.add(task)
        return task


# ------------------------------------------------------------------ holds


def test_a_plan_holds_while_every_known_switch_is_accounted_for_and_its_basis_stands() -> None:
    plan = PlanRec(1, None, A, 1 << S1, SUMMARY, {})
    s1_open = Knowledge(1 << S1, 1 << S1)
    both = Knowledge(0b11, 0b01)
    assert holds(plan, None, Knowledge())
    assert holds(plan, None, s1_open)
    assert not holds(plan, None, both)  # s2 learnt, not accounted for
    assert holds(plan, None, both, extra=1 << S2)  # ... unless the decision accounts for it
    assert holds(plan, s1_open, s1_open)
    assert not holds(plan, s1_open, Knowledge(1 << S1, 0))  # its basis replaced (s1 now closed)
    assert not holds(plan, s1_open, Knowledge())  # its basis forgotten


# ------------------------------------------------------------------ checks


def test_observations_are_checked_and_sorted_by_switch() -> None:
    m = _entry()
    assert observations(m, (SwitchObs("s2", False), SwitchObs("s1", True)), A) == [(S1, True), (S2, False)]
    assert observations(m, (SwitchObs("s1", True), SwitchObs("s1", True)), A) == [(S1, True)]
    with pytest.raises(UnknownSwitch):
        observations(m, (SwitchObs("nope", True),), A)
    with pytest.raises(InvalidObservation, match="does not end there"):
        observations(m, (SwitchObs("s2", True),), B)  # s2 joins a and c
    with pytest.raises(InvalidObservation, match="both open and closed"):
        observations(m, (SwitchObs("s1", True), SwitchObs("s1", False)), A)
    assert ttls(m, (SwitchObs("s1", True, ttl_ns=5), SwitchObs("s2", False))) == {S1: 5}


def test_a_report_names_a_switch_of_the_map_seen_from_one_of_its_ends() -> None:
    m = _entry()
    assert reported(m, SwitchReport("s2", True)) == (S2, -1)
    assert reported(m, SwitchReport("s2", True, at="c")) == (S2, C)
    with pytest.raises(InvalidObservation):
        reported(m, SwitchReport("s2", True, at="b"))
    with pytest.raises(UnknownSwitch):
        reported(m, SwitchReport("s9", True))


def test_policy_first_refuses_a_contradiction_and_records_it() -> None:
    m = _entry("first")
    m.knowledge.merge([(S1, True)], "x", A, 1)
    k = m.knowledge.knowledge
    check_conflicts(m, k, [(S1, True), (S2, False)], source="y", at=A, t=2)  # agrees: nothing
    assert m.knowledge.conflicts == 0
    with pytest.raises(KnowledgeConflict, match="'s1' is known open"):
        check_conflicts(m, k, [(S1, False)], source="y", at=A, t=3)
    assert m.knowledge.conflicts == 1
    latest = _entry("latest")
    latest.knowledge.merge([(S1, True)], "x", A, 1)
    check_conflicts(latest, latest.knowledge.knowledge, [(S1, False)], source="y", at=A, t=3)  # not here


# ------------------------------------------------------------------ learn and replan


def test_learning_replans_only_the_active_sharing_agents_whose_plans_it_breaks_in_id_order() -> None:
    f = Fleet()
    f.add(_task("r3"))
    f.add(_task("r1"))
    f.add(_task("r2", accounted=1 << S2))  # its plan accounted for s2: it holds
    f.add(_task("r4", share=False))  # plans with its own observations
    f.add(_task("r5", state=TaskState.REPLANNING))  # already replanning
    f.add(_task("r0"))  # the requester: its own request decides
    f.learning.learn(f.m, [(S2, False)], source="r0", at=A, t=10, exclude="r0")
    assert f.replans == [("r1", B, "update"), ("r3", B, "update")]
    assert [f.ctx.tasks[a].state for a in ("r1", "r3")] == [TaskState.REPLANNING] * 2
    assert f.ctx.tasks["r1"].replans == 1 and f.ctx.tasks["r2"].replans == 0
    (out,) = f.ctx.out.take()
    assert isinstance(out, SendKnowledge) and out.update.map == "m" and out.update.version == 1
    assert [(st.switch, st.open) for st in out.update.changed] == [("s2", False)]


def test_a_duplicate_changes_nothing_and_publishes_nothing() -> None:
    f = Fleet()
    f.add(_task("r1"))
    f.learning.learn(f.m, [(S1, True)], source="x", at=A, t=1, exclude=None)
    f.ctx.out.take()
    f.replans.clear()
    f.learning.learn(f.m, [(S1, True)], source="y", at=A, t=2, exclude=None)
    assert f.ctx.out.take() == [] and f.replans == [] and f.m.knowledge.version == 1


def test_statuses_expire_at_their_event_time_and_the_broken_plans_are_replanned() -> None:
    f = Fleet()
    f.add(_task("r1", accounted=0b11))  # accounts for both: only forgetting breaks its basis
    f.ctx.basis["r1"] = Knowledge(1 << S1, 1 << S1)
    f.learning.learn(f.m, [(S1, True)], source="x", at=A, t=100, exclude=None, ttl={S1: 50})
    f.ctx.out.take()
    f.learning.expire(149)  # due at 150: nothing yet
    assert f.ctx.out.take() == [] and f.replans == []
    f.learning.expire(150)
    assert f.ctx.out.take() == [SendKnowledge(KnowledgeUpdate("m", 2, (), ("s1",)))]
    assert f.replans == [("r1", B, "update")]
    f.learning.expire(10**9)  # nothing left to expire
    assert f.ctx.out.take() == []


# ------------------------------------------------------------------ the roster's idle rule


def test_an_ended_task_frees_its_slot_after_agent_idle_ns_of_silence() -> None:
    f = Fleet(idle=100)
    t = f.add(_task("r1", state=TaskState.ACTIVE))
    t.last_ns = 0
    f.roster.free_idle(100)  # still active at its first look: looked at again at 200
    assert "r1" in f.ctx.tasks
    t.state = TaskState.ARRIVED
    f.ctx.counts[TaskState.ACTIVE] -= 1
    f.ctx.counts[TaskState.ARRIVED] += 1
    t.ended_ns = 150
    f.roster.free_idle(200)  # ended at 150: free at 250
    assert "r1" in f.ctx.tasks and f.ctx.out.take() == []
    f.roster.free_idle(249)
    assert "r1" in f.ctx.tasks
    f.roster.free_idle(250)
    assert "r1" not in f.ctx.tasks and f.roster.names(0, 10) == [] and f.roster.on("m") == []
    assert f.ctx.out.take() == [
        Logged("agent_freed", "'r1': slot freed, task 1 arrived and no request for 100 ns")
    ]
    assert f.ctx.counts[TaskState.ARRIVED] == 0


def test_the_roster_keeps_agents_sorted_per_map_and_overall() -> None:
    f = Fleet()
    for name in ("r2", "r10", "r1"):
        f.add(_task(name))
    assert f.roster.names(0, 10) == ["r1", "r10", "r2"]
    assert f.roster.names(1, 1) == ["r10"]
    assert f.roster.on("m") == ["r1", "r10", "r2"] and f.roster.on("other") == []
    moved = _task("r10")
    moved.map_id = "other"
    f.roster.replace(f.ctx.tasks["r10"], moved)
    assert f.roster.on("m") == ["r1", "r2"] and f.roster.on("other") == ["r10"]
    f.roster.forget("r1")
    assert f.roster.names(0, 10) == ["r10", "r2"]
